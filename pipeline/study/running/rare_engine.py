"""Running a rare-event study ([rare_event]): subset simulation through the study kernel.

The sampler (:class:`pipeline.stats.subset.SubsetSampler`) works in the standard-normal image
of the study's distributed disorder, z in R^d with d the disordered elements; a sample's
disorder factors are 1 + F^-1(Phi(z)) (:func:`pipeline.study.definition.disorder.normal_uniforms`),
its
response y is the critical speed (stable up to u_max, or invalid: +inf) and the event is
y < ``below``. Each round's candidates go out in blocks of ``block_size`` rows as ordinary
:class:`~pipeline.study.running.kernel.BlockTask` s (with ``normal`` set) to the same Dask workers
(or in process with ``workers=0``) as a plain study, and come back in any order: a row's
critical speed does not depend on its block, and the sampler's random numbers come from
(seed, level, chain, step) alone, so the store depends only on the study file.

Each completed level is written (:mod:`pipeline.study.store.rare_store`) before the next starts; a
rerun replays the stored levels through the sampler (which checks them against their random
streams) and continues with the first missing level, so a run killed at any point resumes to
the identical store. The final values (estimate, interval, CoV, the disorder pattern given
the event, the mode that flutters first) are written when the sampler stops.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from tqdm import tqdm

from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import SubsetOptions, SubsetResult, level_gamma
from pipeline.study.definition.config import DistributedDisorder
from pipeline.study.definition.disorder import normal_uniforms
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import StoreError
from pipeline.study.running.engine import _make_parents, default_store, plural
from pipeline.study.running.faults import checkpoint
from pipeline.study.running.kernel import BlockTask, PointTask, run_task
from pipeline.study.running.scheduler import check_workers, dask_client, results_dask, results_local
from pipeline.study.sampling.rare_importance import importance_values, run_importance
from pipeline.study.store.lock import resolve_store, store_lock
from pipeline.study.store.prepare import check_writable
from pipeline.study.store.rare_store import (
    check_same_study,
    final_done,
    levels_done,
    rare_info,
    read_levels,
    write_final,
    write_level,
    write_template,
)
from pipeline.study.store.reader import is_store
from pipeline.study.store.replace import create_store, recover, replace_store

N_AUX = 2  # per sample: instability mode, solver flag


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
        who = plural(self.workers, "worker") if self.workers else "in process"
        state = "converged" if self.converged else "NOT converged (max_levels): a bound"
        return (f"{self.name}: P = {self.probability:.4g} [{self.ci[0]:.3g}, {self.ci[1]:.3g}]"
                f", CoV {self.cov:.3f}, {plural(self.levels_done, 'level')} ({state}), "
                f"{self.evaluations} model evaluations, in {self.store}; this run: "
                f"{plural(self.levels_computed, 'level')} in {self.seconds:.1f} s ({who})")


def event_threshold(rs: ResolvedStudy) -> float:
    """b* in dimensionless u: ``below``, or ``below_kmh`` converted with the ordered train.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.

    Returns
    -------
    float
        The event threshold b* (the event is u_cr < b*).

    Raises
    ------
    StoreError
        If ``below_kmh`` converts to a u not below ``analyses.critical_speed.u_max``.
    """
    re = rs.study.rare_event
    assert re is not None
    if re.below is not None:
        return float(re.below)
    base = rs.points[0].base
    per_u = float(np.asarray(rs.model.u_to_kmh(base, 1.0)))
    u = float(re.below_kmh) / per_u  # type: ignore[arg-type]
    u_max = rs.study.analyses.critical_speed.u_max  # type: ignore[union-attr]
    if u >= u_max:
        raise StoreError(f"rare_event.below_kmh: {re.below_kmh:g} km/h is u = {u:.4g}, not "
                         f"below analyses.critical_speed.u_max = {u_max:g}")
    return u


def subset_options(rs: ResolvedStudy) -> SubsetOptions:
    """The sampler's options from the study (d = the distributed disorder's elements).

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.

    Returns
    -------
    SubsetOptions
        Dimension, threshold (:func:`event_threshold`), the ``[rare_event]`` settings, the
        study's seed and :data:`N_AUX` auxiliary outputs per sample.
    """
    from pipeline.study.definition.disorder import n_uniforms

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
        if isinstance(e, DistributedDisorder):
            n = _n_elements(rs, e)
            out[:, col:col + n] = 1.0 + e.distribution.ppf(u[:, col:col + n])
            col += n
    return out


def _n_elements(rs: ResolvedStudy, e: DistributedDisorder) -> int:
    from pipeline.study.definition.disorder import n_elements

    return n_elements(e, rs.n_cars, rs.model)


class _Evaluator:
    """Evaluates rounds of candidates in blocks, on Dask workers or in process."""

    def __init__(self, rs: ResolvedStudy, client: Any, limit: int) -> None:
        self.rs, self.client, self.limit = rs, client, limit
        self.counter = 0  # unique task keys within the run

    def tasks(self, z: np.ndarray) -> list[BlockTask | PointTask]:
        rs, bs = self.rs, self.rs.block_size
        out: list[BlockTask | PointTask] = []
        for i in range(0, z.shape[0], bs):
            rows = z[i:i + bs]
            out.append(BlockTask(rs.points[0], rs.seed, self.counter, 0, rows.shape[0],
                                 rs.factor_fields, False, normal=rows))
            self.counter += 1
        return out

    def __call__(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y, aux) of the rows of ``z``: critical speed (+inf: none), mode and flag."""
        m = z.shape[0]
        if m == 0:
            return np.empty(0), np.empty((0, N_AUX))
        tasks = self.tasks(z)
        y, aux = np.empty(m), np.empty((m, N_AUX))
        results = (results_local(tasks, lambda t: False) if self.client is None else
                   results_dask(self.rs, tasks, self.client, self.limit, lambda t: False,
                                prefix=f"rare{self.counter}"))
        by_block = {t.block: i * self.rs.block_size for i, t in enumerate(tasks)
                    if isinstance(t, BlockTask)}
        for task, arrays in results:
            assert isinstance(task, BlockTask)
            s = by_block[task.block]
            u = np.asarray(arrays["critical_speed"], dtype=float)
            y[s:s + u.size] = np.where(np.isnan(u), np.inf, u)
            aux[s:s + u.size, 0] = arrays["instability_mode"]
            aux[s:s + u.size, 1] = arrays["solver_flag"]
        return y, aux


