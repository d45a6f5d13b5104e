"""Interval assessment: is (a.u, b.u] free of flutter onsets, else where to solve, or the root.

Between two neighbouring speeds every complex branch's Re lambda is the cubic Hermite
polynomial of the end values and slopes, with the error bound of
:func:`pipeline.dynamics.search.hermite.errors`. The interval is safe when no branch's cubic
plus its bound comes within rounding of 0. Otherwise it is split where the danger is: at the
Hermite root of a sign change (a Newton step that uses both ends) until the root is within
``DELTA_CONV`` of a solved speed (relative below ``U_REF``: :func:`tolerance_scale`), or where
a branch comes closest to the axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.codes import BoolArray, FloatArray
from pipeline.dynamics.search.hermite import (
    HM0,
    HM1,
    TGRID,
    TPOW_T,
    W_COL,
    errors,
    first_root,
)
from pipeline.dynamics.search.points import BATCH, Point, groups, stack

DELTA_CONV = 3e-5  # a root is accepted this close to a solved speed (error ~ C delta^2)
H_MIN = 1e-7  # shortest interval that is still split
#: DELTA_CONV and H_MIN hold from this speed up; below it they shrink in proportion to u
#: (DELTA_CONV / U_REF = 1e-5 relative), so that u has the same relative accuracy near u = 0
U_REF = 3.0
#: ... down to this speed (the absolute floor of both, far below any onset of interest)
U_FLOOR = 1e-12


def tolerance_scale(u: float) -> float:
    """Factor on DELTA_CONV and H_MIN at speed u: 1 from U_REF up, u / U_REF below it.

    Parameters
    ----------
    u
        The speed (of the root, or of the interval's end).

    Returns
    -------
    float
        The factor, in [U_FLOOR / U_REF, 1].
    """
    return 1.0 if u >= U_REF else max(u, U_FLOOR) / U_REF


@dataclass
class Decision:
    """Verdict on an interval: ``kind`` "safe", "split" (solve at ``u``) or "root"
    (the onset at ``u`` on ``slot``, -1 if no slot accounts for it, with its ``frequency``)."""

    kind: str  # "safe" | "split" | "root"
    u: float = math.nan
    slot: int = -1
    frequency: float = math.nan


SAFE = Decision("safe")


class AssessReq:
    """A search's request: assess the interval [a, b] (:func:`assess_batch`); ``nb`` is the
    neighbouring point for the error estimate, ``at_div``: b is the divergence speed."""

    __slots__ = ("a", "b", "nb", "at_div")

    def __init__(self, a: Point, b: Point, nb: Point | None, at_div: bool):
        self.a, self.b, self.nb, self.at_div = a, b, nb, at_div


def assess_batch(reqs: list[AssessReq]) -> list[Decision]:
    """Assessments of many intervals: the safety test stacked (equal slot counts), the rest
    per interval where a branch comes near the axis.

    Parameters
    ----------
    reqs
        The requests.

    Returns
    -------
    list of Decision
        One per request.
    """
    out: list[Decision] = [SAFE] * len(reqs)
    for rows in groups([(q.a.sel.size,) for q in reqs], BATCH):
        for r, res in zip(rows, _assess_group([reqs[r] for r in rows]), strict=True):
            out[r] = res
    return out


def _assess_group(qs: list[AssessReq]) -> list[Decision]:
    B, n = len(qs), qs[0].a.sel.size
    hs = [q.b.u - q.a.u for q in qs]
    floor = np.maximum(stack([q.a.fl for q in qs]), stack([q.b.fl for q in qs]))
    X = np.array([p.rs for q in qs for p in (q.a, q.b)]).reshape(B, 4, n)  # r0, s0, r1, s1
    partial = [b for b, q in enumerate(qs) if not (q.a.allcx and q.b.allcx)]
    is_partial = set(partial)
    cxs = []
    for b in partial:
        cx = qs[b].a.cx & qs[b].b.cx
        X[b][:, ~cx] = [[-1.0], [0.0], [-1.0], [0.0]]  # real or undefined: not a candidate
        cxs.append(cx)
    c = (HM0 + np.array(hs)[:, None, None] * HM1) @ X
    err = errors([(q.a, q.b, q.nb) for q in qs], hs, c[:, 3], True)
    for b, cx in zip(partial, cxs, strict=True):
        err[b][~cx] = 0.0
    F = TPOW_T @ c  # (B, T, n): the cubic plus its error bound on the t grid, per slot
    F += W_COL * err[:, None, :]
    danger = F.max(axis=1) > -floor
    out = []
    for b, (q, near) in enumerate(zip(qs, danger.any(axis=1).tolist(), strict=True)):
        cand = q.b.cand
        if near or b in is_partial or cand.unstable_complex or cand.unstable_real:
            out.append(_decide(q.a, q.b, q.at_div, hs[b], floor[b], c[b], F[b], danger[b],
                               b in is_partial))
        else:  # _decide's verdict
            out.append(SAFE)
    return out


def _decide(a: Point, b: Point, at_div: bool, h: float, floor: FloatArray, c: FloatArray,
            F: FloatArray, danger: BoolArray, partial: bool) -> Decision:
    """The assessment of [a, b] from the Hermite cubics c (4, n) and their bounds F (T, n)."""
    r1 = b.re
    h_min = H_MIN * tolerance_scale(b.u)
    if not np.count_nonzero(danger):
        # a branch that became real inside and is positive, or any positive eigenvalue that
        # no slot accounts for: bisect (the Hermite model does not hold there)
        stray = b.cand.unstable_complex or (b.cand.unstable_real and not at_div)
        if stray or (partial and np.count_nonzero((a.real != b.real) & (r1 > floor))):
            if h < h_min:
                return Decision("root", b.u, -1, 0.0)
            return Decision("split", 0.5 * (a.u + b.u), -1)  # bisect
        return SAFE
    F += floor
    sign = danger & (r1 > -floor)  # a branch within rounding of 0 at b has its root there
    roots = sign.nonzero()[0]
    t_root = {int(j): first_root(c[:, j]) for j in roots}
    if h < h_min:
        if not t_root:
            return SAFE
        j = min(t_root, key=t_root.__getitem__)
        return Decision("root", a.u + t_root[j] * h, j, _imag_at(a, b, j, t_root[j], h))
    bumps = (danger & ~sign).nonzero()[0]
    first_danger = (F[:, bumps] > 0).argmax(axis=0) if bumps.size else np.zeros(0, int)
    bump_first = float(TGRID[first_danger.min()]) if bumps.size else math.inf
    if t_root:
        j = min(t_root, key=t_root.__getitem__)
        tr = t_root[j]
        if bump_first > tr:
            ur = a.u + tr * h
            if min(tr, 1 - tr) * h <= DELTA_CONV * tolerance_scale(ur):
                return Decision("root", ur, j, _imag_at(a, b, j, tr, h))
            return Decision("split", ur, j)  # at the root
    # a branch comes near the axis without a sign change at b: solve where it comes closest
    jb = int(bumps[first_danger.argmin()])
    tm = min(max(float(TGRID[F[:, jb].argmax()]), 0.05), 0.95)
    return Decision("split", a.u + tm * h, jb)  # at the bump


def _imag_at(a: Point, b: Point, j: int, t: float, h: float) -> float:
    """|Im lambda| of slot j at t on [a, b] (its Hermite cubic): the onset frequency."""
    f0, f1 = a.lam.imag[j], b.lam.imag[j]
    g0, g1 = h * a.dlam.imag[j], h * b.dlam.imag[j]
    dd = f1 - f0
    v = f0 + g0 * t + (3 * dd - 2 * g0 - g1) * t**2 + (-2 * dd + g0 + g1) * t**3
    return float(abs(v))


__all__ = ["DELTA_CONV", "H_MIN", "SAFE", "U_FLOOR", "U_REF", "AssessReq", "Decision",
           "assess_batch", "tolerance_scale"]
