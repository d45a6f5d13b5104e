"""The dense critical-speed search against the plain reference (the scan method: 0.01 scan +
Brent) and the tracking method: speeds to 1e-6, kinds, modes, solve counts, flags."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics import CriticalSpeed, critical_speed
from pipeline.dynamics import search as fast_search
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.search import SearchOptions
from pipeline.model import MatrixParts, TrainBatch, TrainParameters, solver_parts

PAPER = TrainParameters.paper()


def _distributed(rng: np.random.Generator, kind: str, amp: float = 0.1) -> TrainParameters:
    """The paper's distributed imperfections: delta uniform on [0, amp] per car / coupler."""
    p, n = PAPER, PAPER.n_cars
    if kind == "kfkb":  # one draw per car for both supports
        d = rng.uniform(0, amp, n)
        return p.replace(k_f=p.k_f * (1 + d), k_b=p.k_b * (1 + d))
    if kind == "m":  # J scaled with m
        d = rng.uniform(0, amp, n)
        return p.replace(mass=p.mass * (1 + d), inertia=p.inertia * (1 + d))
    if kind == "k_alpha":
        return p.replace(k_alpha=p.k_alpha * (1 + rng.uniform(0, amp, n - 1)))
    return p.replace(k_eta=p.k_eta * (1 + rng.uniform(0, amp, n - 1)))


def _local(car: int, **scale: float) -> TrainParameters:
    changes = {}
    for name, f in scale.items():
        v = np.array(getattr(PAPER, name), dtype=float)
        v[car] *= f
        changes[name] = v
    return PAPER.replace(**changes)


def _damped(c: float) -> TrainParameters:
    return _local(15, k_f=0.0, k_b=0.0).replace(c_f=np.full(16, c), c_b=np.full(16, c))


# realizations whose first two onsets lie within 0.03-0.09 of each other (found by a search
# with the dense tracker): (seed, kind, amp) in the draw order kfkb 0.1, kfkb 0.3, m 0.1, m 0.3
_CLOSE = [(0, "kfkb", 0.3), (4, "kfkb", 0.1), (8, "m", 0.3), (11, "m", 0.3)]


def _close(seed: int, kind: str, amp: float) -> TrainParameters:
    rng = np.random.default_rng(seed)
    order = [("kfkb", 0.1), ("kfkb", 0.3), ("m", 0.1), ("m", 0.3)]
    draws = [_distributed(rng, k, a) for k, a in order]
    return draws[order.index((kind, amp))]


def _members() -> list[TrainParameters]:
    rng = np.random.default_rng(20260613)
    out = [_distributed(rng, k) for k in ("kfkb", "m", "k_alpha", "k_eta") for _ in range(6)]
    out += [_distributed(rng, k, 0.4) for k in ("kfkb", "m") for _ in range(4)]
    out += [_close(*c) for c in _CLOSE]
    out += [_local(15, k_f=0.0, k_b=0.0), _local(4, k_f=0.0, k_b=0.0),
            _local(4, mass=2.0, inertia=2.0), PAPER, _damped(0.1)]
    # PAPER was PAPER.replace(eps=0.0), but TrainBatch.stack took the first member's eps = 1
    # for it: it always was the paper's train (issue 12 item 4; stack now refuses the mix)
    return out


@pytest.fixture(scope="module")
def batch_results() -> tuple[list[TrainParameters], CriticalSpeed, CriticalSpeed]:
    members = _members()
    batch = TrainBatch.stack(members)
    return members, critical_speed(batch, 15.0), critical_speed(batch, 15.0, method="scan")


@pytest.mark.slow
def test_fast_search_equals_reference_to_1e6(batch_results) -> None:
    members, fast, ref = batch_results
    assert fast.u.shape == (len(members),)
    np.testing.assert_array_equal(np.isnan(fast.u), np.isnan(ref.u))
    ok = ~np.isnan(ref.u)
    assert np.max(np.abs(fast.u[ok] - ref.u[ok])) <= 1e-6
    np.testing.assert_array_equal(fast.kind, ref.kind)
    flutter = fast.kind == InstabilityKind.FLUTTER
    np.testing.assert_allclose(fast.frequency[flutter], ref.frequency[flutter], atol=1e-6)
    assert np.all(fast.flag == 0)
    assert fast.kind.dtype == np.int8 and fast.flag.dtype == np.int8


@pytest.mark.slow
def test_few_solves(batch_results) -> None:
    _, fast, ref = batch_results
    assert np.median(fast.n_solves) <= 12
    assert fast.n_solves.max() <= 40
    assert np.all(ref.n_solves > 20 * fast.n_solves)


