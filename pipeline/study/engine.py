"""Orchestration: validate, prepare the store, fan blocks out to Dask, write as they return.

The client process is the only writer. Tasks (one per grid point for the ordered train and the
loci, one per block of realizations) are submitted with at most ``2 x workers`` in flight, so
memory does not grow with the number of realizations; each result is written (region write of
whole chunks) and then entered in the ledger, and a rerun computes only the blocks the ledger
lacks. ``workers=0`` runs the same tasks in this process without Dask (for debugging).
"""

from __future__ import annotations

import errno
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from tqdm import tqdm

from pipeline.study.errors import StoreError, UsageError
from pipeline.study.faults import checkpoint
from pipeline.study.kernel import BlockTask, PointTask, run_task
from pipeline.study.lock import lock_holder, resolve_store, store_lock
from pipeline.study.replace import (
    check_space,
    create_store,
    recover,
    replace_store,
    tree_bytes,
)
from pipeline.study.resolve import ResolvedStudy, StudyPoint
from pipeline.study.stopping import (
    Decision,
    PointMonitor,
    describe,
    needed_point_variables,
    needed_variables,
)
from pipeline.study.store import (
    StoreWriter,
    blank_rows,
    check_integrity,
    check_resumable,
    read_state,
)
from pipeline.study.template import LEDGER, estimate_bytes, variable_specs, write_template

BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Runs compute the localization measures with the modes (root attr ``localization_measures``;
#: the tasks' ``measures`` option). A store started otherwise is not resumed.
LOCALIZATION_MEASURES = True
SCHEDULER_TIMEOUT = 10.0  # s to reach a --scheduler (and finish its handshake)
WORKERS_TIMEOUT = 120.0  # s for the first worker of a --scheduler to appear
_DASK_LOGGERS = ("distributed", "tornado", "asyncio", "bokeh")


class RunError(RuntimeError):
    """A task failed on a worker (completed blocks stay in the store; rerun to resume)."""


@dataclass(frozen=True)
class RunSummary:
    name: str
    store: Path
    points: int
    realizations_total: int
    realizations_done: int
    blocks_computed: int
    blocks_skipped: int
    realizations_computed: int
    seconds: float
    workers: int
    stopping: tuple[str, ...] = ()  # per grid point: how its stopping rule ended (if any)

    @property
    def complete(self) -> bool:
        return self.realizations_done == self.realizations_total

    def line(self) -> str:
        rate = self.realizations_computed / self.seconds if self.seconds > 0 else 0.0
        state = "complete" if self.complete else "INCOMPLETE"
        head = (f"{self.name}: {self.realizations_done}/{self.realizations_total} realizations "
                f"({plural(self.points, 'grid point')}) {state} in {self.store}; ")
        if not self.blocks_computed and not self.workers:
            return head + (f"nothing to compute ({plural(self.blocks_skipped, 'block')} "
                           "already done)" + self._stop_text())
        who = plural(self.workers, "worker") if self.workers else "in process"
        return head + (f"this run: {plural(self.blocks_computed, 'block')}, "
                       f"{plural(self.realizations_computed, 'realization')} in "
                       f"{self.seconds:.1f} s ({rate:.1f} realizations/s, {who}), "
                       f"{plural(self.blocks_skipped, 'block')} already done"
                       ) + self._stop_text()

    def _stop_text(self) -> str:
        if not self.stopping:
            return ""
        if len(self.stopping) == 1:
            return f"; {self.stopping[0]}"
        early = sum(s.startswith("stopped at") for s in self.stopping)
        return (f"; stopping rule: {early} of {len(self.stopping)} grid points stopped early "
                "(pipeline info shows each)")


def plural(n: int, noun: str) -> str:
    """``"1 block"``, ``"2 blocks"``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def default_store(rs: ResolvedStudy) -> Path:
    return Path("results") / f"{rs.name}.zarr"


def default_workers() -> int:
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def check_workers(workers: int | None) -> None:
    """UsageError unless ``workers`` is None, 0 or at most one per available core.

    Parameters
    ----------
    workers : int or None
        Requested local workers.

    Raises
    ------
    UsageError
        Above the cores available to this process (each worker is a process of its own).
    """
    cores = default_workers()
    if workers is not None and workers > cores:
        raise UsageError(f"--workers {workers}: at most {cores} (the cores available to this "
                         "process; each worker is a process of its own); use --scheduler to "
                         "compute on more machines")


def _is_pipeline_store(path: Path) -> bool:
    """Whether ``path`` is something 'pipeline run' wrote, even damaged: root attrs with a
    study hash, or a ledger."""
    try:
        attrs = json.loads((path / "zarr.json").read_text()).get("attributes", {})
        if "schema_version" in attrs and "study_hash" in attrs:
            return True
    except (OSError, ValueError, AttributeError):
        pass
    return (path / LEDGER / "block_writes" / "zarr.json").is_file()


def _nested_stores(path: Path) -> list[Path]:
    """Zarr groups below the store other than its root and ledger (a store inside it)."""
    found = []
    for dirpath, dirs, files in os.walk(path):
        here = Path(dirpath)
        if here in (path, path / LEDGER):
            continue
        if "zarr.json" in files:
            try:
                kind = json.loads((here / "zarr.json").read_text()).get("node_type")
            except (OSError, ValueError, AttributeError):
                kind = None
            if kind != "array":
                found.append(here)
                dirs.clear()
    return found


def _check_replaceable(path: Path) -> None:
    if not _is_pipeline_store(path):
        raise StoreError(f"{path}: exists and is not a pipeline store; refusing to overwrite "
                         "it")
    nested = _nested_stores(path)
    if nested:
        raise StoreError(f"{path}: holds another store ({nested[0]}) that 'pipeline run' did "
                         "not write; move it out before overwriting")


def prepare_store(rs: ResolvedStudy, path: Path, *, overwrite: bool, measures: bool
                  ) -> StoreWriter:
    """Create, replace or reopen the store; refuse anything that would corrupt one.

    Runs under the store's lock, with ``path`` resolved (:func:`run_study` does both).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    path : pathlib.Path
        The resolved store.
    overwrite : bool
        Replace an existing pipeline store.
    measures : bool
        Whether the localization measures are computed.

    Returns
    -------
    StoreWriter
        The writer, its ledger counts without the damaged blocks (which are recomputed).
    """
    path = Path(path)
    _check_writable(path)

    def write(directory: Path) -> None:
        write_template(directory, rs, measures)

    needed = estimate_bytes(rs, measures)
    empty_dir = path.is_dir() and not any(path.iterdir())
    if path.exists() and not empty_dir:
        if overwrite:
            _check_replaceable(path)
            check_space(path, needed, freed=tree_bytes(path))
            replace_store(path, write)
            return StoreWriter(path, rs, measures)
        state = read_state(path)
        check_resumable(state, rs, measures)
        damage = check_integrity(state, list(variable_specs(rs, measures)))
        if not damage.recomputable:
            raise StoreError(f"{path}: {damage.summary()}; recompute it with --overwrite")
        writer = StoreWriter(path, rs, measures, damage)
        todo = int(np.count_nonzero(writer.block_counts == 0))
        check_space(path, estimate_bytes(rs, measures, blocks=todo))
        return writer
    check_space(path, needed)
    create_store(path, write)
    return StoreWriter(path, rs, measures)


def _writable(path: Path) -> bool:
    # root passes os.access whatever the mode bits: honour a store made read-only (chmod a-w)
    return os.access(path, os.W_OK) and bool(path.stat().st_mode & 0o222)


def _check_writable(path: Path) -> None:
    """StoreError unless the store (or the directory it will be created in) is writable."""
    if path.exists() and not path.is_dir():
        raise StoreError(f"{path}: exists and is a file, not a store directory; give --store a "
                         "directory path (it is created if missing)")
    if not path.exists():
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not (parent.is_dir() and _writable(parent)):
            raise StoreError(f"{path}: cannot create the store, {parent} is not a writable "
                             "directory")
        return
    dirs = [path] + [d for d in path.iterdir() if d.is_dir()]
    locked = [d for d in dirs if not _writable(d)]
    if locked:
        raise StoreError(f"{path}: store is read-only (no write permission on {locked[0]}); "
                         f"make it writable (chmod -R u+w {path}) or give another --store")


def _tasks(rs: ResolvedStudy, writer: StoreWriter, measures: bool, used: np.ndarray
           ) -> list[BlockTask | PointTask]:
    fields = rs.factor_fields
    out: list[BlockTask | PointTask] = []
    for p in rs.points:
        if writer.point_counts[p.index] == 0:
            out.append(PointTask(p, rs.seed, fields, rs.n_loci, measures))
    for p in rs.points:
        for b in range(rs.n_blocks):
            if writer.block_counts[p.index, b] == 0 and rs.block_range(b)[0] < used[p.index]:
                start, stop = rs.block_range(b)
                out.append(BlockTask(p, rs.seed, b, start, stop, fields, measures))
    return out


def _probe_scheduler(address: str, timeout: float) -> None:
    """RunError unless a Dask server at ``address`` completes its handshake within
    ``timeout`` (a listener that is not Dask, e.g. an HTTP server, never sends one)."""
    import asyncio

    from distributed.comm import connect

    async def handshake() -> None:
        comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout)
        await comm.close()

    try:
        asyncio.run(handshake())
    except (OSError, TimeoutError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}" if str(exc) else (
            "no Dask handshake: something else listens there" if isinstance(
                exc, TimeoutError | asyncio.TimeoutError) else type(exc).__name__)
        raise RunError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                       f"({why}); check the address or start one with 'dask scheduler'"
                       ) from None


@contextmanager
def _quiet_on_interrupt() -> Iterator[None]:
    """On Ctrl-C, silence Dask's loggers while the cluster shuts down (no worker tracebacks:
    the CLI prints one line)."""
    try:
        yield
    except KeyboardInterrupt:
        for name in _DASK_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while worker processes start: they inherit it, so Ctrl-C in a terminal
    (sent to the whole process group) reaches only this process, which shuts them down."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[tuple[Any, int]]:
    """A distributed Client and its number of worker threads.

    Parameters
    ----------
    workers : int or None
        LocalCluster size (None: one per core); at most one per core.
    scheduler : str or None
        Address of a running scheduler (then ``workers`` is ignored).

    Yields
    ------
    tuple
        The client and its number of worker threads.
    """
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        _probe_scheduler(scheduler, SCHEDULER_TIMEOUT)
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise RunError(f"cannot reach the Dask scheduler at {scheduler} within "
                           f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: {exc}); check the "
                           "address or start one with 'dask scheduler'") from None
        try:
            with _quiet_on_interrupt():
                try:
                    client.wait_for_workers(1, timeout=WORKERS_TIMEOUT)
                except TimeoutError:
                    raise RunError(f"the Dask scheduler at {scheduler} has no workers after "
                                   f"{WORKERS_TIMEOUT:g} s; start some with 'dask worker "
                                   f"{scheduler}'") from None
                n = sum(int(v) for v in client.nthreads().values())
                yield client, max(n, 1)
        finally:
            client.close()
        return
    check_workers(workers)
    n = workers or default_workers()
    with dask.config.set({"distributed.nanny.pre-spawn-environ": BLAS_ENV}), _sigint_ignored():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR,
                               env=BLAS_ENV)
    try:
        with _quiet_on_interrupt():
            client = Client(cluster)
            try:
                yield client, n
            finally:
                client.close()
    finally:
        cluster.close()


def _describe(task: BlockTask | PointTask) -> str:
    where = f"point {task.point.index}"
    if isinstance(task, BlockTask):
        return f"block {task.block} (realizations {task.start}-{task.stop - 1}) of {where}"
    return f"reference task (ordered train, loci) of {where}"


def _key(rs: ResolvedStudy, task: BlockTask | PointTask) -> str:
    if isinstance(task, BlockTask):
        return f"block-{rs.study_hash[:10]}-{task.point.index}-{task.block}"
    return f"point-{rs.study_hash[:10]}-{task.point.index}"


def results_dask(rs: ResolvedStudy, tasks: list[BlockTask | PointTask], client: Any,
                 limit: int, skip: Callable[[BlockTask | PointTask], bool],
                 prefix: str = "pipeline"
                 ) -> Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]:
    """Results of ``tasks`` on the client's workers as they complete, ``limit`` in flight.

    Parameters
    ----------
    rs : ResolvedStudy
        The study (names the task keys).
    tasks : list
        The tasks, submitted in order.
    client : distributed.Client
        The client.
    limit : int
        Tasks in flight at most (memory does not grow with the number of tasks).
    skip : callable
        Asked at submission: True leaves the task out (the stopping rule).
    prefix : str
        Start of the task keys (``pipeline`` for runs, ``verify`` for pipeline verify).

    Yields
    ------
    tuple
        (task, its arrays).
    """
    from distributed import as_completed

    todo = (t for t in tasks if not skip(t))  # skip: asked at submission (stopping rule)
    running: dict[str, BlockTask | PointTask] = {}
    ac = as_completed()

    def submit_next() -> None:
        task = next(todo, None)
        if task is not None:
            fut = client.submit(run_task, task, key=f"{prefix}-{_key(rs, task)}", pure=False,
                                retries=1)
            running[fut.key] = task
            ac.add(fut)

    for _ in range(limit):
        submit_next()
    try:
        for fut in ac:
            task = running.pop(fut.key)
            try:
                arrays = fut.result()
            except Exception as exc:
                raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}; "
                               "completed blocks are kept, rerun to resume") from exc
            fut.release()
            submit_next()
            yield task, arrays
    finally:
        for fut in list(ac.futures):
            fut.cancel()


def results_local(tasks: list[BlockTask | PointTask],
                  skip: Callable[[BlockTask | PointTask], bool]
                  ) -> Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]:
    """Results of ``tasks`` computed one after the other in this process (``workers=0``)."""
    for task in tasks:
        if skip(task):
            continue
        try:
            arrays = run_task(task)
        except Exception as exc:
            raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}") from exc
        yield task, arrays


def run_study(rs: ResolvedStudy, store: str | Path | None = None, *, workers: int | None = None,
              scheduler: str | None = None, overwrite: bool = False, progress: bool = True,
              stream: IO[str] | None = None) -> RunSummary:
    """Run (or resume) a resolved study into a Zarr store and return the run's summary.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    store : str or pathlib.Path, optional
        The store (default ``results/<name>.zarr``).
    workers : int, optional
        LocalCluster size (default: one single-threaded worker per core; 0: no Dask, in this
        process).
    scheduler : str, optional
        Address of an existing dask.distributed scheduler (``workers`` is then ignored).
    overwrite : bool
        Replace an existing store of any study.
    progress : bool
        Show a progress bar.
    stream : file, optional
        Where the progress bar goes (default stderr).

    Returns
    -------
    RunSummary
        What the run computed and what the store holds now.
    """
    t0 = time.perf_counter()
    path = resolve_store(store if store is not None else default_store(rs))  # every spelling
    given = Path(store) if store is not None else default_store(rs)  # of one store: one lock
    measures = LOCALIZATION_MEASURES
    if not scheduler:
        check_workers(workers)
    _check_writable(path)  # before the lock file is made next to the store
    made = _make_parents(path)
    try:
        with store_lock(path):
            recover(path)  # an interrupted overwrite or creation: finish it, clean up
            return _run_locked(rs, path, given, t0, workers=workers, scheduler=scheduler,
                               overwrite=overwrite, progress=progress, stream=stream,
                               measures=measures)
    except StoreError:
        for d in reversed(made):  # refused before anything was written: leave no trace
            try:
                d.rmdir()
            except OSError:
                break
        raise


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


def _run_locked(rs: ResolvedStudy, path: Path, given: Path, t0: float, *, workers: int | None,
                scheduler: str | None, overwrite: bool, progress: bool,
                stream: IO[str] | None, measures: bool) -> RunSummary:
    writer = prepare_store(rs, path, overwrite=overwrite, measures=measures)
    monitors = _monitors(rs, writer)
    tasks = _tasks(rs, writer, measures, writer.stopped_at())
    n_blocks_total = len(rs.points) * rs.n_blocks
    done = _realizations_done(rs, writer)
    skipped = n_blocks_total - sum(isinstance(t, BlockTask) for t in tasks)
    computed_blocks = computed_real = 0
    n_workers = 0
    bar = tqdm(total=int(writer.stopped_at().sum()), initial=done, unit="realization",
               desc=rs.name, disable=not progress, file=stream or sys.stderr,
               dynamic_ncols=True, smoothing=0.05)

    def skip(task: BlockTask | PointTask) -> bool:
        mon = monitors.get(task.point.index)
        return isinstance(task, BlockTask) and mon is not None and task.start >= mon.stop

    consumer = _Consumer(writer, bar, monitors)
    try:
        if tasks:
            if workers == 0 and not scheduler:
                consumer.consume(results_local(tasks, skip))
            else:
                with dask_client(workers, scheduler) as (client, n_workers):
                    consumer.consume(results_dask(rs, tasks, client, 2 * n_workers, skip))
        computed_blocks, computed_real = consumer.blocks, consumer.realizations
    except OSError as exc:  # disk full, store removed under us: the ledger stays consistent
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        raise RunError(f"{path}: {exc.strerror or exc} while writing the store"
                       f"{' (the disk is full)' if full else ''}; completed blocks are kept, "
                       "fix it and run again to resume") from None
    finally:
        bar.close()
    used = writer.stopped_at()
    return RunSummary(
        name=rs.name, store=given, points=len(rs.points), realizations_total=int(used.sum()),
        realizations_done=_realizations_done(rs, writer), blocks_computed=computed_blocks,
        blocks_skipped=skipped, realizations_computed=computed_real,
        seconds=time.perf_counter() - t0, workers=n_workers,
        stopping=tuple(describe(m.rule, m.decision) for m in monitors.values()
                       if m.decision is not None),
    )


def _monitors(rs: ResolvedStudy, writer: StoreWriter) -> dict[int, PointMonitor]:
    """One stopping-rule monitor per grid point, caught up with what the store holds.

    A stored decision is taken as it is (and its trim repeated: a run killed between the
    decision and the trim leaves data past the stop); otherwise the written blocks are fed
    in and the checkpoints they cover are evaluated now.
    """
    rule = rs.study.stopping
    if rule is None:
        return {}
    out: dict[int, PointMonitor] = {}
    stored = writer.read_stop()
    names = [n for n in needed_variables(rule) if n in writer.specs]
    for p in rs.points:
        mon = PointMonitor(rule, rs.realizations, rs.block_size, p.base.n_sites)
        out[p.index] = mon
        if stored[p.index] is not None:
            mon.decision = stored[p.index]
            writer.trim(p, mon.decision.n)
            continue
        blocks = np.flatnonzero(writer.block_counts[p.index] > 0)
        if blocks.size:
            values = writer.read_block_variables(p, names)
            for b in blocks.tolist():
                start, stop = rs.block_range(b)
                mon.add_block(start, stop, {k: v[start:stop] for k, v in values.items()})
        if writer.point_counts[p.index] > 0:
            mon.add_point(writer.read_point_variables(p, list(needed_point_variables(rule))))
        _decide(writer, p, mon)
    return out


def _decide(writer: StoreWriter, point: StudyPoint, mon: PointMonitor) -> Decision | None:
    """Evaluate the checkpoints now covered; record (and apply) a decision when one falls."""
    if mon.decision is not None:
        return None
    d = mon.advance()
    if d is not None:
        writer.write_stop(point, d.n, d.estimate, d.halfwidth, d.met)
    return d


class _Consumer:
    """Writes results as they arrive; feeds and applies the stopping rule of each point."""

    def __init__(self, writer: StoreWriter, bar: Any, monitors: dict[int, PointMonitor]):
        self.writer, self.bar, self.monitors = writer, bar, monitors
        self.blocks = self.realizations = 0

    def consume(self, results: Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]
                ) -> None:
        w = self.writer
        for task, arrays in results:
            mon = self.monitors.get(task.point.index)
            if isinstance(task, PointTask):
                w.write_point(task.point, arrays)
                if mon is not None:
                    mon.add_point(arrays)
                    self._after(task.point, mon)
                continue
            if mon is not None and task.start >= mon.stop:
                continue  # in flight when the point stopped: past the stop, not written
            if mon is not None and task.stop > mon.stop:
                arrays = blank_rows(w.specs, arrays, mon.stop - task.start)
            w.write_block(task.point, task.block, arrays)
            checkpoint("run:block")
            n = min(task.stop, mon.stop if mon is not None else task.stop) - task.start
            self.blocks += 1
            self.realizations += n
            self.bar.update(n)
            if mon is not None and mon.decision is None:
                mon.add_block(task.start, task.stop, arrays)
                self._after(task.point, mon)

    def _after(self, point: StudyPoint, mon: PointMonitor) -> None:
        d = _decide(self.writer, point, mon)
        if d is not None and d.n < mon.R:
            self.bar.total -= mon.R - d.n
            self.bar.refresh()


def _realizations_done(rs: ResolvedStudy, writer: StoreWriter) -> int:
    """Realizations written, up to each grid point's stop."""
    used = writer.stopped_at()
    ranges = [rs.block_range(b) for b in range(rs.n_blocks)]
    start = np.array([r[0] for r in ranges])[None, :]
    stop = np.minimum(np.array([r[1] for r in ranges])[None, :], used[:, None])
    return int(np.sum((writer.block_counts > 0) * np.clip(stop - start, 0, None)))


__all__ = ["BLAS_ENV", "LOCALIZATION_MEASURES", "RunError", "RunSummary", "check_workers",
           "dask_client", "default_store", "default_workers", "lock_holder", "plural",
           "prepare_store", "results_dask", "results_local", "run_study", "store_lock"]
