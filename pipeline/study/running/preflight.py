"""Before a run: what a study will cost, and what in it would waste the run.

:func:`estimate` sizes a resolved study: its realizations (per grid point times grid points),
the bytes of its store (:func:`pipeline.study.store.layout.store_bytes`, from the schema and
the chunking) and its run time, from a per-realization cost model (:data:`COST_TABLE`).
:func:`advice` lists the warnings ``pipeline validate`` and ``pipeline run`` print: a
critical-speed range that ends below the ordered train's first onset (every realization would
read "stable"), and a study that needs more disk, memory or time than the machine has.
:func:`check_ceiling` refuses to run more realizations than ``[run] max_realizations`` without
``--yes``.

The cost model. A block of a grid point costs, per realization, ``modal(N, n_modes)`` (the
modes and their localization measures) plus ``critical(N)`` (the critical-speed search with its
checks); a grid point's reference task costs one more realization of each for the ordered
train, plus ``locus(N)`` per speed of the eigenvalue loci of the ordered train and of the first
``analyses.loci.realizations`` realizations. Each term is interpolated in log N - log t
between the train lengths of :data:`COST_TABLE` (N = 4 to 512), constant below the shortest
and continued past the longest with the growth exponent of the last measured interval (for a
long train's critical speed about N^2: the checks of its result solve the dense spectrum at
the onset); ``modal`` is linear in n_modes through its values at 1 and K = min(16, DOFs)
modes. The times are CPU seconds of one worker (one BLAS
thread); the wall time divides them by the workers (two workers ran 1.93 x as fast as one,
``docs/performance.md``). Models other than the two trains use the LTB table at their number
of DOFs (2N for a train).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.study.definition.config import DEFAULT_MAX_REALIZATIONS
from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint
from pipeline.study.errors import UsageError
from pipeline.study.store.replace import format_bytes, free_bytes

__all__ = ["COST_MEASURED", "COST_TABLE", "DEFAULT_MAX_REALIZATIONS", "IN_PROCESS_SECONDS",
           "Estimate", "advice", "check_ceiling", "estimate", "format_bytes", "format_seconds",
           "in_process", "store_fits", "store_path"]


#: Seconds of one worker per realization (``modal_1``, ``modal_k``: the modes and their
#: measures with 1 and K = min(16, DOFs) modes; ``critical``: the critical-speed search with
#: the kernel's checks of its result (the dense spectrum at the onset among them, most of the
#: cost of a long train); ``critical_modal``: with the K modes) and per speed of the loci of
#: one train (``locus``), by model and train length N. Measured by
#: ``benchmarks/bench_estimate.py`` (see :data:`COST_MEASURED`; the N = 4 rows' ``modal_1`` came
#: first in the process and carry its warm-up).
COST_TABLE: dict[str, dict[int, dict[str, float]]] = {
    "LTB": {
        4: {"modal_1": 0.001432, "modal_k": 0.0005395, "critical": 0.006069,
            "critical_modal": 0.006847, "locus": 0.0002553},
        8: {"modal_1": 0.0004274, "modal_k": 0.0006303, "critical": 0.009361,
            "critical_modal": 0.009678, "locus": 0.0004735},
        16: {"modal_1": 0.0007335, "modal_k": 0.0007745, "critical": 0.01477,
             "critical_modal": 0.01305, "locus": 0.002315},
        32: {"modal_1": 0.001991, "modal_k": 0.00219, "critical": 0.08233,
             "critical_modal": 0.07753, "locus": 0.007694},
        64: {"modal_1": 0.003957, "modal_k": 0.004071, "critical": 0.3257, "critical_modal": 0.324,
             "locus": 0.03615},
        128: {"modal_1": 0.0194, "modal_k": 0.02208, "critical": 0.8633, "critical_modal": 0.9166,
              "locus": 0.3305},
        256: {"modal_1": 0.01788, "modal_k": 0.03216, "critical": 3.688, "critical_modal": 3.176,
              "locus": 1.452},
        512: {"modal_1": 0.09522, "modal_k": 0.09138, "critical": 14.52, "critical_modal": 13.66},
    },
    "LEB": {
        4: {"modal_1": 0.0003804, "modal_k": 0.0002029, "critical": 0.001149,
            "critical_modal": 0.001255, "locus": 7.29e-05},
        8: {"modal_1": 0.0002245, "modal_k": 0.0002423, "critical": 0.001721,
            "critical_modal": 0.001676, "locus": 0.0001037},
        16: {"modal_1": 0.0002339, "modal_k": 0.0002749, "critical": 0.002871,
             "critical_modal": 0.006375, "locus": 0.0004932},
        32: {"modal_1": 0.000629, "modal_k": 0.001194, "critical": 0.008704,
             "critical_modal": 0.009017, "locus": 0.001169},
        64: {"modal_1": 0.001393, "modal_k": 0.001691, "critical": 0.04368,
             "critical_modal": 0.04221, "locus": 0.00557},
        128: {"modal_1": 0.003624, "modal_k": 0.004494, "critical": 0.2068,
              "critical_modal": 0.2053, "locus": 0.02154},
        256: {"modal_1": 0.008813, "modal_k": 0.01042, "critical": 1.196, "critical_modal": 1.149,
              "locus": 0.1292},
        512: {"modal_1": 0.02333, "modal_k": 0.03069, "critical": 3.005, "critical_modal": 3.73},
    },
}
#: When and how :data:`COST_TABLE` was measured.
COST_MEASURED = ("python benchmarks/bench_estimate.py --repeat 2, 2026-12-25 04:23 to 04:40, on "
                 "the shared 2-core machine under a load average of 9 to 13: CPU times (best "
                 "of 2), which such a load inflates too, so the table errs high")

#: Warn when the run would take longer than this on its workers (seconds).
LONG_RUN_SECONDS = 24 * 3600.0
#: The onset check's budget: the search time of the ordered trains it examines, shortest
#: first, by the cost model (two searches each: to u_max, then to ONSET_REACH x u_max).
ONSET_BUDGET_SECONDS = 0.15
#: ... and at most this many distinct ordered trains.
ONSET_MAX_TRAINS = 16
#: The onset check looks for the first onset up to this multiple of u_max (at most 1000).
ONSET_REACH = 4.0


# ------------------------------------------------------------------ formatting
def format_seconds(s: float) -> str:
    """``3.2 h``-style text: s, min, h, days or years, two significant digits.

    Parameters
    ----------
    s : float
        Seconds.

    Returns
    -------
    str
        The duration with its unit.
    """
    for unit, size in (("years", 365.25 * 86400), ("days", 86400.0), ("h", 3600.0),
                       ("min", 60.0)):
        if s >= size:
            return f"{s / size:.2g} {unit}"
    return f"{s:.2g} s"


# ------------------------------------------------------------------ the cost model
def _table_for(rs: ResolvedStudy, points: Sequence[StudyPoint]) -> tuple[dict[int, dict[
        str, float]], np.ndarray]:
    """The cost table of the study's model and each point's train length in its terms."""
    model = rs.model
    name = model.name
    dofs = np.array([model.n_dof(p.base) for p in points], dtype=float)
    cars = np.array([p.base.n_sites for p in points], dtype=float)
    if name == "LTB" and np.array_equal(dofs, 2 * cars):
        return COST_TABLE["LTB"], cars
    if name == "LEB" and np.array_equal(dofs, cars + 1):
        return COST_TABLE["LEB"], cars
    return COST_TABLE["LTB"], np.maximum(dofs / 2, 1.0)  # the LTB train of as many DOFs


def _interp(table: dict[int, dict[str, float]], key: str, n: np.ndarray) -> np.ndarray:
    """``key`` of the table at lengths ``n``: log-log interpolation, constant below the
    shortest length, continued with the last interval's exponent past the longest."""
    lengths = np.array(sorted(k for k in table if key in table[k]), dtype=float)
    values = np.array([max(table[int(k)][key], 1e-9) for k in lengths])
    x, y = np.log(lengths), np.log(values)
    logn = np.log(np.maximum(n, lengths[0]))
    out = np.interp(logn, x, y)
    if lengths.size > 1:
        slope = max((y[-1] - y[-2]) / (x[-1] - x[-2]), 0.0)
        out = np.where(logn > x[-1], y[-1] + slope * (logn - x[-1]), out)
    return np.asarray(np.exp(out))