def _level_stats(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """p_k, gamma_k and delta_k of a just-completed level (with its own threshold)."""
    y, thr = np.asarray(arrays["y"]), float(arrays["threshold"])
    ind = y < thr
    p = np.count_nonzero(ind) / n
    g = level_gamma(ind, np.asarray(arrays["chain"]))
    d = math.sqrt((1 - p) / (n * p) * max(1 + g, 0.0)) if p > 0 else math.inf
    return {"level_probability": np.asarray(p), "level_gamma": np.asarray(g),
            "level_cov": np.asarray(d)}


def final_values(rs: ResolvedStudy, r: SubsetResult, level0_z: np.ndarray,
                 ordered_u: float) -> dict[str, np.ndarray]:
    """The final variables of the store from the sampler's result.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    r : SubsetResult
        The sampler's result.
    level0_z : ndarray, shape (N, d)
        The level-0 samples (for the unconditional disorder mean ``disorder_mean``).
    ordered_u : float
        The ordered train's critical speed.

    Returns
    -------
    dict of str to ndarray
        Store variable name -> value: the per-level probabilities, CoVs and gammas, the event
        estimate, interval, CoVs and bound, convergence flags, the disorder given the event,
        the fraction of failing samples per instability mode, the ordered critical speed
        and the evaluation counts.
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
        "event_mode_fraction": frac, "ordered_critical_speed": np.asarray(ordered_u),
        "model_evaluations": np.asarray(r.evaluations),
    }


def _write_final_levels(path: Path, values: dict[str, np.ndarray], n_levels: int) -> None:
    import zarr

    for name in ("level_probability", "level_cov", "level_gamma"):
        a = zarr.open_array(str(path / name), mode="r+")
        a[:n_levels] = np.asarray(values.pop(name), dtype=float)
    write_final(path, values)


def _ordered_u(rs: ResolvedStudy) -> float:
    out = run_task(PointTask(rs.points[0], rs.seed, rs.factor_fields, 0, False))
    return float(out["ordered_critical_speed"])


def _prepare(rs: ResolvedStudy, path: Path, threshold: float, overwrite: bool) -> None:
    def write(directory: Path) -> None:
        write_template(directory, rs, threshold)

    empty_dir = path.is_dir() and not any(path.iterdir())
    if path.exists() and not empty_dir:
        if not is_store(path):
            raise StoreError(f"{path}: exists and is not a pipeline store; refusing to "
                             "overwrite it")
        if overwrite:
            replace_store(path, write)
            return
        check_same_study(path, rs)
        return
    create_store(path, write)


def run_rare(rs: ResolvedStudy, store: str | Path | None = None, *,
             workers: int | None = None, scheduler: str | None = None,
             overwrite: bool = False, progress: bool = True,
             stream: IO[str] | None = None) -> RareSummary:
    """Run (or resume) a rare-event study into its store.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    store, workers, scheduler, overwrite, progress, stream
        As for :func:`pipeline.study.running.engine.run_study`.

    Returns
    -------
    RareSummary
    """
    t0 = time.perf_counter()
    if rs.study.rare_event is None:
        raise ValueError("run_rare: the study has no [rare_event]")
    path = resolve_store(store if store is not None else default_store(rs))
    given = Path(store) if store is not None else default_store(rs)
    if not scheduler:
        check_workers(workers)
    check_writable(path)
    options = subset_options(rs)
    _make_parents(path)
    with store_lock(path):
        recover(path)
        _prepare(rs, path, options.threshold, overwrite)
        n_done = levels_done(path)
        sampler = SubsetSampler.from_arrays(options, read_levels(path, n_done))
        computed, n_workers, stage = 0, 0, None
        bar = tqdm(total=None, initial=sampler.evaluations, unit="evaluation",
                   desc=f"{rs.name} level {sampler.levels_completed}",
                   disable=not progress, file=stream or sys.stderr, dynamic_ncols=True)
        re = rs.study.rare_event
        stage_due = bool(re.importance_samples) and not final_done(path)
        try:
            if not sampler.done or stage_due:
                with _evaluation(rs, workers, scheduler) as (evaluate, n_workers):
                    if not sampler.done:
                        computed = _levels(sampler, evaluate, path, bar)
                    if stage_due and sampler.result().converged:
                        bar.set_description(f"{rs.name} importance stage")
                        stage = run_importance(rs, options,
                                               read_levels(path, sampler.levels_completed),
                                               evaluate)
                        bar.update(re.importance_samples)
                        checkpoint("rare:importance")
        finally:
            bar.close()
        r = sampler.result()
        if not final_done(path):
            z0 = np.asarray(read_levels(path, 1)["z"][0])
            values = final_values(rs, r, z0, _ordered_u(rs))
            if stage is not None:
                values.update(importance_values(stage, r))
            _write_final_levels(path, values, sampler.levels_completed)
        summary = rare_info(path)
    return RareSummary(name=rs.name, store=given, levels_done=sampler.levels_completed,
                       levels_computed=computed, evaluations=summary["model_evaluations"],
                       probability=summary["event_probability"],
                       ci=tuple(summary["event_probability_ci"]),
                       cov=summary["event_cov_interval"], converged=r.converged,
                       seconds=time.perf_counter() - t0, workers=n_workers)


@contextmanager
def _evaluation(rs: ResolvedStudy, workers: int | None, scheduler: str | None
                ) -> Iterator[tuple[_Evaluator, int]]:
    """The evaluator: in process (``workers == 0``, no scheduler) or on a Dask client."""
    if workers == 0 and not scheduler:
        yield _Evaluator(rs, None, 1), 0
        return
    with dask_client(workers, scheduler) as (client, n_workers):
        yield _Evaluator(rs, client, 2 * n_workers), n_workers


def _levels(sampler: SubsetSampler, evaluate: _Evaluator, path: Path, bar: Any) -> int:
    """Run the sampler to the end, writing each completed level; returns levels computed."""
    n = sampler.options.samples_per_level
    computed = 0
    while (z := sampler.ask()) is not None:
        y, aux = evaluate(z)
        finished = sampler.tell(y, aux)
        bar.update(z.shape[0])
        checkpoint("rare:round")
        if finished:
            k = sampler.levels_completed - 1
            arrays = sampler.level_arrays(k)
            write_level(path, k, {**arrays, **_level_stats(arrays, n)})
            computed += 1
            checkpoint("rare:level")
            bar.set_description(f"{evaluate.rs.name} level {sampler.levels_completed}")
    return computed


__all__ = ["N_AUX", "RareSummary", "disorder_factors", "event_threshold", "final_values",
           "run_rare", "subset_options"]
