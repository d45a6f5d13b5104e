"""A finished run closes its local cluster without a word: the worker's heartbeat-failure
record (a 29-line CommClosedError traceback when a busy machine makes a heartbeat fall
between the scheduler's close and the worker's) is filtered in every worker process, and
nothing else is. ``benchmarks/clean_ends.py`` runs 20 small studies beside a CPU-bound
process and counts the tracebacks."""

from __future__ import annotations

import logging

from pipeline.study.running.scheduler import _HeartbeatAtShutdown, dask_client


def _record(msg: str, level: int = logging.ERROR) -> logging.LogRecord:
    return logging.LogRecord("distributed.worker", level, __file__, 1, msg, None, None)


def test_the_filter_drops_the_heartbeat_failure_only() -> None:
    f = _HeartbeatAtShutdown()
    assert not f.filter(_record("Failed to communicate with scheduler during heartbeat."))
    assert f.filter(_record("Compute Failed"))
    assert f.filter(_record("Unexpected exception during heartbeat. Closing worker."))


def _filters() -> list[str]:
    return [type(f).__name__ for f in logging.getLogger("distributed.worker").filters]


def test_every_local_worker_has_the_filter() -> None:
    with dask_client(2, None) as (client, n):
        assert n == 2
        got = client.run(_filters)
    assert len(got) == 2 and all(v == ["_HeartbeatAtShutdown"] for v in got.values()), got
