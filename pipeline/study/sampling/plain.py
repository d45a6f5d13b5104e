"""Plain Monte Carlo: every realization of every grid point, block by block.

The tasks are the grid points' reference tasks (the ordered train, the loci) that the store
lacks, then the blocks it lacks, in (point, block) order; each result is written as it
arrives, in any order (a realization's numbers do not depend on its block, its worker or the
order). What persists to resume: the ledger's blocks and points (a rerun submits only what the
ledger lacks, and damaged units, which read as not done).

A block is the store's unit (one chunk along ``realization``, one ledger entry), but not
always one task (:class:`BlockPlan`): on workers, the first block of a run goes out in parts
that double from a sixteenth of a block (the progress bar moves within a second or so of the
first task), and near the end the parts shrink with the work left, to a sixteenth of a block,
so that the workers finish together instead of one waiting for a last whole block. The parts
of a block are put back together on the client (in realization order) and the block is written
whole,
as one region write of its chunks and one ledger entry: the store, its chunks and the values
are those of whole-block tasks (a realization's numbers do not depend on its batch), only the
tasks differ. A run killed between parts loses the parts of the unwritten block; its rerun
computes that block again.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.faults import checkpoint
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask
from pipeline.study.sampling.base import BarStart, Sampler, Task
from pipeline.study.store.writer import StoreWriter


def plural(n: int, noun: str) -> str:
    """``"1 block"``, ``"2 blocks"``.

    Parameters
    ----------
    n : int
        The count.
    noun : str
        The singular noun; the plural adds "s".

    Returns
    -------
    str
        ``"<n> <noun>"`` or ``"<n> <noun>s"``.
    """
    return f"{n} {noun}{'' if n == 1 else 's'}"


@dataclass(frozen=True)
class RunSummary:
    """What a run of a plain study did and what its store holds."""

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
    blocks_past_stop: int = 0  # blocks a stopping rule left out (not computed, not counted)

    @property
    def complete(self) -> bool:
        return self.realizations_done == self.realizations_total

    def line(self) -> str:
        """The one-line report ``pipeline run`` prints at the end.

        Returns
        -------
        str
            Name, realizations done / total, grid points, complete or INCOMPLETE, the store; what
            this run computed (blocks, realizations, seconds, rate, workers) or that nothing was
            left to compute; and how the stopping rule ended, if there is one.
        """
        rate = self.realizations_computed / self.seconds if self.seconds > 0 else 0.0
        state = "complete" if self.complete else "INCOMPLETE"
        head = (f"{self.name}: {self.realizations_done}/{self.realizations_total} realizations "
                f"({plural(self.points, 'grid point')}) {state} in {self.store}; ")
        past = (f", {self.blocks_past_stop} past the stop" if self.blocks_past_stop else "")
        if not self.blocks_computed and not self.workers:
            return head + (f"nothing to compute ({plural(self.blocks_skipped, 'block')} "
                           f"already done{past})" + self._stop_text())
        who = plural(self.workers, "worker") if self.workers else "in process"
        return head + (f"this run: {plural(self.blocks_computed, 'block')}, "
                       f"{plural(self.realizations_computed, 'realization')} in "
                       f"{self.seconds:.1f} s ({rate:.1f} realizations/s, {who}), "
                       f"{plural(self.blocks_skipped, 'block')} already done{past}"
                       ) + self._stop_text()

    def _stop_text(self) -> str:
        if not self.stopping:
            return ""
        if len(self.stopping) == 1:
            return f"; {self.stopping[0]}"
        early = sum(s.startswith("stopped at") for s in self.stopping)
        return (f"; stopping rule: {early} of {len(self.stopping)} grid points stopped early "
                "(pipeline info shows each)")


#: the smallest part of a split block: this fraction of ``block_size`` (rounded up)
PART_FRACTION = 16


class BlockPlan:
    """The tasks of whole blocks, as submitted: whole, or in parts (the module docstring).

    Parameters
    ----------
    block_size : int
        The store's block (chunk) size.
    queued : int
        Realizations of the whole blocks queued, not yet taken (:meth:`take` counts them
        down; an over-estimate only splits less).
    """

    def __init__(self, block_size: int, queued: int) -> None:
        self.block_size = block_size
        self.min_part = max(1, math.ceil(block_size / PART_FRACTION))
        self.queued = queued
        #: worker threads the tasks run on (0: in this process); the engine sets it
        self.workers = 1
        self._block: BlockTask | None = None  # the block being split
        self._next = 0  # its next realization to submit
        self._size = 0  # the size of its next part (first block: doubling)
        self._first = True  # the run's first block not taken yet

    def pending_split(self) -> bool:
        """Whether a block's parts remain to be submitted."""
        return self._block is not None

    def add(self, task: BlockTask) -> None:
        """Start submitting a whole block (taken from the queue)."""
        n = task.stop - task.start
        self.queued = max(self.queued - n, 0)
        self._block, self._next = task, task.start
        # the run's first block in doubling parts on workers (the first tick while the rest
        # are busy); in this process parts would only run one after the other, so whole
        self._size = self.min_part if self._first and self.workers > 0 else n
        self._first = False

    def take(self) -> BlockTask:
        """The next task of the block being submitted: the rest of it, or a part."""
        task = self._block
        assert task is not None
        rest = task.stop - self._next
        size = self._size
        if self.workers > 0:  # the tail: parts of the work left over twice the workers
            left = rest + self.queued
            size = min(size, max(self.min_part, math.ceil(left / (2 * self.workers))))
        if rest - size < self.min_part:  # no sliver left behind
            size = rest
        start = self._next
        self._next += size
        self._size *= 2
        if self._next >= task.stop:
            self._block = None
        if start == task.start and size == task.stop - task.start:
            return task
        return replace(task, start=start, stop=start + size)


