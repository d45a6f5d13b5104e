"""Issue 12, "answers that read as right but are not": each case of the issue, exactly.

1. the LEB penalty form (stiffness ratio 7e-13) is searched, not flagged degenerate;
2. a failed search has its own kind ("failed", code 3), in the API and in the store;
3. the onset guard checks the reported branch, not the eigenvalue with the largest real part;
4. TrainBatch.stack refuses members whose shared fields (eps, beta, ...) differ;
5. u_c has the same relative accuracy near u = 0 (all stiffnesses scaled);
6. the participation ratio of an all-zero mode is NaN without a warning.
"""

from __future__ import annotations

import copy
import json
import math
import warnings
from functools import cache
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr
from scipy.linalg import block_diag

from pipeline import convergence, results, summarize
from pipeline.cli import main as cli_main
from pipeline.codes import InstabilityKind, SearchFlag, SolverFlag
from pipeline.dynamics import CriticalSpeed, System, critical_speed, stability_events
from pipeline.dynamics.search import SearchOptions, search_parts
from pipeline.dynamics.tracking import state_eig
from pipeline.localization.measures import participation_ratio
from pipeline.model import (
    MatrixParts,
    ParameterError,
    TrainBatch,
    TrainParameters,
    solver_parts,
)
from pipeline.report import build_report, fig_critical_speed
from pipeline.study import resolve_study, run_study, store_info
from pipeline.study.definition.disorder import member_parameters
from pipeline.study.running import guards
from pipeline.study.running import kernel as kernel_module
from pipeline.study.running.kernel import BlockTask, compute_block
from pipeline.study.verify.verify import verify_store

# ---- a small study store in which one realization's critical-speed search really fails
#: 6 realizations of a 4-car LTB train, all fluttering below u_max (as in test_faults.py).
SMALL: dict[str, Any] = {
    "name": "failing",
    "realizations": 6,
    "seed": 99,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 15.0}},
    "run": {"block_size": 6},
}
FAILED_MEMBER = 1


def fail_one_search(monkeypatch: pytest.MonkeyPatch) -> None:
    """Realization FAILED_MEMBER of every block is searched with a budget of 3 solves: a
    genuine failed search (SearchFlag.BRACKET), the others as usual."""
    real = kernel_module.critical_speed

    def batch(system: System, u_max: float = 15.0, **kw: Any) -> CriticalSpeed:
        got = real(system, u_max, **kw)
        res = {k: np.array(v, copy=True) for k, v in got.arrays().items()}
        i = FAILED_MEMBER
        if system.size > i:  # not the ordered train
            one = System.from_parts(MatrixParts(*(x[i:i + 1] for x in (
                system.parts.M, system.parts.C0, system.parts.C1, system.parts.K0,
                system.parts.K2))))
            failed = real(one, u_max, search=SearchOptions(max_solves=3)).arrays()
            for k in res:
                res[k][i] = failed[k][0]
        return CriticalSpeed.from_arrays(res, got.method)

    monkeypatch.setattr(kernel_module, "critical_speed", batch)


def failing_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **changes: Any) -> Path:
    """Run SMALL (with ``changes``) in this process, one search failing; the store's path."""
    fail_one_search(monkeypatch)
    data = copy.deepcopy(SMALL)
    data.update(changes)
    store = tmp_path / "failing.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    return store

U_LEB = 16.2066670  # the exact (rigid-joint) LEB train's flutter onset, mode 1
U_LTB = 9.0400527  # the paper's LTB train, mode 1

#: The study of issue 12, item 3 (120,000 realizations; only single ones are computed here).
ISSUE_STUDY: dict[str, Any] = {
    "name": "issue12_item3", "realizations": 120000, "seed": 777123,
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 2}, "critical_speed": {"u_max": 15.0}},
    "run": {"block_size": 2000},
}


@cache
def _issue_study() -> Any:
    return resolve_study(ISSUE_STUDY)


