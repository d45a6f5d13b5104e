"""Finite-chain localization measures on synthetic modes of known shape (their speed is
measured by benchmarks/run_all.py, part (e))."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from threadpoolctl import threadpool_limits

from pipeline.dynamics import modal_analysis
from pipeline.localization import (
    CLASS_NAMES,
    EXTENDED,
    STRONG,
    WEAK,
    car_amplitudes,
    localization_class,
    localization_factor,
    localization_length,
    mac,
    mode_measures,
    participation_ratio,
    peak_car,
)
from pipeline.model import TrainBatch, TrainParameters, assemble
from pipeline.model.trains import car_end_displacements


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


def _exp_mode(n: int, peak: int, gamma: float, *, alternate: bool = False) -> np.ndarray:
    j = np.arange(n)
    a = np.exp(-gamma * np.abs(j - peak))
    return a * np.where(j % 2 == 1, -1.0, 1.0) if alternate else a


def test_car_amplitude_is_the_larger_end_displacement() -> None:
    l = np.array([2.0, 3.0])
    # car 1: y = 1, alpha = 0.5 -> ends 0, 2; car 2: y = -1, alpha = 0.1 -> ends -1.3, -0.7
    shapes = np.array([[1.0], [0.5], [-1.0], [0.1]])
    ends = car_end_displacements(shapes, l)
    np.testing.assert_allclose(car_amplitudes(ends), [[2.0, 1.3]])
    with pytest.raises(ValueError, match=r"\(\.\.\., N, 2\)"):
        car_amplitudes(np.zeros((3, 4)))


@pytest.mark.parametrize(("peak", "gamma"), [(20, 0.3), (0, 0.5), (39, 0.2), (5, 1.7)])
def test_exponential_modes_recovered(peak: int, gamma: float) -> None:
    """gamma from both sides (or one, at an end), exact for a pure exponential; PR in closed
    form; sign alternation (nodes between cars) does not matter."""
    n = 40
    for alternate in (False, True):
        a = np.abs(_exp_mode(n, peak, gamma, alternate=alternate))
        assert localization_factor(a) == pytest.approx(gamma, rel=1e-10)
        assert localization_length(a) == pytest.approx(1 / gamma, rel=1e-10)
        assert peak_car(a) == peak + 1
        s2 = np.sum(a**2)
        assert participation_ratio(a) == pytest.approx(s2**2 / (n * np.sum(a**4)), rel=1e-12)


def test_participation_ratio_limits() -> None:
    n = 16
    assert participation_ratio(np.ones(n)) == pytest.approx(1.0)
    one = np.zeros(n)
    one[4] = 3.0
    assert participation_ratio(one) == pytest.approx(1 / n)
    sine = np.abs(np.sin(np.pi * (np.arange(200) + 0.5) / 200 * 3))
    assert participation_ratio(sine) == pytest.approx(2 / 3, rel=1e-3)
    # a strongly localized mode: PR ~ tanh(gamma) / (N tanh(2 gamma)) * (...) ~ 1 / (N gamma)
    a = _exp_mode(400, 200, 0.05)
    assert participation_ratio(a) * 400 == pytest.approx(
        (1 / np.tanh(0.05)) ** 2 / (1 / np.tanh(0.1)), rel=1e-3)


def test_extended_and_oscillating_modes_have_no_decay() -> None:
    j = np.arange(16)
    for k in (1, 2, 3, 7):
        a = np.abs(np.cos(np.pi * k * (j + 0.5) / 16))
        # the envelope is flat up to the sampling of the cosine's crests: nodes are not decay
        assert localization_factor(a) * 16 < 0.5  # gamma N: far below the strong threshold 8


def test_noise_floor_and_single_car_modes() -> None:
    # a steep mode whose tail sinks into rounding noise: the noise is ignored
    rng = np.random.default_rng(0)
    a = _exp_mode(60, 30, 2.0) + 1e-16 * rng.random(60)
    assert localization_factor(a) == pytest.approx(2.0, rel=1e-6)
    # truncated by the floor: still the slope, not flattened by the cut
    b = _exp_mode(300, 150, 0.4) * np.exp(0.3 * rng.standard_normal(300))
    g = localization_factor(b, noise_floor=1e-8)
    assert g == pytest.approx(0.4, rel=0.08)
    # a mode on one car (everything else below the floor) gets the floor's bound
    c = np.zeros(16)
    c[7] = 1.0
    assert localization_factor(c) == pytest.approx(np.log(1e11))
    assert np.isnan(localization_factor(np.zeros(16)))


def test_truncation_bias_is_removed_on_average() -> None:
    """Random-walk tails (log amplitude with drift -gamma and unit-variance steps, as in a
    disordered chain) cut by the noise floor: the mean fitted gamma is unbiased to 3 %."""
    rng = np.random.default_rng(1)
    gamma, n = 0.5, 241
    steps = -gamma + 0.6 * rng.standard_normal((400, 2, 120))
    side = np.concatenate([np.zeros((400, 2, 1)), np.cumsum(steps, axis=-1)], axis=-1)
    side = np.minimum(side, -1e-3)
    side[..., 0] = 0.0
    ln_a = np.concatenate([side[:, 0, ::-1], side[:, 1, 1:]], axis=-1)
    assert ln_a.shape == (400, n)
    g = localization_factor(np.exp(ln_a), noise_floor=1e-11)
    assert g.mean() == pytest.approx(gamma, rel=0.03)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(1e-6, 1e3), min_size=2, max_size=40),
       st.floats(1e-3, 1e3))
def test_measure_invariants(amps: list[float], scale: float) -> None:
    a = np.array(amps)
    pr = participation_ratio(a)
    assert 1 / a.size - 1e-12 <= pr <= 1 + 1e-12
    assert participation_ratio(scale * a) == pytest.approx(pr, rel=1e-9)
    g = localization_factor(a)
    assert g >= 0
    assert localization_factor(scale * a) == pytest.approx(g, rel=1e-6, abs=1e-9)
    assume(np.count_nonzero(a == a.max()) == 1)  # ties: the first maximum is the peak
    assert localization_factor(a[::-1]) == pytest.approx(g, rel=1e-6, abs=1e-9)


def test_mac_with_mass_matrix() -> None:
    rng = np.random.default_rng(3)
    n = 6
    M = np.diag(rng.uniform(0.5, 2.0, n))
    phi = rng.standard_normal((n, 3))
    m = mac(phi, phi, M)
    np.testing.assert_allclose(np.diagonal(m), 1.0)
    assert np.all((m >= 0) & (m <= 1 + 1e-12))
    np.testing.assert_allclose(m, m.T)
    # scaling and sign do not matter; M-orthogonal vectors give 0
    np.testing.assert_allclose(mac(-3 * phi, phi, M), m)
    psi = phi[:, 1] - (phi[:, 0] @ M @ phi[:, 1]) / (phi[:, 0] @ M @ phi[:, 0]) * phi[:, 0]
    assert mac(phi[:, :1], psi[:, None], M)[0, 0] == pytest.approx(0.0, abs=1e-20)
    # a mode mixed 60/40 (in M-norm) between two M-orthonormal modes
    p = TrainParameters.paper("LTB", n_cars=8)
    res = modal_analysis(p, 4)
    Mf = assemble(p).M[0]
    mix = np.sqrt(0.6) * res.shapes[:, 0] + np.sqrt(0.4) * res.shapes[:, 1]
    np.testing.assert_allclose(mac(mix[:, None], res.shapes, Mf)[0], [0.6, 0.4, 0, 0],
                               atol=1e-10)
    with pytest.raises(ValueError, match="mass matrix"):
        mac(phi, phi, np.ones(n))


def test_classes() -> None:
    cls = localization_class([0.1, 9.0, 1.0, 2.0, 0.5], [0.7, 0.5, 0.1, 0.5, 0.9],
                             [0.99, 0.99, 0.99, 0.5, 0.95])
    np.testing.assert_array_equal(cls, [EXTENDED, STRONG, STRONG, WEAK, EXTENDED])
    assert CLASS_NAMES[STRONG] == "strong" and CLASS_NAMES[WEAK] == "weak"
    assert localization_class(1.0, 0.7) == EXTENDED


def _batch(model: str, B: int, seed: int) -> TrainBatch:
    base = TrainParameters.paper(model)
    rng = np.random.default_rng(seed)
    a = {k: np.repeat(np.asarray(getattr(base, k))[None], B, 0)
         for k in TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS}
    d = rng.uniform(0, 0.1, (B, base.n_cars))
    a["k_f"] = a["k_f"] * (1 + d)
    a["k_b"] = a["k_b"] * (1 + d)
    return TrainBatch(base, a)


def test_mode_measures_on_trains() -> None:
    base = TrainParameters.paper("LTB")
    ref = modal_analysis(base, 16)
    batch = _batch("LTB", 2000, 0)
    res = modal_analysis(batch, 16)
    M = assemble(batch).M
    out = mode_measures(res.end_displacements, res.shapes, M, ref.shapes)
    for key in ("participation_ratio", "localization_factor", "gamma_n", "localization_length",
                "peak_car", "mac", "mac_best", "best_match", "localization_class"):
        assert out[key].shape == (2000, 16), key
    np.testing.assert_allclose(out["gamma_n"], 16 * out["localization_factor"])
    assert np.all((out["peak_car"] >= 1) & (out["peak_car"] <= 16))
    assert np.all(out["mac_best"] >= out["mac"] - 1e-12)
    # the ordered train against itself: MAC 1, extended
    own = mode_measures(ref.end_displacements, ref.shapes, assemble(base).M[0], ref.shapes)
    np.testing.assert_allclose(own["mac"], 1.0, atol=1e-9)
    assert np.all(own["localization_class"] == EXTENDED)
    # (their throughput is measured by benchmarks/run_all.py, part (e): a timing is no test)