class _Parts:
    """The parts of one block received so far."""

    def __init__(self) -> None:
        self.arrays: list[tuple[int, Arrays]] = []
        self.n = 0


def _join(parts: list[tuple[int, Arrays]]) -> Arrays:
    """One block's results from its parts: realization-first arrays concatenated in
    realization order, the timing the first start, the last end and the CPU seconds summed."""
    parts = sorted(parts, key=lambda p: p[0])
    first = parts[0][1]
    out: Arrays = {}
    for name, arr in first.items():
        if name == "_started_unix":
            out[name] = np.array(min(float(p[name]) for _, p in parts))
        elif name == "_finished_unix":
            out[name] = np.array(max(float(p[name]) for _, p in parts))
        elif name == "_cpu_seconds":
            out[name] = np.array(sum(float(p[name]) for _, p in parts))
        else:
            out[name] = np.concatenate([p[name] for _, p in parts], axis=0)
            assert out[name].dtype == arr.dtype
    return out


class PlainMonteCarlo(Sampler):
    """Every realization of every grid point (the default algorithm)."""

    name: ClassVar[str] = "plain"

    @staticmethod
    def runs(rs: ResolvedStudy) -> bool:
        """Any study without ``[rare_event]`` (the stopping rule extends this one)."""
        return rs.study.rare_event is None

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        super().__init__(rs, writer, measures)
        self.blocks = self.realizations = 0
        self.skipped = int(np.count_nonzero(writer.block_counts > 0))  # done before this run
        self.todo: deque[Task] = deque(self._tasks(writer.stopped_at()))
        self.plan = BlockPlan(rs.block_size, sum(t.stop - t.start for t in self.todo
                                                 if isinstance(t, BlockTask)))
        self._parts: dict[tuple[int, int], _Parts] = {}
        self._ticked: dict[tuple[int, int], int] = {}  # realizations of parts on the bar

    def _tasks(self, used: np.ndarray) -> list[Task]:
        rs, w = self.rs, self.writer
        out: list[Task] = []
        fields = rs.factor_fields
        for p in rs.points:
            if w.point_counts[p.index] == 0:
                out.append(PointTask(p, rs.seed, fields, rs.n_loci, self.measures))
        for p in rs.points:
            for b in range(rs.n_blocks):
                if w.block_counts[p.index, b] == 0 and rs.block_range(b)[0] < used[p.index]:
                    start, stop = rs.block_range(b)
                    out.append(BlockTask(p, rs.seed, b, start, stop, fields, self.measures))
        return out

    def realizations_done(self) -> int:
        """Realizations written, up to each grid point's stop."""
        rs, used = self.rs, self.writer.stopped_at()
        ranges = [rs.block_range(b) for b in range(rs.n_blocks)]
        start = np.array([r[0] for r in ranges])[None, :]
        stop = np.minimum(np.array([r[1] for r in ranges])[None, :], used[:, None])
        return int(np.sum((self.writer.block_counts > 0) * np.clip(stop - start, 0, None)))

    def bar_start(self) -> BarStart:
        done = self.realizations_done()
        return BarStart(max(int(self.writer.stopped_at().sum()), done), done, "realization",
                        self.rs.name)

    def left(self) -> int:
        """Realizations this run has left to compute (the blocks queued)."""
        return self.plan.queued

    def set_workers(self, workers: int) -> None:
        """The worker threads the tasks run on (0: in this process): sizes the tail's parts."""
        self.plan.workers = int(workers)

    def next_task(self) -> Task | None:
        if not self.plan.pending_split():
            task = self._next_whole()
            if not isinstance(task, BlockTask):
                return task
            self.plan.add(task)
        return self.plan.take()

    def _next_whole(self) -> Task | None:
        """The next whole block or reference task of the queue (None: none left)."""
        return self.todo.popleft() if self.todo else None

    def receive(self, task: Task, arrays: Arrays) -> None:
        if isinstance(task, BlockTask):
            start, stop = self.rs.block_range(task.block)
            if (task.start, task.stop) != (start, stop):  # a part: the block when complete
                key = (task.point.index, task.block)
                parts = self._parts.setdefault(key, _Parts())
                parts.arrays.append((task.start, arrays))
                parts.n += task.stop - task.start
                if self._counts(task):
                    self._ticked[key] = self._ticked.get(key, 0) + task.stop - task.start
                    self.bar.update(task.stop - task.start)
                if parts.n < stop - start:
                    return
                del self._parts[key]
                task = replace(task, start=start, stop=stop)
                arrays = _join(parts.arrays)
        self._receive_whole(task, arrays)

    def _counts(self, task: BlockTask) -> bool:
        """Whether a part's realizations move the progress bar when it arrives."""
        return True

    def _receive_whole(self, task: Task, arrays: Arrays) -> None:
        """A reference task's results, or a whole block's (its parts joined)."""
        if isinstance(task, PointTask):
            self.writer.write_point(task.point, arrays)
            return
        self._write_block(task, arrays, task.stop - task.start)

    def _write_block(self, task: BlockTask, arrays: Arrays, n: int) -> None:
        self.writer.write_block(task.point, task.block, arrays)
        checkpoint("run:block")
        self.blocks += 1
        self.realizations += n
        ticked = self._ticked.pop((task.point.index, task.block), 0)
        if n > ticked:
            self.bar.update(n - ticked)

    def summary(self, seconds: float, workers: int) -> RunSummary:
        rs = self.rs
        used = self.writer.stopped_at()
        starts = np.array([rs.block_range(b)[0] for b in range(rs.n_blocks)])
        past = int(np.count_nonzero(starts[None, :] >= used[:, None]))
        return RunSummary(
            name=rs.name, store=self.store, points=len(rs.points),
            realizations_total=int(used.sum()), realizations_done=self.realizations_done(),
            blocks_computed=self.blocks, blocks_skipped=self.skipped, blocks_past_stop=past,
            realizations_computed=self.realizations, seconds=seconds, workers=workers,
            stopping=self.stopping_lines())

    def stopping_lines(self) -> tuple[str, ...]:
        """How each grid point's stopping rule ended (none without a stopping rule)."""
        return ()


__all__ = ["PART_FRACTION", "BlockPlan", "PlainMonteCarlo", "RunSummary", "plural"]
