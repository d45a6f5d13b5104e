"""The lock-step driver: each realization's search is a generator, all advance together.

A search keeps a sorted list of solved speeds (:class:`~pipeline.dynamics.search.points.Point`)
and a prefix of it verified free of onsets. It yields the next speed it needs, or a request
(a match, an interval assessment, a step, a mode-path check) and receives the answer.
:func:`drive` answers the requests of all searches in batches of their kind and solves all
pending speeds of one round in one batched eigen-solve. Every batched step gives each request
the numbers it would get alone, so the results do not depend on the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from typing import Any

import numpy as np

from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.search.assess import AssessReq, assess_batch
from pipeline.dynamics.search.matching import MatchReq, match_batch
from pipeline.dynamics.search.options import SearchOptions, SearchResult
from pipeline.dynamics.search.paths import PathReq, path_batch
from pipeline.dynamics.search.points import Cand, Point, cands
from pipeline.dynamics.search.start import label_start
from pipeline.dynamics.search.step import StepReq, step_batch

# what a search yields: a speed to solve (float) or a request answered by the driver
Request = MatchReq | AssessReq | StepReq | PathReq
Req = float | Request
Search = Generator[Req, Any, SearchResult]

_BATCHED: dict[type, Callable[[list[Any]], list[Any]]] = {
    MatchReq: match_batch, AssessReq: assess_batch, StepReq: step_batch, PathReq: path_batch}


def search(solver: StateSolver, i: int, u_max: float, h_init: float, start: Point | None,
           u_div: float, zero_tol: float, options: SearchOptions) -> Search:
    """The search for member i: yields speeds and receives their candidates (:class:`Cand`),
    or yields requests and receives the answers (see :func:`drive`); returns its result.

    Parameters
    ----------
    solver
        The batch's eigen-solver (for the residual check of the critical pair).
    i
        The member.
    u_max
        Highest speed searched.
    h_init
        First step from u = 0.
    start
        The u = 0 point (None: solve at u = 0 and label the modes there).
    u_div
        The member's divergence speed (inf if none up to u_max).
    zero_tol
        |lambda| accepted as 0 at u_div.
    options
        Budgets and acceptance.

    Returns
    -------
    generator
        Its return value (``StopIteration.value``) is the member's :class:`SearchResult`.
    """
    flag = SearchFlag(0)
    if start is None:
        start, ok = label_start((yield 0.0))
        if not ok:
            flag |= SearchFlag.DEGENERATE
    n_solves = 2  # the u = 0 solve and the small divergence solve
    u_lim = min(u_max, u_div)
    pts: list[Point] = [start]
    k = 0  # (pts[0].u, pts[k].u] is verified free of onsets
    mode_fixes = 0
    checked: set[tuple[float, ...]] = set()
    none = InstabilityKind.NONE
    while True:
        if n_solves >= options.max_solves:
            return SearchResult.found(math.nan, none, 0, math.nan, n_solves,
                                      flag | SearchFlag.BRACKET)
        if k == len(pts) - 1:
            if pts[k].u < u_lim:
                hn = h_init if len(pts) == 1 else (yield StepReq(pts[-3:]))
                un = min(pts[k].u + hn, u_lim)
                if u_lim - un < 1e-3 * hn:
                    un = u_lim
                cd = yield un
                n_solves += 1
                sel, cost = yield MatchReq(pts[k], cd, pts[k - 1] if k > 0 else None)
                pts.append(Point(cd, sel, cost))
                continue
            if u_lim == u_max and u_div > u_max:
                return SearchResult.found(math.nan, none, 0, math.nan, n_solves, flag)
            # divergence at u_div = pts[-1].u
            last = pts[-1]
            z = int(np.argmin(np.abs(last.cand.lam)))  # the eigenvalue at 0
            mine = np.flatnonzero(last.sel == z)
            if mine.size:
                j = int(mine[0])
                fix = yield PathReq(pts, j, len(pts) - 1, checked)
            else:  # no branch was continued onto it: resolve the last step
                real = np.flatnonzero(last.real)
                j = int(real[np.argmin(np.abs(last.lam[real]))]) if real.size else -1
                fix = (len(pts) - 2, 0.5 * (pts[-2].u + last.u))
            onset = (u_div, InstabilityKind.DIVERGENCE, 0.0, last, z)
        else:
            a, b = pts[k], pts[k + 1]
            nb = pts[k - 1] if k > 0 else (pts[k + 2] if k + 2 < len(pts) else None)
            d = yield AssessReq(a, b, nb, b.u >= u_div - 1e-12)
            if d.kind == "safe":
                k += 1
                continue
            if d.kind == "split":
                cand = yield d.u if a.u < d.u < b.u else 0.5 * (a.u + b.u)
                n_solves += 1
                yield from _insert(pts, k + 1, cand)
                continue
            j = d.slot
            if j < 0:
                return SearchResult.found(d.u, InstabilityKind.FLUTTER, 0, math.nan, n_solves,
                                          flag | SearchFlag.BRACKET)
            fix = yield PathReq(pts, j, k + 1 if abs(b.u - d.u) < abs(a.u - d.u) else k, checked)
            near = a if abs(a.u - d.u) <= abs(b.u - d.u) else b
            if near.cand.vr is None:  # the u = 0 point of the symmetric start: no vectors
                near = b
            onset = (d.u, InstabilityKind.FLUTTER, d.frequency, near, int(near.sel[j]))
        # an onset: the critical branch's continuation must be unambiguous up to it
        if fix is not None and mode_fixes < options.max_mode_fixes:
            m, um = fix
            mode_fixes += 1
            cand = yield um
            n_solves += 1
            yield from _insert(pts, m + 1, cand)
            k = m
            continue
        if fix is not None:
            flag |= SearchFlag.AMBIGUOUS
        u_on, kind, freq, at, c = onset
        if kind == InstabilityKind.DIVERGENCE:
            bad = abs(at.cand.lam[c]) > zero_tol
        else:
            bad = solver.residual(i, at.cand, c) > options.resid_max
        if bad:
            flag |= SearchFlag.RESIDUAL
        return SearchResult.found(u_on, kind, j + 1, freq, n_solves, flag)


def _insert(pts: list[Point], pos: int, cd: Cand) -> Generator[Req, Any, None]:
    """Insert a solved speed at pts[pos] and re-continue the branches to its right."""
    sel, cost = yield MatchReq(pts[pos - 1], cd, pts[pos - 2] if pos >= 2 else None)
    pts.insert(pos, Point(cd, sel, cost))
    for m in range(pos + 1, len(pts)):
        sel, cost = yield MatchReq(pts[m - 1], pts[m].cd, pts[m - 2] if m >= 2 else None)
        pts[m].cost = cost
        if sel.shape == pts[m].sel.shape and not (sel != pts[m].sel).any():
            break
        pts[m].set_sel(sel)


def drive(searches: dict[int, Search], solver: StateSolver) -> dict[int, SearchResult]:
    """Run the searches in lock-step: one batched solve per round for all pending speeds.

    Between solves the searches' other requests are answered in batches of their kind until
    every search waits for a solve.

    Parameters
    ----------
    searches
        Member index -> its search (:func:`search`).
    solver
        The batch's eigen-solver.

    Returns
    -------
    dict
        Member index -> its result.
    """
    results: dict[int, SearchResult] = {}
    speeds: dict[int, float] = {}
    work: dict[type, list[tuple[int, Request]]] = {}

    def send(i: int, value: object) -> None:
        try:
            req = searches[i].send(value)
        except StopIteration as stop:
            results[i] = stop.value
            return
        if isinstance(req, float):
            speeds[i] = req
        else:
            work.setdefault(type(req), []).append((i, req))

    for i in searches:
        send(i, None)
    while work or speeds:
        while work:
            batches = list(work.items())
            work.clear()
            for kind, items in batches:
                answers = _BATCHED[kind]([req for _, req in items])
                for (i, _), ans in zip(items, answers, strict=True):
                    send(i, ans)
        if speeds:
            idx = np.array(sorted(speeds), dtype=np.intp)  # ascending, as every round
            u = np.array([speeds[i] for i in idx.tolist()], dtype=float)
            speeds.clear()
            for i, c in zip(idx.tolist(), cands(solver.solve(idx, u)), strict=True):
                send(i, c)
    return results


__all__ = ["Req", "Search", "drive", "search"]