def _realization(r: int) -> TrainParameters:
    rs = _issue_study()
    p = rs.points[0]
    return member_parameters(p.study, p.base, rs.seed, p.index, r)


def _parts(p: TrainParameters | list[TrainParameters]) -> MatrixParts:
    batch = TrainBatch.stack(p) if isinstance(p, list) else TrainBatch.from_parameters(p)
    return solver_parts(batch)[0]


def _leb_penalty(k_eta: float | None = None) -> TrainParameters:
    p = TrainParameters.paper("LEB", rigid_joints=False)
    return p if k_eta is None else p.replace(k_eta=np.full_like(p.k_eta, k_eta))


# ---------------------------------------------------------------- 1. the LEB penalty form
def test_leb_penalty_form_gives_its_onset() -> None:
    """The u = 0 start's rigid-body test is scale-aware: the paper's penalty form (w^2_min /
    w^2_max = 7.1e-13) is searched. The search's onset is only known to the rounding of its
    1e10 matrix entries (Re lambda to ~3e-7 against a slope of 7.5e-5 per unit u: 1.1e-3 off
    at the preset's k_eta = 2.833e9); critical_speed refines it in the penalty coordinates
    (pipeline.dynamics.penalty), within 1e-3 of the exact form at every k_eta, the preset's
    included (tests/test_penalty.py: to 1.4e-10)."""
    exact = critical_speed(TrainParameters.paper("LEB"), 20.0)
    assert (exact.kind, exact.mode, exact.flag) == ("flutter", 1, 0)
    assert exact.u == pytest.approx(U_LEB, abs=1e-7)
    for k_eta, tol in ((1e9, 1e-3), (2e9, 1e-3), (2.8e9, 1e-3), (None, 1e-3)):
        cs = critical_speed(_leb_penalty(k_eta), 20.0)
        assert (cs.kind, cs.mode, cs.flag) == ("flutter", 1, 0), (k_eta, cs)
        assert cs.u == pytest.approx(U_LEB, abs=tol), (k_eta, cs)
        assert cs.frequency == pytest.approx(exact.frequency, rel=1e-5)


@pytest.mark.parametrize(("model", "rigid"), [("LTB", False), ("LEB", False), ("LEB", True)])
def test_rigid_body_modes_still_fail_the_start(model: str, rigid: bool) -> None:
    """Without supports the train has rigid-body modes at u = 0: the search fails (and says
    so), whatever the form."""
    p = TrainParameters.paper(model, rigid_joints=rigid)
    free = p.replace(k_f=np.zeros(p.n_cars), k_b=np.zeros(p.n_cars))
    cs = critical_speed(free, 20.0)
    assert cs.flag & SearchFlag.DEGENERATE and cs.kind == "failed" and math.isnan(cs.u)


def test_a_penalty_beyond_double_precision_fails_the_start() -> None:
    """k_eta = 1e11: the lowest w^2 is within 1e3 of its rounding level; searched, it would
    return noise (an onset at u = 2e-7). It fails instead, as the guards' conditioning check
    would."""
    cs = critical_speed(_leb_penalty(1e11), 20.0)
    assert cs.flag & SearchFlag.DEGENERATE and cs.kind == "failed"


def test_from_si_and_paper_agree_on_the_leb_default() -> None:
    """from_si's LEB default was the penalty form (rigid_joints=False), paper's the exact
    rigid joints: both are now the exact form, which gives the LEB onset."""
    p = TrainParameters.from_si(n_cars=16, model="LEB")
    assert p.rigid_joints and p == TrainParameters.paper("LEB")
    assert not TrainParameters.from_si(n_cars=16, model="LTB").rigid_joints
    assert not TrainParameters.from_si(n_cars=16, model="LEB", rigid_joints=False).rigid_joints
    cs = critical_speed(p, 20.0)
    assert (cs.kind, cs.mode, cs.flag) == ("flutter", 1, 0)
    assert cs.u == pytest.approx(U_LEB, abs=1e-7)


