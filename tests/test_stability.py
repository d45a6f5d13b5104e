"""Stability against the paper (docs/model.md, "What the tests check"), closed forms and
cross-checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.dynamics import System, critical_speed, modal_analysis, stability_events
from pipeline.dynamics.stability import eigenvalue_loci
from pipeline.dynamics.tracking import state_eig
from pipeline.model import MatrixParts, TrainParameters, solver_parts


def _car16_no_supports() -> TrainParameters:
    p = TrainParameters.paper()
    kf, kb = p.k_f.copy(), p.k_b.copy()
    kf[15] = kb[15] = 0.0
    return p.replace(k_f=kf, k_b=kb)


def test_ordered_ltb_flutters_in_mode_1_just_above_9() -> None:
    cs = critical_speed(TrainParameters.paper(), u_max=15.0)
    assert cs.kind == "flutter" and cs.mode == 1
    assert 9.0 < cs.u < 9.1
    assert cs.frequency == pytest.approx(0.37, abs=0.01)


def test_ordered_ltb_modes_2_and_3_stable_up_to_15() -> None:
    events = stability_events(TrainParameters.paper(), u_max=15.0)
    assert not [e for e in events if e.mode in (2, 3)]


def test_car16_without_supports_matches_paper() -> None:
    p = _car16_no_supports()
    cs = critical_speed(p, u_max=15.0)
    assert cs.kind == "flutter" and cs.mode == 3 and 8.2 < cs.u < 8.35
    ev = stability_events(p, u_max=15.0)
    m2 = [e for e in ev if e.mode == 2 and e.kind == "flutter"]
    assert m2 and m2[0].u == pytest.approx(10.0, abs=0.05)
    coal = [e for e in ev if e.mode == 1 and e.kind == "coalescence"]
    assert coal and coal[0].u == pytest.approx(10.961, abs=0.005)
    div = [e for e in ev if e.mode == 1 and e.kind == "divergence"]
    assert div and div[0].u == pytest.approx(10.982, abs=0.005)
    assert coal[0].u < div[0].u


def test_critical_speed_refined_to_1e6() -> None:
    """Re lambda of the critical branch changes sign within +-1e-6 of the reported u."""
    p = TrainParameters.paper()
    cs = critical_speed(p)
    parts, _ = solver_parts(p)
    lam, _ = state_eig(parts, np.array([cs.u - 1e-6, cs.u + 1e-6]), vectors=False)
    target = 1j * cs.frequency
    near = [lam[i][np.argmin(np.abs(lam[i] - target))] for i in range(2)]
    assert near[0].real < 0 < near[1].real


@pytest.mark.parametrize("model", ["LTB", "LEB"])
def test_modal_equals_state_space_at_rest(model: str) -> None:
    rng = np.random.default_rng(7)
    p = TrainParameters.paper(model)
    p = p.replace(k_f=p.k_f * (1 + rng.uniform(0, 0.1, 16)), mass=p.mass * 1.05)
    omega = modal_analysis(p).omega
    parts, _ = solver_parts(p)
    lam, _ = state_eig(parts, 0.0, vectors=False)
    w = np.sort(lam[0].imag[lam[0].imag > 0])
    assert w.size == omega.size
    np.testing.assert_allclose(w, omega, rtol=1e-10)
    np.testing.assert_allclose(lam[0].real, 0.0, atol=1e-10)


def test_leb_penalty_converges_to_exact_constraint() -> None:
    exact = modal_analysis(TrainParameters.paper("LEB")).omega
    errors = []
    for k in (1e2, 1e3, 1e4, 1e5, 1e6):
        q = TrainParameters.paper("LEB", rigid_joints=False).replace(k_eta=np.full(15, k))
        errors.append(np.max(np.abs(modal_analysis(q, exact.size).omega - exact) / exact))
    assert all(b < a / 5 for a, b in zip(errors, errors[1:], strict=False))  # ~1/k_eta
    assert errors[-1] < 1e-4
    # the paper's penalty (1e15 N/m) is no closer than 1e8: rounding takes over
    paper_pen = modal_analysis(TrainParameters.paper("LEB", rigid_joints=False), exact.size).omega
    assert np.max(np.abs(paper_pen - exact) / exact) < 1e-4


def test_leb_penalty_and_exact_critical_speed_agree() -> None:
    exact = critical_speed(TrainParameters.paper("LEB"), u_max=20.0)
    pen = critical_speed(
        TrainParameters.paper("LEB", rigid_joints=False).replace(k_eta=np.full(15, 1e7)),
        u_max=20.0)
    assert exact.kind == pen.kind == "flutter" and exact.mode == pen.mode
    assert exact.u > 15.0  # docs/model.md: LEB's first instability lies above u = 15
    assert pen.u == pytest.approx(exact.u, rel=1e-5)


def _parts(M: list, C0: list, C1: list, K0: list, K2: list) -> MatrixParts:
    return MatrixParts(*(np.asarray(x, dtype=float)[None] for x in (M, C0, C1, K0, K2)))


def test_single_dof_coalescence_then_divergence_closed_form() -> None:
    """lambda^2 + u lambda + (1 - u^2/4) = 0: pair real at u = sqrt(2), root through 0 at u = 2."""
    parts = _parts([[1.0]], [[0.0]], [[1.0]], [[1.0]], [[-0.25]])
    ev = stability_events(System.from_parts(parts), u_max=3.0)
    kinds = [(e.kind, e.mode) for e in ev]
    assert kinds == [("coalescence", 1), ("divergence", 1)]
    assert ev[0].u == pytest.approx(math.sqrt(2), abs=1e-8)
    assert ev[1].u == pytest.approx(2.0, abs=1e-8)
    cs = critical_speed(System.from_parts(parts), u_max=3.0)[0]
    assert (cs.kind, cs.mode, cs.frequency) == ("divergence", 1, 0.0)


def test_tracking_follows_crossing_branches() -> None:
    """K = diag(1 + u^2, 2): mode 1's frequency sqrt(1 + u^2) crosses mode 2's sqrt(2) at u = 1."""
    parts = _parts(np.eye(2), np.zeros((2, 2)), 0.001 * np.eye(2), np.diag([1.0, 2.0]),
                   np.diag([1.0, 0.0]))
    u = np.linspace(0.0, 2.0, 41)
    br = eigenvalue_loci(System.from_parts(parts), u)
    up = br.sign == 1
    m1 = br.eigenvalues[:, (br.mode == 1) & up][:, 0]
    m2 = br.eigenvalues[:, (br.mode == 2) & up][:, 0]
    np.testing.assert_allclose(m1.imag, np.sqrt(1 + u**2), rtol=1e-5)
    np.testing.assert_allclose(m2.imag, np.sqrt(2.0), rtol=1e-5)


def test_flutter_closed_form_two_dof() -> None:
    """Circulatory coupling M = I, C = c I, K = [[1, g], [-g, 1]] with g = k u^2.

    Characteristic (lambda^2 + c lambda + 1)^2 + g^2 = 0; at onset lambda = i w gives
    1 - w^2 = 0 and c w = g, so w = 1 and u = sqrt(c / k).
    """
    c, k = 0.1, 0.02
    parts = _parts(np.eye(2), c * np.eye(2), np.zeros((2, 2)), np.eye(2),
                   [[0.0, k], [-k, 0.0]])
    cs = critical_speed(System.from_parts(parts), u_max=5.0)[0]
    assert cs.kind == "flutter"
    assert cs.u == pytest.approx(math.sqrt(c / k), abs=1e-6)
    assert cs.frequency == pytest.approx(1.0, abs=1e-6)


def test_eps_zero_flutters_near_6_7() -> None:
    """docs/model.md's note on Table 1's "A'/A = 0": with eps = 0 the ordered train flutters
    early."""
    cs = critical_speed(TrainParameters.paper().replace(eps=0.0))
    assert cs.kind == "flutter" and cs.u == pytest.approx(6.7, abs=0.05)


def test_dense_events_find_a_divergence_that_coalesces_within_one_step() -> None:
    """The rigid-joint LEB train without car 16's supports diverges at u = 12.0298: its mode-1
    pair coalesces at 12.0259 and the rising real root crosses 0 at 12.0298, both inside one
    0.02 step of the dense scan. The dense events used to skip that crossing (its branch
    entered the step with Im < 0, read as a conjugate partner's) and report mode 3's flutter
    at 13.84; they now agree with the fast search and the plain max Re scan."""
    p = TrainParameters.paper("LEB")
    k_f, k_b = p.k_f.copy(), p.k_b.copy()
    k_f[-1] = k_b[-1] = 0.0
    q = p.replace(k_f=k_f, k_b=k_b)
    fast = critical_speed(q, 20.0)
    dense = critical_speed(q, 20.0, method="tracking")
    ref = critical_speed(q, 20.0, method="scan")
    assert fast.kind == dense.kind == "divergence" and fast.mode == dense.mode == 1
    assert abs(dense.u - fast.u) < 1e-9 and abs(dense.u - ref.u) < 1e-9
    assert abs(dense.u - 12.0298358) < 1e-6
