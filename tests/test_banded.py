"""Long trains: banded assembly, banded modes, banded eigenpairs, the windowed search."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sl

from pipeline.codes import InstabilityKind
from pipeline.dynamics import System, critical_speed, modal_analysis
from pipeline.dynamics.banded_eig import BandedQuadratic
from pipeline.dynamics.critical.windowed import (
    Window,
    WindowOptions,
    layout,
    long_critical_speeds,
    window_parts,
)
from pipeline.dynamics.modal.banded import banded_modes, sylvester_count
from pipeline.dynamics.search import search_parts
from pipeline.dynamics.tracking import state_eig
from pipeline.localization import mode_measures
from pipeline.model import TrainBatch, TrainParameters, rigid_joint_basis, solver_parts
from pipeline.model.banded import (
    PARTS,
    assemble_banded,
    band_matvec,
    expand_joints,
    solver_parts_banded,
)
from pipeline.model.trains import assemble_train


def _random_batch(model: str, n: int, count: int, seed: int, rigid: bool | None = None
                  ) -> TrainBatch:
    """Trains with every per-car and per-coupler field disordered, dampers, nose and drag."""
    rng = np.random.default_rng(seed)
    p = TrainParameters.paper(model, n, rigid_joints=rigid)  # type: ignore[arg-type]
    members = []
    for _ in range(count):
        f = {k: getattr(p, k) * (1 + rng.uniform(0, 0.3, getattr(p, k).size))
             for k in p.CAR_FIELDS + p.COUPLER_FIELDS}
        f["c_f"] = rng.uniform(0, 0.01, n)
        f["c_eta"] = rng.uniform(0, 0.01, n - 1)
        f["c_alpha"] = rng.uniform(0, 0.01, n - 1)
        members.append(p.replace(**f, f_n=0.7, drag_damping=0.01, eps=0.3))
    return TrainBatch.stack(members)


def _kfkb(model: str, n: int, count: int, seed: int) -> TrainBatch:
    """The paper's distributed disorder: k_f, k_b of a car share one uniform [0, 0.1] draw."""
    rng = np.random.default_rng(seed)
    p = TrainParameters.paper(model, n)  # type: ignore[arg-type]
    out = []
    for _ in range(count):
        d = 1 + rng.uniform(0, 0.1, n)
        out.append(p.replace(k_f=p.k_f * d, k_b=p.k_b * d))
    return TrainBatch.stack(out)


@pytest.mark.parametrize("model,rigid", [("LTB", None), ("LEB", True), ("LEB", False)])
@pytest.mark.parametrize("n", [2, 3, 4, 7, 20])
def test_banded_parts_equal_dense(model: str, rigid: bool | None, n: int) -> None:
    b = _random_batch(model, n, 3, seed=n)
    for dense, banded in ((solver_parts(b)[0], solver_parts_banded(b).dense()),
                          (assemble_train(b, include_shear=True),
                           assemble_banded(b, include_shear=True).dense())):
        for k in PARTS:
            x, y = getattr(dense, k), getattr(banded, k)
            assert x.shape == y.shape
            assert np.abs(x - y).max() <= 4e-16 * np.abs(x).max(), k


def test_band_helpers() -> None:
    rng = np.random.default_rng(1)
    b = _random_batch("LTB", 9, 2, seed=1)
    bp = assemble_banded(b)
    d = bp.dense()
    x = rng.standard_normal((2, 18, 3))
    assert band_matvec(bp.K2, bp.p, x) == pytest.approx(d.K2 @ x, rel=1e-14, abs=1e-14)
    assert np.array_equal(bp.sparse("C1", 1).toarray(), d.C1[1])
    hl = b.arrays["half_length"]
    w = rng.standard_normal((2, 10, 4))
    assert expand_joints(w, hl) == pytest.approx(rigid_joint_basis(hl) @ w, abs=1e-15)


