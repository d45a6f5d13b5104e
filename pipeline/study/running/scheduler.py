"""Where a study's tasks run: a local Dask cluster, a running scheduler, or this process.

``dask_client`` starts (or connects to) the cluster with one BLAS thread per worker process;
``results_dask`` streams task results as they complete with a bounded number in flight, so
memory does not grow with the number of realizations; ``results_local`` is the same loop in
this process (``workers=0``). The engine and ``pipeline verify`` both run through here.
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import RunError, UsageError
from pipeline.study.running.kernel import BlockTask, PointTask, run_task

__all__ = [
    "BLAS_ENV",
    "SCHEDULER_TIMEOUT",
    "WORKERS_TIMEOUT",
    "check_workers",
    "dask_client",
    "default_workers",
    "results_dask",
    "results_local",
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
    """Results of ``tasks`` computed one after the other in this process (``workers=0``).

    Parameters
    ----------
    tasks : list[BlockTask | PointTask]
        The tasks, in order.
    skip : Callable[[BlockTask | PointTask], bool]
        Tasks for which it returns True are not run (done already).

    Yields
    ------
    tuple[BlockTask | PointTask, dict[str, numpy.ndarray]]
        Each task run and its result arrays, as it completes.

    Raises
    ------
    RunError
        If a task raises (the message names the task; the original is chained).
    """
    for task in tasks:
        if skip(task):
            continue
        try:
            arrays = run_task(task)
        except Exception as exc:
            raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}") from exc
        yield task, arrays
