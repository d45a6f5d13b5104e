"""Step control: the next speed from the last point of a search.

Steps grow by error control on the last interval (the Hermite error allowed per step is
``THETA`` of each branch's distance from 0, growth at most ``RHO_MAX``) and aim at the first
crossing of 0 predicted by the Hermite polynomial through the last two or three points.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.codes import BoolArray, FloatArray
from pipeline.dynamics.search.hermite import TGRID, TGRID_COL, errors
from pipeline.dynamics.search.points import BATCH, Point, groups, stack

RHO_MAX = 2.0  # step growth per step
THETA = 0.1  # Hermite error allowed per step, as a fraction of a branch's distance from 0
_PW = {L: np.arange(2 * L) for L in (2, 3)}
_PW1 = {L: np.maximum(_PW[L] - 1, 0) for L in (2, 3)}


class StepReq:
    """A search's request: the next step from its last point (:func:`step_batch`)."""

    __slots__ = ("use",)

    def __init__(self, use: list[Point]):
        self.use = use  # the last two or three points


def step_batch(reqs: list[StepReq]) -> list[float]:
    """Next steps of many searches, those of equal shapes on stacked arrays.

    Parameters
    ----------
    reqs
        The requests (each with the last two or three points of its search).

    Returns
    -------
    list of float
        The step from each request's last point.
    """
    out = [0.0] * len(reqs)
    live: list[tuple[int, float, BoolArray | None]] = []  # (request, h, cx if not all complex)
    for r, q in enumerate(reqs):
        a, b = q.use[-2], q.use[-1]
        h = b.u - a.u
        cx = None if a.allcx and b.allcx else a.cx & b.cx
        if not b.sel.size or (cx is not None and not np.count_nonzero(cx)):
            out[r] = RHO_MAX * h  # no complex branch to control the error of
        else:
            live.append((r, h, cx))
    # error control on the last interval
    keys: list[tuple[int, ...]] = [(reqs[r].use[-1].sel.size, len(reqs[r].use))
                                   for r, _, _ in live]
    by_live: dict[int, float] = {}
    for g in groups(keys, BATCH):
        for k, h_next in zip(g, _controlled([live[k] for k in g], reqs), strict=True):
            by_live[k] = h_next
    hn = [by_live[k] for k in range(len(live))]
    # aimed at the first predicted crossing, of the slots complex at all points used
    todo: list[tuple[int, list[Point], BoolArray | None]] = []  # (live index, use, ok)
    for k, (r, _, cx) in enumerate(live):
        use = reqs[r].use
        if all(p.allcx for p in use):
            todo.append((k, use, None))
            continue
        ok = (use[-2].cx & use[-1].cx if cx is None else cx).copy()
        for p in use:
            ok &= p.cx
        if ok.any():
            todo.append((k, use, ok))
    sc = [math.inf] * len(live)
    keys = [(len(use), use[-1].sel.size if ok is None else int(np.count_nonzero(ok)))
            for _, use, ok in todo]
    for g in groups(keys, BATCH):
        grp = [todo[i] for i in g]
        for (k, _, _), s in zip(grp, _crossings([(use, ok, hn[k]) for k, use, ok in grp]),
                                strict=True):
            sc[k] = s
    for k, (r, h, _) in enumerate(live):
        h_next = hn[k]
        if sc[k] < h_next:
            h_next = sc[k] * 1.01 + 1e-4 * h
        out[r] = float(h_next)
    return out


def _controlled(live: list[tuple[int, float, BoolArray | None]], reqs: list[StepReq]
                ) -> list[float]:
    """Steps by error control of searches with equal slot and point counts, stacked."""
    uses = [reqs[r].use for r, _, _ in live]
    B, L, n = len(uses), len(uses[0]), uses[0][-1].sel.size
    R = np.array([p.rs for use in uses for p in use]).reshape(B, L, 2, n)  # Re lambda, slope
    hs = [h for _, h, _ in live]
    a, b = R[:, -2], R[:, -1]
    c3 = 2 * (a[:, 0] - b[:, 0]) + np.array(hs)[:, None] * (a[:, 1] + b[:, 1])
    err = errors([(use[-2], use[-1], use[-3] if L == 3 else None) for use in uses], hs, c3,
                 True)
    fl = stack([use[-1].fl for use in uses])
    ratio = err / (THETA * np.abs(b[:, 0]) + fl)
    for k, (_, _, cx) in enumerate(live):
        if cx is not None:
            ratio[k] = np.where(cx, ratio[k], 0.0)
    out = []
    for q, h in zip(ratio.max(axis=1).tolist(), hs, strict=True):
        rho = RHO_MAX if q <= 0 else min(RHO_MAX, max(0.25, 0.9 * q ** (-0.25)))
        out.append(rho * h)
    return out


def _crossings(items: list[tuple[list[Point], BoolArray | None, float]]) -> list[float]:
    """Distance from each use[-1] to the first zero of any slot's extrapolated Hermite fit
    through the points ``use`` within ``hmax`` (inf if none), for items (use, ok, hmax) with
    equal point counts and equal counts of the slots ``ok`` to extrapolate (None: all)."""
    B, L = len(items), len(items[0][0])
    scale = [use[-1].u - use[0].u for use, _, _ in items]
    x = np.array([[(p.u - use[-1].u) / s_ for p in use] for (use, _, _), s_ in zip(items, scale,
                                                                                  strict=True)])
    x = x[:, :, None]
    pw, pw1 = _PW[L], _PW1[L]
    V = np.empty((B, 2 * L, pw.size))  # rows: value, slope (per x) at each point
    V[:, 0::2] = x ** pw
    V[:, 1::2] = pw * x ** pw1 / np.array(scale)[:, None, None]
    rhs = np.array([np.concatenate([p.rs for p in use]) if ok is None
                    else np.concatenate([p.rs for p in use])[:, ok] for use, ok, _ in items])
    try:
        coef = np.linalg.solve(V, rhs)
    except np.linalg.LinAlgError:  # one of them is singular: each on its own
        if B == 1:
            return [math.inf]
        return [_crossings([it])[0] for it in items]
    P = (np.array([hmax / s_ for (_, _, hmax), s_ in zip(items, scale, strict=True)]
                  )[:, None, None] * TGRID_COL) ** pw
    top = (np.swapaxes(coef, 1, 2) @ np.swapaxes(P, 1, 2)).max(axis=1)  # (B, T): max over slots
    return [_first_crossing(top[k], hmax, use[-1].re if ok is None else use[-1].re[ok])
            for k, (use, ok, hmax) in enumerate(items)]


def _first_crossing(top: FloatArray, hmax: float, re: FloatArray) -> float:
    """Distance to the first zero of top (the largest fit on the t grid of [0, hmax]), whose
    value at 0 is the largest of re; inf if none."""
    hit = (top >= 0).nonzero()[0]
    if hit.size == 0:
        return math.inf
    s = hmax * TGRID
    k = int(hit[0])
    if k == 0:
        s_lo, t_lo = 0.0, float(re.max())
    else:
        s_lo, t_lo = float(s[k - 1]), float(top[k - 1])
    t_hi = float(top[k])
    return s_lo + (float(s[k]) - s_lo) * (-t_lo) / (t_hi - t_lo) if t_hi > t_lo else float(s[k])


__all__ = ["RHO_MAX", "THETA", "StepReq", "step_batch"]