def test_banded_assembly_memory_is_linear() -> None:
    bp = assemble_banded(TrainParameters.paper("LTB", 4096))
    assert bp.K0.shape == (1, 7, 8192)  # a dense part would be 8192 x 8192


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_banded_modes_equal_dense(model: str) -> None:
    b = _kfkb(model, 48, 3, seed=4)
    res = modal_analysis(b, 12, method="banded")
    _, _, info = banded_modes(solver_parts_banded(b), 12)
    ref = modal_analysis(b, 12, method="dense")
    assert np.all(np.abs(res.omega**2 - ref.omega**2) <= 1e-10 * ref.omega**2)
    assert info.count_ok.all() and not info.fallback.any()
    assert info.residual.max() < 1e-13
    Mf = assemble_train(b, include_shear=True).M
    for i in range(3):  # the subspace, not only single vectors (near-degenerate lowest band)
        assert sl.subspace_angles(res.shapes[i], ref.shapes[i]).max() < 1e-9
    # mass-normalised with the full mass matrix, the same signs as modal_analysis
    G = np.einsum("bik,bij,bjl->bkl", res.shapes, Mf, res.shapes)
    assert G == pytest.approx(np.broadcast_to(np.eye(12), G.shape), abs=1e-12)
    assert res.shapes == pytest.approx(ref.shapes, abs=1e-8)
    m1 = mode_measures(res.end_displacements, res.shapes, Mf, ref.shapes[0])
    m2 = mode_measures(ref.end_displacements, ref.shapes, Mf, ref.shapes[0])
    for key in ("participation_ratio", "mac", "mac_best"):
        assert np.asarray(m1[key]) == pytest.approx(np.asarray(m2[key]), abs=1e-10)
    if model == "LTB":  # (LEB: neighbouring cars share a joint, so the peak car is a tie)
        assert np.array_equal(m1["peak_car"], m2["peak_car"])
        assert np.asarray(m1["localization_factor"]) == pytest.approx(
            np.asarray(m2["localization_factor"]), abs=1e-6)


def test_closed_form_frequencies() -> None:
    # ordered LTB train with k_f = k_b: the in-phase lateral motion strains no coupler and
    # no yaw, so w^2 = (k_f + k_b) / (m + 2 chi mu l) exactly, the lowest eigenvalue
    p = TrainParameters.paper("LTB", 40)
    w2, _, info = banded_modes(solver_parts_banded(p), 4)
    m_y = p.mass[0] + 2 * p.chi * p.mu * p.half_length[0]
    assert w2[0, 0] == pytest.approx(2.0 / m_y, rel=1e-13)
    # two decoupled cars: the lowest of the single-car w_y^2 and w_alpha^2, and the counts
    q = TrainParameters.paper("LTB", 2).replace(k_eta=0.0, k_alpha=0.0,
                                                k_f=[1.0, 1.5], k_b=[1.0, 1.5])
    l, m = q.half_length, q.mass + 2 * q.chi * q.mu * q.half_length
    J = q.inertia + (2 / 3) * q.chi * q.mu * l**3
    exact = np.sort(np.concatenate([(q.k_f + q.k_b) / m,
                                    q.beta**2 * l**2 * (q.k_f + q.k_b) / J]))
    bp = solver_parts_banded(q)
    w2, _, _ = banded_modes(bp, 1)
    assert w2[0, 0] == pytest.approx(exact[0], rel=1e-13)
    for k in range(4):
        tau = exact[k] * (1 + 1e-9)
        assert sylvester_count(bp, 0, tau) == k + 1
    assert modal_analysis(q).omega**2 == pytest.approx(exact, rel=1e-13)


def test_modal_auto_chooses_by_size() -> None:
    b = _kfkb("LTB", 24, 2, seed=5)
    a = modal_analysis(b, 6, method="banded")
    d = modal_analysis(b, 6)  # N = 24: the dense path
    assert (a.method, d.method) == ("banded", "dense")
    assert a.omega == pytest.approx(d.omega, rel=1e-12)
    assert a.shapes == pytest.approx(d.shapes, abs=1e-9)
    one = modal_analysis(b.member(1), 6, method="banded")  # bit for bit as in the batch
    assert np.array_equal(one.omega, a.omega[1]) and np.array_equal(one.shapes, a.shapes[1])


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_banded_pair_and_onset(model: str) -> None:
    p = _kfkb(model, 24, 1, seed=6).member(0)
    parts, T = solver_parts(p)
    u = 7.0
    lam, V = state_eig(parts, u)
    assert V is not None
    j = int(np.argmax(lam[0].imag * (lam[0].imag < 0.39)))  # a lowest-band eigenvalue
    bq = BandedQuadratic(solver_parts_banded(p))
    rng = np.random.default_rng(0)
    x0 = V[0, :parts.n, j] * (1 + 1e-3 * rng.standard_normal(parts.n))
    pr = bq.pair(complex(lam[0, j]) + 1e-6, x0, u)
    assert abs(pr.lam - lam[0, j]) <= 1e-13 * abs(lam[0, j])
    assert pr.residual < 1e-14
    h = 1e-5  # d lambda / du against central differences of the refined pair
    lp, lm = bq.pair(pr.lam, pr.x, u + h).lam, bq.pair(pr.lam, pr.x, u - h).lam
    assert pr.dlam == pytest.approx((lp - lm) / (2 * h), rel=1e-5)
    # the onset: Newton in u lands on the dense search's critical speed
    r = search_parts(parts, 30.0)[0]
    lam_c, Vc = state_eig(parts, r.u + 0.05)
    assert Vc is not None
    k = int(np.argmin(np.abs(lam_c[0] - 1j * r.frequency)))
    on, steps = bq.onset(complex(lam_c[0, k]), Vc[0, :parts.n, k], r.u + 0.05)
    assert steps < 30
    assert abs(on.u - r.u) < 1e-8
    assert abs(on.lam.real) < 1e-15 and abs(on.lam.imag) == pytest.approx(r.frequency, rel=1e-8)


