"""The penalty form's onsets to the accuracy of the model (pipeline.dynamics.penalty).

The LEB train with the paper's shear penalty (``rigid_joints=False``, k_eta = 2.833e9): the
dense search's onset is 1.1e-3 off (rounding of its 1e10 entries); refined in the (z, g)
coordinates of the penalty form it is the rigid-joint onset less 0.393 / k_eta, to ~1e-13.
"""

from __future__ import annotations

import numpy as np
import pytest

import pipeline.dynamics.critical as critical_module
from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics import System, critical_speed, penalty
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.penalty import (
    PenaltyProblem,
    dense_onset_error,
    refine_eigenpair,
    refine_onset,
    refine_search_onset,
)
from pipeline.dynamics.search import search_parts
from pipeline.model import TrainBatch, TrainParameters, solver_parts
from pipeline.model.matrices import penalty_form
from pipeline.model.penalty import PenaltyForm
from pipeline.model.trains import assemble_train

U_LEB = 16.2066670  # the exact (rigid-joint) LEB train's flutter onset, mode 1 (test_edges)
C_PENALTY = 0.393  # u_rigid - u_penalty ~ C_PENALTY / k_eta on the paper's LEB train


def _leb_penalty(k_eta: float | None = None) -> TrainParameters:
    p = TrainParameters.paper("LEB", rigid_joints=False)
    return p if k_eta is None else p.replace(k_eta=np.full_like(p.k_eta, k_eta))


def _no_penalty(params: TrainParameters) -> PenaltyForm:
    """The solver parts of ``params`` as a penalty form without a penalty (T = I)."""
    parts = solver_parts(params)[0]
    n = parts.n
    return PenaltyForm(parts, np.zeros((1, 0, n)), np.zeros((1, 0)), np.zeros((1, 0)),
                       np.eye(n)[None], np.zeros((1, n, 0)))


@pytest.fixture(scope="module")
def rigid() -> tuple[float, float]:
    """The exact LEB onset (u, omega): the search's, refined by the same Newton iteration."""
    cs = critical_speed(TrainParameters.paper("LEB"), 20.0)
    r = refine_onset(_no_penalty(TrainParameters.paper("LEB")), cs.u, cs.frequency)
    assert r.converged and abs(r.u - cs.u) < 1e-9
    return r.u, r.frequency


