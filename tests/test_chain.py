"""gamma(omega) of the infinite train chain, and the decay of modes of a long finite train."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eig_banded, solve_banded
from threadpoolctl import threadpool_limits

from pipeline.localization import (
    car_amplitudes,
    car_masses,
    cell_matrices,
    cell_matrix,
    infinite_chain_gamma,
    localization_factor,
    nominal_cell,
    ordered_exponents,
    peak_car,
)
from pipeline.model import TrainParameters, assemble
from pipeline.model.distributions import Normal, Uniform
from pipeline.model.trains import car_end_displacements


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_ordered_chain_is_exact(model: str) -> None:
    p = TrainParameters.paper(model)
    w = np.array([0.30, 0.36, 0.375, 0.45, 2.0])
    res = infinite_chain_gamma(p, w, {}, n_cells=3000, n_chains=2, burn_in=300)
    exact = ordered_exponents(p, w)
    stop = exact[:, 1] > 1e-3
    # real stop band: exact after burn-in; complex stop band (eigenvalue quartet
    # e^(+-g +- iq), equal exponents rotating within their plane): O(1 / n)
    real = stop & (exact[:, 0] - exact[:, 1] > 1e-3)
    np.testing.assert_allclose(res.gamma[real], exact[real, 1], rtol=1e-9)
    np.testing.assert_allclose(res.exponents[real, 0, 0], exact[real, 0], rtol=1e-9)
    np.testing.assert_allclose(res.gamma_err[real], 0.0, atol=1e-12)
    np.testing.assert_allclose(res.gamma[stop], exact[stop, 1], rtol=2e-3)
    assert np.all(res.gamma[~stop] < 2e-3)  # pass band: 0 up to O(1 / n)


def test_pairs_and_reproducibility_under_strong_disorder() -> None:
    p = TrainParameters.paper("LTB")
    spec = {"k_fb": Uniform(low=-0.6, high=0.6), "mass": Uniform(low=-0.2, high=0.2),
            "k_eta": Uniform(low=0.0, high=1.0), "k_alpha": Normal(sigma=0.1)}
    w = np.array([0.3, 0.38, 0.42])
    a = infinite_chain_gamma(p, w, spec, n_cells=4000, n_chains=4, seed=5)
    ex = a.exponents
    assert np.all(ex[..., 1] > 0)
    np.testing.assert_allclose(ex + ex[..., ::-1], 0.0, atol=5e-3 * np.abs(ex).max())
    assert np.all(a.gamma_err > 0) and np.all(a.gamma_err < 0.05 * a.gamma)
    # same seed: same numbers; a frequency's gamma does not depend on the other frequencies
    b = infinite_chain_gamma(p, w[1:2], spec, n_cells=4000, n_chains=4, seed=5)
    assert b.gamma[0] == pytest.approx(a.gamma[1], rel=1e-12)
    c = infinite_chain_gamma(p, w[1:2], spec, n_cells=4000, n_chains=4, seed=6)
    assert c.gamma[0] != b.gamma[0]
    assert c.gamma[0] == pytest.approx(b.gamma[0], abs=5 * (b.gamma_err[0] + c.gamma_err[0]))


def test_cell_disorder_definitions() -> None:
    """mass scales m and J (not the fluid's added mass); k_fb scales k_f and k_b together."""
    p = TrainParameters.paper("LTB")
    m_y, m_a = car_masses(p)
    f = np.array([1.0, 1.3])
    T = cell_matrices(p, np.array([0.4]), {"mass": f, "k_fb": f[::-1], "k_alpha": f})[0]
    for i in range(2):
        ref = cell_matrix(0.4, half_length=p.half_length[0],
                          mass_y=p.mass[0] * f[i] + (m_y[0] - p.mass[0]),
                          mass_alpha=p.inertia[0] * f[i] + (m_a[0] - p.inertia[0]),
                          k_f=p.k_f[0] * f[1 - i], k_b=p.k_b[0] * f[1 - i], k_eta=p.k_eta[0],
                          k_alpha=p.k_alpha[0] * f[i], beta=p.beta)
        np.testing.assert_allclose(T[i], ref, rtol=1e-14)


def test_input_errors() -> None:
    p = TrainParameters.paper("LTB")
    with pytest.raises(ValueError, match="unknown properties"):
        infinite_chain_gamma(p, 0.4, {"k_z": Uniform(low=0, high=1)})
    with pytest.raises(ValueError, match="1 \\+ delta <= 0"):
        infinite_chain_gamma(p, 0.4, {"mass": Uniform(low=-2, high=-1.5)}, n_cells=10,
                             n_chains=2)
    with pytest.raises(ValueError, match="uniform"):
        infinite_chain_gamma(p.replace(k_f=np.linspace(1, 2, 16)), 0.4, {})
    with pytest.raises(ValueError, match="low <= high"):
        Uniform(low=1.0, high=0.0)
    with pytest.raises(ValueError, match="missing keys"):
        infinite_chain_gamma({"k_f": 1.0}, 0.4, {})


def test_nominal_cell_mapping_equals_train() -> None:
    p = TrainParameters.paper("LEB")
    cell = {**nominal_cell(p), "beta": p.beta, "rigid_joints": True}
    w = np.array([0.3, 0.5])
    np.testing.assert_array_equal(cell_matrices(cell, w, {}), cell_matrices(p, w, {}))
    spec = {"k_fb": Uniform(low=0, high=0.1)}
    a = infinite_chain_gamma(cell, w, spec, n_cells=500, n_chains=2)
    b = infinite_chain_gamma(p, w, spec, n_cells=500, n_chains=2)
    np.testing.assert_array_equal(a.gamma, b.gamma)


# ------------------------------------------------------------------ long finite train
def _banded(p: TrainParameters) -> tuple[np.ndarray, np.ndarray]:
    """K at u = 0 as an upper band (4, 2N) (K[3 - s, j] = K[j - s, j]) and the diagonal of M,
    written from docs/model.md's springs; checked against :func:`assemble` below."""
    N, n = p.n_cars, 2 * p.n_cars
    l = p.half_length
    bl = p.beta * l
    K = np.zeros((4, n))
    y = np.arange(0, n, 2)
    a = y + 1

    def add(i: np.ndarray, j: np.ndarray, v: np.ndarray | float) -> None:
        np.add.at(K, (3 - (j - i), j), v)

    add(y, y, p.k_f + p.k_b)
    add(y, a, (p.k_b - p.k_f) * bl)
    add(a, a, (p.k_f + p.k_b) * bl**2)
    dofs = [y[:-1], a[:-1], y[1:], a[1:]]
    coef = [-np.ones(N - 1), -l[:-1], np.ones(N - 1), -l[1:]]
    for s in range(4):
        for t in range(s, 4):
            add(dofs[s], dofs[t], p.k_eta * coef[s] * coef[t])
    add(a[:-1], a[:-1], p.k_alpha)
    add(a[1:], a[1:], p.k_alpha)
    add(a[:-1], a[1:], -p.k_alpha)
    m_y, m_a = car_masses(p)
    M = np.empty(n)
    M[y], M[a] = m_y, m_a
    return K, M


def _k_disordered(n_cars: int, seed: int) -> TrainParameters:
    p = TrainParameters.paper("LTB", n_cars=n_cars)
    d = np.random.default_rng(seed).uniform(0.0, 0.1, n_cars)  # k_f = k_b share one draw
    return p.replace(k_f=p.k_f * (1 + d), k_b=p.k_b * (1 + d))


def test_banded_matrices_match_assembly() -> None:
    p = _k_disordered(7, 0)
    p = p.replace(k_eta=p.k_eta * np.linspace(0.9, 1.1, 6), k_alpha=p.k_alpha * 1.05)
    Kb, Mb = _banded(p)
    parts = assemble(p)
    K = sum(np.diag(Kb[3 - s, s:], s) + (np.diag(Kb[3 - s, s:], -s) if s else 0)
            for s in range(4))
    np.testing.assert_allclose(K, parts.K0[0], atol=1e-12)
    np.testing.assert_array_equal(Mb, np.diagonal(parts.M[0]))


def _modes_in_window(p: TrainParameters, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Modes with lo <= omega <= hi: eigenvalues of the banded M^-1/2 K M^-1/2 (LAPACK sbevx,
    no vectors: O(N)), vectors by two steps of inverse iteration with a banded LU each."""
    K, M = _banded(p)
    n = M.size
    s = 1 / np.sqrt(M)
    ab = np.zeros((4, n))
    for k in range(4):
        ab[3 - k, k:] = K[3 - k, k:] * s[: n - k] * s[k:]
    full = np.zeros((7, n))
    full[:4] = ab
    for k in range(1, 4):
        full[3 + k, : n - k] = ab[3 - k, k:]
    w2 = eig_banded(ab, eigvals_only=True, select="v", select_range=(lo**2, hi**2))
    rng = np.random.default_rng(0)
    vecs = np.empty((n, w2.size))
    for i, lam in enumerate(w2):
        A = full.copy()
        A[3] -= lam
        x = rng.standard_normal(n)
        for _ in range(2):
            x = solve_banded((3, 3), A, x, check_finite=False)
            x /= np.linalg.norm(x)
        vecs[:, i] = x
    return np.sqrt(w2), vecs * s[:, None]


def test_long_train_modes_decay_at_the_infinite_chain_rate() -> None:
    """3000 cars, k_f = k_b uniform on [0, 0.1] per car (sigma / R ~ 2: modes localized within
    a few cars): in three frequency windows of the lowest band, the mean decay rate of the
    modes (peaks away from the ends) is the infinite chain's gamma at their frequencies, within
    10 %. Over six trains the window means lie 0.91-1.03 of gamma_inf (0.95-1.00 pooled)."""
    N = 3000
    p = _k_disordered(N, 7)
    grid = np.linspace(0.376, 0.394, 19)
    chain = infinite_chain_gamma(TrainParameters.paper("LTB"), grid,
                                 {"k_fb": Uniform(low=0, high=0.1)}, n_cells=8000, n_chains=8,
                                 seed=3)
    assert np.all(chain.gamma_err < 0.01 * chain.gamma)
    fitted, expected = [], []
    for lo, hi in ((0.378, 0.379), (0.3845, 0.3855), (0.390, 0.391)):
        omega, shapes = _modes_in_window(p, lo, hi)
        amp = car_amplitudes(car_end_displacements(shapes, p.half_length))
        peak = peak_car(amp)
        inner = (peak > 100) & (peak < N - 100)
        assert inner.sum() >= 100
        g = localization_factor(amp[inner])
        g_inf = np.interp(omega[inner], grid, chain.gamma)
        assert g.mean() == pytest.approx(g_inf.mean(), rel=0.10)
        fitted.append(g)
        expected.append(g_inf)
    assert np.concatenate(fitted).mean() == pytest.approx(np.concatenate(expected).mean(),
                                                          rel=0.10)
    # the modes are localized well within the train: xi of one to three cars
    assert 0.3 < np.concatenate(fitted).mean() < 1.0