def test_layout_and_whole_train_window() -> None:
    for n in (24, 37, 100):
        opts = WindowOptions(block=6, margin=3)
        lay = layout(n, opts)
        owned = np.concatenate([np.arange(w.own_lo, w.own_hi) for w in lay])
        assert np.array_equal(owned, np.arange(n))  # the blocks partition the cars
        for w in lay:
            assert w.stop - w.start == 12 and 0 <= w.start and w.stop <= n
            assert w.start == 0 or w.own_lo - w.start >= 3
            assert w.stop == n or w.stop - w.own_hi >= 3
    # a window holding the whole train is the train
    for model in ("LTB", "LEB"):
        b = _random_batch(model, 9, 2, seed=3)
        d, off = window_parts(b.base, b.arrays, [0, 1], [Window(0, 9, 0, 9)] * 2, 9)
        ref = solver_parts(b)[0]
        assert off == 0
        for k in PARTS:
            assert getattr(d, k) == pytest.approx(getattr(ref, k), rel=1e-14, abs=1e-15)


@pytest.mark.parametrize("model,n,opts", [("LTB", 48, WindowOptions(8, 4)),
                                          ("LEB", 160, WindowOptions(16, 16))])
def test_windowed_search_equals_dense(model: str, n: int, opts: WindowOptions) -> None:
    b = _kfkb(model, n, 3, seed=8)
    u_max = 15.0 if model == "LTB" else 30.0
    long = long_critical_speeds(System.of(b), u_max, windows=opts)
    dense = search_parts(solver_parts(b)[0], u_max)
    for x, d in zip(long, dense, strict=True):
        assert x.method == "windows", x.notes
        assert math.isfinite(d.u) and abs(x.u - d.u) <= 1e-8
        assert x.kind == d.kind == InstabilityKind.FLUTTER
        assert x.mode == d.mode
        assert x.frequency == pytest.approx(d.frequency, rel=1e-7)
        assert x.residual < 1e-13
    alone = long_critical_speeds(System.of(b.member(2)), u_max, windows=opts)[0]
    assert (alone.u, alone.mode, alone.frequency) == (long[2].u, long[2].mode, long[2].frequency)
    arr = critical_speed(b, u_max, method="windowed", windows=opts)
    assert np.abs(arr.u - np.array([d.u for d in dense])).max() <= 1e-8
    assert not arr.details["dense_fallback"].any()


#: bench_long accuracy (LEB, N = 256, seed 7): realization -> the dense search's
#: (search_parts of the whole train: u, mode), each flutter with flag 0
LEB_256_DENSE = {37: (13.835474349635863, 11), 12: (13.754751202923968, 15)}


@pytest.mark.parametrize("realization", sorted(LEB_256_DENSE))
def test_windowed_search_leb_256_as_dense(realization: int) -> None:
    """37: mode 11, extended over about 80 cars, crosses at u = 13.8355 on the train but at
    13.889 in its window (cars 16-64), whose search stops at the window's first onset, the
    localized mode 1 (13.8437; 13.8430 on the train): the windowed search returned mode 1,
    7.5e-3 too high, until windows were scanned past their first onset. 12: the same u, but
    mode 13 for 15 while the mode number came from the window's labels instead of the
    train's branch continued to u = 0."""
    u, mode = LEB_256_DENSE[realization]
    d = 1 + np.random.default_rng(7).uniform(0.0, 0.1, (realization + 1, 256))[realization]
    p = TrainParameters.paper("LEB", 256)
    r = long_critical_speeds(System.of(p.replace(k_f=p.k_f * d, k_b=p.k_b * d)), 30.0)[0]
    assert r.method == "windows", r.notes
    assert r.kind == InstabilityKind.FLUTTER and r.mode == mode
    assert abs(r.u - u) <= 1e-8


