"""The pure per-task computation: draws -> TrainBatch (any model) -> modes -> measures ->
stability.

A task returns a dict of numpy arrays named as in :mod:`pipeline.study.store.schema` (without the
sweep dims); it does no I/O, so workers need no shared filesystem. Tasks run with BLAS limited
to one thread (the engine's workers get OMP/OPENBLAS/MKL_NUM_THREADS=1; threadpoolctl, when
installed, enforces it in the task too), which also keeps results bitwise independent of the
worker layout.

Data flow: a block's trains become one :class:`~pipeline.dynamics.system.System`, whose
matrices are assembled once (the full parts, whose mass matrix the measures use; the solver's
parts, reduced by the model's constraint basis T when it has one, e.g. a train's rigid joints;
the band of a long train) and which is passed to the public front doors
:func:`~pipeline.dynamics.modal_analysis` and :func:`~pipeline.dynamics.critical_speed` (the
same functions users call, with the same automatic choice of method), the measures and the
guards. The ordered model's reference modes are solved once per task.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.codes import FloatArray, InstabilityKind, SolverFlag
from pipeline.dynamics import ModalResult, System, critical_speed, modal_analysis
from pipeline.dynamics.stability import TIE_GAP, eigenvalue_loci, onset_gaps
from pipeline.dynamics.tracking import Branches
from pipeline.localization import mode_measures
from pipeline.model.base import Parameters, TrainBatch
from pipeline.model.registry import model_of
from pipeline.study.definition.config import CriticalSpeedAnalysis, LociAnalysis
from pipeline.study.definition.disorder import disordered_batch, draw_factors
from pipeline.study.definition.resolve import StudyPoint
from pipeline.study.running import guards
from pipeline.study.store.schema import (
    MEASURE_KEYS,
    ORDERED_MEASURES,
    branch_labels,
    factor_name,
)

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
    measures: bool  # compute the pipeline.localization measures of the modes
    #: only these realizations of the block, as one batch (pipeline verify's sample)
    only: tuple[int, ...] | None = None
    #: (B, n_uniforms) standard-normal coordinates of the rows (a rare-event study's
    #: samples): the factors are F^-1(Phi(z)) instead of the realization streams' draws
    normal: FloatArray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class PointTask:
    """The ordered train of one grid point, and the loci of its first realizations."""

    point: StudyPoint
    seed: int
    fields: tuple[str, ...]
    n_loci: int
    measures: bool


@dataclass(frozen=True)
class _Reference:
    """The ordered train's modes and full mass matrix (batch of one), for the measures."""

    modal: ModalResult
    M: FloatArray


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
def _measures(modal: ModalResult, M: FloatArray, reference: _Reference,
              valid: np.ndarray | None = None) -> Arrays:
    """The stored measures of the modes (mass matrix ``M``), of the ``valid`` rows only."""
    if valid is not None and not np.all(valid):  # measures of the valid modes only
        if np.any(valid):
            sub = ModalResult(modal.omega[valid], modal.shapes[valid],
                              modal.end_displacements[valid])
            part = _measures(sub, M[valid], reference)
        else:  # only for the names, shapes and dtypes
            part = _measures(reference.modal, reference.M, reference)
        out: Arrays = {}
        for name, arr in part.items():
            full = np.zeros((valid.size,) + arr.shape[1:], dtype=arr.dtype)
            if np.any(valid):
                full[valid] = arr
            out[name] = full
        return out  # the invalid rows are set to NaN/0 by guards.invalidate
    raw = mode_measures(modal.end_displacements, modal.shapes, M, reference.modal.shapes)
    return {name: np.asarray(raw[key]) for name, key in MEASURE_KEYS.items()}


def _critical_speeds(system: System, spec: CriticalSpeedAnalysis) -> tuple[Arrays, np.ndarray]:
    """Per realization: u, kind code, mode, onset frequency, solves; and solver_flag bits."""
    res = critical_speed(system, spec.u_max).arrays()
    found = {
        "critical_speed": np.asarray(res["u"], dtype=float),
        "instability_kind": np.asarray(res["kind"]).astype(np.int8),
        "instability_mode": np.asarray(res["mode"], dtype=np.int16),
        "onset_frequency": np.asarray(res["frequency"], dtype=float),
        "n_solves": np.asarray(res["n_solves"], dtype=np.int32),
    }
    with np.errstate(all="ignore"):
        gap = onset_gaps(system.parts, found["critical_speed"], found["onset_frequency"],
                         found["instability_kind"] == InstabilityKind.FLUTTER)
    found["onset_mode_gap"] = gap
    found["mode_ambiguous"] = (gap < TIE_GAP).astype(np.int8)  # NaN compares False
    return found, guards.search_flags(res["flag"], system.size)


