"""Subset simulation of a rare event (``[rare_event]``), with its importance-sampling stage.

The sampler (:class:`pipeline.stats.subset.SubsetSampler`) works in the standard-normal image
of the study's distributed disorder, z in R^d with d the disordered elements; a sample's
disorder factors are 1 + F^-1(Phi(z)) (:func:`pipeline.study.definition.disorder.draw_factors`
with ``normal=z``), its response y is the critical speed (stable up to u_max, or invalid:
+inf) and the event is y < ``below``. Each round's candidates go out in blocks of
``block_size`` rows as ordinary :class:`~pipeline.study.running.kernel.BlockTask` s (with
``normal`` set) to the engine's workers, and come back in any order: a row's critical speed does
not depend on its block, and the sampler's random numbers come from (seed, level, chain, step)
alone (:mod:`pipeline.streams`), so the store depends only on the study file. The ordered
train's critical speed is the study's reference task, as in every store.

After the levels converge, ``importance_samples`` > 0 adds a stage: a surrogate of u_cr is
fitted to every level's samples and that many samples are drawn and evaluated
(:mod:`pipeline.stats.importance`); their estimate replaces the subset one when usable (at least
10 samples in the event). The stage is written with the final values, so a run killed during it
redoes it whole on resume, with the same samples (they depend only on the levels and the seed).

What persists to resume: each completed level (``level_writes`` in the ledger, after its
samples and values); a rerun replays the stored levels through the sampler (which checks them
against their random streams) and continues with the first missing level, so a run killed at
any point resumes to the identical store. The final values (estimate, interval, CoV, the
disorder pattern given the event, the mode that flutters first) are written when the sampler
stops (``final_writes``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from pipeline.stats.importance import (
    ImportanceError,
    ImportancePlan,
    ImportanceResult,
    fit_surrogate,
    importance_estimate,
    importance_plan,
)
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import (
    SubsetOptions,
    SubsetResult,
    level_gamma,
    lognormal_interval,
    plain_mc_evaluations,
)
from pipeline.study.definition.disorder import n_elements, n_uniforms, normal_uniforms
from pipeline.study.definition.rare import event_threshold
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.faults import checkpoint
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask
from pipeline.study.sampling.base import BarStart, Sampler, Task
from pipeline.study.sampling.plain import plural
from pipeline.study.store.writer import StoreWriter

N_AUX = 2  # per sample: instability mode, solver flag

#: The level arrays the sampler's checkpoint needs, store name -> its key in ARRAY_KEYS.
LEVEL_KEYS: dict[str, str] = {
    "sample_z": "z", "sample_chain": "chain", "sample_step": "step",
    "sample_parent": "parent", "level_threshold": "threshold", "level_n_below": "n_below",
    "level_acceptance": "acceptance", "level_scale": "scale",
    "level_evaluations": "evaluations",
}

Reader = Callable[[str], np.ndarray]


@dataclass(frozen=True)
class RareSummary:
    """What a rare-event run did and what its store holds."""

    name: str
    store: Path
    levels_done: int
    levels_computed: int
    evaluations: int
    probability: float
    ci: tuple[float, float]
    cov: float
    converged: bool
    seconds: float
    workers: int

    @property
    def complete(self) -> bool:
        return True

    def line(self) -> str:
        """The one-line report ``pipeline run`` prints at the end."""
        who = plural(self.workers, "worker") if self.workers else "in process"
        state = "converged" if self.converged else "NOT converged (max_levels): a bound"
        return (f"{self.name}: P = {self.probability:.4g} [{self.ci[0]:.3g}, {self.ci[1]:.3g}]"
                f", CoV {self.cov:.3f}, {plural(self.levels_done, 'level')} ({state}), "
                f"{self.evaluations} model evaluations, in {self.store}; this run: "
                f"{plural(self.levels_computed, 'level')} in {self.seconds:.1f} s ({who})")


def subset_options(rs: ResolvedStudy) -> SubsetOptions:
    """The sampler's options from the study (d = the distributed disorder's elements).

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.

    Returns
    -------
    SubsetOptions
        Dimension, threshold (:func:`~pipeline.study.definition.rare.event_threshold`), the
        ``[rare_event]`` settings, the study's seed and :data:`N_AUX` auxiliary outputs per
        sample.
    """
    re = rs.study.rare_event
    assert re is not None
    return SubsetOptions(dim=n_uniforms(rs.study), threshold=event_threshold(rs),
                         samples_per_level=re.samples_per_level, p0=re.p0,
                         max_levels=re.max_levels, seed=rs.seed, proposal=re.proposal,
                         confidence=re.confidence, n_aux=N_AUX)


def disorder_factors(rs: ResolvedStudy, z: np.ndarray) -> np.ndarray:
    """(B, d) factors 1 + F^-1(Phi(z)) of the standard-normal variables, entry by entry.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    z : ndarray, shape (B, d)
        Standard-normal samples, columns in the order of the distributed disorder's elements.

    Returns
    -------
    ndarray, shape (B, d)
        The multiplicative factors, each column through its entry's distribution.
    """
    u = normal_uniforms(z)
    out = np.empty_like(u)
    col = 0
    for e in rs.study.disorder:
        if e.kind == "distributed":
            n = n_elements(e, rs.n_cars, rs.model)
            out[:, col:col + n] = 1.0 + e.distribution.ppf(u[:, col:col + n])
            col += n
    return out


def read_levels(read: Reader, n_levels: int) -> dict[str, np.ndarray]:
    """The first ``n_levels`` stored levels as :meth:`SubsetSampler.from_arrays` wants them.

    ``y`` is the critical speed with NaN (stable up to u_max, or invalid) as +inf; ``aux``
    the instability mode and solver flag.

    Parameters
    ----------
    read : callable
        Store variable name -> its values (a level variable: the level axis first).
    n_levels : int
        How many leading levels to read.

    Returns
    -------
    dict of str to ndarray
        The values of :data:`LEVEL_KEYS` (``z``, ``chain``, ...) plus ``y`` and ``aux``, each
        with a leading level axis of length ``n_levels``.
    """
    out = {key: np.asarray(read(name)[:n_levels]) for name, key in LEVEL_KEYS.items()}
    u = np.asarray(read("sample_critical_speed")[:n_levels], dtype=float)
    out["y"] = np.where(np.isnan(u), np.inf, u)
    mode = np.asarray(read("sample_instability_mode")[:n_levels], dtype=float)
    flag = np.asarray(read("sample_solver_flag")[:n_levels], dtype=float)
    out["aux"] = np.stack([mode, flag], axis=-1)
    return out


def level_values(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The store variables of one completed level (``SubsetSampler.level_arrays``), with its
    p_k, gamma_k and delta_k (against its own threshold).

    Parameters
    ----------
    arrays : dict
        The sampler's arrays of the level.
    n : int
        Samples per level.

    Returns
    -------
    dict
        Store name -> value of the level (no level axis).
    """
    y, thr = np.asarray(arrays["y"], dtype=float), float(arrays["threshold"])
    ind = y < thr
    p = np.count_nonzero(ind) / n
    g = level_gamma(ind, np.asarray(arrays["chain"]))
    d = math.sqrt((1 - p) / (n * p) * max(1 + g, 0.0)) if p > 0 else math.inf
    values: dict[str, np.ndarray] = {
        "sample_critical_speed": np.where(np.isinf(y), np.nan, y),
        "sample_instability_mode": np.asarray(arrays["aux"][:, 0]).astype(np.int16),
        "sample_solver_flag": np.asarray(arrays["aux"][:, 1]).astype(np.int8),
        "level_probability": np.asarray(p), "level_gamma": np.asarray(g),
        "level_cov": np.asarray(d),
    }
    for name, key in LEVEL_KEYS.items():
        values[name] = np.asarray(arrays[key])
    return values


