"""The one engine: validate, prepare the store, run the study's sampling algorithm, write the
results as they return.

Every study runs through :func:`run_study`: the store is locked, recovered from an interrupted
overwrite, created, replaced or reopened (:func:`pipeline.study.store.prepare.prepare_store`),
and the study's algorithm (:func:`pipeline.study.sampling.sampler_for`) catches up with what it
holds. Then the loop: the algorithm's next tasks are submitted until ``limit`` are in flight
(``2 x workers`` on Dask, one at a time in this process), each result is handed back to the
algorithm as it completes (it writes it: region writes of whole chunks, then the ledger entry)
and the progress bar moves; when nothing is left to submit or in flight, the algorithm writes
its last values. The client process is the only writer, and memory does not grow with the
number of realizations. ``workers=0`` runs the same tasks in this process without Dask (for
debugging and small studies); so does a plain study whose remaining work is a few CPU seconds
when no ``workers``, scheduler or batch-job cluster is given
(:func:`pipeline.study.running.preflight.in_process`): the same tasks, the same store, without
waiting for a cluster to start.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from tqdm import tqdm

from pipeline.study.definition.config import ClusterOptions
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import RunError, StoreError, UsageError
from pipeline.study.running.preflight import in_process
from pipeline.study.running.scheduler import (
    Executor,
    check_cluster,
    check_scheduler,
    check_workers,
    cluster_options,
    default_workers,
    executor,
)
from pipeline.study.sampling import sampler_for
from pipeline.study.sampling.active import ActiveSummary
from pipeline.study.sampling.base import Sampler, Summary
from pipeline.study.sampling.plain import PlainMonteCarlo, RunSummary, plural
from pipeline.study.sampling.subset import RareSummary
from pipeline.study.store.layout import LOCALIZATION_MEASURES
from pipeline.study.store.lock import lock_holder, resolve_store, store_lock
from pipeline.study.store.prepare import check_writable, prepare_store
from pipeline.study.store.replace import disk_full, recover

if TYPE_CHECKING:
    from distributed.security import Security



def default_store(rs: ResolvedStudy) -> Path:
    """The store path used when none is given: ``results/<study name>.zarr``.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.

    Returns
    -------
    pathlib.Path
        A path relative to the current directory.
    """
    return Path("results") / f"{rs.name}.zarr"


def run_study(rs: ResolvedStudy, store: str | Path | None = None, *, workers: int | None = None,
              scheduler: str | None = None, overwrite: bool = False, progress: bool = True,
              stream: IO[str] | None = None, cluster: ClusterOptions | str | bool | None = None,
              security: Security | None = None, dashboard: bool = False,
              on_ready: Callable[[], None] | None = None
              ) -> RunSummary | RareSummary | ActiveSummary:
    """Run (or resume) a resolved study into a Zarr store and return the run's summary.

    Parameters
    ----------
    rs : ResolvedStudy
        The study (plain, with a stopping rule, or a rare-event study: its algorithm is
        :func:`pipeline.study.sampling.sampler_for`'s).
    store : str or pathlib.Path, optional
        The store (default ``results/<name>.zarr``).
    workers : int, optional
        LocalCluster size (default: one single-threaded worker per core, or this process when
        the work left is at most :data:`~pipeline.study.running.preflight.IN_PROCESS_SECONDS`
        of CPU; 0: no Dask, in this process).
    scheduler : str, optional
        Address of an existing dask.distributed scheduler (``workers`` is then ignored):
        ``tcp://`` or ``tls://`` (with ``security``).
    overwrite : bool
        Replace an existing store of any study.
    progress : bool
        Show a progress bar.
    stream : file, optional
        Where the progress bar goes (default stderr).
    cluster : ClusterOptions, str or bool, optional
        Batch jobs of a SLURM or PBS queue as the workers (``workers`` is then ignored):
        default the study's ``[run.cluster]`` table unless ``workers`` or ``scheduler`` is
        given; ``"slurm"`` or ``"pbs"`` that system with the table's other keys; False none
        (:func:`pipeline.study.running.scheduler.cluster_options`).
    security : distributed.security.Security, optional
        TLS settings of the client for a ``tls://`` scheduler (default: Dask's
        ``distributed.comm.tls`` configuration;
        :func:`pipeline.study.running.scheduler.tls_security`).
    dashboard : bool, default False
        Serve the Dask dashboard on 127.0.0.1 and print its address to stderr (with a
        scheduler, print the scheduler's).
    on_ready : callable, optional
        Called once the store is checked and ready, before the first task (``pipeline run``
        prints its warnings there, so that a refused store gets its one error line alone).

    Returns
    -------
    RunSummary or RareSummary or ActiveSummary
        What the run computed and what the store holds now (a RareSummary for a rare-event
        study).
    """
    t0 = time.perf_counter()
    path = resolve_store(store if store is not None else default_store(rs))  # every spelling
    given = Path(store) if store is not None else default_store(rs)  # of one store: one lock
    if scheduler and cluster not in (None, False):
        raise UsageError("--cluster and --scheduler: give one (where the workers are)")
    jobs = None if scheduler or (workers is not None and cluster is None) else \
        cluster_options(rs, cluster)
    if scheduler:
        check_scheduler(scheduler, security)
    elif jobs is not None:
        check_cluster(jobs)
    else:
        check_workers(workers)
    check_writable(path)  # before the lock file is made next to the store
    made = _make_parents(path)
    try:
        with store_lock(path):
            recover(path)  # an interrupted overwrite or creation: finish it, clean up
            writer = prepare_store(rs, path, overwrite=overwrite,
                                   measures=LOCALIZATION_MEASURES)
            sampler = sampler_for(rs)(rs, writer, LOCALIZATION_MEASURES)
            sampler.store = given
            if on_ready is not None:
                on_ready()
            if workers is None and not scheduler and jobs is None and isinstance(
                    sampler, PlainMonteCarlo) and in_process(rs, sampler.left()):
                workers = 0  # a small study: done before a local cluster would be up
            n_workers = _run(sampler, progress, stream, path, _Where(
                workers, scheduler, jobs, security, dashboard))
            summary = sampler.summary(time.perf_counter() - t0, n_workers)
    except StoreError:
        for d in reversed(made):  # refused before anything was written: leave no trace
            try:
                d.rmdir()
            except OSError:
                break
        raise
    assert isinstance(summary, RunSummary | RareSummary | ActiveSummary)
    return summary


@dataclass(frozen=True)
class _Where:
    """Where the tasks run (``executor``'s arguments)."""

    workers: int | None
    scheduler: str | None
    cluster: ClusterOptions | None
    security: Security | None
    dashboard: bool


def _run(sampler: Sampler, progress: bool, stream: IO[str] | None, path: Path,
         where: _Where) -> int:
    """The loop of the module docstring; the number of Dask workers (0: in process)."""
    start = sampler.bar_start()
    bar = tqdm(total=start.total, initial=start.initial, unit=start.unit, desc=start.desc,
               disable=not progress, file=stream or sys.stderr, dynamic_ncols=True,
               smoothing=0.05)
    sampler.bar = bar
    if sampler.postfix():
        bar.set_postfix_str(sampler.postfix(), refresh=False)
    n_workers = 0
    try:
        local = where.workers == 0 and not where.scheduler and where.cluster is None
        sampler.set_workers(0 if local else where.workers or default_workers())
        first = sampler.next_task()
        if first is not None:
            with executor(sampler.rs, where.workers, where.scheduler, cluster=where.cluster,
                          security=where.security, dashboard=where.dashboard) as ex:
                n_workers = ex.workers
                sampler.set_workers(n_workers)
                ex.submit(first)
                _loop(sampler, ex)
        sampler.finish()
    except OSError as exc:  # disk full, store removed under us: the ledger stays consistent
        full = " (the disk is full)" if disk_full(exc) else ""
        raise RunError(f"{path}: {exc.strerror or exc} while writing the store{full}; "
                       "completed blocks are kept, fix it and run again to resume") from None
    finally:
        bar.close()
    return n_workers


def _loop(sampler: Sampler, ex: Executor) -> None:
    while True:
        while ex.pending < ex.limit:
            task = sampler.next_task()
            if task is None:
                break
            ex.submit(task)
        if not ex.pending:
            return
        task, arrays = ex.next_result()
        sampler.receive(task, arrays)


def _make_parents(path: Path) -> list[Path]:
    """Create the store's missing parent directories; return them, outermost first."""
    missing = [p for p in reversed(path.parents) if not p.exists()]
    for p in missing:
        try:
            p.mkdir()
        except FileExistsError:
            pass
        except OSError as exc:
            raise StoreError(f"{path}: cannot create the directory {p} ({exc.strerror})"
                             ) from None
    return missing


__all__ = ["LOCALIZATION_MEASURES", "RunError", "RunSummary", "Summary", "default_store",
           "lock_holder", "plural", "run_study", "store_lock"]
