"""Active learning of a rare event (pipeline.stats.active, [rare_event] method =
"active_learning"): analytic limit states with known probabilities, the ask/tell checkpoint
resumed bit for bit, and the study through the engine killed and resumed to the identical
store, verified and reported."""

from __future__ import annotations

import math
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
from scipy.special import ndtr, ndtri

from pipeline.report import build_report
from pipeline.stats.active import ActiveError, ActiveLearner, ActiveOptions, active_learning
from pipeline.study import resolve_study, run_study, store_info, verify_store
from pipeline.study.definition.config import StudyError


def linear(dim: int, p: float) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
    """y = beta - sum(z) / sqrt(d): P[y < 0] = p exactly."""
    beta = -float(ndtri(p))
    return (lambda z: beta - z.sum(axis=1) / math.sqrt(dim)), p


def curved(dim: int, p: float) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
    """y = beta - z_1 + k sum_{j>1} (log(1 + z_j^2) - c): a limit state curved in every
    other variable, not a polynomial (so not within the surrogate's quadratic trend); its
    probability E[Phi(-(beta + k S))] by 4e5 draws of S (relative error ~1e-3)."""
    beta, k = -float(ndtri(p)), 0.3 / math.sqrt(dim)
    c = 0.6358  # E log(1 + z^2), z ~ N(0, 1), to 4 digits (the shift only moves P a little)
    s = (np.log1p(np.random.default_rng(7).standard_normal((400_000, dim - 1)) ** 2)
         - c).sum(axis=1)
    truth = float(ndtr(-(beta + k * s)).mean())
    return (lambda z: beta - z[:, 0] + k * (np.log1p(z[:, 1:] ** 2) - c).sum(axis=1)), truth


@pytest.mark.parametrize(("shape", "dim", "p", "seed", "budget"), [
    (linear, 16, 1e-3, 1, 200),
    (linear, 32, 1e-6, 2, 500),
    (curved, 16, 1e-3, 3, 500),
])
def test_interval_covers_the_truth_of_an_analytic_limit_state(
        shape: Callable[..., tuple[Callable[[np.ndarray], np.ndarray], float]], dim: int,
        p: float, seed: int, budget: int) -> None:
    fn, truth = shape(dim, p)
    r = active_learning(fn, dim, 0.0, seed=seed, initial=2 * dim, batch=8,
                        max_evaluations=budget, samples_per_level=4000, target_cov=0.15)
    assert r.evaluations <= budget
    assert r.ci[0] <= truth <= r.ci[1], (r.probability, r.ci, truth)
    # the interval is the sampling one widened by the classification error, never narrower
    assert r.cov >= r.cov_sampling and r.cov_classification >= 0
    if shape is linear:  # the trend holds a hyperplane: found in a few rounds
        assert r.converged and r.evaluations <= 250


@pytest.mark.parametrize("correction", [0, 40])
def test_learner_resumes_from_its_rounds_bit_for_bit(correction: int) -> None:
    fn, _ = curved(8, 1e-3)
    o = ActiveOptions(dim=8, threshold=0.0, initial=16, batch=8, max_evaluations=80,
                      samples_per_level=1000, seed=5, target_cov=0.05, n_aux=1,
                      correction=correction)
    a = ActiveLearner(o)
    rounds = []
    while (z := a.ask()) is not None:
        y = fn(z)
        a.tell(y, y[:, None] * 2)
        rounds.append(a.round_arrays(a.rounds_completed - 1))
    ref = a.result()
    stages = [int(r["stage"]) for r in rounds]
    assert (1 in stages) == bool(correction) and stages == sorted(stages)
    # cut after every round (with a correction stage: in it too): the resumed learner asks
    # the same points and ends identical
    for cut in sorted({1, 2, 4, len(rounds) - 1, *(i for i, s in enumerate(stages) if s)}):
        b = ActiveLearner.from_arrays(o, rounds[:cut])
        while (z := b.ask()) is not None:
            y = fn(z)
            b.tell(y, y[:, None] * 2)
        assert np.array_equal(b.z, a.z) and np.array_equal(b.y, a.y)
        got = b.result()
        assert got.probability == ref.probability and got.ci == ref.ci
        assert got.cov_classification == ref.cov_classification
        assert [e.stage for e in b.rounds] == stages
    # a stored round that is not what the streams give is refused
    bad = [dict(r) for r in rounds[:2]]
    bad[0]["z"] = bad[0]["z"] + 1e-9
    with pytest.raises(ActiveError, match="round 0"):
        ActiveLearner.from_arrays(o, bad)