def test_solve_count_is_what_the_solver_did() -> None:
    parts, _ = solver_parts(TrainBatch.stack(_members()[:6]))
    calls = []
    orig = StateSolver.solve

    def counting(self: StateSolver, idx: np.ndarray, u: np.ndarray) -> list:
        calls.append(np.asarray(idx).copy())
        return orig(self, idx, u)

    StateSolver.solve = counting  # type: ignore[method-assign]
    try:
        res = fast_search.search_parts(parts)
    finally:
        StateSolver.solve = orig  # type: ignore[method-assign]
    per = np.bincount(np.concatenate(calls), minlength=6)
    # + the u = 0 modal solve and the small divergence solve
    np.testing.assert_array_equal([r.n_solves for r in res], per + 2)


@pytest.mark.parametrize("params, u, kind, mode", [
    (PAPER, 9.0400527, "flutter", 1),
    (_local(15, k_f=0.0, k_b=0.0), 8.2522938, "flutter", 3),
    (_damped(0.1), 10.9820966, "divergence", 1),
])
def test_paper_cases(params: TrainParameters, u: float, kind: str, mode: int) -> None:
    cs = critical_speed(params)
    assert (cs.kind, cs.mode, cs.flag) == (kind, mode, 0)
    assert cs.u == pytest.approx(u, abs=1e-7)
    assert cs.n_solves <= 12


@pytest.mark.slow
def test_modes_match_the_dense_tracker(batch_results) -> None:
    members, fast, _ = batch_results
    for i in (0, 6, 24, 28):  # k_f/k_b, m, and the strong ones
        dense = critical_speed(members[i], method="tracking")
        assert (fast.kind[i], fast.mode[i]) == (1, dense.mode), i
        assert fast.u[i] == pytest.approx(dense.u, abs=1e-6)


def test_batch_equals_single_member_search() -> None:
    members = _members()[::9]
    res = critical_speed(TrainBatch.stack(members))
    for i, m in enumerate(members):
        cs = critical_speed(m)
        assert res.u[i] == pytest.approx(cs.u, abs=1e-9)
        assert res.mode[i] == cs.mode


def _same(x: object, y: object) -> bool:
    """Equal to the bit (nan equal to nan), through tuples, arrays and dataclasses."""
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.shape == y.shape
                and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"))
    if isinstance(x, tuple) and isinstance(y, tuple):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    if dataclasses.is_dataclass(x) and dataclasses.is_dataclass(y):
        return type(x) is type(y) and _same(dataclasses.astuple(x), dataclasses.astuple(y))
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    return type(x) is type(y) and x == y


def test_stacked_primitives_round_as_single() -> None:
    """The stacked numpy calls of the batched steps (matmul on (B, ...) stacks, as matrix-matrix,
    matrix-vector and vector-matrix products, real and complex; linalg.solve on stacks; power
    with broadcast exponents) give each slice exactly what the slice alone gives, for every
    batch size and slot / column count, including 1 (where matmul takes its gemv path)."""
    from pipeline.dynamics.search.hermite import HM0, HM1, TGRID_COL, TPOW_T

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 16, 32, 33, 64):
        for B in (1, 2, 7, 32):
            X = rng.standard_normal((B, 4, n)) * 10.0 ** rng.integers(-8, 3, (B, 1, n))
            hs = rng.uniform(1e-6, 3.0, B)
            c = (HM0 + hs[:, None, None] * HM1) @ X
            F = TPOW_T @ c
            Xc = X + 1j * rng.standard_normal(X.shape)
            rows4 = np.array([[2.0, h, -2.0, h] for h in hs])[:, None, :]
            d3, d3c = (rows4 @ X)[:, 0], (rows4 @ Xc)[:, 0]
            for L in (2, 3):
                pw = np.arange(2 * L)
                u = np.sort(rng.uniform(0.0, 15.0, (B, L)), axis=1)
                scale = u[:, -1] - u[:, 0]
                x = ((u - u[:, -1:]) / scale[:, None])[:, :, None]
                V = np.empty((B, 2 * L, 2 * L))
                V[:, 0::2] = x ** pw
                V[:, 1::2] = pw * x ** np.maximum(pw - 1, 0) / scale[:, None, None]
                R = rng.standard_normal((B, 2 * L, n))
                coef = np.linalg.solve(V, R)
                P = ((hs / scale)[:, None, None] * TGRID_COL) ** pw
                top = np.swapaxes(coef, 1, 2) @ np.swapaxes(P, 1, 2)
                for b in range(B):
                    v1 = np.empty((2 * L, 2 * L))
                    x1 = x[b].copy()
                    v1[0::2] = x1 ** pw
                    v1[1::2] = pw * x1 ** np.maximum(pw - 1, 0) / scale[b]
                    assert np.array_equal(v1, V[b])
                    cf = np.linalg.solve(v1, R[b].copy())
                    assert np.array_equal(cf, coef[b])
                    p1 = ((hs[b] / scale[b]) * TGRID_COL) ** pw
                    assert np.array_equal(cf.T @ p1.T, top[b])
            for b in range(B):
                c1 = (HM0 + hs[b] * HM1) @ X[b].copy()
                assert np.array_equal(c1, c[b]) and np.array_equal(TPOW_T @ c1, F[b])
                r1 = np.array([2.0, hs[b], -2.0, hs[b]])
                assert np.array_equal(r1 @ X[b].copy(), d3[b])
                assert np.array_equal(r1 @ Xc[b].copy(), d3c[b])


