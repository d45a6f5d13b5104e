"""The pure per-task computation: draws -> TrainBatch -> modes -> measures -> stability.

A task returns a dict of numpy arrays named as in :mod:`pipeline.study.schema` (without the
sweep dims); it does no I/O, so workers need no shared filesystem. Tasks run with BLAS limited
to one thread (the engine's workers get OMP/OPENBLAS/MKL_NUM_THREADS=1; threadpoolctl, when
installed, enforces it in the task too), which also keeps results bitwise independent of the
worker layout.
"""

from __future__ import annotations

import contextlib
import inspect
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.codes import InstabilityKind, SolverFlag
from pipeline.dynamics import stability
from pipeline.dynamics.modal import ModalResult, modal_analysis
from pipeline.model.matrices import TrainBatch, assemble
from pipeline.model.parameters import TrainParameters
from pipeline.study import guards
from pipeline.study.config import CriticalSpeedAnalysis, LociAnalysis
from pipeline.study.disorder import disordered_batch, draw_factors
from pipeline.study.resolve import StudyPoint
from pipeline.study.schema import MEASURE_KEYS, factor_name

Arrays = dict[str, np.ndarray]


@dataclass(frozen=True)
class BlockTask:
    """Realizations [start, stop) of one grid point."""

    point: StudyPoint
    seed: int
    block: int
    start: int
    stop: int
    fields: tuple[str, ...]  # disorder factor fields stored
    measures: bool  # compute pipeline.localization measures


@dataclass(frozen=True)
class PointTask:
    """The ordered train of one grid point, and the loci of its first realizations."""

    point: StudyPoint
    seed: int
    fields: tuple[str, ...]
    n_loci: int
    measures: bool


def measures_function() -> Callable[..., dict[str, Any]] | None:
    """``mode_measures`` of pipeline.localization, or None while it does not exist."""
    for module in ("pipeline.localization", "pipeline.localization.measures"):
        try:
            mod = __import__(module, fromlist=["mode_measures"])
        except ImportError:
            continue
        fn = getattr(mod, "mode_measures", None)
        if callable(fn):
            return fn
    return None


@contextlib.contextmanager
def _single_thread_blas() -> Iterator[None]:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # workers get OMP/OPENBLAS/MKL_NUM_THREADS=1 from the engine
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


# ------------------------------------------------------------------ pieces
def _modal(batch: TrainBatch, n_modes: int) -> ModalResult:
    return modal_analysis(batch, n_modes)


def _measures(modal: ModalResult, batch: TrainBatch, reference: ModalResult,
              valid: np.ndarray | None = None) -> Arrays:
    if valid is not None and not np.all(valid):  # measures of the valid modes only
        if np.any(valid):
            sub = ModalResult(modal.omega[valid], modal.shapes[valid],
                              modal.end_displacements[valid])
            part = _measures(sub, TrainBatch(batch.base, {k: v[valid] for k, v in
                                                          batch.arrays.items()}), reference)
        else:  # only for the names, shapes and dtypes
            part = _measures(reference, TrainBatch.from_parameters(batch.base), reference)
        out: Arrays = {}
        for name, arr in part.items():
            full = np.zeros((valid.size,) + arr.shape[1:], dtype=arr.dtype)
            if np.any(valid):
                full[valid] = arr
            out[name] = full
        return out  # the invalid rows are set to NaN/0 by guards.invalidate
    fn = measures_function()
    if fn is None:
        return {}
    M = assemble(batch).M
    raw = fn(modal.end_displacements, modal.shapes, M, reference.shapes)
    return {name: np.asarray(raw[key]) for name, key in MEASURE_KEYS.items() if key in raw}


def _batch_search() -> Callable[..., Any] | None:
    fn = getattr(stability, "critical_speeds_batch", None)
    return fn if callable(fn) else None


def search_name() -> str:
    """Which critical-speed search the kernel uses (stored, and checked on resume)."""
    if _batch_search() is not None:
        return "pipeline.dynamics.stability.critical_speeds_batch"
    return "pipeline.dynamics.stability.critical_speed"