def test_correction_stage_measures_a_poor_surrogate_and_still_covers() -> None:
    """A surrogate from the initial design alone misjudges a curved 1e-3 event; the
    correction stage (true evaluations on its failure density) measures by how much
    (alpha != 1, surrogate_disagrees) and its interval covers the truth where the
    surrogate's own does not."""
    fn, truth = curved(16, 1e-3)
    # one seed (seeds 11-13 give P / truth 0.80, 0.99, 1.01 with alpha 1.6-2.2; the coverage
    # over 20 seeds per case is benchmarks/bench_active.py's)
    r = active_learning(fn, 16, 0.0, seed=13, initial=32, batch=8, max_evaluations=240,
                        samples_per_level=2000, target_cov=0.1, correction=200)
    c = r.correction
    assert c is not None and c.samples >= 40 and r.evaluations <= 240
    assert r.ci[0] <= truth <= r.ci[1], (r.probability, r.ci, truth)
    assert r.probability == pytest.approx(c.augmented * c.alpha)
    learned = [e.probability for e in r.rounds if e.stage != 1][-1]
    assert learned < 0.5 * truth  # the surrogate alone: far below, and said to be
    assert c.disagrees and c.alpha > 1.5
    # M+ and M- are true-model estimates on the same samples: P - M+ + M- is the importance
    # estimate of P(mu < 0), which the last learning round's subset simulation also gave
    mp, mm = c.misclassified
    assert 0 <= mp <= r.probability and mm >= 0
    assert 0.5 < (r.probability - mp + mm) / learned < 2.0, (r.probability - mp + mm, learned)


def test_a_futile_correction_gives_its_reserve_back_to_the_learning() -> None:
    """Where the learning has not resolved a 1e-6 event, the surrogate's failure density is
    far broader than the event (P_s / P_eps x the searches left < FUTILE_FAILING failing
    samples expected): no correction stage; the reserve is learned with (rounds marked
    stage 2), and the run is the one without a correction stage, bit for bit."""
    fn, _ = curved(8, 1e-6)
    kw = {"seed": 3, "initial": 16, "batch": 8, "max_evaluations": 64,
          "samples_per_level": 1000, "target_cov": 0.1}
    with_reserve = active_learning(fn, 8, 0.0, correction=40, **kw)
    without = active_learning(fn, 8, 0.0, correction=0, **kw)
    assert with_reserve.correction is None and with_reserve.evaluations == 64
    stages = [e.stage for e in with_reserve.rounds]
    assert stages[0] == 0 and stages[-1] == 2 and 1 not in stages
    assert with_reserve.probability == without.probability and with_reserve.ci == without.ci
    # and resumes across the release
    o = ActiveOptions(dim=8, threshold=0.0, correction=40, **kw)  # type: ignore[arg-type]
    a = ActiveLearner(o)
    rounds = []
    while (z := a.ask()) is not None:
        a.tell(fn(z))
        rounds.append(a.round_arrays(a.rounds_completed - 1))
    cut = stages.index(2) + 1
    b = ActiveLearner.from_arrays(o, rounds[:cut])
    while (z := b.ask()) is not None:
        b.tell(fn(z))
    assert np.array_equal(b.z, a.z) and b.result().probability == a.result().probability


def test_augmented_probability_is_the_mean_failure_probability() -> None:
    """P_eps of the augmented subset simulation (mu + sigma xi < 0 in d + 1 variables)
    against E[Phi(-mu / sigma)] by plain Monte Carlo on the same surrogate, and the
    candidates: distinct, from the failure density (their mean pi well above P_eps)."""
    from pipeline.stats.active import fit_surrogate
    from pipeline.stats.correction import augmented_population

    fn, _ = linear(6, 2e-3)
    rng = np.random.default_rng(4)
    z = rng.standard_normal((60, 6)) * 1.5
    s = fit_surrogate(z, fn(z), space="normal")
    aug = augmented_population(s, dim=6, samples_per_level=4000, p0=0.1, max_levels=8,
                               seed=9, key=(7,), confidence=0.95, inflate=1.0)
    zz = rng.standard_normal((400_000, 6))
    mu, sd = s.predict(zz, std=True)
    assert sd is not None
    direct = float(ndtr(-mu / np.maximum(sd, 1e-12)).mean())
    lo, hi = aug.subset.ci
    assert lo <= direct <= hi, (aug.probability, aug.subset.ci, direct)
    assert np.unique(aug.z, axis=0).shape[0] == aug.z.shape[0] >= 100
    assert aug.pi.mean() > 10 * aug.probability


# ------------------------------------------------------------------ through the engine
@pytest.fixture(scope="module")
def al_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """4-car LTB train, k_f = k_b uniform [0, 0.1]; 8 initial samples, rounds of 4."""
    out = study(
        name="al_small", seed=3, model={"preset": "LTB", "n_cars": 4},
        disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                   "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
        analyses={"critical_speed": {"u_max": 15.0}},
        rare_event={"method": "active_learning", "below": 10.5, "max_evaluations": 24,
                    "learning_batch": 4, "initial_samples": 8, "samples_per_level": 500,
                    "target_cov": 0.05},
        run={"block_size": 3},
    )
    del out["realizations"]
    return out


