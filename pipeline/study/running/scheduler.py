"""Where a study's tasks run: a local Dask cluster, a running scheduler, or this process.

``dask_client`` starts (or connects to) the cluster with one BLAS thread per worker process.
An :class:`Executor` takes tasks (:meth:`Executor.submit`) and hands back their results as
they complete (:meth:`Executor.next_result`); the engine keeps at most ``limit`` in flight, so
memory does not grow with the number of realizations. :class:`DaskExecutor` runs them on the
client's workers, :class:`LocalExecutor` in this process (``workers=0``), one after the other in
the order submitted. The engine (every sampling algorithm) and ``pipeline verify`` run through
here (:func:`executor`).
"""

from __future__ import annotations

import logging
import os
import signal
import uuid
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import RunError, UsageError
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask, run_task

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "BLAS_ENV",
    "SCHEDULER_TIMEOUT",
    "WORKERS_TIMEOUT",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "check_workers",
    "dask_client",
    "default_workers",
    "executor",
]


BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


SCHEDULER_TIMEOUT = 10.0  # s to reach a --scheduler (and finish its handshake)


WORKERS_TIMEOUT = 120.0  # s for the first worker of a --scheduler to appear


_DASK_LOGGERS = ("distributed", "tornado", "asyncio", "bokeh")


def default_workers() -> int:
    """Dask workers used by default: the CPUs this process may run on.

    Returns
    -------
    int
        ``len(os.sched_getaffinity(0))`` (``os.cpu_count()`` where that is missing), at least 1.
    """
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


class _HeartbeatAtShutdown(logging.Filter):
    """Drops a local worker's "Failed to communicate with scheduler during heartbeat." record.

    The local cluster's scheduler runs in this process, so a worker fails its heartbeat only
    when the cluster is closing (or this process is stalled: then the client reports it): a
    busy machine makes a heartbeat fall between the scheduler's close and the worker's, and
    distributed logs it with a 29-line ``CommClosedError`` traceback. Every other record of
    the worker passes.
    """

    MESSAGE = "Failed to communicate with scheduler during heartbeat."

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != self.MESSAGE


def dask_setup(worker: Any = None) -> None:
    """Worker preload hook (the local cluster preloads this module in every worker process,
    restarted ones too): `_HeartbeatAtShutdown` on the worker logger, once."""
    logger = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _HeartbeatAtShutdown) for f in logger.filters):
        logger.addFilter(_HeartbeatAtShutdown())


@contextmanager
def _quiet_close() -> Iterator[None]:
    """Dask's loggers of this process silenced while a finished run closes its local cluster
    (the scheduler and the comms close under running heartbeats: nothing the user can act on).
    """
    levels = {name: logging.getLogger(name).level for name in _DASK_LOGGERS}
    for name in _DASK_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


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
                               env=BLAS_ENV, preload=[__name__])
    try:
        with _quiet_on_interrupt():
            client = Client(cluster)
            try:
                yield client, n
            finally:
                with _quiet_close():
                    client.close()
    finally:
        with _quiet_close():
            cluster.close()


Task = BlockTask | PointTask


def _describe(task: Task) -> str:
    where = f"point {task.point.index}"
    if isinstance(task, BlockTask):
        if task.normal is not None:
            return f"block {task.block} ({task.stop - task.start} samples) of the rare-event study"
        return f"block {task.block} (realizations {task.start}-{task.stop - 1}) of {where}"
    return f"reference task (ordered train, loci) of {where}"


class Executor:
    """Tasks in, results out as they complete (the interface; see the module docstring).

    ``workers``: Dask worker threads (0 in this process); ``limit``: tasks the engine keeps in
    flight; ``pending``: tasks submitted whose results have not been handed back.
    """

    workers: int = 0
    limit: int = 1

    @property
    def pending(self) -> int:
        raise NotImplementedError

    def submit(self, task: Task) -> None:
        """Start a task (its result comes back from :meth:`next_result`)."""
        raise NotImplementedError

    def next_result(self) -> tuple[Task, Arrays]:
        """The next completed task and its result (RunError if the task failed)."""
        raise NotImplementedError


class LocalExecutor(Executor):
    """The tasks in this process, one after the other in the order submitted."""

    def __init__(self) -> None:
        self._todo: deque[Task] = deque()

    @property
    def pending(self) -> int:
        return len(self._todo)

    def submit(self, task: Task) -> None:
        self._todo.append(task)

    def next_result(self) -> tuple[Task, Arrays]:
        task = self._todo.popleft()
        try:
            arrays = run_task(task)
        except Exception as exc:
            raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}") from exc
        return task, arrays


class DaskExecutor(Executor):
    """The tasks on a distributed client's workers (``2 x workers`` in flight)."""

    def __init__(self, client: Client, workers: int, prefix: str, tag: str) -> None:
        from distributed import as_completed

        self.client, self.workers, self.limit = client, workers, 2 * workers
        self.prefix, self.tag = prefix, tag
        self._running: dict[object, Task] = {}
        self._ac = as_completed()
        self._n = 0

    @property
    def pending(self) -> int:
        return len(self._running)

    def submit(self, task: Task) -> None:
        kind = "block" if isinstance(task, BlockTask) else "point"
        key = f"{self.prefix}-{kind}-{self.tag}-{self._n}"  # e.g. pipeline-block-<study>-<run>-7
        self._n += 1
        fut = self.client.submit(run_task, task, key=key, pure=False, retries=1)
        self._running[fut.key] = task
        self._ac.add(fut)

    def next_result(self) -> tuple[Task, Arrays]:
        fut = next(self._ac)
        task = self._running.pop(fut.key)
        try:
            arrays = fut.result()
        except Exception as exc:
            raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}; "
                           "completed blocks are kept, rerun to resume") from exc
        fut.release()
        return task, arrays

    def close(self) -> None:
        """Cancel whatever is still in flight."""
        for fut in list(self._ac.futures):
            fut.cancel()


@contextmanager
def executor(rs: ResolvedStudy, workers: int | None, scheduler: str | None,
             prefix: str = "pipeline") -> Iterator[Executor]:
    """The executor of a run or a verification: in this process (``workers == 0`` and no
    scheduler) or on a Dask client (a local cluster of ``workers``, or the scheduler at
    ``scheduler``).

    Parameters
    ----------
    rs : ResolvedStudy
        The study (names the task keys).
    workers : int or None
        Local workers (None: one per core; 0: in this process).
    scheduler : str or None
        Address of a running scheduler.
    prefix : str
        Start of the task keys (``pipeline`` for runs, ``verify`` for pipeline verify).

    Yields
    ------
    Executor
    """
    if workers == 0 and not scheduler:
        yield LocalExecutor()
        return
    with dask_client(workers, scheduler) as (client, n):
        ex = DaskExecutor(client, n, prefix, f"{rs.study_hash[:10]}-{uuid.uuid4().hex[:8]}")
        try:
            yield ex
        finally:
            ex.close()