def _kind_codes(kind: Any) -> np.ndarray:
    arr = np.asarray(kind)
    if arr.dtype.kind in "iub":
        return arr.astype(np.int8)
    return np.array([InstabilityKind[str(k).upper()] for k in arr.ravel()], dtype=np.int8
                    ).reshape(arr.shape)


def _critical_speeds(batch: TrainBatch, spec: CriticalSpeedAnalysis) -> tuple[Arrays, np.ndarray]:
    """Per realization: u, kind code, mode, onset frequency, solves; and solver_flag bits."""
    B = batch.size
    fn = _batch_search()
    if fn is not None:
        kwargs: dict[str, Any] = {}
        params = inspect.signature(fn).parameters
        if "du" in params:
            kwargs["du"] = spec.du
        if "warm_start" in params:
            # a warm start carries one member's search into the next: results would then
            # depend on which realizations share a block (the block size), so it stays off
            kwargs["warm_start"] = False
        res = fn(batch, spec.u_max, **kwargs)
        found = {
            "critical_speed": np.asarray(res["u"], dtype=float),
            "instability_kind": _kind_codes(res["kind"]),
            "instability_mode": np.asarray(res["mode"], dtype=np.int16),
            "onset_frequency": np.asarray(res["frequency"], dtype=float),
            "n_solves": np.asarray(res["n_solves"], dtype=np.int32),
        }
        return found, guards.search_flags(res.get("flag"), B)
    u = np.full(B, np.nan)
    kind = np.zeros(B, dtype=np.int8)
    mode = np.zeros(B, dtype=np.int16)
    freq = np.full(B, np.nan)
    solves = np.zeros(B, dtype=np.int32)
    failed = np.zeros(B, dtype=bool)
    for i in range(B):
        try:
            cs = stability.critical_speed(batch.member(i), spec.u_max, du=spec.du)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            failed[i] = True
            continue
        u[i], kind[i], mode[i] = cs.u, InstabilityKind[cs.kind.upper()], cs.mode
        freq[i], solves[i] = cs.frequency, cs.n_solves
    out = {"critical_speed": u, "instability_kind": kind, "instability_mode": mode,
           "onset_frequency": freq, "n_solves": solves}
    failed_bits = SolverFlag.SEARCH_FAILED | SolverFlag.STABILITY_INVALID
    return out, np.where(failed, failed_bits, 0).astype(np.int8)