def final_values(rs: ResolvedStudy, r: SubsetResult, level0_z: np.ndarray
                 ) -> dict[str, np.ndarray]:
    """The final variables of the store from the sampler's result (the levels' statistics
    too, rewritten with the result's).

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    r : SubsetResult
        The sampler's result.
    level0_z : ndarray, shape (N, d)
        The level-0 samples (for the unconditional disorder mean ``disorder_mean``).

    Returns
    -------
    dict of str to ndarray
        Store variable name -> value: the per-level probabilities, CoVs and gammas, the event
        estimate, interval, CoVs and bound, convergence flags, the disorder given the event,
        the fraction of failing samples per instability mode and the evaluation counts.
    """
    re = rs.study.rare_event
    assert re is not None
    fac = disorder_factors(rs, r.final_z)
    mean, std, se = r.conditional(fac)
    modes = r.final_aux[r.failing, 0].astype(np.int64)
    frac = np.zeros(rs.n_dof)
    if modes.size:
        counts = np.bincount(np.clip(modes, 0, rs.n_dof), minlength=rs.n_dof + 1)[1:]
        frac = counts / modes.size
    p, c = r.probability, r.cov_interval
    mc = (1 - p) / (p * c * c) if p > 0 and c > 0 else math.nan
    met = re.target_cov is not None and r.cov_interval <= re.target_cov
    return {
        "level_probability": r.conditional_probabilities, "level_cov": r.level_cov,
        "level_gamma": r.gamma,
        "event_probability": np.asarray(p), "event_probability_ci": np.asarray(r.ci),
        "event_cov": np.asarray(r.cov), "event_cov_lineage": np.asarray(r.cov_lineage),
        "event_cov_interval": np.asarray(r.cov_interval), "event_bound": np.asarray(r.bound),
        "event_converged": np.asarray(int(r.converged)),
        "event_cov_target_met": np.asarray(int(met)),
        "plain_mc_evaluations": np.asarray(mc),
        "event_disorder_mean": mean, "event_disorder_std": std, "event_disorder_se": se,
        "disorder_mean": disorder_factors(rs, level0_z).mean(axis=0),
        "event_mode_fraction": frac, "model_evaluations": np.asarray(r.evaluations),
    }


