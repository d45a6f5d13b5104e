"""The optional Monte Carlo stopping rule of a study (``[stopping]`` in the study file).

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
from dataclasses import dataclass

import numpy as np

from pipeline.stats import RunningEstimate, statistic
from pipeline.study.definition.config import StoppingRule
from pipeline.study.store.schema import VARIABLES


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


@dataclass(frozen=True)
class Decision:
    """How a grid point ended: ``n`` realizations used, the estimate and half-width there."""

    n: int
    estimate: float
    halfwidth: float
    met: bool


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


__all__ = ["Decision", "PointMonitor", "completed_rows", "describe", "needed_point_variables",
           "needed_variables"]