def _modal_cost(table: dict[int, dict[str, float]], n: np.ndarray, k: np.ndarray
                ) -> np.ndarray:
    one, kk = _interp(table, "modal_1", n), _interp(table, "modal_k", n)
    big_k = np.minimum(16.0, 2 * n)  # the K of the table (the LTB's DOFs at most)
    slope = np.maximum(kk - one, 0.0) / np.maximum(big_k - 1, 1.0)
    return np.asarray(one + slope * (np.asarray(k, dtype=float) - 1))


@dataclass(frozen=True)
class Estimate:
    """What a study will cost: realizations, store bytes and run time (cost model)."""

    #: realizations per grid point (the cap under a stopping rule) x grid points
    realizations: int
    points: int
    store_bytes: int
    #: CPU seconds of one worker for the whole study (blocks and reference tasks)
    cpu_seconds: float
    #: of which the eigenvalue loci ([analyses.loci])
    loci_seconds: float
    workers: int
    #: bytes of the block variables of one realization (the store's, uncompressed)
    realization_bytes: int
    stopping: bool = False

    @property
    def wall_seconds(self) -> float:
        """The run time on :attr:`workers` workers (CPU time / workers)."""
        return self.cpu_seconds / max(self.workers, 1)

    def line(self) -> str:
        """One-line summary: size, store bytes, run time."""
        most = "at most " if self.stopping else ""
        s = "s" if self.realizations != 1 else ""
        return (f"{most}{self.realizations:,} realization{s} in all, store about "
                f"{format_bytes(self.store_bytes)}, run time about "
                f"{format_seconds(self.wall_seconds)} on {self.workers} "
                f"worker{'s' if self.workers != 1 else ''} (cost model: "
                f"{format_seconds(self.cpu_seconds)} of CPU)")


