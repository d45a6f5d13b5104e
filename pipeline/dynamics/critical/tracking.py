"""The tracking method: every branch tracked on a grid of speeds (mode number = rank by
frequency at u = 0) and each sign change of Re lambda refined by Brent's method to
|du| <= 1e-9; the lowest onset wins. About 750 solves per train for u_max = 15: the slow,
independent check of the dense search (:func:`pipeline.dynamics.stability.stability_events`
lists every event it finds)."""

from __future__ import annotations

from typing import ClassVar

from pipeline.codes import InstabilityKind
from pipeline.dynamics.critical.base import (
    CriticalSpeed,
    CriticalSpeedMethod,
    blank,
    grid_step,
)
from pipeline.dynamics.stability import DEFAULT_DU, events_from_branches, grid, track_parts
from pipeline.dynamics.system import System


class GridTracking(CriticalSpeedMethod):
    """Tracking on a grid of step ``du`` with Brent refinement of every onset.

    Parameters
    ----------
    du : float
        Grid step of the tracking scan (the onsets are refined to 1e-9 whatever it is).
    """

    name: ClassVar[str] = "tracking"

    def __init__(self, *, du: float = DEFAULT_DU) -> None:
        self.du = grid_step(du)

    def solve(self, system: System, u_max: float) -> CriticalSpeed:
        """Every member tracked on its own (``n_solves``: the grid and the refinements).

        Parameters
        ----------
        system : System
            The trains.
        u_max : float
            Highest speed scanned.

        Returns
        -------
        CriticalSpeed
        """
        out = blank(system.size)
        speeds = grid(u_max, self.du)
        for i in range(system.size):
            one = system.member(i).parts
            events, solves = events_from_branches(one, track_parts(one, speeds))
            onsets = [e for e in events if e.kind != "coalescence"]
            out["n_solves"][i] = speeds.size + solves
            if onsets:
                e = onsets[0]
                out["u"][i], out["mode"][i], out["frequency"][i] = e.u, e.mode, e.frequency
                out["kind"][i] = InstabilityKind[e.kind.upper()]
        return CriticalSpeed.from_arrays(out, self.name)


__all__ = ["GridTracking"]