# ---------------------------------------------------------------- 2. a failed search
def test_a_failed_search_has_its_own_kind() -> None:
    p = TrainParameters.paper("LTB")
    parts = _parts(p)
    (r,) = search_parts(parts, 15.0, options=SearchOptions(max_solves=3))  # budget spent
    assert r.flag & SearchFlag.BRACKET and r.kind == InstabilityKind.FAILED
    assert math.isnan(r.u) and math.isnan(r.frequency) and r.mode == 0
    free = p.replace(k_f=np.zeros(16), k_b=np.zeros(16))
    res = critical_speed(TrainBatch.stack([p, free]), 15.0)
    assert res.kind.tolist() == [InstabilityKind.FLUTTER, InstabilityKind.FAILED]
    assert res.flag[1] & SearchFlag.DEGENERATE and np.isnan(res.u[1])
    assert InstabilityKind.FAILED == 3 and InstabilityKind.FAILED.label == "failed"


def test_the_guards_store_failures_as_failed() -> None:
    """A realization whose search failed, or whose critical speed the guards rejected, is
    stored with instability_kind 3 (failed), never 0 (stable)."""
    failed = {"critical_speed": np.array([9.0, np.nan, 9.1, np.nan]),
              "instability_kind": np.array([1, 3, 1, 0], np.int8),
              "instability_mode": np.array([1, 0, 2, 0], np.int16),
              "onset_frequency": np.array([0.37, np.nan, 0.38, np.nan])}
    flag = np.array([0, 0, SolverFlag.ONSET_INCONSISTENT | SolverFlag.STABILITY_INVALID, 0],
                    np.int8)
    out = guards.guard(dict(failed), flag)
    assert out["instability_kind"].tolist() == [1, 3, 3, 0]
    assert out["solver_flag"][1] == SolverFlag.SEARCH_FAILED | SolverFlag.STABILITY_INVALID
    assert out["solver_flag"][3] == 0  # stable: NaN is its meaning
    assert np.isnan(out["critical_speed"][2]) and out["instability_mode"][2] == 0