# ------------------------------------------------------------------ the importance stage
@dataclass(frozen=True)
class ImportanceStage:
    """The stage's samples, their responses and the estimate (None: F~ could not be
    sampled, the subset estimate stands)."""

    plan: ImportancePlan | None
    y: np.ndarray
    aux: np.ndarray
    result: ImportanceResult | None

    @property
    def used(self) -> bool:
        """The stage's estimate replaces the subset one."""
        return self.result is not None and self.result.usable


def importance_stage(rs: ResolvedStudy, options: SubsetOptions,
                     levels: dict[str, np.ndarray]) -> ImportancePlan | None:
    """The stage's samples: the surrogate fitted to the levels' samples, then drawn (None:
    the surrogate's event cannot be sampled).

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]`` and ``importance_samples`` > 0.
    options : SubsetOptions
        The sampler's options (dimension, threshold, seed, spawn prefix).
    levels : dict of str to ndarray
        :func:`read_levels` of the completed levels.

    Returns
    -------
    ImportancePlan or None
    """
    re, cs = rs.study.rare_event, rs.study.analyses.critical_speed
    assert re is not None and cs is not None
    b, d = options.threshold, options.dim
    z = np.asarray(levels["z"]).reshape(-1, d)
    y = np.asarray(levels["y"], dtype=float).reshape(-1) - b
    try:
        return importance_plan(fit_surrogate(z, y, cap=cs.u_max - b), re.importance_samples,
                               d, options.seed, options.spawn_prefix)
    except ImportanceError:
        return None


def stage_result(rs: ResolvedStudy, options: SubsetOptions, plan: ImportancePlan | None,
                 u: np.ndarray, aux: np.ndarray) -> ImportanceStage:
    """The stage from its samples' critical speeds (+inf: none) and aux values.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    options : SubsetOptions
        The sampler's options.
    plan : ImportancePlan or None
        :func:`importance_stage`.
    u, aux : numpy.ndarray
        The samples' responses.

    Returns
    -------
    ImportanceStage
    """
    if plan is None:
        re = rs.study.rare_event
        assert re is not None
        n = re.importance_samples
        return ImportanceStage(None, np.full(n, np.inf), np.zeros((n, 2)), None)
    res = importance_estimate(plan, np.asarray(u, dtype=float) - options.threshold,
                              options.confidence, lognormal_interval)
    return ImportanceStage(plan, np.asarray(u, dtype=float), np.asarray(aux), res)