def test_scan_past_a_windows_first_onset() -> None:
    """The scan reports a branch of the window that turns unstable after its first onset, and
    not the one unstable from the start."""
    from pipeline.dynamics.hidden import Deferred, scan_window
    from pipeline.dynamics.tracking import state_eig

    d = 1 + np.random.default_rng(7).uniform(0.0, 0.1, (38, 256))[37]
    p = TrainParameters.paper("LEB", 256)
    b = TrainBatch.from_parameters(p.replace(k_f=p.k_f * d, k_b=p.k_b * d))
    parts, _ = window_parts(b.base, b.arrays, [0], [Window(16, 64, 32, 48)], 256)
    first = search_parts(parts, 30.0)[0]
    lam, V = state_eig(parts, first.u)
    j = int(np.argmin(np.abs(lam[0] - 1j * first.frequency)))
    found, known, solves = scan_window(parts, [V[0][:parts.n, j]], first.u, 13.95, 0.05)
    assert [round(c.u, 2) for c in found] == [13.89] and solves > 0
    assert abs(found[0].lam.imag - 0.37965) < 1e-4
    # two branches unstable at the end, their vectors deferred to a scan that goes on
    assert isinstance(known, Deferred) and (known.u, known.count) == (13.95, 2)
    more, _, _ = scan_window(parts, known, 13.95, 14.0, 0.05)
    assert all(c.u > 13.95 for c in more)


def test_windowed_divergence_and_stable_trains() -> None:
    # a support-free car with weak rotational couplers: flutter first, u exact; and a train
    # stable up to u_max gives no onset, like the dense search
    p = TrainParameters.paper("LTB", 48)
    kf, kb = p.k_f.copy(), p.k_b.copy()
    kf[30] = kb[30] = 0.0
    q = p.replace(k_f=kf, k_b=kb, k_alpha=p.k_alpha * 0.1)
    d = search_parts(solver_parts(q)[0], 20.0)[0]
    x = long_critical_speeds(System.of(q), 20.0, windows=WindowOptions(8, 4))[0]
    assert abs(x.u - d.u) <= 1e-8 and x.mode == d.mode == 1 and int(x.flag) == 0
    s = long_critical_speeds(System.of(_kfkb("LTB", 48, 1, seed=3)), 5.0,
                             windows=WindowOptions(8, 4))[0]
    assert math.isnan(s.u) and s.kind == InstabilityKind.NONE
    # divergence refinement on the full train: K(u) singular at the dense divergence speed
    from pipeline.dynamics.banded_eig import BandedQuadratic
    from pipeline.dynamics.search import divergence_speeds

    parts = solver_parts(q)[0]
    ud = float(divergence_speeds(parts, 20.0)[0])
    K = parts.K0[0] + ud**2 * parts.K2[0]
    w, V = np.linalg.eig(K)
    j = int(np.argmin(np.abs(w)))
    bq = BandedQuadratic(solver_parts_banded(q))
    pr, steps = bq.divergence(V[:, j] * (1 + 1e-3), ud * (1 + 1e-4))
    assert steps < 30 and abs(pr.u - ud) <= 1e-9 and pr.residual < 1e-14


def test_critical_speed_auto_short_train_is_the_dense_search() -> None:
    b = _kfkb("LTB", 16, 2, seed=9)
    arr = critical_speed(b, 15.0)
    dense = search_parts(solver_parts(b)[0], 15.0)
    assert np.array_equal(arr.u, [d.u for d in dense])
    assert np.array_equal(arr.mode, [d.mode for d in dense])
    assert arr.method == "dense"  # (was: every member flagged as the dense fallback)


@pytest.mark.parametrize("model,n,u", [("LTB", 40, 5.0), ("LTB", 24, 8.5), ("LEB", 40, 10.0)])
def test_banded_mode_shapes_with_flow_equal_the_dense_tracker(model: str, n: int, u: float
                                                              ) -> None:
    """Modes 1-3 continued alone on the banded parts (the long-train path of the report's
    mode shapes with flow) give the dense tracker's shapes and Im lambda (LTB 24 at 8.5:
    modes 1 and 2 within 1e-4 of each other)."""
    from pipeline.dynamics.flow_modes import mode_shapes_at_speed

    p = TrainParameters.paper(model, n)
    d = 1 + np.random.default_rng(1).uniform(0, 0.1, n)
    p = p.replace(k_f=p.k_f * d, k_b=p.k_b * d)
    e1, f1 = mode_shapes_at_speed(p, u, 3, method="dense")
    e2, f2 = mode_shapes_at_speed(p, u, 3, method="banded")
    assert np.abs(e1 - e2).max() < 1e-9
    assert np.abs(f1 - f2).max() < 1e-12
