"""The scan method: the plain check of the searches. max over all eigenvalues of Re lambda(u)
is continuous; its first sign change on a grid of step ``du`` (from u = du on) is refined by
Brent's method to 1e-12. No mode numbers (``mode`` 0)."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from pipeline.codes import ComplexArray, InstabilityKind
from pipeline.dynamics.critical.base import (
    CriticalSpeed,
    CriticalSpeedMethod,
    blank,
    grid_step,
)
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.system import System


class MaxReScan(CriticalSpeedMethod):
    """A ``du`` scan of max Re lambda, then Brent (``n_solves``: the eigenvalue solves).

    Parameters
    ----------
    du : float
        Grid step of the scan.
    """

    name: ClassVar[str] = "scan"

    def __init__(self, *, du: float = 0.01) -> None:
        self.du = grid_step(du)

    def solve(self, system: System, u_max: float) -> CriticalSpeed:
        """Every member scanned on its own.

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
        solver = StateSolver(system.parts)
        out = blank(system.size)
        grid = np.arange(1, int(math.floor(u_max / self.du + 1e-9)) + 1) * self.du
        for i in range(system.size):
            count = [0]

            def eigs(u: ArrayLike, i: int = i,
                     count: list[int] = count) -> ComplexArray:
                uu = np.atleast_1d(np.asarray(u, dtype=float))
                count[0] += uu.size
                # eigenvalues of A^T are those of A
                return np.asarray(np.linalg.eigvals(solver.transposed_state(
                    np.full(uu.size, i), uu)), dtype=complex)

            for s in range(0, grid.size, 50):
                g = grid[s:s + 50]
                pos = np.flatnonzero(eigs(g).real.max(axis=1) > 0)
                if pos.size:
                    k = s + int(pos[0])
                    lo = float(grid[k - 1]) if k > 0 else 0.0

                    def g_max(x: float) -> float:
                        return float(eigs(x)[0].real.max())

                    uc = lo if g_max(lo) >= 0 else brentq(
                        g_max, lo, float(grid[k]), xtol=1e-12, rtol=4 * np.finfo(float).eps)
                    lam = eigs(uc)[0]
                    top = lam[np.argmax(lam.real)]
                    real = abs(top.imag) < 1e-8
                    out["u"][i] = uc
                    out["kind"][i] = (InstabilityKind.DIVERGENCE if real
                                      else InstabilityKind.FLUTTER)
                    out["frequency"][i] = 0.0 if real else abs(top.imag)
                    break
            out["n_solves"][i] = count[0]
        return CriticalSpeed.from_arrays(out, self.name)


__all__ = ["MaxReScan"]