def estimate(rs: ResolvedStudy, workers: int | None = None) -> Estimate:
    """Size a resolved study: realizations, store bytes and run time.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    workers : int, optional
        Workers of the run (default: one per core, as ``pipeline run``; 0, in this process,
        counts as one).

    Returns
    -------
    Estimate
        The estimate; its :meth:`Estimate.line` is what ``pipeline validate`` prints.
    """
    from pipeline.study.running.scheduler import default_workers
    from pipeline.study.store.layout import LOCALIZATION_MEASURES, realization_bytes, store_bytes

    n_workers = default_workers() if workers is None else max(int(workers), 1)
    st = rs.study
    an = st.analyses
    points = rs.points
    table, n = _table_for(rs, points)
    per_real = np.zeros(len(points))
    reference = np.zeros(len(points))
    k = np.full(len(points), an.modal.n_modes if an.modal is not None else 0, dtype=float)
    if an.modal is not None:
        per_real += _modal_cost(table, n, k)
    if an.critical_speed is not None:
        if an.modal is not None:  # the search's own share, beside the modes
            extra = np.maximum(_interp(table, "critical_modal", n)
                               - _interp(table, "modal_k", n), 0.0)
            per_real += np.maximum(extra, 0.5 * _interp(table, "critical", n))
        else:
            per_real += _interp(table, "critical", n)
    reference += per_real  # the ordered train: one realization's worth
    loci = np.zeros(len(points))
    if an.loci is not None:
        loci = (1 + rs.n_loci) * an.loci.n_u * _interp(table, "locus", n)
    re = st.rare_event
    count = rs.realizations + (re.importance_samples if re is not None else 0)
    cpu = float(np.sum(count * per_real + reference + loci))
    return Estimate(
        realizations=count * len(points), points=len(points),
        store_bytes=store_bytes(rs, LOCALIZATION_MEASURES), cpu_seconds=cpu,
        loci_seconds=float(np.sum(loci)), workers=n_workers,
        realization_bytes=realization_bytes(rs, LOCALIZATION_MEASURES),
        stopping=st.stopping is not None or re is not None)


#: A study whose remaining work the cost model puts at most this many CPU seconds runs in this
#: process when neither ``workers`` nor a scheduler nor a batch-job cluster is given: a local
#: cluster takes a few seconds to start (its worker processes import the package), longer
#: than the whole run would take in one process.
IN_PROCESS_SECONDS = 3.0


