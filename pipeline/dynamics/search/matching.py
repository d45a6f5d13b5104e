"""Continuation of the slots from one solved speed to the next.

Slot i at point a goes to the candidate j at the new speed of least trapezoid residual
|lambda_j - lambda_i - h (lambda'_i + lambda'_j) / 2|, less the previous interval's
third-derivative term (:func:`match_batch`). The residual of a true pair is
-h^3 (d3 lambda / du3) / 12 + O(h^4); with the previous point taken out, O(h^4).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from pipeline.codes import FloatArray, IntArray
from pipeline.dynamics.eigensolve import Candidates
from pipeline.dynamics.search.points import BATCH, Cand, Point, arange, groups, stack


class MatchReq:
    """A search's request: continue a's slots onto the candidates c (:func:`match_batch`)."""

    __slots__ = ("a", "c", "prev")

    def __init__(self, a: Point, c: Cand, prev: Point | None):
        self.a, self.c, self.prev = a, c, prev


def match_batch(reqs: list[MatchReq]) -> list[tuple[IntArray, FloatArray]]:
    """Slot -> candidate assignments of many requests, those of equal shapes stacked.

    Parameters
    ----------
    reqs
        The requests.

    Returns
    -------
    list of (sel, cost)
        Per request: ``sel`` (n,) the candidate of each slot and ``cost`` (n, m) the residuals.
    """
    out: list[tuple[IntArray, FloatArray]] = [None] * len(reqs)  # type: ignore[list-item]
    keys: list[tuple[int, ...]] = [(q.a.sel.size, q.c.lam.size, int(q.prev is None))
                                   for q in reqs]
    for rows in groups(keys, BATCH):
        for r, res in zip(rows, _match_group([reqs[r] for r in rows]), strict=True):
            out[r] = res
    return out


def _match_group(qs: list[MatchReq]) -> list[tuple[IntArray, FloatArray]]:
    """Requests with equal slot and candidate counts, all with or all without a previous
    point, on (B, ...) stacks."""
    A = stack([q.a.ld for q in qs])  # (B, 2, n): lambda, slope at a
    C = stack([q.c.ld for q in qs])  # (B, 2, m)
    hs = [q.c.u - q.a.u for q in qs]
    h5 = np.array([0.5 * h for h in hs])[:, None]
    base = A[:, 0] + h5 * A[:, 1]
    if qs[0].prev is not None:
        prevs: list[Point] = [q.prev for q in qs]  # type: ignore[misc]
        P = stack([p.ld for p in prevs])
        hps = [q.a.u - p.u for q, p in zip(qs, prevs, strict=True)]
        K = np.array([h**3 / (2 * hp**3) for h, hp in zip(hs, hps, strict=True)])[:, None]
        d3 = K * (2 * (P[:, 0] - A[:, 0]) + np.array(hps)[:, None] * (P[:, 1] + A[:, 1]))
        if all(p.allcx and q.a.allcx for q, p in zip(qs, prevs, strict=True)):
            base = base - d3
        else:
            cx = np.array([p.cx & q.a.cx for q, p in zip(qs, prevs, strict=True)])
            base = base - np.where(cx, d3, 0.0)
    cost = np.abs((C[:, 0] - h5 * C[:, 1])[:, None, :] - base[:, :, None])  # (B, n, m)
    if not math.isfinite(cost.sum()):  # (a slice without inf or nan is left as it is)
        cost[~np.isfinite(cost)] = 1e300
    B, n, m = cost.shape
    r = cost.argmin(axis=2)
    # When every row's minimum is strict and in a column of its own, that is the assignment
    # linear_sum_assignment returns (each row's shortest augmenting path is then its minimum,
    # a free column, and the dual variables of the columns stay 0).
    minima = 0 < n <= m
    if minima:
        lowest = cost <= cost.reshape(B * n, m)[arange(B * n), r.ravel()].reshape(B, n, 1)
        rows = r.tolist()
    out = []
    for b, q in enumerate(qs):
        cb = cost[b]
        if minima and np.count_nonzero(lowest[b]) == n and len(set(rows[b])) == n:
            sel = r[b]
        else:
            sel = _assign(cb)
        if q.c.any_real:
            newly = (~q.a.real & q.c.real[sel]).nonzero()[0]
            if newly.size and m > sel.size:
                sel = _larger_real(sel, newly, q.c.c)
        out.append((sel, cb))
    return out


def _assign(cost: FloatArray) -> IntArray:
    """Rows -> columns of the least total cost (``linear_sum_assignment``)."""
    rows, cols = linear_sum_assignment(cost)
    n = cost.shape[0]
    if rows.size == n:
        return cols
    sel = np.empty(n, dtype=np.intp)
    sel[rows] = cols
    return sel


def _larger_real(sel: IntArray, newly: IntArray, c: Candidates) -> IntArray:
    """A pair that met on the real axis keeps the larger of its two real eigenvalues.

    (The one that can reach 0: label_modes' convention for real pairs.) The partner is the
    unassigned real candidate nearest to the assigned one.
    """
    sel = sel.copy()
    free = np.setdiff1d(np.flatnonzero(c.real), sel)
    for j in newly.tolist():
        if free.size == 0:
            break
        mine = c.lam[sel[j]].real
        k = int(np.argmin(np.abs(c.lam[free].real - mine)))
        if c.lam[free[k]].real > mine:
            sel[j], free[k] = free[k], sel[j]
    return sel


__all__ = ["MatchReq", "match_batch"]