def _load(path: Path) -> xr.Dataset:
    with xr.open_zarr(path, consolidated=False) as ds:
        return ds.load()


def test_subset_identity_unchanged_by_the_method_keys(
        study: Callable[..., dict[str, Any]], al_study: dict[str, Any]) -> None:
    sub = study(al_study)
    sub["rare_event"] = {"below": 10.5, "samples_per_level": 20, "max_levels": 4}
    explicit = study(sub)
    explicit["rare_event"] = {**sub["rare_event"], "method": "subset"}
    a, b = resolve_study(sub), resolve_study(explicit)
    assert a.study_hash == b.study_hash and "method" not in a.identity_json
    assert "active_learning" in resolve_study(al_study).identity_json


@pytest.mark.parametrize(("changes", "key"), [
    ({"initial_samples": 10}, "initial_samples"),  # not a multiple of learning_batch
    ({"max_evaluations": 10}, "max_evaluations"),  # no learning round
    ({"importance_samples": 200}, "importance_samples"),
    ({"correction_samples": 13}, "correction_samples"),  # more than 24 - 8 - 4 leaves
    ({"correction_samples": -1}, "correction_samples"),
    ({"method": "cross"}, "rare_event.method"),
])
def test_bad_active_learning_tables_name_the_key(
        study: Callable[..., dict[str, Any]], al_study: dict[str, Any],
        changes: dict[str, Any], key: str) -> None:
    bad = study(al_study)
    bad["rare_event"] = {**al_study["rare_event"], **changes}
    with pytest.raises(StudyError, match=key):
        resolve_study(bad)


def test_active_run_kill_and_resume_identical_verify_report(
        tmp_path: Path, al_study: dict[str, Any], write_study: Callable[..., Path],
        subprocess_env: dict[str, str], pipeline_cmd: Callable[..., list[str]]) -> None:
    ref = tmp_path / "ref.zarr"
    summary = run_study(resolve_study(al_study), ref, workers=0, progress=False)
    a = _load(ref)
    assert a.attrs["method"] == "active_learning"
    n = int(a.model_evaluations)
    assert 8 < n <= 24 and summary.evaluations == n
    z = a.sample_z.values
    assert np.isfinite(z[:n // 4]).all() and np.isnan(z[n // 4:]).all()
    lo, hi = a.event_probability_ci.values
    assert lo <= float(a.event_probability) <= hi
    assert float(a.event_cov) >= float(a.event_cov_sampling)
    # the default correction stage: half the budget, its rounds marked, its searches counted
    stage = a.round_stage.values[:n // 4]
    assert stage[0] == 0 and stage[-1] == 1 and np.all(np.diff(stage) >= 0)
    assert int(a.event_correction_samples) == 4 * int(stage.sum()) == 12
    assert float(a.event_probability) == pytest.approx(
        float(a.event_augmented_probability) * float(a.event_correction_factor))
    # killed after its second round, with another block size: resumed to the same store
    study_file = write_study(al_study)
    killed = tmp_path / "killed.zarr"
    cmd = pipeline_cmd("run", str(study_file), "--store", str(killed), "--workers", "0",
                       "--no-progress", "--block-size", "2")
    proc = subprocess.run(cmd, env={**subprocess_env, "PIPELINE_FAULT": "kill:rare:level@3"},
                          capture_output=True, timeout=600)
    assert proc.returncode == -9, proc.stderr.decode()
    assert not store_info(killed)["complete"]
    proc = subprocess.run(cmd, env=subprocess_env, capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode()
    b = _load(killed)
    xr.testing.assert_identical(a, b)
    for name in a.data_vars:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name
    rep = verify_store(killed, sample=2)
    assert rep.ok and rep.final and rep.replayed >= 3, rep.text()
    # a tampered estimate is found
    import zarr
    arr = zarr.open_array(str(killed / "event_probability"), mode="r+")
    arr[...] = float(arr[...]) * 1.5 + 1e-3  # (P may be 0 here: the correction found none)
    assert not verify_store(killed, sample=0).ok
    page = build_report(ref, tmp_path / "report")
    assert page.ok and "rare_active" in page.figures
    html = page.html.read_text()
    assert "active learning" in html and "classification" in html
    # this small train has no u_cr below 10.5: the correction finds no failing sample, and
    # the page says there is no estimate, only a bound
    assert int(a.event_correction_failing) == 0 and "No estimate" in html
