"""Mode-path checks: is the critical branch's continuation up to an onset unambiguous?

Where the critical branch's assignment is ambiguous, or another branch's Hermite path passes
within the error of its own (a crossing and a veering look alike at that step), the interval
is split, so that the onset's mode number is that of a fine tracking.
"""

from __future__ import annotations

import numpy as np

from pipeline.codes import ComplexArray, FloatArray
from pipeline.dynamics.search.hermite import TGRID, TPOW, errors
from pipeline.dynamics.search.points import BATCH, Point, arange, groups

KAPPA = 4.0  # branches closer than this x their path errors may have swapped
AMB_MAX = 0.3  # an assignment is unambiguous when its cost < this x the best alternative


class PathReq:
    """A search's request: the first interval on slot j's path (pts[0..upto]) whose
    continuation may be wrong. Either the assignment was ambiguous, or another branch's
    Hermite path passes closer to j's than their estimated errors. Answered by
    :func:`path_batch` with (interval index m, speed to solve) or None; intervals found fine
    are added to ``cache``."""

    __slots__ = ("pts", "j", "upto", "cache")

    def __init__(self, pts: list[Point], j: int, upto: int, cache: set[tuple[float, ...]]):
        self.pts, self.j, self.upto, self.cache = pts, j, upto, cache


def path_batch(reqs: list[PathReq]) -> list[tuple[int, float] | None]:
    """Mode-path checks of many requests, the near-path tests of all on stacked arrays.

    Each request's intervals are scanned in order up to the first ambiguous assignment;
    the found interval is the first that is ambiguous or has a near path, and the intervals
    before it are cached, as a test of one interval after the other would have left them.

    Parameters
    ----------
    reqs
        The requests.

    Returns
    -------
    list
        Per request: (m, u), the first doubtful interval [pts[m], pts[m + 1]] and the speed
        to solve in it, or None if the path is fine.
    """
    scans = []
    rows: list[tuple[list[Point], int, int]] = []  # (pts, j, m) of the paths to test
    owner: list[int] = []
    for r, q in enumerate(reqs):
        pts, j = q.pts, q.j
        seq: list[tuple[int, tuple[float, ...]]] = []  # intervals to pass, in order
        amb_at = -1
        for m in range(min(q.upto, len(pts) - 1)):
            a, b = pts[m], pts[m + 1]
            key = (a.u, b.u, float(j), float(a.sel[j]), float(b.sel[j]))
            if key in q.cache:
                continue
            if a.real[j] != b.real[j]:  # the pair met on the real axis inside: no smooth path
                seq.append((m, key))
                continue
            if b.amb(j) > AMB_MAX:
                amb_at = m
                break
            seq.append((m, key))
            # Hermite paths hold where a branch is complex at both ends or real at both ends
            if a.fin[j] and b.fin[j]:
                rows.append((pts, j, m))
                owner.append(r)
        scans.append((seq, amb_at))
    near: dict[int, tuple[int, float]] = {}
    keys: list[tuple[int, ...]] = [(pts[0].sel.size,) for pts, _, _ in rows]
    for group in groups(keys, 4 * BATCH):  # in order: an owner's first find stays
        for r, at in _near_rows([rows[g] for g in group], [owner[g] for g in group]).items():
            near.setdefault(r, at)
    out: list[tuple[int, float] | None] = []
    for r, (q, (seq, amb_at)) in enumerate(zip(reqs, scans, strict=True)):
        found = near.get(r)
        if found is None and amb_at >= 0:
            found = amb_at, 0.5 * (q.pts[amb_at].u + q.pts[amb_at + 1].u)
        stop = found[0] if found is not None else len(q.pts)
        for m, k in seq:
            if m < stop:
                q.cache.add(k)
        out.append(found)
    return out


def _near_rows(rows: list[tuple[list[Point], int, int]], owner: list[int]
               ) -> dict[int, tuple[int, float]]:
    """Per owner, the first of its rows (pts, j, m) -- in order -- where another branch's
    Hermite path on [pts[m], pts[m + 1]] passes within the error estimates of slot j's, and
    the speed to solve there. All rows at once (equal slot counts)."""
    R = len(rows)
    ar = arange(R)
    J = np.array([j for _, j, _ in rows])
    ivals = [(pts[m], pts[m + 1], pts[m - 1] if m > 0 else (pts[m + 2] if m + 2 < len(pts)
                                                           else None)) for pts, _, m in rows]
    X = np.array([p.ld for a, b, _ in ivals for p in (a, b)]).reshape(R, 4, -1)
    hs = [b.u - a.u for a, b, _ in ivals]
    H = np.array(hs)[:, None]
    D = X - X[ar, :, J][:, :, None]  # lambda, slope at a, at b, relative to slot j's
    D0, G0, D1, G1 = D[:, 0], D[:, 1], D[:, 2], D[:, 3]
    c3 = 2 * (X[:, 0] - X[:, 2]) + H * (X[:, 1] + X[:, 3])
    e = errors(ivals, hs, c3, False)
    tol = KAPPA * (e + e[ar, J][:, None]) + 1e-13
    ok = np.array([a.fin for a, _, _ in ivals]) & np.array([b.fin for _, b, _ in ivals])
    if any(a.cd.any_real or b.cd.any_real for a, b, _ in ivals):
        ok &= np.array([a.real for a, _, _ in ivals]) == np.array([b.real for _, b, _ in ivals])
    ok[ar, J] = False
    q = np.array([(4 / 27) * h for h in hs])[:, None]
    lower = _segment_distance(D0, D1) - q * (np.abs(G0) + np.abs(G1))
    near_all = ok & (lower < tol)
    found: dict[int, tuple[int, float]] = {}
    for r in near_all.any(axis=1).nonzero()[0].tolist():
        if owner[r] in found:
            continue
        near = near_all[r].nonzero()[0]
        h = hs[r]
        d0, g0, g1 = D0[r][near], G0[r][near], G1[r][near]
        dd = D1[r][near] - d0
        cD = np.stack([d0, h * g0, 3 * dd - h * (2 * g0 + g1), -2 * dd + h * (g0 + g1)])
        dist = np.abs(cD.T @ TPOW)
        close = dist.min(axis=1) < tol[r][near]
        if close.any():
            kk = int(np.argmin(np.where(close, dist.min(axis=1), np.inf)))
            t = min(max(float(TGRID[int(np.argmin(dist[kk]))]), 0.1), 0.9)
            m = rows[r][2]
            found[owner[r]] = m, ivals[r][0].u + t * h
    return found


def _segment_distance(D0: ComplexArray, D1: ComplexArray) -> FloatArray:
    """Distance from 0 to each segment [D0, D1] in the complex plane."""
    e = D1 - D0
    n2 = (e * e.conj()).real
    t = np.divide(-(D0 * e.conj()).real, n2, out=np.zeros(n2.shape), where=n2 > 0)
    return np.abs(D0 + np.minimum(np.maximum(t, 0.0), 1.0) * e)


__all__ = ["AMB_MAX", "KAPPA", "PathReq", "path_batch"]
