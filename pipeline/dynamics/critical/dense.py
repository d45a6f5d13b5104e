"""The dense method: the adaptive critical-speed search of :mod:`pipeline.dynamics.search` on
the solver's dense parts (4n x 4n first-order eigen-solves, about ten per train), every member
of the batch searched in lock-step and each independent of the others."""

from __future__ import annotations

from typing import ClassVar

from pipeline.dynamics.critical.base import CriticalSpeed, CriticalSpeedMethod
from pipeline.dynamics.search import DEFAULT_OPTIONS, SearchOptions, as_arrays, search_parts
from pipeline.dynamics.system import System


class DenseSearch(CriticalSpeedMethod):
    """The adaptive search on dense parts (every model with flow; ``"auto"`` picks it up to
    the windowed method's threshold).

    Parameters
    ----------
    search : SearchOptions
        Budgets and acceptance of the search.
    """

    name: ClassVar[str] = "dense"

    def __init__(self, *, search: SearchOptions = DEFAULT_OPTIONS) -> None:
        self.options = search

    @classmethod
    def suits(cls, system: System) -> bool:
        """Always: the fallback of ``"auto"``."""
        return True

    def solve(self, system: System, u_max: float) -> CriticalSpeed:
        """The adaptive search of every member (see :mod:`pipeline.dynamics.search`).

        Parameters
        ----------
        system : System
            The trains.
        u_max : float
            Highest speed searched.

        Returns
        -------
        CriticalSpeed
        """
        return CriticalSpeed.from_arrays(
            as_arrays(search_parts(system.parts, u_max, options=self.options)), self.name)


__all__ = ["DenseSearch"]