def in_process(rs: ResolvedStudy, remaining: int) -> bool:
    """Whether a run of ``rs`` with ``remaining`` realizations left to compute is small
    enough to run in this process (:data:`IN_PROCESS_SECONDS` of CPU by the cost model of
    :func:`pipeline.study.running.preflight.estimate`), given no ``workers``.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    remaining : int
        Realizations (over all grid points) the run has left to compute.

    Returns
    -------
    bool
    """
    if remaining <= 0:
        return True
    est = estimate(rs, workers=1)
    share = min(remaining / max(est.realizations, 1), 1.0)
    return est.cpu_seconds * share <= IN_PROCESS_SECONDS


# ------------------------------------------------------------------ the ceiling
def check_ceiling(rs: ResolvedStudy, est: Estimate, yes: bool) -> None:
    """Refuse a study of more realizations than its ``[run] max_realizations``, unless
    ``yes``.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    est : Estimate
        Its estimate.
    yes : bool
        ``pipeline run --yes``: run it anyway.

    Raises
    ------
    UsageError
        One line: the size, the estimate and how to go on.
    """
    ceiling = rs.study.run.max_realizations
    if yes or est.realizations <= ceiling:
        return
    raise UsageError(
        f"run.max_realizations: {est.realizations:,} realizations "
        f"({rs.realizations:,} x {est.points:,} grid points) exceed the ceiling of "
        f"{ceiling:,}; store about {format_bytes(est.store_bytes)}, run time about "
        f"{format_seconds(est.wall_seconds)} on {est.workers} workers; nothing was written: "
        "run again with --yes, or raise [run] max_realizations in the study file")


# ------------------------------------------------------------------ warnings
def _free_bytes(store: Path) -> int | None:
    """Free bytes of the file system the store is (or will be) on, as the run's own space
    check counts them (:func:`pipeline.study.store.replace.free_bytes`); None if unknown."""
    try:
        return free_bytes(store)
    except OSError:
        return None


def _memory_bytes() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """BLAS on one thread, as in the workers (threadpoolctl, when installed)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _onset_warning(rs: ResolvedStudy) -> str | None:
    """The warning for a ``[analyses.critical_speed] u_max`` below the first onset of the
    ordered trains, the distinct ones checked shortest first within a time budget."""
    from pipeline.dynamics import critical_speed

    spec = rs.study.analyses.critical_speed
    if spec is None or not rs.model.has_flow or rs.study.rare_event is not None:
        return None
    u_max = spec.u_max
    distinct: dict[str, StudyPoint] = {}
    for p in rs.points:  # the ordered train is fixed by the point's [model]
        distinct.setdefault(repr(p.study.model), p)
    trains = sorted(distinct.values(), key=lambda p: (rs.model.n_dof(p.base), p.index))
    table, n = _table_for(rs, trains)
    cost = 2 * _interp(table, "critical", n)
    checked = 0
    stable: list[tuple[StudyPoint, Any]] = []
    spent = 0.0  # by the cost model, so that the trains checked do not depend on the load
    with _one_blas_thread():
        for p, c in zip(trains, cost, strict=True):
            if checked >= ONSET_MAX_TRAINS or spent + c > ONSET_BUDGET_SECONDS:
                break
            spent += float(c)
            checked += 1
            cs = critical_speed(p.base, u_max)
            if cs.kind != "none":  # loses stability within [0, u_max], or the search failed
                continue
            reach = min(1000.0, ONSET_REACH * u_max)
            stable.append((p, critical_speed(p.base, reach) if reach > u_max else cs))
    if not stable:
        return None
    key = "analyses.critical_speed.u_max"
    found = [(p, r) for p, r in stable if r.kind in ("flutter", "divergence")]
    if found:
        p, r = min(found, key=lambda pr: float(pr[1].u))
        onset = f"u = {float(r.u):.4g} ({r.kind}, mode {int(r.mode)}{_where(rs, p)})"
        hint = f"raise u_max above {float(r.u):.4g}"
    else:
        reach = min(1000.0, ONSET_REACH * u_max)
        onset = f"(none up to u = {reach:g})"
        hint = f"the ordered train is stable up to {reach:g}"
    model = rs.model.name
    if len(distinct) == 1:
        whose = f"the ordered {model} train's first onset {onset}"
    else:
        scope = (f"{checked} of {len(distinct)} checked, the shortest first, up to N = "
                 f"{trains[checked - 1].base.n_sites}" if checked < len(distinct)
                 else f"all {checked} checked")
        whose = (f"the first onset of {len(stable)} of the distinct ordered {model} trains "
                 f"({scope}); the lowest: {onset}")
    return (f"{key} = {u_max:g} is below {whose}: every realization would read 'stable' "
            f"unless its disorder lowers the onset below {u_max:g}; {hint}")


def _where(rs: ResolvedStudy, p: StudyPoint) -> str:
    if not rs.sweep_dims:
        return ""
    label = ", ".join(f"{d}={rs.sweep_values[i][j]}"
                      for i, (d, j) in enumerate(zip(rs.sweep_dims, p.position, strict=True)))
    return f", at {label}"


def _size_keys(rs: ResolvedStudy) -> str:
    """The keys that make a study large, for the warnings."""
    st = rs.study
    keys = [f"realizations = {rs.realizations:,}"]
    for ax, values in zip(st.sweep, rs.sweep_values, strict=True):
        keys.append(f"sweep {ax.name} ({len(values)} values)")
    keys.append(f"model.n_cars up to {rs.n_cars}")
    if st.analyses.modal is not None:
        keys.append(f"analyses.modal.n_modes = {st.analyses.modal.n_modes}")
    return ", ".join(keys)


def store_path(rs: ResolvedStudy, store: str | Path | None = None) -> Path:
    """The store's path: ``store``, or ``results/<name>.zarr`` (as ``pipeline run``)."""
    return Path(store) if store is not None else Path("results") / f"{rs.name}.zarr"