def test_the_form_is_the_assembly_with_the_penalty_apart() -> None:
    p = _leb_penalty(3.0).replace(c_eta=np.full(15, 0.25))
    form = penalty_form(p)
    assert form is not None and penalty_form(TrainParameters.paper("LEB")) is None
    ref = assemble_train(TrainBatch.from_parameters(p), include_shear=True)
    for a, b in zip(form.full().__dict__.values(), ref.__dict__.values(), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    np.testing.assert_allclose(form.G @ form.T, 0.0, atol=1e-15)
    np.testing.assert_array_equal(form.G @ form.S, np.eye(15)[None])  # exactly
    assert np.linalg.matrix_rank(form.W[0]) == 32
    # the soft parts in (z, g): no penalty in them, so no entry near k_eta
    assert np.abs(penalty_form(_leb_penalty()).reduced().K0).max() < 1e4


def test_preset_penalty_onset_to_its_true_accuracy(rigid: tuple[float, float]) -> None:
    """Issue 12, item 1: the paper's penalty form's onset within 1e-3 of 16.2067 (before: the
    dense search's 16.2077967, 1.1e-3 off); refined it is within 1.4e-10 of the rigid
    joint, the penalty's own O(1/k_eta)."""
    p = _leb_penalty()
    dense = search_parts(solver_parts(p)[0], 20.0)[0]
    assert abs(dense.u - U_LEB) > 1e-3  # the dense search alone misses the band
    cs = critical_speed(p, 20.0)
    assert (cs.kind, cs.mode, cs.flag) == ("flutter", dense.mode, 0)
    assert cs.n_solves == dense.n_solves
    assert cs.u == pytest.approx(U_LEB, abs=1e-3)
    assert cs.u == pytest.approx(rigid[0] - C_PENALTY / p.k_eta[0], abs=1e-12)
    assert cs.frequency == pytest.approx(rigid[1], rel=1e-11)


@pytest.mark.parametrize("k_eta", [1e9, 2.833e9, 1e11, 1e12])
def test_refined_onset_converges_to_the_rigid_joint(rigid: tuple[float, float],
                                                    k_eta: float) -> None:
    """From the rigid-joint onset, the Newton iteration in the penalty coordinates finds the
    penalty's onset at u_rigid - 0.393 / k_eta, also where the dense form's u = 0 start fails
    (k_eta >= 1e11, test_edges): the error shrinks like 1/k_eta down to ~1e-13."""
    r = refine_onset(penalty_form(_leb_penalty(k_eta)), *rigid)
    assert r.converged and r.iterations <= 6
    err = rigid[0] - r.u
    assert err == pytest.approx(C_PENALTY / k_eta, abs=3e-13)
    assert abs(err) <= 1e-9 and r.frequency == pytest.approx(rigid[1], rel=1e-11)
    assert r.slope == pytest.approx(7.546e-5, rel=1e-3)


def test_refined_eigenvalues_match_the_dense_ones_where_the_dense_are_accurate() -> None:
    """At k_eta = 1e6 the dense first-order solve is accurate to ~1e-10: every soft eigenvalue
    and its velocity agree with the refined ones; at the paper's k_eta they differ by ~1e-6,
    the dense rounding (~eps k_eta), not the refinement."""
    u = 16.2
    for k_eta, tol, floor in ((1e6, 5e-10, 0.0), (None, 5e-6, 5e-8)):
        p = _leb_penalty(k_eta)
        parts = solver_parts(p)[0]
        c = StateSolver(parts).solve(np.array([0]), np.array([u]))[0]
        soft = np.flatnonzero((c.lam.imag > 0) & (np.abs(c.lam) < 3.0))
        assert soft.size == 15
        form = penalty_form(p)
        worst = 0.0
        for j in soft:
            lam, x, dlam = refine_eigenpair(form, u, c.lam[j])
            worst = max(worst, abs(lam - c.lam[j]))
            if k_eta is not None:
                assert dlam == pytest.approx(c.dlam[j], abs=1e-6)
                # the refined pair is an eigenpair of the assembled problem too
                M, C, K = (X[0] for X in parts.at(u))
                r = (lam**2 * M + lam * C + K) @ x
                assert np.linalg.norm(r) <= 1e-7 * np.abs(K).max() * np.linalg.norm(x)
        assert floor <= worst <= tol


def test_refined_onset_matches_the_dense_search_at_a_moderate_penalty() -> None:
    """k_eta = 100: the dense search is accurate (its estimate 2e-8), the two agree."""
    p = _leb_penalty(100.0)
    parts = solver_parts(p)[0]
    dense = search_parts(parts, 20.0)[0]
    r = refine_onset(penalty_form(p), dense.u, dense.frequency)
    assert r.converged and r.u == pytest.approx(dense.u, abs=1e-9)
    assert r.frequency == pytest.approx(dense.frequency, rel=1e-10)


def test_the_ltb_and_rigid_joint_paths_are_untouched() -> None:
    """The LTB train's shear spring is no stiff penalty (estimate 1e-11 < REFINE_TOL): the
    search's numbers are returned as they are; the rigid-joint LEB has no penalty form."""
    for p, u_max in ((TrainParameters.paper("LTB"), 15.0), (TrainParameters.paper("LEB"), 20.0)):
        parts = solver_parts(p)[0]
        r = search_parts(parts, u_max)[0]
        cs = critical_speed(p, u_max)
        assert (cs.u, cs.frequency, cs.mode, cs.flag, cs.n_solves) == (
            r.u, r.frequency, r.mode, int(r.flag), r.n_solves)
    p = TrainParameters.paper("LTB")
    parts = solver_parts(p)[0]
    r = search_parts(parts, 15.0)[0]
    form = penalty_form(p)
    assert form is not None
    assert refine_search_onset(form, parts, 0, r.u, r.frequency, False) is None
    pb = PenaltyProblem(form)
    x, y = pb.null_vectors(1j * r.frequency, r.u)
    assert dense_onset_error(parts, 0, r.u, pb.slope(1j * r.frequency, r.u, x, y).real) < 1e-10


def test_a_batch_is_refined_member_by_member(rigid: tuple[float, float]) -> None:
    members = [_leb_penalty(), _leb_penalty(1e9), _leb_penalty(1e11)]
    out = critical_speed(TrainBatch.stack(members), 20.0)
    for i, p in enumerate(members[:2]):
        cs = critical_speed(p, 20.0)
        assert out.u[i] == pytest.approx(cs.u, abs=1e-12)
        assert out.kind[i] == InstabilityKind.FLUTTER and out.flag[i] == 0
        assert out.u[i] == pytest.approx(rigid[0] - C_PENALTY / p.k_eta[0], abs=1e-12)
    assert out.kind[2] == InstabilityKind.FAILED  # the u = 0 start fails, as test_edges
    # bare matrix parts are searched as before, without refinement
    raw = critical_speed(System.from_parts(solver_parts(TrainBatch.stack(members[:1]))[0]),
                         20.0)
    assert abs(raw.u[0] - U_LEB) > 1e-3


def test_divergence_is_refined_too() -> None:
    """Car 16 without supports diverges (rigid joints: u = 12.0298); the penalty form's
    divergence refined from it lies 0.386 / k_eta below, and matches the dense search at
    k_eta = 1e3."""
    base = TrainParameters.paper("LEB")
    k = base.k_f.copy()
    k[-1] = 0.0
    p = base.replace(k_f=k, k_b=k)
    exact = critical_speed(p, 30.0)
    assert exact.kind == "divergence"
    for k_eta in (1e3, 2.833e9):
        q = p.replace(rigid_joints=False, k_eta=np.full(15, k_eta))
        r = refine_onset(penalty_form(q), exact.u, 0.0, divergence=True)
        assert r.converged and r.frequency == 0.0
        assert exact.u - r.u == pytest.approx(0.386 / k_eta, rel=2e-3, abs=1e-12)
        if k_eta == 1e3:
            cs = critical_speed(q, 30.0)
            assert cs.kind == "divergence" and cs.u == pytest.approx(r.u, abs=1e-10)


def test_a_failed_refinement_keeps_the_search_and_says_so(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    monkeypatch.setattr(penalty, "MAX_ITERATIONS", 0)
    p = _leb_penalty()
    dense = search_parts(solver_parts(p)[0], 20.0)[0]
    cs = critical_speed(p, 20.0)
    assert cs.u == dense.u and cs.frequency == dense.frequency
    assert cs.flag & SearchFlag.RESIDUAL and cs.kind == "flutter"


def test_a_long_trains_soft_penalty_skips_the_dense_estimate(monkeypatch: pytest.MonkeyPatch
                                                             ) -> None:
    """The LTB shear coupler (k_eta = 0.028) is no stiff penalty, the LEB's (2.8e9) is: a long
    LTB train's windowed onset is returned without the O(N^3) dense rounding estimate, a short
    one still goes through it (and keeps its search's numbers, as above)."""
    ltb, leb = penalty_form(TrainParameters.paper("LTB")), penalty_form(_leb_penalty())
    assert ltb is not None and leb is not None
    assert not penalty.stiff(ltb) and penalty.stiff(leb)
    called: list[int] = []

    def counted(*args: object) -> None:
        called.append(1)

    monkeypatch.setattr(critical_module, "refine_search_onset", counted)
    cs = critical_speed(TrainParameters.paper("LTB", 128), 15.0)
    assert cs.method == "windowed" and cs.kind == "flutter" and not called
    assert "refined" not in cs.details
    short = critical_speed(TrainParameters.paper("LTB"), 15.0)
    assert called == [1] and short.details["refined"].tolist() == [False]


@pytest.mark.parametrize("preset", ["LTB", "LEB"])
def test_the_stacked_problems_give_each_members_own_numbers(preset: str) -> None:
    """PenaltyProblems (the study's onset check, the rounding estimates of a batch's onsets)
    gives each member what its own PenaltyProblem gives, to rounding: the eigenvalue by
    Newton near an onset, and the dense rounding estimate of refine_search_onset."""
    if preset == "LTB":  # its shear coupler is a (soft) penalty form
        base, u_max = TrainParameters.paper("LTB"), 15.0
    else:  # a moderate shear penalty
        p = TrainParameters.paper("LEB", 6, rigid_joints=False)
        base, u_max = p.replace(k_eta=np.full_like(p.k_eta, 100.0)), 30.0
    rng = np.random.default_rng(5)
    n = np.asarray(base.k_f).size
    system = System(TrainBatch.stack([base.replace(k_f=base.k_f * (1 + rng.uniform(0, 0.1, n)))
                                      for _ in range(4)]))
    form = system.penalty
    assert form is not None
    cs = critical_speed(system, u_max)
    assert np.all(np.asarray(cs.kind) == InstabilityKind.FLUTTER)
    idx = np.arange(4)
    u, w = np.asarray(cs.u), np.asarray(cs.frequency)
    got = penalty.PenaltyProblems(form, idx).eigenvalues(1j * w.astype(complex), u - 1e-4 * u)
    for i in range(4):
        own = refine_eigenpair(form, float(u[i] - 1e-4 * u[i]), 1j * w[i], member=i)[0]
        assert abs(got[i] - own) <= 1e-12 * abs(own)
        assert got[i].real < 0  # stable just below the onset
    est = penalty.onset_errors(form, system.parts, idx, u, w, np.zeros(4, dtype=bool))
    for i in range(4):
        pb = PenaltyProblem(form, i)
        x, y = pb.null_vectors(1j * w[i], float(u[i]))
        own = dense_onset_error(system.parts, i, float(u[i]),
                                pb.slope(1j * w[i], float(u[i]), x, y).real)
        assert np.isfinite(own) and abs(est[i] - own) <= 1e-8 * own