def importance_values(stage: ImportanceStage, r: SubsetResult) -> dict[str, np.ndarray]:
    """The stage's store variables, and the event variables it replaces when used.

    Parameters
    ----------
    stage : ImportanceStage
        The stage.
    r : SubsetResult
        The subset simulation's result.

    Returns
    -------
    dict of str to ndarray
        ``importance_*`` and ``subset_*`` variables and ``model_evaluations`` (the levels'
        and the stage's); when the stage is used also ``event_probability``,
        ``event_probability_ci``, ``event_cov``, ``event_cov_interval`` and
        ``plain_mc_evaluations`` with its estimate.
    """
    n = stage.y.size
    res, plan = stage.result, stage.plan
    nan = math.nan
    out: dict[str, np.ndarray] = {
        "importance_critical_speed": np.where(np.isinf(stage.y), np.nan, stage.y),
        "importance_instability_mode": stage.aux[:, 0].astype(np.int16),
        "importance_solver_flag": stage.aux[:, 1].astype(np.int8),
        "importance_z": plan.z if plan is not None else np.full((n, r.final_z.shape[1]), nan),
        "importance_inside": (plan.inside if plan is not None else np.zeros(n)).astype(np.int8),
        "importance_weight": res.weights if res is not None else np.full(n, nan),
        "importance_probability": np.asarray(res.probability if res else nan),
        "importance_probability_ci": np.asarray(res.ci if res else (nan, nan)),
        "importance_cov": np.asarray(res.cov if res else nan),
        "importance_surrogate_probability": np.asarray(res.surrogate_probability if res
                                                       else nan),
        "importance_hits": np.asarray(res.hits if res else 0),
        "importance_outside": np.asarray(res.outside if res else 0),
        "importance_used": np.asarray(int(stage.used)),
        "subset_probability": np.asarray(r.probability),
        "subset_probability_ci": np.asarray(r.ci),
        "subset_cov_interval": np.asarray(r.cov_interval),
        "model_evaluations": np.asarray(r.evaluations + n),
    }
    if stage.used and res is not None:
        p, c = res.probability, res.cov
        out.update({"event_probability": np.asarray(p), "event_probability_ci":
                    np.asarray(res.ci), "event_cov": np.asarray(c),
                    "event_cov_interval": np.asarray(c),
                    "plain_mc_evaluations": np.asarray(plain_mc_evaluations(p, c))})
    return out


def final_and_stage(rs: ResolvedStudy, sampler: SubsetSampler, levels: dict[str, np.ndarray],
                    stage: ImportanceStage | None) -> dict[str, np.ndarray]:
    """Every final variable: :func:`final_values`, then :func:`importance_values` over them.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    sampler : SubsetSampler
        The sampler, done.
    levels : dict
        :func:`read_levels` (at least level 0).
    stage : ImportanceStage or None
        The importance stage, if the study has one.

    Returns
    -------
    dict of str to ndarray
    """
    r = sampler.result()
    values = final_values(rs, r, np.asarray(levels["z"][0]))
    if stage is not None:
        values.update(importance_values(stage, r))
    return values


