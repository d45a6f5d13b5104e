"""The stopping rule (``[stopping]`` in the study file): plain Monte Carlo that stops each grid
point once a statistic is known well enough.

Each grid point is followed on its own. Its realizations arrive in blocks, in any order; the
rule is evaluated only at the checkpoints n = check_every, 2 check_every, ..., and at the
study's ``realizations`` (the maximum), and only once every realization before the checkpoint
has arrived. At a checkpoint it takes the first n realizations in realization order and
computes the statistic with :class:`pipeline.stats.RunningEstimate` (the same numbers as
``pipeline.results.convergence`` at that n). The point stops at the first checkpoint n >=
``min_realizations`` whose confidence-interval half-width is <= ``target`` (relative:
target x |estimate|); at the maximum it ends with the target unmet. The decision depends on
realizations [0, n) only: every block size, worker count and interruption gives the same n.

After a stop at n the engine submits no block that starts at or after n, writes nothing past
n, and blanks (fill values, ledger entry 0) whatever had already been written past n, so the
store holds exactly the realizations [0, n) of the grid point. The outcome is in the store's
``stopping_realizations``, ``stopping_estimate``, ``stopping_halfwidth`` and
``stopping_target_met`` variables (one value per grid point).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from pipeline.stats import RunningEstimate, statistic
from pipeline.study.definition.config import StoppingRule
from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask
from pipeline.study.sampling.base import BarStart, Task
from pipeline.study.sampling.plain import PlainMonteCarlo
from pipeline.study.store.schema import VARIABLES
from pipeline.study.store.writer import Decision, StoreWriter, blank_rows


def _reads(rule: StoppingRule, group: str) -> tuple[str, ...]:
    return tuple(v for v in statistic(rule.statistic).reads if VARIABLES[v].group == group)


def needed_variables(rule: StoppingRule) -> tuple[str, ...]:
    """Block variables the monitor reads: the statistic's, those of the completion test and,
    for a critical-speed statistic, ``solver_flag`` (which realizations it counts).

    Parameters
    ----------
    rule : StoppingRule
        The study's ``[stopping]`` section.

    Returns
    -------
    tuple[str, ...]
        Store variable names of the block group; ``frequency`` and ``n_solves`` after the
        statistic's, then ``solver_flag`` for a critical-speed statistic.
    """
    counted = ("solver_flag",) if statistic(rule.statistic).needs == "critical_speed" else ()
    return _reads(rule, "block") + ("frequency", "n_solves") + counted


def needed_point_variables(rule: StoppingRule) -> tuple[str, ...]:
    """Point variables (the ordered train's) the statistic reads, fed by ``add_point``.

    Parameters
    ----------
    rule : StoppingRule
        The study's ``[stopping]`` section.

    Returns
    -------
    tuple[str, ...]
        Store variable names of the point group (empty for most statistics).
    """
    return _reads(rule, "point")


def completed_rows(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per realization of a block: complete, as ``pipeline.results.completed`` decides it.

    Parameters
    ----------
    arrays : Mapping[str, numpy.ndarray]
        A block's result arrays, realization first; ``frequency`` (realization, mode) is used if
        present, else ``n_solves`` (realization,).

    Returns
    -------
    numpy.ndarray
        bool, shape (realization,): no NaN frequency in the row (or ``n_solves`` > 0).

    Raises
    ------
    KeyError
        If ``arrays`` has neither ``frequency`` nor ``n_solves``.
    """
    if "frequency" in arrays:
        f = np.asarray(arrays["frequency"], dtype=float)
        return np.asarray(~np.isnan(f.reshape(f.shape[0], -1)).any(axis=1))
    if "n_solves" in arrays:
        return np.asarray(np.asarray(arrays["n_solves"]) > 0)
    raise KeyError("completion: a block result has neither 'frequency' nor 'n_solves'")


class PointMonitor:
    """The stopping rule of one grid point (fed by :meth:`add_block` / :meth:`add_point`)."""

    def __init__(self, rule: StoppingRule, realizations: int, block_size: int, n_cars: int):
        self.rule = rule
        self.statistic = statistic(rule.statistic)
        self.R = realizations
        self.block_size = block_size
        self.n_cars = n_cars
        # per realization, the statistic's block variables (its mode's column)
        self._block = {v: np.full(realizations, np.nan) for v in _reads(rule, "block")}
        self._point_names = _reads(rule, "point")
        self._point: dict[str, float] = {}
        self._done = np.zeros(realizations, dtype=bool)
        n_blocks = math.ceil(realizations / block_size)
        self._arrived = np.zeros(n_blocks, dtype=bool)
        self._prefix_blocks = 0  # blocks [0, this) have all arrived
        every = rule.check_every
        self.checkpoints = sorted({*range(every, realizations + 1, every), realizations})
        self._next = 0
        self._est = RunningEstimate(rule.statistic, rule.confidence)
        self._fed = 0  # realizations [0, this) are in the running estimate
        self.decision: Decision | None = None
        #: the half-width at the last checkpoint and the target it had to meet (the bar's)
        self.halfwidth = math.nan
        self.goal = math.nan

    @property
    def horizon(self) -> int:
        """Realizations this point runs to as far as is known: the decision's n, else the
        next checkpoint (where the rule may stop it)."""
        if self.decision is not None:
            return self.decision.n
        return self.checkpoints[self._next] if self._next < len(self.checkpoints) else self.R

    @property
    def stop(self) -> int:
        """Realizations this point uses: the decision's n, else all of them (so far)."""
        return self.decision.n if self.decision is not None else self.R

    def add_block(self, start: int, stop: int, arrays: Mapping[str, np.ndarray]) -> None:
        """A block's results (realizations [start, stop)), as the kernel returns them.

        Parameters
        ----------
        start, stop : int
            The block's realizations, [start, stop).
        arrays : Mapping[str, numpy.ndarray]
            The block's result arrays, realization first; must hold the statistic's block
            variables and ``frequency`` or ``n_solves`` (:func:`completed_rows`).

        Raises
        ------
        KeyError
            If a variable the statistic reads, or both completion variables, are missing.
        """
        col = None if self.rule.mode is None else self.rule.mode - 1
        for name, values in self._block.items():
            a = np.asarray(arrays[name], dtype=float)
            values[start:stop] = a if col is None else a[:, col]
        # a failed search is not counted by a critical-speed statistic (as in summarize)
        self._done[start:stop] = self.statistic.counted(arrays, completed_rows(arrays))
        self._arrived[start // self.block_size] = True
        while self._prefix_blocks < self._arrived.size and self._arrived[self._prefix_blocks]:
            self._prefix_blocks += 1

    def add_point(self, arrays: Mapping[str, np.ndarray]) -> None:
        """The grid point's reference results (the ordered train's), when the statistic reads
        them.

        Parameters
        ----------
        arrays : Mapping[str, numpy.ndarray]
            The point task's result arrays; only the statistic's point variables are kept (their
            first value).
        """
        for name in self._point_names:
            if name in arrays:
                self._point[name] = float(np.asarray(arrays[name]).reshape(-1)[0])

    def _arrived_upto(self) -> int:
        return min(self._prefix_blocks * self.block_size, self.R)

    def advance(self) -> Decision | None:
        """Evaluate every checkpoint that the arrived prefix covers; the decision, if any.

        Checkpoints run in order (every ``check_every`` realizations, and the last one) once every
        block up to them has arrived and the point variables the statistic reads are in.

        Returns
        -------
        Decision or None
            The decision once the target is met (at or after ``min_realizations``) or the last
            checkpoint is reached; None while undecided. Once made it is returned unchanged.
        """
        while self.decision is None and self._next < len(self.checkpoints):
            c = self.checkpoints[self._next]
            if c > self._arrived_upto() or len(self._point) < len(self._point_names):
                break
            seg = {name: values[self._fed:c] for name, values in self._block.items()}
            x = self.statistic.compute({**seg, **self._point}, self.n_cars)
            self._est.extend(x, self._done[self._fed:c])
            self._fed = c
            est, lo, hi, n = self._est.value()
            half = 0.5 * (hi - lo)
            goal = self.rule.target * (abs(est) if self.rule.relative else 1.0)
            minimum = self.rule.min_realizations or 0
            met = c >= minimum and n > 0 and math.isfinite(half) and half <= goal
            self.halfwidth, self.goal = half, goal
            if met or c == self.R:
                self.decision = Decision(c, est, half, bool(met))
            self._next += 1
        return self.decision


def describe(rule: StoppingRule, d: Decision) -> str:
    """One line on how a grid point ended.

    Parameters
    ----------
    rule : StoppingRule
        The study's ``[stopping]`` section.
    d : Decision
        The point's decision.

    Returns
    -------
    str
        "stopped at n realizations: ..." when the target was met, else "ran all n realizations
        without meeting the target: ...", with the estimate and CI half-width.
    """
    what = rule.statistic + (f" (mode {rule.mode})" if rule.mode is not None else "")
    goal = f"{rule.target:g}" + (" x |estimate|" if rule.relative else "")
    if d.met:
        return (f"stopped at {d.n} realizations: {what} = {d.estimate:.6g} +- {d.halfwidth:.3g} "
                f"({rule.confidence:.0%} CI half-width <= {goal})")
    return (f"ran all {d.n} realizations without meeting the target: {what} = "
            f"{d.estimate:.6g} +- {d.halfwidth:.3g} (target {goal})")


class StoppingMonteCarlo(PlainMonteCarlo):
    """Plain Monte Carlo with the study's stopping rule, one monitor per grid point: a block
    that starts at or after a point's stop is not submitted (nor written if in flight), one
    that straddles it is written with the rows past the stop blank. What persists to resume:
    the ledger's blocks and points, and each point's decision (``stopping_*``); a point without
    a decision is caught up from its stored blocks."""

    name: ClassVar[str] = "stopping"

    @staticmethod
    def runs(rs: ResolvedStudy) -> bool:
        """A study with ``[stopping]``."""
        return rs.study.rare_event is None and rs.study.stopping is not None

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        super().__init__(rs, writer, measures)
        self.monitors = self._monitors()

    def _monitors(self) -> dict[int, PointMonitor]:
        """One monitor per grid point, caught up with what the store holds.

        A stored decision is taken as it is (and its trim repeated: a run killed between the
        decision and the trim leaves data past the stop); otherwise the written blocks are
        fed in and the checkpoints they cover are evaluated now.
        """
        rs, writer = self.rs, self.writer
        rule = rs.study.stopping
        assert rule is not None
        out: dict[int, PointMonitor] = {}
        stored = writer.read_stop()
        names = [n for n in needed_variables(rule) if n in writer.specs]
        for p in rs.points:
            mon = PointMonitor(rule, rs.realizations, rs.block_size, p.base.n_sites)
            out[p.index] = mon
            decided = stored[p.index]
            if decided is not None:
                mon.decision = decided
                writer.trim(p, decided.n)
                continue
            blocks = np.flatnonzero(writer.block_counts[p.index] > 0)
            if blocks.size:
                values = writer.read_block_variables(p, names)
                for b in blocks.tolist():
                    start, stop = rs.block_range(b)
                    mon.add_block(start, stop, {k: v[start:stop] for k, v in values.items()})
            if writer.point_counts[p.index] > 0:
                mon.add_point(writer.read_point_variables(p, list(needed_point_variables(rule))))
            self._decide(p, mon)
        return out

    def _decide(self, point: StudyPoint, mon: PointMonitor) -> Decision | None:
        """Evaluate the checkpoints now covered; record (and apply) a decision when one falls."""
        if mon.decision is not None:
            return None
        d = mon.advance()
        if d is not None:
            self.writer.write_stop(point, d.n, d.estimate, d.halfwidth, d.met)
        return d

    def bar_start(self) -> BarStart:
        # the bar runs to the next checkpoints, not to the maximum
        done = self.realizations_done()
        total = sum(m.horizon for m in self.monitors.values())
        return BarStart(max(total, done), done, "realization", self.rs.name)

    def _next_whole(self) -> Task | None:
        while self.todo:
            task = self.todo.popleft()
            mon = self.monitors[task.point.index]
            if isinstance(task, BlockTask) and task.start >= mon.stop:
                continue  # past the stop: asked at submission
            return task
        return None

    def _counts(self, task: BlockTask) -> bool:
        return task.start < self.monitors[task.point.index].stop

    def _receive_whole(self, task: Task, arrays: Arrays) -> None:
        mon = self.monitors[task.point.index]
        if isinstance(task, PointTask):
            self.writer.write_point(task.point, arrays)
            mon.add_point(arrays)
            self._after(task.point, mon)
            return
        if task.start >= mon.stop:
            return  # in flight when the point stopped: past the stop, not written
        if task.stop > mon.stop:
            arrays = blank_rows(self.writer.specs, arrays, mon.stop - task.start)
        self._write_block(task, arrays, min(task.stop, mon.stop) - task.start)
        if mon.decision is None:
            mon.add_block(task.start, task.stop, arrays)
            self._after(task.point, mon)

    def _after(self, point: StudyPoint, mon: PointMonitor) -> None:
        self._decide(point, mon)
        total = max(sum(m.horizon for m in self.monitors.values()), int(self.bar.n))
        if total != self.bar.total:
            self.bar.total = total
        self.bar.set_postfix_str(self.postfix(), refresh=False)
        self.bar.refresh()

    def postfix(self) -> str:
        """The bar's note: grid points stopped, and the widest current half-width of the
        others against its target (NaN before the first checkpoint)."""
        open_ = [m for m in self.monitors.values() if m.decision is None]
        stopped = len(self.monitors) - len(open_)
        text = f"{stopped}/{len(self.monitors)} stopped"
        checked = [m for m in open_ if math.isfinite(m.halfwidth)]
        if checked:
            worst = max(checked, key=lambda m: m.halfwidth / m.goal if m.goal else math.inf)
            text += f", half-width {worst.halfwidth:.3g} (target {worst.goal:.3g})"
        elif open_:
            text += f", first check at {min(m.horizon for m in open_)}"
        return text

    def finish(self) -> None:
        """Every point stopped: the rows past the last stop are blank, cut them."""
        if all(m.decision is not None for m in self.monitors.values()):
            self.writer.cut(int(self.writer.stopped_at().max()))

    def stopping_lines(self) -> tuple[str, ...]:
        return tuple(describe(m.rule, m.decision) for m in self.monitors.values()
                     if m.decision is not None)


__all__ = ["Decision", "PointMonitor", "StoppingMonteCarlo", "completed_rows", "describe",
           "needed_point_variables", "needed_variables"]
