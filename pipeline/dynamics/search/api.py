"""Entry point of the critical-speed search on pre-assembled matrix parts (the dense method of
:mod:`pipeline.dynamics.critical` calls it; so do the windowed method's window searches)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.search.driver import Search, drive, search
from pipeline.dynamics.search.options import DEFAULT_OPTIONS, SearchOptions, SearchResult
from pipeline.dynamics.search.start import divergence_speeds, modal_start
from pipeline.model.base import MatrixParts


def check_u_max(u_max: float) -> None:
    """ValueError unless ``u_max`` is a finite number > 0.

    Parameters
    ----------
    u_max : float
        Highest speed searched.
    """
    if not (math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")


def search_parts(parts: MatrixParts, u_max: float = 15.0, *, h_init: float | None = None,
                 options: SearchOptions = DEFAULT_OPTIONS) -> list[SearchResult]:
    """Critical speed of every member of pre-assembled (possibly reduced) parts.

    Parameters
    ----------
    parts
        Matrix parts of the batch, (B, n, n) each.
    u_max
        Highest speed searched (finite, > 0).
    h_init
        First step from u = 0 (default u_max / 7; at most u_max).
    options
        Budgets and acceptance of the search.

    Returns
    -------
    list of SearchResult
        One per member, in order. Members with a rigid-body mode at u = 0 fail: kind
        ``InstabilityKind.FAILED``, u = nan and ``SearchFlag.DEGENERATE``.
    """
    check_u_max(u_max)
    solver = StateSolver(parts)
    B = parts.M.shape[0]
    starts, bad = modal_start(parts)
    u_div = divergence_speeds(parts, u_max)
    zero_tol = 1e-10 * solver.scale(u_max)  # |lambda| of the divergence root at u_div
    h0 = u_max / 7 if h_init is None else min(float(h_init), u_max)
    searches: dict[int, Search] = {
        i: search(solver, i, u_max, h0, starts[i], float(u_div[i]), float(zero_tol[i]), options)
        for i in range(B) if not bad[i]}
    res = drive(searches, solver)
    return [res[i] if i in res else SearchResult.found(math.nan, InstabilityKind.NONE, 0,
                                                       math.nan, 1, SearchFlag.DEGENERATE)
            for i in range(B)]


def as_arrays(results: list[SearchResult]) -> dict[str, NDArray[np.generic]]:
    """Search results as arrays over the batch.

    Parameters
    ----------
    results
        One result per member.

    Returns
    -------
    dict
        ``u``, ``kind`` (int8, :class:`~pipeline.codes.InstabilityKind`), ``mode``,
        ``frequency``, ``n_solves`` and ``flag`` (int8, :class:`~pipeline.codes.SearchFlag`).
    """
    return {
        "u": np.array([r.u for r in results], dtype=float),
        "kind": np.array([r.kind for r in results], dtype=np.int8),
        "mode": np.array([r.mode for r in results], dtype=np.int64),
        "frequency": np.array([r.frequency for r in results], dtype=float),
        "n_solves": np.array([r.n_solves for r in results], dtype=np.int64),
        "flag": np.array([r.flag for r in results], dtype=np.int8),
    }


__all__ = ["as_arrays", "check_u_max", "search_parts"]
