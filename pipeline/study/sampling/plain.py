"""Plain Monte Carlo: every realization of every grid point, block by block.

The tasks are the grid points' reference tasks (the ordered train, the loci) that the store
lacks, then the blocks it lacks, in (point, block) order; each result is written as it
arrives, in any order (a realization's numbers do not depend on its block, its worker or the
order). What persists to resume: the ledger's blocks and points (a rerun submits only what the
ledger lacks, and damaged units, which read as not done).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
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

    def next_task(self) -> Task | None:
        return self.todo.popleft() if self.todo else None

    def receive(self, task: Task, arrays: Arrays) -> None:
        if isinstance(task, PointTask):
            self.writer.write_point(task.point, arrays)
            return
        self._write_block(task, arrays, task.stop - task.start)

    def _write_block(self, task: BlockTask, arrays: Arrays, n: int) -> None:
        self.writer.write_block(task.point, task.block, arrays)
        checkpoint("run:block")
        self.blocks += 1
        self.realizations += n
        self.bar.update(n)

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


__all__ = ["PlainMonteCarlo", "RunSummary", "plural"]
