"""Train cell transfer matrices against the assembled model (docs/model.md) at u = 0."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh
from threadpoolctl import threadpool_limits

from pipeline.dynamics import modal_analysis
from pipeline.localization import (
    SYMPLECTIC_FORM,
    car_amplitudes,
    cell_matrices,
    coupler_matrix,
    free_free_determinant,
    ordered_exponents,
    pass_band,
    train_transfer_matrices,
)
from pipeline.model import TrainParameters, solver_parts


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


def _disordered(model: str, n_cars: int, seed: int) -> TrainParameters:
    p = TrainParameters.paper(model, n_cars=n_cars)
    rng = np.random.default_rng(seed)
    fields = {k: getattr(p, k) * (1 + rng.uniform(0, 0.1, n)) for k, n in
              (("mass", n_cars), ("k_f", n_cars), ("k_b", n_cars), ("k_alpha", n_cars - 1),
               ("k_eta", n_cars - 1))}
    fields["inertia"] = p.inertia * fields["mass"] / p.mass
    return p.replace(**fields)


def _bisect(p: TrainParameters, lo: np.ndarray, hi: np.ndarray, n_iter: int = 60
            ) -> np.ndarray:
    """Vectorised bisection of free_free_determinant on brackets with a sign change."""
    f_lo = free_free_determinant(p, lo)
    assert np.all(f_lo * free_free_determinant(p, hi) < 0), "bracket without a sign change"
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        f_mid = free_free_determinant(p, mid)
        left = f_lo * f_mid <= 0
        hi = np.where(left, mid, hi)
        lo = np.where(left, lo, mid)
        f_lo = np.where(left, f_lo, f_mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("model", ["LTB", "LEB"])
@pytest.mark.parametrize("disordered", [False, True])
def test_free_free_roots_are_the_assembled_frequencies(model: str, disordered: bool) -> None:
    """The transfer-matrix derivation reproduces every natural frequency of the finite train
    (all 32 LTB / 17 LEB modes of the 16-car train, disorder on every property): the frequency
    determinant changes sign once between consecutive modal frequencies (and nowhere else on a
    fine grid), and its roots are the frequencies."""
    p = _disordered(model, 16, 4) if disordered else TrainParameters.paper(model)
    om = modal_analysis(p).omega
    edges = np.concatenate([[0.5 * om[0]], 0.5 * (om[1:] + om[:-1]), [1.5 * om[-1]]])
    roots = _bisect(p, edges[:-1], edges[1:])
    np.testing.assert_allclose(roots, om, rtol=1e-10)
    grid = np.concatenate([np.linspace(e0, e1, 60) for e0, e1 in zip(edges[:-1], edges[1:],
                                                                         strict=True)])
    d = free_free_determinant(p, grid)
    assert np.count_nonzero(np.sign(d[:-1]) != np.sign(d[1:])) == om.size


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_symplectic(model: str) -> None:
    T = train_transfer_matrices(_disordered(model, 8, 1), np.array([0.2, 0.374, 0.6, 2.0]))
    J = SYMPLECTIC_FORM
    err = np.swapaxes(T, -1, -2) @ J @ T - J
    scale = np.linalg.norm(T, axis=(-2, -1))[..., None, None] ** 2
    assert np.abs(err / scale).max() < 1e-14
    np.testing.assert_allclose(np.linalg.det(T), 1.0, rtol=1e-9)


def test_rigid_joint_is_the_stiff_shear_limit() -> None:
    """LEB with exact rigid joints = limit k_eta -> inf of the penalty form, O(1/k_eta)."""
    p = TrainParameters.paper("LEB", n_cars=4)
    w = np.array([0.4, 0.8])
    T_rigid = cell_matrices(p, w, {})
    for k_eta, tol in ((1e4, 2e-3), (1e7, 2e-6)):
        q = p.replace(k_eta=np.full(3, k_eta), rigid_joints=False)
        T_pen = cell_matrices(q, w, {})
        assert np.abs(T_pen - T_rigid).max() / np.abs(T_rigid).max() < tol
    G = coupler_matrix(1.0, 2.0, rigid_joints=True)
    assert G[0, 2] == 0.0 and G[1, 3] == 0.5
    with pytest.raises(ValueError, match="broken"):
        coupler_matrix(0.0, 2.0)


def _bloch_bands(model: str, n_q: int = 801) -> tuple[TrainParameters, np.ndarray, np.ndarray]:
    """omega(q) of an interior cell of the assembled (reduced for LEB) matrices of an ordered
    12-car train: K(q) = sum_s K_{j, j+s} e^{i q s} (+ h.c.), same for M."""
    p = TrainParameters.paper(model, n_cars=12)
    parts, T = solver_parts(p)
    K, M = parts.K0[0], parts.M[0]
    d = 2 if T is None else 1  # DOFs per cell: (y, alpha) per car, or one joint
    j = 5
    reach = 3
    kb = [K[d * j:d * j + d, d * (j + s):d * (j + s) + d] for s in range(reach + 1)]
    mb = [M[d * j:d * j + d, d * (j + s):d * (j + s) + d] for s in range(reach + 1)]
    assert np.abs(kb[reach]).max() == 0 and np.abs(mb[reach]).max() == 0
    qs = np.linspace(0.0, np.pi, n_q)
    out = []
    for q in qs:
        Kq = kb[0].astype(complex)
        Mq = mb[0].astype(complex)
        for s in range(1, reach):
            Kq = Kq + kb[s] * np.exp(1j * q * s) + kb[s].T * np.exp(-1j * q * s)
            Mq = Mq + mb[s] * np.exp(1j * q * s) + mb[s].T * np.exp(-1j * q * s)
        out.append(np.sqrt(eigh(Kq, Mq, eigvals_only=True)))
    return p, qs, np.array(out)


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_dispersion_matches_bloch_analysis(model: str) -> None:
    p, qs, W = _bloch_bands(model)
    # at every omega(q) the cell matrix has the Bloch eigenvalue e^{iq}
    sub = slice(0, None, 20)
    for b in range(W.shape[1]):
        lam = np.linalg.eigvals(cell_matrices(p, W[sub, b], {}))
        dist = np.min(np.abs(lam - np.exp(1j * qs[sub])[:, None]), axis=-1)
        assert dist.max() < 1e-6  # eigenvalues at band edges are double: sqrt(eps) accuracy
    # pass bands from the transfer matrix agree with the Bloch bands away from their edges
    bands = [(W[:, b].min(), W[:, b].max()) for b in range(W.shape[1])]
    grid = np.linspace(0.3, 1.5, 2401)
    inside = np.zeros(grid.size, bool)
    near_edge = np.zeros(grid.size, bool)
    for lo, hi in bands:
        inside |= (grid >= lo) & (grid <= hi)
        near_edge |= (np.abs(grid - lo) < 1e-4) | (np.abs(grid - hi) < 1e-4)
    np.testing.assert_array_equal(pass_band(p, grid)[~near_edge], inside[~near_edge])
    # band edges: inside just within, outside just beyond (lowest branch: omega_0 at q = 0)
    lo, hi = bands[0]
    assert lo == pytest.approx(np.sqrt(2.0 / (p.mass[0] + 2 * p.chi * p.mu * p.half_length[0])),
                               rel=1e-12)
    assert pass_band(p, np.array([lo * (1 + 1e-5), hi * (1 - 1e-5)])).all()
    assert not pass_band(p, np.array([lo * (1 - 1e-5), hi * (1 + 1e-5)])).any()
    if model == "LTB":
        assert hi == pytest.approx(0.384276, abs=1e-6)  # a narrow band: k_eta << k_f + k_b


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_finite_ordered_train_lies_in_pass_bands_except_end_modes(model: str) -> None:
    """Every mode of the ordered 50-car train lies in a pass band, except modes localized at the
    free ends (stop-band surface modes), which decay into the train at the ordered chain's
    rate."""
    _, _, W = _bloch_bands(model)
    bands = [(W[:, b].min(), W[:, b].max()) for b in range(W.shape[1])]
    p = TrainParameters.paper(model, n_cars=50)
    res = modal_analysis(p)
    inside = np.zeros(res.omega.size, bool)
    for lo, hi in bands:
        inside |= (res.omega >= lo * (1 - 1e-9)) & (res.omega <= hi * (1 + 1e-9))
    outside = np.flatnonzero(~inside)
    if model == "LEB":
        assert outside.size == 0
        return
    # LTB: one pair of end modes just below the second (yaw) band, omega ~ 0.486
    assert outside.size == 2
    assert np.all(np.abs(res.omega[outside] - 0.4861) < 1e-3)
    for i in outside:
        A = car_amplitudes(res.end_displacements[i])
        A = A / A.max()
        assert A[:3].max() == 1.0 or A[-3:].max() == 1.0  # peak at an end
        assert A[25] < 0.25  # e^{-0.1 * 25} from either end
        rate = -np.polyfit(np.arange(1, 9), np.log(A[1:9]), 1)[0]  # before the ends interfere
        gamma = ordered_exponents(p, res.omega[i])[1]
        assert rate == pytest.approx(gamma, rel=0.05)