def store_fits(est: Estimate, store: Path) -> bool:
    """Whether the whole store fits in the free space of its file system (``pipeline run``
    refuses it otherwise, with its own one-line error, before writing anything).

    Parameters
    ----------
    est : Estimate
        The study's estimate.
    store : pathlib.Path
        Where the store goes.

    Returns
    -------
    bool
        True also when the free space cannot be read.
    """
    free = _free_bytes(store.absolute())
    return free is None or est.store_bytes <= free


def advice(rs: ResolvedStudy, est: Estimate, store: str | Path | None = None
           ) -> list[str]:
    """The warnings of a study before it runs, one line each, naming the key.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    est : Estimate
        Its :func:`estimate`.
    store : str or pathlib.Path, optional
        Where its store goes (default ``results/<name>.zarr``), for the free disk space.

    Returns
    -------
    list of str
        Warnings (empty when none): ``u_max`` below the ordered train's first onset, more
        disk than the store's file system has free, more memory than the machine has for
        the blocks in flight, more than a day of run time.
    """
    out: list[str] = []
    onset = _onset_warning(rs)
    if onset is not None:
        out.append(onset)
    path = store_path(rs, store)
    free = _free_bytes(path.absolute())
    if free is not None and est.store_bytes > free:
        out.append(f"the store needs about {format_bytes(est.store_bytes)} and "
                   f"{path.parent or '.'} has {format_bytes(free)} free ({_size_keys(rs)})")
    memory = _memory_bytes()
    in_flight = 2 * est.workers * rs.block_size * est.realization_bytes
    if memory is not None and in_flight > memory:
        out.append(f"run.block_size = {rs.block_size} holds about "
                   f"{format_bytes(rs.block_size * est.realization_bytes)} per block "
                   f"({format_bytes(est.realization_bytes)} per realization: "
                   f"{_size_keys(rs)}), {format_bytes(in_flight)} with 2 blocks in flight "
                   f"per worker, more than the machine's {format_bytes(memory)} of memory; "
                   "lower run.block_size or analyses.modal.n_modes")
    if est.wall_seconds > LONG_RUN_SECONDS:
        loci = (f"; the eigenvalue loci ([analyses.loci]) take "
                f"{est.loci_seconds / est.cpu_seconds:.0%} of it"
                if est.loci_seconds > 0.5 * est.cpu_seconds else "")
        out.append(f"the run would take about {format_seconds(est.wall_seconds)} on "
                   f"{est.workers} workers ({_size_keys(rs)}){loci}")
    return out