def _canonical_branches(br: Branches) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Branches ordered by (mode, -sign): columns (mode 1 +, mode 1 -, mode 2 +, ...)."""
    order = np.lexsort((-np.asarray(br.sign), np.asarray(br.mode)))
    return br.eigenvalues[:, order], np.asarray(br.mode)[order], np.asarray(br.sign)[order]


def _loci(train: System, spec: LociAnalysis) -> np.ndarray:
    """The public :func:`~pipeline.dynamics.eigenvalue_loci` of one train, its branches in
    the store's order."""
    grid = np.linspace(0.0, spec.u_max, spec.n_u)
    br = eigenvalue_loci(train, grid)
    lam, mode, sign = _canonical_branches(br)
    want_mode, want_sign = branch_labels(lam.shape[1] // 2)
    if not (np.array_equal(mode, want_mode) and np.array_equal(sign, want_sign)):
        raise ValueError("eigenvalue loci: branches do not pair up into modes")
    return np.asarray(lam)


def _scales_kmh(base: Parameters, u: np.ndarray) -> np.ndarray:
    return np.asarray(model_of(base).u_to_kmh(base, u), dtype=float)


# ------------------------------------------------------------------ tasks
def compute_block(task: BlockTask) -> Arrays:
    """All per-realization variables of realizations [start, stop) of one grid point.

    Parameters
    ----------
    task : BlockTask
        The block.

    Returns
    -------
    dict
        Block variables of :data:`pipeline.study.store.schema.VARIABLES` (and ``factor_*``),
        realization first, checked and invalidated by :mod:`pipeline.study.running.guards`.
    """
    with _single_thread_blas():
        return _compute_block(task)


def _compute_block(task: BlockTask) -> Arrays:
    point, study = task.point, task.point.study
    base = point.base
    reals: Sequence[int] = range(task.start, task.stop) if task.only is None else task.only
    B = len(reals)
    factors = draw_factors(study, base, task.seed, point.index, reals, task.fields,
                           normal=task.normal)
    system = System(disordered_batch(base, factors, B))  # assembled once, on first use
    out: Arrays = {factor_name(f): factors[f] for f in task.fields}
    flag = np.zeros(B, dtype=np.int8)  # guards: checked, invalid values NaN, then stored
    modal_bits: np.ndarray | None = None
    an = study.analyses
    if an.modal is not None:
        modal = modal_analysis(system, an.modal.n_modes)
        out["frequency"] = modal.omega
        out["mode_shape"] = modal.end_displacements
        modal_bits = guards.modal_flags(system, modal)
        flag |= modal_bits
        if task.measures:
            ordered = System(TrainBatch.from_parameters(base))
            reference = _Reference(modal_analysis(ordered, an.modal.n_modes), ordered.full.M)
            valid = (flag & SolverFlag.MODAL_INVALID) == 0
            out.update(_measures(modal, system.full.M, reference, valid=valid))
    if an.critical_speed is not None:
        if modal_bits is None:  # the conditioning check needs the modes
            with np.errstate(all="ignore"):
                modal_bits = guards.modal_flags(system, modal_analysis(system,
                                                                       method="dense"))
        cs, cs_flag = _critical_speeds(system, an.critical_speed)
        cs["critical_speed_kmh"] = _scales_kmh(base, cs["critical_speed"])
        out.update(cs)
        flag |= cs_flag | guards.conditioning_flags(modal_bits)
        flag |= guards.onset_flags(system, cs, an.critical_speed.u_max,
                                   skip=(flag & SolverFlag.STABILITY_INVALID) != 0)
    return guards.guard(out, flag)


def compute_point(task: PointTask) -> Arrays:
    """The ordered train's reference values and the loci of the first realizations.

    Parameters
    ----------
    task : PointTask
        The grid point.

    Returns
    -------
    dict
        Point variables of :data:`pipeline.study.store.schema.VARIABLES`.
    """
    with _single_thread_blas():
        return _compute_point(task)


def _compute_point(task: PointTask) -> Arrays:
    point, study = task.point, task.point.study
    base = point.base
    an = study.analyses
    out: Arrays = {}
    ordered = System(TrainBatch.from_parameters(base))
    if an.modal is not None:
        modal = modal_analysis(ordered, an.modal.n_modes)
        out["ordered_frequency"] = modal.omega[0]
        out["ordered_mode_shape"] = modal.end_displacements[0]
        if task.measures:
            m = _measures(modal, ordered.full.M, _Reference(modal, ordered.full.M))
            for name in ORDERED_MEASURES:
                out[f"ordered_{name}"] = m[name][0]
    if an.critical_speed is not None:
        cs, _ = _critical_speeds(ordered, an.critical_speed)
        out["ordered_critical_speed"] = cs["critical_speed"][0]
        out["ordered_critical_speed_kmh"] = _scales_kmh(base, cs["critical_speed"])[0]
        out["ordered_instability_kind"] = cs["instability_kind"][0]
        out["ordered_instability_mode"] = cs["instability_mode"][0]
        out["ordered_onset_frequency"] = cs["onset_frequency"][0]
    if an.loci is not None:
        lam = _loci(ordered, an.loci)
        out["ordered_loci_eigenvalue_real"] = lam.real
        out["ordered_loci_eigenvalue_imag"] = lam.imag
        if task.n_loci:
            reals = range(task.n_loci)
            factors = draw_factors(study, base, task.seed, point.index, reals, task.fields)
            batch = disordered_batch(base, factors, task.n_loci)
            members = System(batch)
            loci = np.stack([_loci(members.member(i), an.loci)
                             for i in range(task.n_loci)])
            out["loci_eigenvalue_real"] = loci.real
            out["loci_eigenvalue_imag"] = loci.imag
    return out


TIMING_KEYS = ("_started_unix", "_finished_unix", "_cpu_seconds")


def run_task(task: BlockTask | PointTask) -> Arrays:
    """Entry point the engine submits to workers; adds the task's timing (``TIMING_KEYS``).

    Parameters
    ----------
    task : BlockTask or PointTask
        The task.

    Returns
    -------
    dict
        :func:`compute_block` or :func:`compute_point`, with the task's wall-clock start and
        end (unix seconds) and CPU seconds.
    """
    started, cpu = time.time(), time.process_time()
    out = compute_block(task) if isinstance(task, BlockTask) else compute_point(task)
    out["_started_unix"] = np.array(started)
    out["_finished_unix"] = np.array(time.time())
    out["_cpu_seconds"] = np.array(time.process_time() - cpu)
    return out


__all__ = ["TIMING_KEYS", "Arrays", "BlockTask", "PointTask", "compute_block", "compute_point",
           "run_task"]
