"""Tasks that are not blocks (issue 24): a run's first block in doubling parts, the tail in
parts that shrink with the work left, joined on the client and written whole; the store is
that of whole-block tasks. Small studies run in this process by default."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline.study import read_state, resolve_study, run_study
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.running import preflight, scheduler
from pipeline.study.running.kernel import BlockTask, PointTask, run_task
from pipeline.study.sampling.plain import PART_FRACTION, BlockPlan, PlainMonteCarlo
from pipeline.study.store.prepare import prepare_store
from pipeline.study.store.reader import resolve_stored


def _stored_study(store: Path) -> ResolvedStudy:
    state = read_state(store)
    return resolve_stored(state.attrs, state.block_size)


def _drain(plan: BlockPlan, rs: ResolvedStudy, blocks: range) -> list[list[int]]:
    """The part sizes the plan submits for ``blocks`` of grid point 0, block by block."""
    out: list[list[int]] = []
    p = rs.points[0]
    for b in blocks:
        start, stop = rs.block_range(b)
        plan.add(BlockTask(p, rs.seed, b, start, stop, (), False))
        sizes, at = [], start
        while plan.pending_split():
            t = plan.take()
            assert (t.block, t.start) == (b, at) and at < t.stop <= stop  # in order, no gap
            sizes.append(t.stop - t.start)
            at = t.stop
        assert at == stop
        out.append(sizes)
    return out


def test_block_plan_first_block_doubles_the_tail_shrinks(
        study: Callable[..., dict[str, Any]]) -> None:
    rs = resolve_study(study(realizations=3200, run={"block_size": 320}))
    plan = BlockPlan(rs.block_size, rs.realizations)
    plan.workers = 2
    sizes = _drain(plan, rs, range(rs.n_blocks))
    small = 320 // PART_FRACTION
    assert sizes[0] == [small, 2 * small, 4 * small, 8 * small, 320 - 15 * small]
    assert all(s == [320] for s in sizes[1:6])  # whole blocks while the work left is large
    tail = [n for s in sizes[6:] for n in s]
    assert len(tail) > 8 and min(tail) == small
    assert max(tail[-4:]) <= 2 * small  # the last tasks: a few parts of a sixteenth each
    assert sum(map(sum, sizes)) == rs.realizations


def test_block_plan_splits_the_first_block_on_workers_only(
        study: Callable[..., dict[str, Any]]) -> None:
    """On workers the first block goes out in doubling parts; in this process (where parts
    would only run one after the other) every block is whole."""
    rs = resolve_study(study(realizations=250, run={"block_size": 50}))
    plan = BlockPlan(rs.block_size, rs.realizations)
    plan.workers = 1
    assert _drain(plan, rs, range(rs.n_blocks))[0] == [4, 8, 16, 22]
    plan = BlockPlan(rs.block_size, rs.realizations)
    plan.workers = 0
    assert all(s == [50] for s in _drain(plan, rs, range(rs.n_blocks)))
    one = BlockPlan(1, 5)  # a block of one realization is never split
    assert _drain(one, resolve_study(study(realizations=5, run={"block_size": 1})),
                  range(5)) == [[1]] * 5


def test_parts_move_the_bar_and_the_block_is_written_once_whole(
        small_store: Path, tmp_path: Path, science: Callable[[Path], xr.Dataset]) -> None:
    """A block of 8 in parts (for one worker: doubling from 1, the tail sized by the work
    left): each part moves the progress bar as it arrives, in any order; the ledger gets the
    block once all its parts are in; the store equals the one written in blocks of 2."""
    rs = _stored_study(small_store).with_block_size(8)
    store = tmp_path / "parts.zarr"
    sampler = PlainMonteCarlo(rs, prepare_store(rs, store, overwrite=False, measures=True),
                              True)
    sampler.set_workers(1)
    tasks = []
    while (task := sampler.next_task()) is not None:
        tasks.append(task)
    assert isinstance(tasks[0], PointTask)
    parts = tasks[1:]
    spans = [(t.start, t.stop) for t in parts if isinstance(t, BlockTask)]
    assert len(spans) == len(parts) >= 3 and spans[:2] == [(0, 1), (1, 3)]
    assert [a for a, _ in spans[1:]] == [b for _, b in spans[:-1]] and spans[-1][1] == 8
    sampler.receive(tasks[0], run_task(tasks[0]))
    ledger = zarr.open_array(store / "_ledger" / "block_writes", mode="r")
    counts = np.cumsum([b - a for a, b in spans[::-1]])
    for task, n in zip(parts[::-1], counts, strict=True):  # the last part first
        sampler.receive(task, run_task(task))
        assert sampler.bar.n == n
        assert int(ledger[0, 0]) == (1 if n == 8 else 0)
    sampler.finish()
    xr.testing.assert_identical(science(store), science(small_store))
    started = zarr.open_array(store / "_ledger" / "block_started_unix", mode="r")[0, 0]
    finished = zarr.open_array(store / "_ledger" / "block_finished_unix", mode="r")[0, 0]
    assert np.isfinite(started) and finished >= started


def test_tail_parts_on_two_workers_leave_the_store_unchanged(
        small_store: Path, tmp_path: Path, science: Callable[[Path], xr.Dataset],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The engine's own loop with the tail sized for two workers (the tasks run in this
    process): parts of the last blocks, the store identical to the one of blocks of 2."""
    rs = _stored_study(small_store).with_block_size(4)
    seen: list[tuple[int, int]] = []
    real = scheduler.LocalExecutor.submit

    def submit(self: scheduler.LocalExecutor, task: Any) -> None:
        if isinstance(task, BlockTask):
            seen.append((task.start, task.stop))
        real(self, task)

    monkeypatch.setattr(scheduler.LocalExecutor, "workers", 2)
    monkeypatch.setattr(scheduler.LocalExecutor, "submit", submit)
    run_study(rs, tmp_path / "tail.zarr", workers=0, progress=False)
    assert seen == [(0, 1), (1, 3), (3, 4), (4, 5), (5, 6), (6, 7), (7, 8)]
    xr.testing.assert_identical(science(tmp_path / "tail.zarr"), science(small_store))


def test_a_small_study_runs_in_process_by_default(
        small_store: Path, tmp_path: Path, study: Callable[..., dict[str, Any]]) -> None:
    rs = _stored_study(small_store)
    assert preflight.in_process(rs, rs.realizations)
    summary = run_study(rs, tmp_path / "small.zarr", progress=False)
    assert summary.complete and summary.workers == 0 and "in process" in summary.line()
    big = resolve_study(study(realizations=20000))  # minutes of CPU: a local cluster
    assert not preflight.in_process(big, big.realizations)
    assert preflight.in_process(big, 0) and preflight.in_process(big, 1)