def test_batch_of_one_rounds_as_in_a_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every batched step answers each request with the numbers it gets as a batch of one
    (the stacked matmul / solve / elementwise operations act on each slice as on the slice
    alone), so no result depends on the batch: checked on every request of a search."""
    from pipeline.dynamics.search import driver
    from pipeline.dynamics.search.paths import PathReq

    counts: dict[str, int] = {}

    def checked(name: str, fn: Any) -> Any:
        def answer(reqs: list[Any]) -> list[Any]:
            alone = []
            for q in reqs:  # a path check caches what it finds fine: alone on a copy
                q1 = PathReq(q.pts, q.j, q.upto, set(q.cache)) if isinstance(q, PathReq) else q
                alone.append(fn([q1])[0])
            got = fn(reqs)
            for a, g in zip(alone, got, strict=True):
                assert _same(a, g), (name, a, g)
            counts[name] = counts.get(name, 0) + len(reqs)
            return got
        return answer

    for kind, fn in list(driver._BATCHED.items()):
        monkeypatch.setitem(driver._BATCHED, kind, checked(kind.__name__, fn))
    members = _members() + [_damped(1.0), _damped(2.0)]  # these with real pairs in steps
    parts, _ = solver_parts(TrainBatch.stack(members))
    res = fast_search.search_parts(parts)
    assert set(counts) == {"MatchReq", "AssessReq", "StepReq", "PathReq"}, counts
    # and end to end: each member searched alone gives its result in the batch to the bit
    monkeypatch.undo()
    for i in [*range(0, len(members), 4), len(members) - 1]:
        one = MatrixParts(*(x[i:i + 1] for x in (parts.M, parts.C0, parts.C1, parts.K0, parts.K2)))
        assert _same(fast_search.search_parts(one)[0], res[i]), i


def test_divergence_roots_closed_form() -> None:
    """lambda^2 + u lambda + (1 - u^2/4): det K(u) = 1 - u^2/4 vanishes at u = 2."""
    parts = MatrixParts(*(np.array([[[v]]]) for v in (1.0, 0.0, 1.0, 1.0, -0.25)))
    assert fast_search.divergence_speeds(parts, 3.0)[0] == pytest.approx(2.0, abs=1e-12)
    assert np.isinf(fast_search.divergence_speeds(parts, 1.9)[0])


def test_velocities_match_finite_differences() -> None:
    parts, _ = solver_parts(TrainBatch.stack([_members()[3]]))
    u, h = 6.3, 1e-5
    lo, mid, hi = StateSolver(parts).solve(np.zeros(3, dtype=np.intp), np.array([u - h, u, u + h]))
    for lam, dlam in zip(mid.lam, mid.dlam, strict=True):
        fd = (hi.lam[np.argmin(np.abs(hi.lam - lam))] - lo.lam[np.argmin(np.abs(lo.lam - lam))])
        assert abs(fd / (2 * h) - dlam) < 1e-5 * abs(dlam) + 1e-9


def test_stable_train_reports_none() -> None:
    cs = critical_speed(PAPER, u_max=8.0)
    assert (cs.kind, cs.mode, cs.flag) == ("none", 0, 0) and np.isnan(cs.u)
    assert np.isnan(cs.frequency)


def test_flags() -> None:
    parts, _ = solver_parts(TrainBatch.from_parameters(PAPER))
    # a failing residual check on the critical pair
    orig = StateSolver.residual
    StateSolver.residual = lambda self, i, c, j: 1.0  # type: ignore[method-assign, assignment]
    try:
        r = fast_search.search_parts(parts)[0]
    finally:
        StateSolver.residual = orig  # type: ignore[method-assign]
    assert r.flag & SearchFlag.RESIDUAL and r.u == pytest.approx(9.0400527, abs=1e-7)
    # the solve budget runs out: no answer, flagged
    r = fast_search.search_parts(parts, options=SearchOptions(max_solves=4))[0]
    assert r.flag & SearchFlag.BRACKET and np.isnan(r.u)
    # K0 singular (no supports at all): rigid-body modes at u = 0
    free = PAPER.replace(k_f=np.zeros(16), k_b=np.zeros(16))
    res = critical_speed(TrainBatch.stack([free, PAPER]))
    assert res.flag[0] & SearchFlag.DEGENERATE and np.isnan(res.u[0])
    assert res.flag[1] == 0 and res.u[1] == pytest.approx(9.0400527, abs=1e-7)


def test_u_max_is_validated() -> None:
    with pytest.raises(ValueError, match="u_max"):
        critical_speed(TrainBatch.from_parameters(PAPER), 0.0)
