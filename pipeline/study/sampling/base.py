"""The one interface of a sampling algorithm, and what the engine hands it.

A study is its definition (:mod:`pipeline.study.definition`), a sampling algorithm and a store
(:mod:`pipeline.study.store`). An algorithm is a :class:`Sampler`: built on the store a run
writes (:class:`~pipeline.study.store.writer.StoreWriter`), it first catches up with what the
store holds (what it persisted to resume: the ledger's units and their data), then the engine
(:mod:`pipeline.study.running.engine`) asks it for the next task to evaluate
(:meth:`Sampler.next_task`: a task, or None to wait for the results in flight), hands it every
result as it arrives (:meth:`Sampler.receive`, which writes through the store writer) and,
when nothing is left to submit or in flight, lets it write its last values
(:meth:`Sampler.finish`). The scheduler, the lock, the writer, the progress bar, resume and
``pipeline verify`` exist once and serve every algorithm.

The algorithms, one file each (the table is :data:`pipeline.study.sampling.SAMPLERS`):
plain Monte Carlo (:mod:`.plain`), the stopping rule (:mod:`.stopping`), subset simulation
with its importance stage (:mod:`.subset`) and active learning on a Gaussian-process surrogate
(:mod:`.active`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Protocol

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask
from pipeline.study.store.writer import StoreWriter

Task = BlockTask | PointTask


class Bar(Protocol):
    """What an algorithm asks of the progress bar (tqdm's methods)."""

    n: float
    total: float | None

    def update(self, n: float = 1) -> object: ...

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None: ...

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None: ...

    def refresh(self) -> None: ...


class NoBar:
    """The progress bar of an algorithm nobody watches."""

    n: float = 0
    total: float | None = None

    def update(self, n: float = 1) -> object:
        self.n += n
        return None

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        return None

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        return None

    def refresh(self) -> None:
        return None


@dataclass(frozen=True)
class BarStart:
    """Where the progress bar starts: ``total`` (None: unknown), ``initial``, the ``unit``
    counted and its ``desc``."""

    total: int | None
    initial: int
    unit: str
    desc: str


class Summary(Protocol):
    """What a run reports: ``complete`` and the one line ``pipeline run`` prints."""

    @property
    def complete(self) -> bool: ...

    def line(self) -> str: ...


class Sampler(ABC):
    """A sampling algorithm (the module docstring says what the engine asks of it).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    writer : StoreWriter
        The store the run writes, prepared (created or reopened) by the engine.
    measures : bool
        Whether the localization measures are computed with the modes.
    """

    name: ClassVar[str]

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        self.rs, self.writer, self.measures = rs, writer, measures
        self.bar: Bar = NoBar()
        #: the store as the caller named it (the engine sets it; summaries print it)
        self.store: Path = writer.path

    @staticmethod
    @abstractmethod
    def runs(rs: ResolvedStudy) -> bool:
        """Whether this algorithm runs the study (the engine takes the first of
        :data:`pipeline.study.sampling.SAMPLERS` that does)."""

    @abstractmethod
    def bar_start(self) -> BarStart:
        """Where the progress bar starts (after catching up with the store)."""

    @abstractmethod
    def next_task(self) -> Task | None:
        """The next task to submit, or None: nothing to submit until a result in flight
        arrives (or, with nothing in flight, the algorithm is done)."""

    @abstractmethod
    def receive(self, task: Task, arrays: Arrays) -> None:
        """One task's results (written to the store here).

        Parameters
        ----------
        task : Task
            The task.
        arrays : dict
            Its results (:func:`pipeline.study.running.kernel.run_task`).
        """

    def set_workers(self, workers: int) -> None:  # noqa: B027 (a hook)
        """The worker threads the tasks run on (0: in this process), as soon as known (the
        engine calls it before the first task, with its guess, and once the executor runs);
        default: not used."""

    def finish(self) -> None:  # noqa: B027 (a hook: most algorithms write nothing more)
        """Write what comes after the last result (default: nothing)."""

    def postfix(self) -> str:
        """The progress bar's note (default: none)."""
        return ""

    @abstractmethod
    def summary(self, seconds: float, workers: int) -> Summary:
        """What this run did and what the store holds now.

        Parameters
        ----------
        seconds : float
            The run's wall time.
        workers : int
            Dask workers (0: in process).

        Returns
        -------
        Summary
        """


__all__ = ["Bar", "BarStart", "NoBar", "Sampler", "Summary", "Task"]
