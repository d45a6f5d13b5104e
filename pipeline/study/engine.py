"""Orchestration: validate, prepare the store, fan blocks out to Dask, write as they return.

The client process is the only writer. Tasks (one per grid point for the ordered train and the
loci, one per block of realizations) are submitted with at most ``2 x workers`` in flight, so
memory does not grow with the number of realizations; each result is written (region write of
whole chunks) and then entered in the ledger, and a rerun computes only the blocks the ledger
lacks. ``workers=0`` runs the same tasks in this process without Dask (for debugging).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from tqdm import tqdm

from pipeline.study.kernel import BlockTask, PointTask, run_task
from pipeline.study.resolve import ResolvedStudy, StudyPoint
from pipeline.study.stopping import (
    Decision,
    PointMonitor,
    describe,
    needed_point_variables,
    needed_variables,
)
from pipeline.study.store import (
    StoreError,
    StoreWriter,
    blank_rows,
    check_resumable,
    is_store,
    read_state,
)
from pipeline.study.template import create_store

BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Runs compute the localization measures with the modes (root attr ``localization_measures``;
#: the tasks' ``measures`` option). A store started otherwise is not resumed.
LOCALIZATION_MEASURES = True
SCHEDULER_TIMEOUT = 10.0  # s to reach a --scheduler before giving up
WORKERS_TIMEOUT = 120.0  # s for the first worker of a --scheduler to appear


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
        where = f"{self.points} grid points" if self.points > 1 else "1 grid point"
        state = "complete" if self.complete else "INCOMPLETE"
        head = (f"{self.name}: {self.realizations_done}/{self.realizations_total} realizations "
                f"({where}) {state} in {self.store}; ")
        if not self.blocks_computed and not self.workers:
            return head + (f"nothing to compute ({self.blocks_skipped} blocks already done)"
                           + self._stop_text())
        who = (f"{self.workers} worker{'s' if self.workers != 1 else ''}" if self.workers
               else "in process")
        return head + (f"this run: {self.blocks_computed} blocks, {self.realizations_computed} "
                       f"realizations in {self.seconds:.1f} s ({rate:.1f} realizations/s, "
                       f"{who}), {self.blocks_skipped} blocks already done") + self._stop_text()

    def _stop_text(self) -> str:
        if not self.stopping:
            return ""
        if len(self.stopping) == 1:
            return f"; {self.stopping[0]}"
        early = sum(s.startswith("stopped at") for s in self.stopping)
        return (f"; stopping rule: {early} of {len(self.stopping)} grid points stopped early "
                "(pipeline info shows each)")


def default_store(rs: ResolvedStudy) -> Path:
    return Path("results") / f"{rs.name}.zarr"


def default_workers() -> int:
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def prepare_store(rs: ResolvedStudy, path: Path, *, overwrite: bool, measures: bool
                  ) -> StoreWriter:
    """Create, replace or reopen the store; refuse anything that would corrupt one."""
    path = Path(path)
    _check_writable(path)
    if path.exists():
        if overwrite:
            empty_dir = path.is_dir() and not any(path.iterdir())
            if not (is_store(path) or empty_dir):
                raise StoreError(f"{path}: exists and is not a pipeline store; refusing to "
                                 "overwrite it")
            if is_store(path):
                read_state(path)  # refuse to delete a Zarr store that 'pipeline run' did not make
            create_store(path, rs, measures, overwrite=True)
        else:
            check_resumable(read_state(path), rs, measures)
    else:
        create_store(path, rs, measures, overwrite=False)
    return StoreWriter(path, rs, measures)


@contextmanager
def store_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock (a sibling ``.<store>.lock`` file) while writing.

    Two runs writing one store would each trust their own ledger counts; the second is refused.
    The lock is released by the kernel when the process dies, SIGKILL included.
    """
    import fcntl

    lock = path.parent / f".{path.name}.lock"
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:  # unwritable place: prepare_store reports it with its own message
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise StoreError(f"{path}: another 'pipeline run' (pid {other}) is writing this "
                             "store; wait for it to finish or give another --store") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)


def lock_holder(path: Path) -> str | None:
    """The pid of the 'pipeline run' writing ``path`` now, or None."""
    import fcntl

    lock = Path(path).parent / f".{Path(path).name}.lock"
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
    finally:
        os.close(fd)
    return None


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


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[tuple[Any, int]]:
    """A distributed Client and its number of worker threads."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise RunError(f"cannot reach the Dask scheduler at {scheduler} within "
                           f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: {exc}); check the "
                           "address or start one with 'dask scheduler'") from None
        try:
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
    n = workers or default_workers()
    with dask.config.set({"distributed.nanny.pre-spawn-environ": BLAS_ENV}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR,
                               env=BLAS_ENV)
    try:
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
        return f"pipeline-block-{rs.study_hash[:10]}-{task.point.index}-{task.block}"
    return f"pipeline-point-{rs.study_hash[:10]}-{task.point.index}"


def _results_dask(rs: ResolvedStudy, tasks: list[BlockTask | PointTask], client: Any,
                  limit: int, skip: Callable[[BlockTask | PointTask], bool]
                  ) -> Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]:
    from distributed import as_completed

    todo = (t for t in tasks if not skip(t))  # skip: asked at submission (stopping rule)
    running: dict[str, BlockTask | PointTask] = {}
    ac = as_completed()

    def submit_next() -> None:
        task = next(todo, None)
        if task is not None:
            fut = client.submit(run_task, task, key=_key(rs, task), pure=False, retries=1)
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


def _results_local(tasks: list[BlockTask | PointTask],
                   skip: Callable[[BlockTask | PointTask], bool]
                   ) -> Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]:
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
    path = Path(store) if store is not None else default_store(rs)
    measures = LOCALIZATION_MEASURES
    _check_writable(path)  # before the lock file is made next to the store
    with store_lock(path):
        return _run_locked(rs, path, t0, workers=workers, scheduler=scheduler,
                           overwrite=overwrite, progress=progress, stream=stream,
                           measures=measures)


def _run_locked(rs: ResolvedStudy, path: Path, t0: float, *, workers: int | None,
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
                consumer.consume(_results_local(tasks, skip))
            else:
                with dask_client(workers, scheduler) as (client, n_workers):
                    consumer.consume(_results_dask(rs, tasks, client, 2 * n_workers, skip))
        computed_blocks, computed_real = consumer.blocks, consumer.realizations
    finally:
        bar.close()
    used = writer.stopped_at()
    return RunSummary(
        name=rs.name, store=path, points=len(rs.points), realizations_total=int(used.sum()),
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
        mon = PointMonitor(rule, rs.realizations, rs.block_size, rs.n_cars)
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


__all__ = ["BLAS_ENV", "LOCALIZATION_MEASURES", "RunError", "RunSummary", "dask_client",
           "default_store", "default_workers", "lock_holder", "prepare_store", "run_study",
           "store_lock"]