def test_a_store_shows_a_failed_search_as_failed(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A study whose search fails for one realization: failed (3) in instability_kind, with
    its CF attrs; not counted as stable by P(unstable); named by the report's status and its
    critical-speed figure; and the store verifies."""
    store = failing_store(tmp_path, monkeypatch)
    i = FAILED_MEMBER
    with xr.open_zarr(store, consolidated=False) as ds:
        kind = ds["instability_kind"].values
        assert kind[i] == InstabilityKind.FAILED and np.all(np.delete(kind, i) == 1)
        assert ds["solver_flag"].values[i] & SolverFlag.SEARCH_FAILED
        assert ds["instability_kind"].attrs["flag_values"] == [0, 1, 2, 3]
        assert ds["instability_kind"].attrs["flag_meanings"].split()[3] == "failed"
        s = summarize(ds).compute()
        assert int(s["n_completed"]) == 6 and int(s["critical_speed_n_valid"]) == 5
        assert float(s["unstable_probability"]) == 1.0  # 5 of 5, not 5 of 6
        c = results.completion(ds)
        assert c["realizations_failed"] == 1
        fig = fig_critical_speed(results.critical_speed_histogram(ds))
        assert fig["failed"] == 1 and fig["n"] == 5
        assert "1 failed" in fig["axes"][0].get_title(loc="left")
        plt.close("all")
    out = build_report(store, tmp_path / "report")
    page = (tmp_path / "report" / "index.html").read_text()
    assert out.ok and "1 of them have no valid critical speed (failed" in page
    assert verify_store(store, sample=2, seed=1).ok


def test_every_statistic_counts_a_failed_search_alike(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """convergence, the stopping rule and summarize count the same realizations: the failed
    one in none of the critical-speed statistics (convergence and the stopping monitor
    used to count it as stable: P(unstable) = 5/6 against summarize's 5/5)."""
    rule = {"statistic": "unstable_probability", "target": 1e-9, "check_every": 6}
    store = failing_store(tmp_path, monkeypatch, stopping=rule)
    with xr.open_zarr(store, consolidated=False) as ds:
        s = summarize(ds).compute()
        assert int(s["critical_speed_n_failed"]) == 1
        assert int(s["instability_count"].sel(instability_kind="failed").sum()) == 1
        assert float(s["instability_fraction"].sum()) == pytest.approx(1.0)
        for name in ("unstable_probability", "below_ordered_probability",
                     "critical_speed_mean"):
            est = convergence(ds, name)["estimate"].dropna("n")
            assert est.sizes["n"] == 5  # the failed one is not one of the n realizations
            assert float(est.isel(n=-1)) == pytest.approx(float(s[name]), rel=1e-12)
        est = convergence(ds, "unstable_probability")["estimate"].dropna("n")
        assert float(est.isel(n=-1)) == 1.0
        # the stopping rule's estimate at its last checkpoint (n = 6) is summarize's
        assert int(ds["stopping_realizations"].values.reshape(-1)[0]) == 6
        assert float(ds["stopping_estimate"].values.reshape(-1)[0]) == 1.0
        old = ds.load().copy(deep=True)
    # an older store's failure (instability_kind 0, solver_flag bit 2) is failed too
    old["instability_kind"].values[FAILED_MEMBER] = 0
    s = summarize(old)
    assert int(s["instability_count"].sel(instability_kind="failed").sum()) == 1
    assert int(s["instability_count"].sel(instability_kind="none").sum()) == 0


def test_pipeline_info_shows_the_failed_realization(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    store = failing_store(tmp_path, monkeypatch)
    assert store_info(store)["realizations_failed"] == 1
    assert cli_main(["info", str(store)]) == 0
    out = capsys.readouterr().out
    assert "failed      1 realization without a valid critical speed" in out
    assert "not stable" in out
    assert cli_main(["info", "--json", str(store)]) == 0
    assert json.loads(capsys.readouterr().out)["realizations_failed"] == 1


# ---------------------------------------------------------------- 3. the onset guard
#: (block, realization) -> (u_c, mode) of the search, flag 0 (an independent 0.01-scan
#: reference agrees to 2e-11); a second mode crosses Re lambda = 0 about 3e-6 later
ISSUE_ONSETS = {(48, 96444): (9.3270041018, 1), (57, 114689): (9.3434367182, 4)}


def _kernel(block: int, only: tuple[int, ...] | None) -> dict[str, np.ndarray]:
    rs = _issue_study()
    start, stop = rs.block_range(block)
    return compute_block(BlockTask(rs.points[0], rs.seed, block, start, stop,
                                   rs.factor_fields, True, only))


@pytest.mark.parametrize(("block", "r"), list(ISSUE_ONSETS))
def test_the_guard_keeps_an_onset_followed_by_a_second_crossing(block: int, r: int) -> None:
    """Realizations 96444 and 114689 of the issue's study, through the kernel (as pipeline
    verify recomputes them: bit for bit the block's values): flag 0 and the search's onset,
    where the guard used to store flag 18 and NaN."""
    out = _kernel(block, (r,))
    u, mode = ISSUE_ONSETS[(block, r)]
    assert out["solver_flag"][0] == 0
    assert out["instability_kind"][0] == InstabilityKind.FLUTTER
    assert out["instability_mode"][0] == mode
    assert out["critical_speed"][0] == pytest.approx(u, abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(("block", "r"), list(ISSUE_ONSETS))
def test_the_issue_blocks_through_the_kernel(block: int, r: int) -> None:
    """Blocks 48 and 57 whole (2000 realizations each, ~2 min on a loaded core)."""
    out = _kernel(block, None)
    i = r - _issue_study().block_range(block)[0]
    u, mode = ISSUE_ONSETS[(block, r)]
    assert out["solver_flag"][i] == 0 and out["instability_mode"][i] == mode
    assert out["critical_speed"][i] == pytest.approx(u, abs=1e-9)
    assert not np.any(out["solver_flag"] & SolverFlag.ONSET_INCONSISTENT)



#: Realizations of the issue's study that 8 mode fixes left ambiguous (flag 64, mode 1, 5, 6
#: stored) and whose mode the dense tracking (du = 0.02) gives as 2, 4 and 7
#: (benchmarks/audit_mode_flags.py on the whole store: 272 such, all settled by 64 fixes).
SETTLED = {671: (9.5108301875, 2), 2651: (9.5641250094, 4), 2788: (9.2939143029, 7)}


@pytest.mark.parametrize("r", list(SETTLED))
def test_the_search_settles_the_mode_eight_fixes_left_uncertain(r: int) -> None:
    parts = _parts(_realization(r))
    u, mode = SETTLED[r]
    old = search_parts(parts, 15.0, options=SearchOptions(max_mode_fixes=8))[0]
    assert old.flag & SearchFlag.AMBIGUOUS and old.mode != mode  # as the store had it
    new = search_parts(parts, 15.0)[0]
    assert new.flag == 0 and new.mode == mode
    assert new.u == pytest.approx(u, abs=1e-9) and abs(new.u - old.u) < 1e-9
    if r == 671:  # the independent mode number, from the dense tracking of every branch
        dense = [e for e in stability_events(System.from_parts(parts), 15.0, du=0.02)
                 if e.kind in ("flutter", "divergence")][0]
        assert dense.mode == mode and dense.u == pytest.approx(u, abs=1e-8)


def _two_trains(delta: float) -> tuple[MatrixParts, float, float]:
    """The paper's LTB train (mode 1 flutters at u_A, omega_A = 0.3704, slope of Re lambda
    4e-5 per unit u) and, uncoupled, a 4-car train whose onset (omega_B = 0.3993) is moved
    to u_A (1 + delta) by scaling its u (C1 / a, K2 / a^2) and whose Re lambda then grows
    ~20 times faster: just past u_A, B's eigenvalue has the largest real part."""
    pa, pb = TrainParameters.paper("LTB"), TrainParameters.from_si(n_cars=4, model="LTB")
    ca, cb = critical_speed(pa, 15.0), critical_speed(pb, 20.0)
    a = ca.u * (1 + delta) / cb.u
    A, B = _parts(pa), _parts(pb)
    scale = {"M": 1.0, "C0": 1.0, "C1": 1 / a, "K0": 1.0, "K2": 1 / a**2}
    parts = MatrixParts(*(block_diag(getattr(A, k)[0], getattr(B, k)[0] * f)[None]
                          for k, f in scale.items()))
    return parts, ca.u, ca.frequency


@pytest.mark.parametrize("delta", [1e-6, 1e-7, 1e-8, 1e-9])
def test_the_guard_on_near_tied_crossings(delta: float) -> None:
    """Train A's onset reported, B crossing delta u_A later (down to 1e-9 apart): the guard
    follows A's branch (nearest i omega_A) and passes; the top eigenvalue at u_A + h is B's."""
    parts, u, omega = _two_trains(delta)
    cs = {"critical_speed": np.array([u]), "instability_kind": np.array([1], np.int8),
          "onset_frequency": np.array([omega])}
    assert guards.onset_flags(System.from_parts(parts), cs, 15.0).tolist() == [0]
    hi, _ = state_eig(parts, np.array([u * (1 + guards.ONSET_STEP)]), vectors=False)
    top = hi[0, np.argmax(hi[0].real)]
    assert abs(abs(top.imag) - omega) > 0.02  # the old test looked at this one and failed


def test_the_guard_still_rejects_a_later_onset() -> None:
    """B crossing 1e-3 u_A before A: reporting A's onset is inconsistent (unstable below)."""
    parts, u, omega = _two_trains(-1e-3)
    cs = {"critical_speed": np.array([u]), "instability_kind": np.array([1], np.int8),
          "onset_frequency": np.array([omega])}
    assert guards.onset_flags(System.from_parts(parts), cs, 15.0).tolist() == [
        SolverFlag.ONSET_INCONSISTENT | SolverFlag.STABILITY_INVALID]


# ---------------------------------------------------------------- 4. stacking
def test_stacking_mixed_scalars_raises() -> None:
    """An eps = 1 and an eps = 0 train stacked used to give 9.04 for both (the first's eps)."""
    p = TrainParameters.paper("LTB")
    q = p.replace(eps=0.0)
    assert critical_speed(p, 15.0).u != critical_speed(q, 15.0).u
    with pytest.raises(ParameterError, match=r"member 1 .*eps"):
        TrainBatch.stack([p, q])
    with pytest.raises(ParameterError, match="beta"):
        TrainBatch.stack([p, p, p.replace(beta=0.5)])
    with pytest.raises(ParameterError, match="rigid_joints"):
        TrainBatch.stack([TrainParameters.paper("LEB"), _leb_penalty()])
    with pytest.raises(ParameterError, match="no members"):
        TrainBatch.stack([])
    # per-car fields may differ: that is what a batch is for
    batch = TrainBatch.stack([p, p.replace(k_f=p.k_f * 0.5)])
    assert batch.size == 2 and batch.k_f[1, 0] == 0.5 * p.k_f[0]


# ---------------------------------------------------------------- 5. relative accuracy
def _scaled(s: float) -> TrainParameters:
    p = TrainParameters.paper("LTB")
    return p.replace(k_f=p.k_f * s, k_b=p.k_b * s, k_eta=p.k_eta * s, k_alpha=p.k_alpha * s)


@pytest.mark.parametrize("u_c", [9e-2, 9e-3, 9e-4, 9e-5, 9e-6, 1e-6])
def test_relative_accuracy_near_zero(u_c: float) -> None:
    """Every stiffness scaled by s: u_c = 9.0400527 sqrt(s) exactly. The acceptance of a root
    was 3e-5 absolute (relative error 1e-4 at u_c ~ 9e-5); now relative below u = 3."""
    u1 = critical_speed(TrainParameters.paper("LTB"), 15.0).u
    assert u1 == pytest.approx(U_LTB, abs=1e-7)
    s = (u_c / u1) ** 2
    p = _scaled(s)
    for u_max in (15.0 * math.sqrt(s), 15.0):
        cs = critical_speed(p, u_max)
        assert (cs.kind, cs.mode, cs.flag) == ("flutter", 1, 0)
        assert abs(cs.u / (u1 * math.sqrt(s)) - 1) <= 1e-8, (u_max, cs)
        assert abs(cs.u / (U_LTB * math.sqrt(s)) - 1) <= 1e-8
    system = System(TrainBatch.from_parameters(p))
    res = critical_speed(system, 15.0)
    cs_ = {"critical_speed": res.u, "instability_kind": res.kind,
           "onset_frequency": res.frequency}
    assert guards.onset_flags(system, cs_, 15.0).tolist() == [0]


# ---------------------------------------------------------------- 6. participation ratio
def test_participation_ratio_of_a_zero_mode_is_nan_without_a_warning() -> None:
    a = np.ones((3, 16))
    a[1] = 0.0
    a[2, 1:] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pr = participation_ratio(a)
        assert np.isnan(participation_ratio(np.zeros(16)))
        # PR does not depend on the amplitudes' scale, even where their squares underflow
        assert participation_ratio(np.full(16, 1e-200)) == 1.0
        assert participation_ratio(np.full(16, 1e200)) == 1.0
    assert pr[0] == 1.0 and np.isnan(pr[1]) and pr[2] == pytest.approx(1 / 16)