# ------------------------------------------------------------------ the algorithm
class SubsetSimulation(Sampler):
    """Subset simulation, level by level, then the importance stage (module docstring)."""

    name: ClassVar[str] = "subset"

    @staticmethod
    def runs(rs: ResolvedStudy) -> bool:
        """A study with ``[rare_event]`` and ``method = "subset"`` (the default)."""
        return rs.study.rare_event is not None and not rs.study.rare_event.active

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        super().__init__(rs, writer, measures)
        re = rs.study.rare_event
        assert re is not None
        self.re = re
        self.options = subset_options(rs)
        written = writer.done("level")
        n_done = 0
        while n_done < written.size and written[n_done]:
            n_done += 1
        self.sampler = SubsetSampler.from_arrays(self.options,
                                                 read_levels(self._read, n_done))
        self.final_written = bool(writer.done("final"))
        self.stage_due = bool(re.importance_samples) and not self.final_written
        self.queue: deque[Task] = deque()
        if not writer.done("point")[0]:
            self.queue.append(PointTask(rs.points[0], rs.seed, rs.factor_fields, 0, False))
        self.counter = 0  # block numbers of this run's tasks
        self.levels_computed = 0
        # the rows of the round (or the stage) in flight: its z, and y / aux as they arrive
        self.rows: dict[int, int] = {}
        self.y = self.aux = self.z = np.empty(0)
        self.waiting = 0
        self.in_stage = False
        self.plan: ImportancePlan | None = None
        self.stage: ImportanceStage | None = None

    def _read(self, name: str) -> np.ndarray:
        return self.writer.values(name)

    def bar_start(self) -> BarStart:
        return BarStart(None, self.sampler.evaluations, "evaluation",
                        f"{self.rs.name} level {self.sampler.levels_completed}")

    def _submit(self, z: np.ndarray) -> None:
        """Queue the rows of ``z`` in blocks of ``block_size`` (their results: y, aux)."""
        m = z.shape[0]
        self.z, self.y, self.aux = z, np.empty(m), np.empty((m, N_AUX))
        self.rows, self.waiting = {}, 0
        bs, rs = self.rs.block_size, self.rs
        for i in range(0, m, bs):
            rows = z[i:i + bs]
            self.queue.append(BlockTask(rs.points[0], rs.seed, self.counter, 0, rows.shape[0],
                                        rs.factor_fields, False, normal=rows))
            self.rows[self.counter] = i
            self.counter += 1
            self.waiting += 1

    def next_task(self) -> Task | None:
        if not self.queue and not self.waiting:
            self._advance()
        return self.queue.popleft() if self.queue else None

    def _advance(self) -> None:
        """Queue the next round (or the stage) once the last one is told."""
        s = self.sampler
        if not s.done:
            z = s.ask()
            if z is not None and z.shape[0]:
                self._submit(z)
            elif z is not None:  # a round whose chains all rejected: nothing to evaluate
                self._told(np.empty(0), np.empty((0, N_AUX)))
                self._advance()
            return
        if self.stage_due and not self.in_stage and s.result().converged:
            self.in_stage = True
            self.bar.set_description(f"{self.rs.name} importance stage")
            self.plan = importance_stage(self.rs, self.options,
                                         read_levels(self._read, s.levels_completed))
            if self.plan is None:  # nothing to evaluate: the subset estimate stands
                self.stage = stage_result(self.rs, self.options, None, np.empty(0),
                                          np.empty((0, N_AUX)))
                self.bar.update(self.re.importance_samples)
                checkpoint("rare:importance")
            else:
                self._submit(self.plan.z)

    def receive(self, task: Task, arrays: Arrays) -> None:
        if isinstance(task, PointTask):
            self.writer.write_point(task.point, arrays)
            return
        s0 = self.rows[task.block]
        u = np.asarray(arrays["critical_speed"], dtype=float)
        self.y[s0:s0 + u.size] = np.where(np.isnan(u), np.inf, u)
        self.aux[s0:s0 + u.size, 0] = arrays["instability_mode"]
        self.aux[s0:s0 + u.size, 1] = arrays["solver_flag"]
        self.waiting -= 1
        if self.waiting:
            return
        if self.in_stage:
            self.stage = stage_result(self.rs, self.options, self.plan, self.y, self.aux)
            self.bar.update(self.re.importance_samples)
            checkpoint("rare:importance")
        else:
            self._told(self.y, self.aux)

    def _told(self, y: np.ndarray, aux: np.ndarray) -> None:
        s = self.sampler
        finished = s.tell(y, aux)
        self.bar.update(y.shape[0])
        checkpoint("rare:round")
        if finished:
            k = s.levels_completed - 1
            self.writer.write("level", (k,), level_values(s.level_arrays(k),
                                                          self.options.samples_per_level))
            self.levels_computed += 1
            checkpoint("rare:level")
            self.bar.set_description(f"{self.rs.name} level {s.levels_completed}")

    def finish(self) -> None:
        if self.final_written:
            return
        levels = read_levels(self._read, self.sampler.levels_completed)
        values = final_and_stage(self.rs, self.sampler, levels, self.stage)
        for name, spec in self.writer.specs.items():  # no stage (not converged): fill values
            if spec.group == "final" and name not in values:
                values[name] = self.writer.blank(name)
        self.writer.write("final", (), values)

    def summary(self, seconds: float, workers: int) -> RareSummary:
        r = self.sampler.result()
        v = self.writer.values
        return RareSummary(
            name=self.rs.name, store=self.store, levels_done=self.sampler.levels_completed,
            levels_computed=self.levels_computed, evaluations=int(v("model_evaluations")),
            probability=float(v("event_probability")),
            ci=(float(v("event_probability_ci")[0]), float(v("event_probability_ci")[1])),
            cov=float(v("event_cov_interval")), converged=r.converged, seconds=seconds,
            workers=workers)


__all__ = ["LEVEL_KEYS", "N_AUX", "ImportanceStage", "RareSummary", "SubsetSimulation",
           "disorder_factors", "final_and_stage", "final_values", "importance_stage",
           "importance_values", "level_values", "read_levels", "stage_result",
           "subset_options"]
