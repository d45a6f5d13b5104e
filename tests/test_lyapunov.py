"""Lyapunov exponents by the QR method against the closed forms (docs/model.md, "The infinite
chain").

Mono-coupled chain: masses m on ground springs k (1 + delta_j), coupling k_c, R = k_c / k.
Statistical error of the estimate: ~ sqrt(gamma / n_total) in weak disorder, so a relative
error of 1 % needs gamma n_total ~ 1e4 (n_total = cells x chains); the chains below are sized
for <= 1.1 % (asserted), a third of the 3 % tolerance (the band centre's spread is ~10 %
above sqrt(gamma / n), hence its longer chains).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from threadpoolctl import threadpool_limits

from pipeline.localization import (
    LyapunovAccumulator,
    lyapunov_exponents,
    mono_coupled_theta_to_omega2,
    mono_coupled_transfer,
    train_transfer_matrices,
)
from pipeline.localization.lyapunov import MAX_INTERVAL
from pipeline.model import TrainParameters

FloatPair = tuple[np.ndarray, np.ndarray]


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


def _uniform_chain_gamma(theta_deg: float, sigma: float, R: float, n_chains: int, n_cells: int,
                         burn_in: int, seed: int) -> tuple[float, float, FloatPair]:
    """Mean and standard error over chains of the largest exponent, chunked."""
    rng = np.random.default_rng(seed)
    W = mono_coupled_theta_to_omega2(math.radians(theta_deg), R)
    half = math.sqrt(3.0) * sigma
    acc = LyapunovAccumulator((n_chains,), 2, burn_in=burn_in)
    chunk = max(1, 2**20 // n_chains)  # ~32 MB of matrices per chunk
    total = burn_in + n_cells
    done = 0
    while done < total:
        n = min(chunk, total - done)
        acc.update(mono_coupled_transfer(W, R, rng.uniform(-half, half, (n_chains, n))))
        done += n
    ex = acc.exponents()
    g = ex[:, 0]
    return float(g.mean()), float(g.std(ddof=1) / math.sqrt(n_chains)), (ex[:, 0], ex[:, 1])


@pytest.mark.parametrize(("theta", "n_cells"), [(45.0, 40_000), (60.0, 60_000),
                                                (120.0, 60_000)])
def test_weak_disorder_matches_perturbation_theory(theta: float, n_cells: int) -> None:
    sigma, R = 0.05, 1.0
    expected = sigma**2 / (8 * R**2 * math.sin(math.radians(theta)) ** 2)
    # burn-in 3 / gamma: the frame's first column is then e^-6 from the Oseledets direction
    g, err, (top, bottom) = _uniform_chain_gamma(theta, sigma, R, 400, n_cells,
                                                 int(3 / expected), seed=int(theta))
    assert err / g < 0.011
    assert g == pytest.approx(expected, rel=0.03)
    # det T = 1: the two exponents are exactly opposite
    np.testing.assert_allclose(top + bottom, 0.0, atol=1e-12)


def test_band_centre_anomaly() -> None:
    sigma, R = 0.05, 1.0
    g, err, _ = _uniform_chain_gamma(90.0, sigma, R, 400, 100_000, 10_000, seed=90)
    assert err / g < 0.011
    assert g == pytest.approx(0.1142 * sigma**2 / R**2, rel=0.03)
    # and clearly not the naive sigma^2 / (8 R^2) (9 % higher)
    assert g < 0.96 * sigma**2 / (8 * R**2)


def _strong_formula(a: float, lam: float) -> float:
    return ((a + lam) * math.log(abs(a + lam)) + (a - lam) * math.log(abs(a - lam))) / (2 * a) - 1


@pytest.mark.parametrize(("ratio", "theta"), [(10.0, 90.0), (10.0, 60.0), (30.0, 120.0)])
def test_strong_disorder_uniform_asymptote(ratio: float, theta: float) -> None:
    R = 1.0
    sigma = ratio * R
    rng = np.random.default_rng(7)
    half = math.sqrt(3.0) * sigma
    W = mono_coupled_theta_to_omega2(math.radians(theta), R)
    T = mono_coupled_transfer(W, R, rng.uniform(-half, half, (20, 20_000)))
    ex = lyapunov_exponents(T, burn_in=100)
    g = ex[:, 0]
    expected = _strong_formula(half / R, 2 * math.cos(math.radians(theta)))
    assert g.std(ddof=1) / math.sqrt(g.size) / expected < 0.002  # spread ~ 1/sqrt(n)
    assert g.mean() == pytest.approx(expected, rel=0.01)
    if theta == 90.0:
        assert expected == pytest.approx(math.log(math.sqrt(3) * sigma / R) - 1, rel=1e-12)
    np.testing.assert_allclose(ex.sum(axis=-1), 0.0, atol=1e-12)


@pytest.mark.parametrize("t", [2.5, -3.0, 7.0, 1e3])
def test_ordered_stop_band_exact(t: float) -> None:
    T = np.broadcast_to(np.array([[t, -1.0], [1.0, 0.0]]), (3, 600, 2, 2))
    ex = lyapunov_exponents(T, burn_in=100)
    gamma = math.acosh(abs(t) / 2)
    np.testing.assert_allclose(ex[:, 0], gamma, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ex[:, 1], -gamma, rtol=0, atol=1e-10)


def test_ordered_pass_band_zero() -> None:
    theta = 1.0
    T = np.broadcast_to(np.array([[2 * math.cos(theta), -1.0], [1.0, 0.0]]), (2000, 2, 2))
    ex = lyapunov_exponents(T)
    np.testing.assert_allclose(ex, 0.0, atol=5e-3)  # O(1/n): bounded rotation


@pytest.mark.parametrize(("log_lam", "rtol", "interval"), [(3.0, 1e-10, 2), (10.0, 1e-6, 1)])
def test_large_growth_per_cell_is_resolved(log_lam: float, rtol: float, interval: int) -> None:
    """gamma = 3 and 10 per cell with a second direction decaying as fast: the QR interval drops
    to 2 and 1 cells and both exponents come out to the accuracy the entries allow."""
    lam = np.exp([log_lam, -log_lam])
    rng = np.random.default_rng(3)
    S = rng.standard_normal((2, 2)) + 2 * np.eye(2)
    T = S @ np.diag(lam) @ np.linalg.inv(S)
    Tn = np.broadcast_to(T, (64, 2, 2))
    ex = lyapunov_exponents(Tn, burn_in=8)
    np.testing.assert_allclose(ex, np.log(lam), rtol=rtol)
    acc = LyapunovAccumulator((), 2)
    acc.update(Tn)
    assert acc.last_interval == interval


def test_interval_adapts_to_norms() -> None:
    T = np.broadcast_to(np.array([[1.0, 0.01], [0.0, 1.0]]), (256, 2, 2))
    acc = LyapunovAccumulator((), 2)
    acc.update(T)
    assert acc.last_interval == MAX_INTERVAL
    acc = LyapunovAccumulator((), 2)
    acc.update(np.broadcast_to(np.array([[40.0, -1.0], [1.0, 0.0]]), (256, 2, 2)))
    assert acc.last_interval == 2  # ||T||_F^2 ~ 1602: 1602^2 < 1e8 < 1602^3 -> 2


def _four_by_four_chain(rng: np.random.Generator, n: int, spread: float) -> np.ndarray:
    """Random symplectic 4 x 4 cells: exp of a Hamiltonian matrix times a fixed symplectic."""
    J = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.eye(2), np.zeros((2, 2))]])
    A = np.array([[3.0, 0.3], [0.0, 1.5]])
    base = np.block([[A, np.zeros((2, 2))], [np.zeros((2, 2)), np.linalg.inv(A).T]])
    out = np.empty((n, 4, 4))
    for i in range(n):
        Hs = rng.standard_normal((4, 4)) * spread
        out[i] = expm(J @ (0.5 * (Hs + Hs.T))) @ base
    assert np.abs(out[0].T @ J @ out[0] - J).max() < 1e-10
    return out


def test_pairs_for_symplectic_4x4_strong_disorder() -> None:
    rng = np.random.default_rng(11)
    T = _four_by_four_chain(rng, 4000, spread=1.5)
    ex = lyapunov_exponents(T[None], burn_in=200)[0]
    assert ex[0] > ex[1] > 0 > ex[2] > ex[3]
    np.testing.assert_allclose(ex + ex[::-1], 0.0, atol=2e-3 * ex[0])


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_pairs_for_train_cells_ordered_and_disordered(model: str) -> None:
    p = TrainParameters.paper(model, n_cars=3001)
    rng = np.random.default_rng(5)
    d = rng.uniform(-0.5, 0.5, p.n_cars)  # strong: +-50 % on k_f = k_b
    q = p.replace(k_f=p.k_f * (1 + d), k_b=p.k_b * (1 + d))
    w = np.array([0.37, 0.38, 0.45, 0.6])
    # 0.37 lies in a complex stop band (a quartet e^(+-g +- iq)): equal exponents rotate within
    # their Oseledets plane and pair only to O(1/n)
    for params, tol in ((p, 1e-5), (q, 1e-3)):
        T = train_transfer_matrices(params, w)
        ex = lyapunov_exponents(T, burn_in=500)
        assert np.all(np.diff(ex, axis=-1) <= 0)
        scale = np.maximum(ex[:, :1], 1.0)
        np.testing.assert_allclose((ex + ex[:, ::-1]) / scale, 0.0, atol=tol)


def test_chunked_feeding_and_burn_in_are_consistent() -> None:
    rng = np.random.default_rng(2)
    T = mono_coupled_transfer(2.0, 1.0, rng.uniform(-0.5, 0.5, (4, 3000)))
    whole = lyapunov_exponents(T, burn_in=700)
    acc = LyapunovAccumulator((4,), 2, burn_in=700)
    for start in range(0, 3000, 450):
        acc.update(T[:, start:start + 450])
    assert acc.n_accumulated == 2300
    np.testing.assert_allclose(acc.exponents(), whole, rtol=1e-9)
    fixed = lyapunov_exponents(T, burn_in=700, reorth_every=3)
    np.testing.assert_allclose(fixed, whole, rtol=1e-9)


def test_input_errors() -> None:
    with pytest.raises(ValueError, match=r"\(\.\.\., n_cells, d, d\)"):
        lyapunov_exponents(np.zeros((5, 2, 3)))
    with pytest.raises(ValueError, match="burn_in"):
        lyapunov_exponents(np.broadcast_to(np.eye(2), (10, 2, 2)), burn_in=10)
    acc = LyapunovAccumulator((3,), 2)
    with pytest.raises(ValueError, match="expected shape"):
        acc.update(np.zeros((4, 10, 2, 2)))
    with pytest.raises(ValueError, match="no cells accumulated"):
        acc.exponents()
    with pytest.raises(ValueError, match="singular"):
        lyapunov_exponents(np.zeros((1, 4, 2, 2)))
