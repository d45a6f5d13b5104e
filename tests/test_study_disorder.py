"""Disorder draws: keyed by (seed, point, realization), distributed as declared, applied right."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy import stats

from pipeline.study import draw_factors, member_parameters, resolve_study
from pipeline.study.definition.disorder import disordered_batch, realization_rng


def _factors(data: dict, reals: range | list[int], point: int = 0) -> dict[str, np.ndarray]:
    rs = resolve_study(data)
    p = rs.points[point]
    return draw_factors(p.study, p.base, rs.seed, p.index, reals, rs.factor_fields)


def test_draws_do_not_depend_on_the_block_split(study: Callable[..., dict[str, Any]]) -> None:
    whole = _factors(study(), range(0, 100))
    parts = [_factors(study(), range(a, b)) for a, b in ((0, 37), (37, 64), (64, 100))]
    for name, arr in whole.items():
        np.testing.assert_array_equal(arr, np.concatenate([p[name] for p in parts]))
    odd = _factors(study(), [99, 3])
    np.testing.assert_array_equal(odd["k_f"], whole["k_f"][[99, 3]])


def test_seed_sequence_key_is_seed_point_realization(study: Callable[..., dict[str, Any]]) -> None:
    rs = resolve_study(study())
    p = rs.points[0]
    f = draw_factors(p.study, p.base, rs.seed, 0, [7], rs.factor_fields)
    u = np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        12345, spawn_key=(0, 7)))).random(32) + 2.0**-54
    np.testing.assert_allclose(f["k_f"][0], 1.0 + 0.1 * u[:16], rtol=0, atol=1e-15)
    np.testing.assert_allclose(f["mass"][0], 1.0 + 0.05 * u[16:], rtol=0, atol=1e-15)
    assert not np.array_equal(realization_rng(12345, 1, 7).random(4),
                              realization_rng(12345, 0, 7).random(4))


def test_uniform_shared_draw_and_mass_scales_inertia(study: Callable[..., dict[str, Any]]) -> None:
    f = _factors(study(), range(2000))
    np.testing.assert_array_equal(f["k_f"], f["k_b"])  # the paper: one draw per car
    assert f["k_f"].min() >= 1.0 and f["k_f"].max() <= 1.1
    assert f["k_f"].mean() == pytest.approx(1.05, abs=0.002)  # sd of the mean ~ 0.0002
    assert stats.kstest((f["k_f"].ravel() - 1.0) / 0.1, "uniform").pvalue > 1e-3
    np.testing.assert_array_equal(f["inertia"], f["mass"])  # J scales with m (docs/model.md)
    assert not np.array_equal(f["mass"], f["k_f"])  # independent entries


def test_truncated_normal_and_lognormal(study: Callable[..., dict[str, Any]]) -> None:
    tn = study(disorder=[{"kind": "distributed", "properties": ["k_alpha"],
                          "distribution": {"type": "truncated_normal", "sigma": 0.2,
                                           "mean": 0.0, "low": -0.1, "high": 0.3}}])
    d = _factors(tn, range(3000))["k_alpha"].ravel() - 1.0
    assert d.shape == (3000 * 15,)
    assert d.min() >= -0.1 and d.max() <= 0.3
    ref = stats.truncnorm(-0.5, 1.5, loc=0.0, scale=0.2)
    assert d.mean() == pytest.approx(ref.mean(), abs=0.003)
    assert stats.kstest(d, ref.cdf).pvalue > 1e-3
    right_tail = study(disorder=[{"kind": "distributed", "properties": ["k_f"],
                                  "distribution": {"type": "truncated_normal", "sigma": 0.01,
                                                   "mean": 0.0, "low": 0.05, "high": 0.2}}])
    d = _factors(right_tail, range(500))["k_f"].ravel() - 1.0
    assert d.min() >= 0.05 and d.mean() == pytest.approx(
        stats.truncnorm(5, 20, scale=0.01).mean(), abs=1e-3)
    ln = study(disorder=[{"kind": "distributed", "properties": ["mass"],
                          "distribution": {"type": "lognormal", "sigma": 0.3, "mu": 0.0}}])
    f = _factors(ln, range(2000))["mass"].ravel()
    assert np.median(f) == pytest.approx(1.0, abs=0.01)
    assert np.std(np.log(f)) == pytest.approx(0.3, rel=0.03)


def test_local_factor_and_value(study: Callable[..., dict[str, Any]]) -> None:
    local = study(disorder=[
        {"kind": "local", "properties": ["k_f", "k_b"], "car": 5, "factor": 0.0},
        {"kind": "local", "properties": ["mass"], "car": 16, "value": 2 * 7.0621},
        {"kind": "local", "properties": ["k_alpha"], "coupler": 3, "factor": 0.5},
    ])
    f = _factors(local, range(3))
    expect = np.ones((3, 16))
    expect[:, 4] = 0.0
    np.testing.assert_array_equal(f["k_f"], expect)
    np.testing.assert_array_equal(f["k_b"], expect)
    rs = resolve_study(local)
    l16 = rs.points[0].base.half_length[15]
    nominal_mass = rs.points[0].base.mass[15]
    assert nominal_mass == pytest.approx(2 * l16)
    assert f["mass"][0, 15] == pytest.approx(2 * 7.0621 / nominal_mass)
    assert f["inertia"][0, 15] == f["mass"][0, 15]
    assert f["k_alpha"][0, 2] == 0.5 and f["k_alpha"][0, [0, 1, 3]].tolist() == [1, 1, 1]


def test_member_parameters_match_the_batch(study: Callable[..., dict[str, Any]]) -> None:
    rs = resolve_study(study())
    p = rs.points[0]
    f = draw_factors(p.study, p.base, rs.seed, 0, range(10), rs.factor_fields)
    batch = disordered_batch(p.base, f, 10)
    m = member_parameters(p.study, p.base, rs.seed, 0, 6)
    for name in ("k_f", "k_b", "mass", "inertia", "k_eta"):
        np.testing.assert_array_equal(getattr(m, name), batch.arrays[name][6])
    np.testing.assert_allclose(m.k_f, p.base.k_f * f["k_f"][6])
    np.testing.assert_allclose(m.inertia, p.base.inertia * f["mass"][6])