def _canonical_branches(br: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Branches ordered by (mode, -sign): columns (mode 1 +, mode 1 -, mode 2 +, ...)."""
    order = np.lexsort((-np.asarray(br.sign), np.asarray(br.mode)))
    return br.eigenvalues[:, order], np.asarray(br.mode)[order], np.asarray(br.sign)[order]


def branch_labels(n_dof: int) -> tuple[np.ndarray, np.ndarray]:
    """branch_mode and branch_sign of the canonical branch order for n_dof DOFs."""
    mode = np.repeat(np.arange(1, n_dof + 1), 2)
    sign = np.tile(np.array([1, -1]), n_dof)
    return mode.astype(np.int16), sign.astype(np.int8)


def _loci(params: TrainParameters, spec: LociAnalysis) -> np.ndarray:
    grid = np.linspace(0.0, spec.u_max, spec.n_u)
    br = stability.eigenvalue_loci(params, grid)
    lam, mode, sign = _canonical_branches(br)
    want_mode, want_sign = branch_labels(lam.shape[1] // 2)
    if not (np.array_equal(mode, want_mode) and np.array_equal(sign, want_sign)):
        raise ValueError("eigenvalue loci: branches do not pair up into modes")
    return np.asarray(lam)


def _scales_kmh(base: TrainParameters, u: np.ndarray) -> np.ndarray:
    return np.asarray(base.u_to_kmh(u), dtype=float)


# ------------------------------------------------------------------ tasks
def compute_block(task: BlockTask) -> Arrays:
    """All per-realization variables of realizations [start, stop) of one grid point."""
    with _single_thread_blas():
        return _compute_block(task)


def _compute_block(task: BlockTask) -> Arrays:
    point, study = task.point, task.point.study
    base = point.base
    reals = range(task.start, task.stop)
    B = len(reals)
    factors = draw_factors(study, base, task.seed, point.index, reals, task.fields)
    batch = disordered_batch(base, factors, B)
    out: Arrays = {factor_name(f): factors[f] for f in task.fields}
    flag = np.zeros(B, dtype=np.int8)  # guards: checked, invalid values NaN, then stored
    modal_bits = None
    an = study.analyses
    if an.modal is not None:
        modal = _modal(batch, an.modal.n_modes)
        out["frequency"] = modal.omega
        out["mode_shape"] = modal.end_displacements
        modal_bits = guards.modal_flags(batch, modal)
        flag |= modal_bits
        if task.measures:
            reference = _modal(TrainBatch.from_parameters(base), an.modal.n_modes)
            valid = (flag & SolverFlag.MODAL_INVALID) == 0
            out.update(_measures(modal, batch, reference, valid=valid))
    if an.critical_speed is not None:
        cs, cs_flag = _critical_speeds(batch, an.critical_speed)
        cs["critical_speed_kmh"] = _scales_kmh(base, cs["critical_speed"])
        out.update(cs)
        flag |= cs_flag | guards.conditioning_flags(batch, modal_bits)
        flag |= guards.onset_flags(batch, cs, an.critical_speed.u_max,
                                   skip=(flag & SolverFlag.STABILITY_INVALID) != 0)
    return guards.guard(out, flag)


def compute_point(task: PointTask) -> Arrays:
    """The ordered train's reference values and the loci of the first realizations."""
    with _single_thread_blas():
        return _compute_point(task)


def _compute_point(task: PointTask) -> Arrays:
    point, study = task.point, task.point.study
    base = point.base
    an = study.analyses
    out: Arrays = {}
    ordered = TrainBatch.from_parameters(base)
    if an.modal is not None:
        modal = _modal(ordered, an.modal.n_modes)
        out["ordered_frequency"] = modal.omega[0]
        out["ordered_mode_shape"] = modal.end_displacements[0]
        if task.measures:
            m = _measures(modal, ordered, modal)
            for key in ("participation_ratio", "localization_factor"):
                if key in m:
                    out[f"ordered_{key}"] = m[key][0]
    if an.critical_speed is not None:
        cs, _ = _critical_speeds(ordered, an.critical_speed)
        out["ordered_critical_speed"] = cs["critical_speed"][0]
        out["ordered_critical_speed_kmh"] = _scales_kmh(base, cs["critical_speed"])[0]
        out["ordered_instability_kind"] = cs["instability_kind"][0]
        out["ordered_instability_mode"] = cs["instability_mode"][0]
        out["ordered_onset_frequency"] = cs["onset_frequency"][0]
    if an.loci is not None:
        lam = _loci(base, an.loci)
        out["ordered_loci_eigenvalue_real"] = lam.real
        out["ordered_loci_eigenvalue_imag"] = lam.imag
        if task.n_loci:
            reals = range(task.n_loci)
            factors = draw_factors(study, base, task.seed, point.index, reals, task.fields)
            batch = disordered_batch(base, factors, task.n_loci)
            loci = np.stack([_loci(batch.member(i), an.loci) for i in range(task.n_loci)])
            out["loci_eigenvalue_real"] = loci.real
            out["loci_eigenvalue_imag"] = loci.imag
    return out


TIMING_KEYS = ("_started_unix", "_finished_unix", "_cpu_seconds")


def run_task(task: BlockTask | PointTask) -> Arrays:
    """Entry point the engine submits to workers; adds the task's timing (``TIMING_KEYS``)."""
    started, cpu = time.time(), time.process_time()
    out = compute_block(task) if isinstance(task, BlockTask) else compute_point(task)
    out["_started_unix"] = np.array(started)
    out["_finished_unix"] = np.array(time.time())
    out["_cpu_seconds"] = np.array(time.process_time() - cpu)
    return out

