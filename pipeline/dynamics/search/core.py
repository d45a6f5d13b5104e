"""Critical speeds with few eigen-solves, batched over realizations.

Per realization the search keeps a sorted list of solved speeds. At each it holds, for every
mode ("slot": the mode's eigenvalue with Im >= 0, numbered by rank of frequency at u = 0),
lambda and d lambda/du (:mod:`pipeline.dynamics.eigensolve`).

- Safety. Between two neighbouring speeds every complex branch's Re lambda is the cubic
  Hermite polynomial of the end values and slopes. Its error is estimated from the jump of the
  cubic's third derivative to the next interval (an estimate of d4/du4). An interval is safe
  when no branch's cubic plus its error comes within rounding of 0; otherwise it is split
  where the danger is.
- Refinement. A sign change is refined by splitting at the Hermite root (a Newton step that
  uses both ends) until the root is within ``_DELTA_CONV`` of a solved speed.
- Steps grow by error control and aim at the first crossing predicted by the Hermite
  polynomial through the last three speeds. ``first_step`` sizes the first step from the
  critical speed of the batch's mean train (the warm start).
- Divergence (a real eigenvalue through 0) is exactly the roots of det K(u) = 0:
  u^2 = -1 / nu for the real negative eigenvalues nu of K0^-1 K2, one small solve; the scan
  stops there.
- Modes. Branches are continued from one speed to the next by assignment on the trapezoid
  residual |lambda_j - lambda_i - h (lambda'_i + lambda'_j) / 2| (less the previous interval's
  third-derivative term). Where the critical branch's assignment is ambiguous, or another
  branch's path passes within the error of its own (a crossing and a veering look alike at
  that step), the interval is split, so its mode number is that of a fine tracking.

All realizations advance in lock-step: each search is a generator that yields the next speed
it needs; :func:`_drive` solves all requests of one round in one batch. The searches also
yield their matches, interval assessments, next steps and mode-path checks, which the driver
answers for many realizations at once on stacked arrays (element by element the same
operations as one realization's, so the same numbers and decisions).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from pipeline.dynamics.eigensolve import REL_NOISE, BoolArray, Candidates, ComplexArray, StateSolver
from pipeline.dynamics.tracking import label_modes
from pipeline.model.matrices import MatrixParts, TrainBatch, solver_parts
from pipeline.model.parameters import FloatArray

KIND_NONE, KIND_FLUTTER, KIND_DIVERGENCE = 0, 1, 2
FLAG_RESIDUAL = 1  # an eigen-solve's residual on the critical pair failed the check
FLAG_BRACKET = 2  # a bracket collapsed or the solve budget ran out
FLAG_AMBIGUOUS = 4  # the critical branch's continuation stayed ambiguous (mode uncertain)
FLAG_DEGENERATE = 8  # K0 not positive definite or the u = 0 labelling failed

_DELTA_CONV = 3e-5  # a root is accepted this close to a solved speed (error ~ C delta^2)
_H_MIN = 1e-7  # shortest interval that is still split
_MAX_SOLVES = 120
_MAX_AMB_FIXES = 8
_KAPPA = 4.0  # branches closer than this x their path errors may have swapped
_AMB_MAX = 0.3  # an assignment is unambiguous when its cost < this x the best alternative
_RHO_MAX = 2.0  # step growth per step
_THETA = 0.1  # Hermite error allowed per step, as a fraction of a branch's distance from 0
_ERR_SAFETY = 4.0
_RESID_MAX = 1e-9
_WARM_FRACTION = 0.38  # first step / critical speed of the mean train
_TGRID = np.linspace(0.0, 1.0, 33)[1:]
_TPOW = np.stack([np.ones_like(_TGRID), _TGRID, _TGRID**2, _TGRID**3])  # (4, T)
_W = 16 * _TGRID**2 * (1 - _TGRID) ** 2  # shape of the Hermite error (1 at t = 1/2)
_DEBUG: list[tuple[list[float], list[str]]] | None = None  # (speeds, reasons) per search


@dataclass
class SearchResult:
    u: float
    kind: int
    mode: int
    frequency: float
    n_solves: int
    flag: int


class _Cand:
    """One solve's candidates and the per-candidate arrays that slot selections are taken of.

    ``pre``: (cx, fin) as formed here, computed for many at once (:func:`_cands`).
    """

    __slots__ = ("c", "u", "lam", "dlam", "ld", "rs", "real", "any_real", "cx", "all_cx", "fin",
                 "all_fin", "fl")

    def __init__(self, c: Candidates, pre: tuple[BoolArray, BoolArray] | None = None):
        self.c = c
        self.u = c.u
        self.lam, self.dlam, self.real = c.lam, c.dlam, c.real
        ld = c.ld
        if ld is None:
            ld = np.empty((2, c.lam.size), dtype=complex)
            ld[0] = c.lam
            ld[1] = c.dlam
        self.ld = ld  # (2, m): lambda, d lambda/du
        self.rs = ld.real  # (2, m): Re lambda and its u-slope
        m = c.lam.size
        self.any_real = bool(np.count_nonzero(c.real))
        if pre is None:
            self.cx = ~c.real & np.isfinite(c.dlam.real)  # complex, with a finite slope
            self.fin = np.isfinite(c.dlam)
        else:
            self.cx, self.fin = pre
        self.all_cx = np.count_nonzero(self.cx) == m
        self.all_fin = np.count_nonzero(self.fin) == m
        self.fl = REL_NOISE * np.abs(c.lam) + 1e-15 if c.fl is None else c.fl


def _cands(cs: list[Candidates]) -> list[_Cand]:
    """:class:`_Cand` of many solves, the masks of those with stacked ``ld`` at once."""
    out: list[_Cand] = []
    keys: list[tuple[int, ...]] = [(c.lam.size if c.ld is not None else -1 - r,)
                                   for r, c in enumerate(cs)]
    rows_of = {}
    for rows in _groups(keys, 8 * _BATCH):
        if len(rows) == 1:
            continue
        dl = np.array([cs[r].ld for r in rows])[:, 1]  # (B, m) d lambda/du
        cx = ~np.array([cs[r].real for r in rows]) & np.isfinite(dl.real)
        fin = np.isfinite(dl)
        for b, r in enumerate(rows):
            rows_of[r] = (cx[b], fin[b])
    for r, c in enumerate(cs):
        out.append(_Cand(c, rows_of.get(r)))
    return out


_TRUE: dict[int, BoolArray] = {}
_FALSE: dict[int, BoolArray] = {}


def _const(table: dict[int, BoolArray], n: int, value: bool) -> BoolArray:
    """A shared read-only array of n values (the masks of slots all complex and finite)."""
    a = table.get(n)
    if a is None:
        a = np.full(n, value)
        a.flags.writeable = False
        table[n] = a
    return a


class _Point:
    """A solved speed: its candidates, the slot -> candidate assignment and slot arrays.

    ``fl`` is the rounding level of Re lambda; ``fin``: d lambda/du finite; ``_c3r`` / ``_c3c``
    cache the scaled third derivative of the interval ending here (see :func:`_c3_scaled`).
    """

    __slots__ = ("u", "cd", "cand", "sel", "cost", "lam", "dlam", "re", "dre", "real", "cx",
                 "fl", "fin", "rs", "ld", "allcx", "allfin", "_c3r", "_c3c")

    def __init__(self, cd: _Cand, sel: NDArray[np.intp], cost: FloatArray | None):
        self.u = cd.u
        self.cd = cd
        self.cand = cd.c
        self.cost = cost
        self.set_sel(sel)

    def set_sel(self, sel: NDArray[np.intp]) -> None:
        cd = self.cd
        self.sel = sel
        self.ld = cd.ld.take(sel, axis=1)  # (2, n), C-ordered: lambda and its u-slope
        self.lam = self.ld[0]
        self.dlam = self.ld[1]
        self.rs = cd.rs.take(sel, axis=1)  # (2, n): Re lambda and its u-slope
        self.re = self.rs[0]
        self.dre = self.rs[1]
        n = sel.size
        self.real = cd.real[sel] if cd.any_real else _const(_FALSE, n, False)
        if cd.all_cx:
            self.cx, self.allcx = _const(_TRUE, n, True), True
        else:
            self.cx = cd.cx[sel]
            self.allcx = np.count_nonzero(self.cx) == n
        if cd.all_fin:
            self.fin, self.allfin = _const(_TRUE, n, True), True
        else:
            self.fin = cd.fin[sel]
            self.allfin = np.count_nonzero(self.fin) == n
        self.fl = cd.fl[sel]
        self._c3r: tuple[object, ...] | None = None
        self._c3c: tuple[object, ...] | None = None

    def amb(self, j: int) -> float:
        """Cost of slot j's assignment over the best alternative for its row or column."""
        if self.cost is None or self.cost.shape[0] < 2:
            return 0.0
        c = self.cost
        s = int(self.sel[j])
        best = float(c[j, s])
        row = c[j].tolist()
        row[s] = math.inf
        col = c[:, s].tolist()
        col[j] = math.inf
        other = min(min(row), min(col))
        return best / other if other > 0 else (0.0 if best == 0 else math.inf)


_ARANGE: dict[int, NDArray[np.intp]] = {}


def _arange(n: int) -> NDArray[np.intp]:
    """np.arange(n), cached."""
    ar = _ARANGE.get(n)
    if ar is None:
        ar = _ARANGE.setdefault(n, np.arange(n))
    return ar


def _assign(cost: FloatArray) -> NDArray[np.intp]:
    """Rows -> columns of the least total cost (``linear_sum_assignment``; rows <= columns).

    When every row's minimum is strict and in a column of its own, that is the assignment
    ``linear_sum_assignment`` returns (each row's shortest augmenting path is then its minimum,
    a free column, and the dual variables of the columns stay 0), so it is taken directly.
    """
    n, m = cost.shape
    if 0 < n <= m:
        r = cost.argmin(axis=1)
        if (np.count_nonzero(cost <= cost[_arange(n), r][:, None]) == n
                and len(set(r.tolist())) == n):
            return r
    rows, cols = linear_sum_assignment(cost)
    return cols if rows.size == n else _full_sel(rows, cols, n)


def _match(a: _Point, c: _Cand, prev: _Point | None) -> tuple[NDArray[np.intp], FloatArray]:
    """Assign a's slots to candidates c by the trapezoid residual (cost matrix returned).

    The residual of a true pair is -h^3 (d3 lambda / du3) / 12 + O(h^4); with a previous
    point the third derivative of the cubic on [prev, a] is taken out, leaving O(h^4).
    """
    h = c.u - a.u
    base = a.lam + (0.5 * h) * a.dlam
    if prev is not None:
        hp = a.u - prev.u
        d3 = (h**3 / (2 * hp**3)) * (2 * (prev.lam - a.lam) + hp * (prev.dlam + a.dlam))
        base = base - (d3 if prev.allcx and a.allcx else np.where(prev.cx & a.cx, d3, 0.0))
    cost = np.abs(c.lam - (0.5 * h) * c.dlam - base[:, None])
    if not math.isfinite(cost.sum()):
        cost[~np.isfinite(cost)] = 1e300
    sel = _assign(cost)
    if c.any_real:
        newly = (~a.real & c.real[sel]).nonzero()[0]
        if newly.size and c.lam.size > sel.size:
            sel = _larger_real(sel, newly, c.c)
    return sel, cost


def _larger_real(sel: NDArray[np.intp], newly: NDArray[np.intp], c: Candidates
                 ) -> NDArray[np.intp]:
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


def _full_sel(rows: NDArray[np.intp], cols: NDArray[np.intp], n: int) -> NDArray[np.intp]:
    sel = np.empty(n, dtype=np.intp)
    sel[rows] = cols
    return sel


def _c3_row(h: float) -> FloatArray:
    """Row giving the Hermite cubic coefficient (t-units) from [f0, g0, f1, g1]."""
    return np.array([2.0, h, -2.0, h])


def _c3_scaled(p: _Point, q: _Point, re: bool) -> NDArray:
    """6 / h^3 x the cubic coefficient on [p, q] of each slot (Re lambda or lambda): d3.

    Cached on q for the current slot assignments of p and q.
    """
    got = q._c3r if re else q._c3c
    if got is not None and got[0] is p and got[1] is p.sel and got[2] is q.sel:
        return got[3]  # type: ignore[return-value]
    hn = q.u - p.u
    Xn = np.concatenate((p.rs, q.rs) if re else (p.ld, q.ld))
    d3 = (6 / hn**3) * (_c3_row(hn) @ Xn)
    if re:
        q._c3r = (p, p.sel, q.sel, d3)
    else:
        q._c3c = (p, p.sel, q.sel, d3)
    return d3


def _error(a: _Point, b: _Point, nb: _Point | None, c3: NDArray, re: bool) -> FloatArray:
    """Max error estimate of the cubic Hermite interpolant on [a, b] per slot.

    h^4 |d4| / 384 (times a safety factor), d4 from the jump of the third derivative to the
    neighbouring interval; the cubic term itself when no neighbour is usable.
    """
    h = b.u - a.u
    if nb is None:
        return np.abs(c3) * (4 / 27)
    p, q = (nb, a) if nb.u < a.u else (b, nb)
    hn = q.u - p.u
    # |d3 - d3n| / ((h + hn) / 2) * h^4 / 384 * safety, with d3 = 6 c3 / h^3
    f = _ERR_SAFETY * 2 / 384 * h**4 / (h + hn)
    est = np.abs((6 / h**3) * c3 - _c3_scaled(p, q, re)) * f
    if not (p.allcx and q.allcx):
        est = np.where(p.cx & q.cx, est, np.abs(c3) * (4 / 27))
    return est


@dataclass
class _Decision:
    kind: str  # "safe" | "split" | "root"
    u: float = math.nan
    slot: int = -1
    frequency: float = math.nan
    why: str = ""


_SAFE = _Decision("safe")


def _first_root(c: FloatArray) -> float:
    """First t in (0, 1] where the cubic c (4,) reaches 0, refined by bisection-Newton."""
    vals = c @ _TPOW
    hit = (vals >= 0).nonzero()[0]
    if hit.size == 0:
        return 1.0  # the end value is 0 to rounding
    k = int(hit[0])
    lo = 0.0 if k == 0 else float(_TGRID[k - 1])
    hi = float(_TGRID[k])
    c0, c1, c2, c3 = (float(x) for x in c)
    flo = c0 if k == 0 else float(vals[k - 1])
    fhi = float(vals[k])
    t = lo - flo * (hi - lo) / (fhi - flo) if fhi != flo else hi
    for _ in range(40):
        f = ((c3 * t + c2) * t + c1) * t + c0
        if f >= 0:
            hi = t
        else:
            lo = t
        df = (3 * c3 * t + 2 * c2) * t + c1
        t_new = t - f / df if df != 0 else 0.5 * (lo + hi)
        if not lo <= t_new <= hi:
            t_new = 0.5 * (lo + hi)
        if abs(t_new - t) < 1e-15:
            return t_new
        t = t_new
    return t


# the Hermite basis in t-units: [c0, c1, c2, c3] = (_HM0 + h _HM1) @ [r0, s0, r1, s1]
_HM0 = np.array([[1.0, 0, 0, 0], [0, 0, 0, 0], [-3.0, 0, 3.0, 0], [2.0, 0, -2.0, 0]])
_HM1 = np.array([[0.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -2.0, 0, -1.0], [0, 1.0, 0, 1.0]])
_TPOW_T = np.ascontiguousarray(_TPOW.T)  # (T, 4)
_W_COL = np.ascontiguousarray(_W[:, None])  # (T, 1)


def _assess(a: _Point, b: _Point, nb: _Point | None, at_div: bool) -> _Decision:
    """Is (a.u, b.u] free of flutter onsets? Else where to solve next, or the root."""
    h = b.u - a.u
    floor = np.maximum(a.fl, b.fl)
    X = np.concatenate((a.rs, b.rs))  # rows r0, s0, r1, s1
    partial = not (a.allcx and b.allcx)
    if partial:
        cx = a.cx & b.cx
        X[:, ~cx] = [[-1.0], [0.0], [-1.0], [0.0]]  # real or undefined: not a flutter candidate
    c = (_HM0 + h * _HM1) @ X
    err = _error(a, b, nb, c[3], True)
    if partial:
        err[~cx] = 0.0
    F = _TPOW_T @ c  # (T, n): the cubic plus its error bound on the t grid, per slot
    F += _W_COL * err
    return _decide(a, b, at_div, h, floor, c, F, F.max(axis=0) > -floor, partial)


def _decide(a: _Point, b: _Point, at_div: bool, h: float, floor: FloatArray, c: FloatArray,
            F: FloatArray, danger: BoolArray, partial: bool) -> _Decision:
    """:func:`_assess` from the Hermite cubics c (4, n) and their bounds F (T, n) on [a, b]."""
    r1 = b.re
    if not np.count_nonzero(danger):
        # a branch that became real inside and is positive, or any positive eigenvalue that
        # no slot accounts for: bisect (the Hermite model does not hold there)
        stray = b.cand.unstable_complex or (b.cand.unstable_real and not at_div)
        if stray or (partial and np.count_nonzero((a.real != b.real) & (r1 > floor))):
            if h < _H_MIN:
                return _Decision("root", b.u, -1, 0.0)
            return _Decision("split", 0.5 * (a.u + b.u), -1, why="bisect")
        return _SAFE
    F += floor
    sign = danger & (r1 > -floor)  # a branch within rounding of 0 at b has its root there
    roots = sign.nonzero()[0]
    t_root = {int(j): _first_root(c[:, j]) for j in roots}
    if h < _H_MIN:
        if not t_root:
            return _SAFE
        j = min(t_root, key=t_root.__getitem__)
        return _Decision("root", a.u + t_root[j] * h, j, _imag_at(a, b, j, t_root[j], h))
    bumps = (danger & ~sign).nonzero()[0]
    first_danger = (F[:, bumps] > 0).argmax(axis=0) if bumps.size else np.zeros(0, int)
    bump_first = float(_TGRID[first_danger.min()]) if bumps.size else math.inf
    if t_root:
        j = min(t_root, key=t_root.__getitem__)
        tr = t_root[j]
        if bump_first > tr:
            ur = a.u + tr * h
            if min(tr, 1 - tr) * h <= _DELTA_CONV:
                return _Decision("root", ur, j, _imag_at(a, b, j, tr, h))
            return _Decision("split", ur, j, why="root")
    # a branch comes near the axis without a sign change at b: solve where it comes closest
    jb = int(bumps[first_danger.argmin()])
    tm = min(max(float(_TGRID[F[:, jb].argmax()]), 0.05), 0.95)
    return _Decision("split", a.u + tm * h, jb, why="bump")


def _imag_at(a: _Point, b: _Point, j: int, t: float, h: float) -> float:
    f0, f1 = a.lam.imag[j], b.lam.imag[j]
    g0, g1 = h * a.dlam.imag[j], h * b.dlam.imag[j]
    dd = f1 - f0
    v = f0 + g0 * t + (3 * dd - 2 * g0 - g1) * t**2 + (-2 * dd + g0 + g1) * t**3
    return float(abs(v))


def _segment_distance(D0: ComplexArray, D1: ComplexArray) -> FloatArray:
    """Distance from 0 to each segment [D0, D1] in the complex plane."""
    e = D1 - D0
    n2 = (e * e.conj()).real
    t = np.divide(-(D0 * e.conj()).real, n2, out=np.zeros(n2.shape), where=n2 > 0)
    return np.abs(D0 + np.minimum(np.maximum(t, 0.0), 1.0) * e)


class _PathReq:
    """A search's request: the first interval on slot j's path (pts[0..upto]) whose
    continuation may be wrong. Either the assignment was ambiguous, or another branch's
    Hermite path passes closer to j's than their estimated errors (a crossing and a veering
    look alike at this step). Answered by :func:`_path_batch` with (interval index m, speed
    to solve) or None; intervals found fine are cached."""

    __slots__ = ("pts", "j", "upto", "cache")

    def __init__(self, pts: list[_Point], j: int, upto: int, cache: set[tuple[float, ...]]):
        self.pts, self.j, self.upto, self.cache = pts, j, upto, cache


def _path_batch(reqs: list[_PathReq]) -> list[tuple[int, float] | None]:
    """Many :class:`_PathReq`, the near-path tests of all on stacked arrays.

    Each request's intervals are scanned in order up to the first ambiguous assignment;
    the found interval is the first that is ambiguous or has a near path, and the intervals
    before it are cached, as a test of one interval after the other would have left them.
    """
    scans = []
    rows: list[tuple[list[_Point], int, int]] = []  # (pts, j, m) of the paths to test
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
            if b.amb(j) > _AMB_MAX:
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
    for group in _groups(keys, 4 * _BATCH):  # in order: an owner's first find stays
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


def _near_rows(rows: list[tuple[list[_Point], int, int]], owner: list[int]
               ) -> dict[int, tuple[int, float]]:
    """Per owner, the first of its rows (pts, j, m) -- in order -- where another branch's
    Hermite path on [pts[m], pts[m + 1]] passes within the error estimates of slot j's, and
    the speed to solve there. All rows at once (equal slot counts)."""
    R = len(rows)
    ar = _arange(R)
    J = np.array([j for _, j, _ in rows])
    ivals = [(pts[m], pts[m + 1], pts[m - 1] if m > 0 else (pts[m + 2] if m + 2 < len(pts)
                                                           else None)) for pts, _, m in rows]
    X = np.array([p.ld for a, b, _ in ivals for p in (a, b)]).reshape(R, 4, -1)
    hs = [b.u - a.u for a, b, _ in ivals]
    H = np.array(hs)[:, None]
    D = X - X[ar, :, J][:, :, None]  # lambda, slope at a, at b, relative to slot j's
    D0, G0, D1, G1 = D[:, 0], D[:, 1], D[:, 2], D[:, 3]
    c3 = 2 * (X[:, 0] - X[:, 2]) + H * (X[:, 1] + X[:, 3])
    e = _errors(ivals, hs, c3, False)
    tol = _KAPPA * (e + e[ar, J][:, None]) + 1e-13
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
        dist = np.abs(cD.T @ _TPOW)
        close = dist.min(axis=1) < tol[r][near]
        if close.any():
            kk = int(np.argmin(np.where(close, dist.min(axis=1), np.inf)))
            t = min(max(float(_TGRID[int(np.argmin(dist[kk]))]), 0.1), 0.9)
            m = rows[r][2]
            found[owner[r]] = m, ivals[r][0].u + t * h
    return found


def _errors(ivals: list[tuple[_Point, _Point, _Point | None]], hs: list[float], c3: NDArray,
            re: bool) -> FloatArray:
    """:func:`_error` of the intervals (a, b, neighbour) in ivals, stacked (c3: (len, n)).

    The neighbours' third derivatives missing from the caches are formed in one batch
    (the same products as :func:`_c3_scaled`'s).
    """
    s6: list[float] = []
    f: list[float] = []
    d3n = np.zeros(c3.shape, dtype=c3.dtype)
    rows: list[tuple[int, _Point | None, _Point | None]] = []  # not the usual estimate
    missing: list[tuple[int, _Point, _Point]] = []
    for r, (a, b, nb) in enumerate(ivals):
        if nb is None:  # the cubic term itself
            rows.append((r, None, None))
            s6.append(1.0)
            f.append(1.0)
            continue
        h = hs[r]
        p, q = (nb, a) if nb.u < a.u else (b, nb)
        hn = q.u - p.u
        s6.append(6 / h**3)
        f.append(_ERR_SAFETY * 2 / 384 * h**4 / (h + hn))
        got = q._c3r if re else q._c3c
        if got is not None and got[0] is p and got[1] is p.sel and got[2] is q.sel:
            d3n[r] = got[3]
        else:
            missing.append((r, p, q))
        if not (p.allcx and q.allcx):
            rows.append((r, p, q))
    if missing:
        hn_ = [q.u - p.u for _, p, q in missing]
        Xn = np.array([(p.rs, q.rs) if re else (p.ld, q.ld) for _, p, q in missing])
        rows4 = np.array([[2.0, h, -2.0, h] for h in hn_])[:, None, :]  # _c3_row
        d3 = np.array([6 / h**3 for h in hn_])[:, None] * (rows4 @ Xn.reshape(len(hn_), 4, -1)
                                                             )[:, 0]
        for k, (r, p, q) in enumerate(missing):
            d3n[r] = d3[k]
            if re:
                q._c3r = (p, p.sel, q.sel, d3[k])
            else:
                q._c3c = (p, p.sel, q.sel, d3[k])
    est = np.abs(np.array(s6)[:, None] * c3 - d3n) * np.array(f)[:, None]
    for r, p_, q_ in rows:
        cubic = np.abs(c3[r]) * (4 / 27)
        est[r] = cubic if p_ is None or q_ is None else np.where(p_.cx & q_.cx, est[r], cubic)
    return est


def _next_step(pts: list[_Point], h_init: float) -> float:
    """Step from the last point: error control on the last interval, aimed at a crossing."""
    b = pts[-1]
    if len(pts) == 1:
        return h_init
    a = pts[-2]
    h = b.u - a.u
    cx = a.cx & b.cx
    if not np.count_nonzero(cx):
        return _RHO_MAX * h
    c3 = 2 * (a.re - b.re) + h * (a.dre + b.dre)
    err = _error(a, b, pts[-3] if len(pts) >= 3 else None, c3, True)
    ratio = err / (_THETA * np.abs(b.re) + b.fl)
    q = float((ratio if a.allcx and b.allcx else np.where(cx, ratio, 0.0)).max())
    rho = _RHO_MAX if q <= 0 else min(_RHO_MAX, max(0.25, 0.9 * q ** (-0.25)))
    hn = rho * h
    use = pts[-3:]
    if all(p.allcx for p in use):
        ok = None
    else:
        ok = cx.copy()
        for p in use:
            ok &= p.cx
    sc = _predicted_crossing(use, ok, hn)
    if sc < hn:
        hn = sc * 1.01 + 1e-4 * h
    return float(hn)


_PW = {L: np.arange(2 * L) for L in (2, 3)}
_PW1 = {L: np.maximum(_PW[L] - 1, 0) for L in (2, 3)}
_TGRID_COL = np.ascontiguousarray(_TGRID[:, None])


def _predicted_crossing(use: list[_Point], ok: BoolArray | None, hmax: float) -> float:
    """Distance from use[-1] to the first zero of any slot's extrapolated Hermite fit.

    ``ok``: the slots to extrapolate (None: all).
    """
    if ok is not None and not ok.any():
        return math.inf
    b = use[-1]
    scale = b.u - use[0].u
    x = np.array([(p.u - b.u) / scale for p in use])[:, None]
    pw, pw1 = _PW[len(use)], _PW1[len(use)]
    V = np.empty((2 * len(use), pw.size))  # rows: value, slope (per x) at each point
    V[0::2] = x ** pw
    V[1::2] = pw * x ** pw1 / scale
    rhs = np.concatenate([p.rs for p in use])
    if ok is not None:
        rhs = rhs[:, ok]
    try:
        coef = np.linalg.solve(V, rhs)
    except np.linalg.LinAlgError:
        return math.inf
    top = (coef.T @ (((hmax / scale) * _TGRID_COL) ** pw).T).max(axis=0)  # per t: max slot
    return _first_crossing(top, hmax, b.re if ok is None else b.re[ok])


def _first_crossing(top: FloatArray, hmax: float, re: FloatArray) -> float:
    """Distance to the first zero of top (the largest fit on the t grid of [0, hmax]), whose
    value at 0 is the largest of re; inf if none."""
    hit = (top >= 0).nonzero()[0]
    if hit.size == 0:
        return math.inf
    s = hmax * _TGRID
    k = int(hit[0])
    if k == 0:
        s_lo, t_lo = 0.0, float(re.max())
    else:
        s_lo, t_lo = float(s[k - 1]), float(top[k - 1])
    t_hi = float(top[k])
    return s_lo + (float(s[k]) - s_lo) * (-t_lo) / (t_hi - t_lo) if t_hi > t_lo else float(s[k])


class _MatchReq:
    """A search's request: continue a's slots onto the candidates c (:func:`_match`)."""

    __slots__ = ("a", "c", "prev")

    def __init__(self, a: _Point, c: _Cand, prev: _Point | None):
        self.a, self.c, self.prev = a, c, prev


class _AssessReq:
    """A search's request: :func:`_assess` of the interval [a, b]."""

    __slots__ = ("a", "b", "nb", "at_div")

    def __init__(self, a: _Point, b: _Point, nb: _Point | None, at_div: bool):
        self.a, self.b, self.nb, self.at_div = a, b, nb, at_div


class _StepReq:
    """A search's request: the next step from its last point (:func:`_next_step`)."""

    __slots__ = ("use",)

    def __init__(self, use: list[_Point]):
        self.use = use  # the last two or three points


# what a search yields: a speed to solve (float) or a request answered by the driver
_Req = float | _MatchReq | _AssessReq | _StepReq | _PathReq
_Gen = Generator[_Req, Any, SearchResult]


_BATCH = 32  # requests per stacked batch (its arrays stay in cache)


def _groups(keys: list[tuple[int, ...]], size: int) -> list[list[int]]:
    """Indices of equal keys, grouped (first-seen order) in groups of at most size."""
    out: dict[tuple[int, ...], list[int]] = {}
    for r, key in enumerate(keys):
        out.setdefault(key, []).append(r)
    return [rows[s:s + size] for rows in out.values() for s in range(0, len(rows), size)]


def _match_batch(reqs: list[_MatchReq]) -> list[tuple[NDArray[np.intp], FloatArray]]:
    """:func:`_match` of many requests; those of equal shapes as stacked arrays (same values)."""
    out: list[tuple[NDArray[np.intp], FloatArray]] = [None] * len(reqs)  # type: ignore[list-item]
    keys: list[tuple[int, ...]] = [(q.a.sel.size, q.c.lam.size, int(q.prev is None))
                                   for q in reqs]
    for rows in _groups(keys, _BATCH):
        if len(rows) == 1:
            q = reqs[rows[0]]
            out[rows[0]] = _match(q.a, q.c, q.prev)
            continue
        for r, res in zip(rows, _match_group([reqs[r] for r in rows]), strict=True):
            out[r] = res
    return out


def _match_group(qs: list[_MatchReq]) -> list[tuple[NDArray[np.intp], FloatArray]]:
    """:func:`_match` of requests with equal slot and candidate counts, all with or all
    without a previous point, element by element the same operations on (B, ...) stacks."""
    A = np.array([q.a.ld for q in qs])  # (B, 2, n): lambda, slope at a
    C = np.array([q.c.ld for q in qs])  # (B, 2, m)
    hs = [q.c.u - q.a.u for q in qs]
    h5 = np.array([0.5 * h for h in hs])[:, None]
    base = A[:, 0] + h5 * A[:, 1]
    if qs[0].prev is not None:
        prevs = [q.prev for q in qs]
        P = np.array([p.ld for p in prevs])  # type: ignore[union-attr]
        hps = [q.a.u - p.u for q, p in zip(qs, prevs, strict=True)]  # type: ignore[union-attr]
        K = np.array([h**3 / (2 * hp**3) for h, hp in zip(hs, hps, strict=True)])[:, None]
        d3 = K * (2 * (P[:, 0] - A[:, 0]) + np.array(hps)[:, None] * (P[:, 1] + A[:, 1]))
        if all(p.allcx and q.a.allcx for q, p in zip(qs, prevs, strict=True)):  # type: ignore
            base = base - d3
        else:
            cx = np.array([p.cx & q.a.cx for q, p in zip(qs, prevs, strict=True)])  # type: ignore
            base = base - np.where(cx, d3, 0.0)
    cost = np.abs((C[:, 0] - h5 * C[:, 1])[:, None, :] - base[:, :, None])  # (B, n, m)
    if not math.isfinite(cost.sum()):
        for cb in cost:
            if not math.isfinite(cb.sum()):
                cb[~np.isfinite(cb)] = 1e300
    B, n, m = cost.shape
    r = cost.argmin(axis=2)
    if 0 < n <= m:  # the row minima, where _assign takes them
        mins = cost.reshape(B * n, m)[_arange(B * n), r.ravel()].reshape(B, n, 1)
        strict = (cost <= mins).reshape(B, n * m).sum(axis=1) == n
        rs = np.sort(r, axis=1)
        good = (strict & (rs[:, 1:] != rs[:, :-1]).all(axis=1)).tolist()
    else:
        good = [False] * B
    out = []
    for b, q in enumerate(qs):
        cb = cost[b]
        sel = r[b] if good[b] else _assign(cb)
        if q.c.any_real:
            newly = (~q.a.real & q.c.real[sel]).nonzero()[0]
            if newly.size and m > sel.size:
                sel = _larger_real(sel, newly, q.c.c)
        out.append((sel, cb))
    return out


def _assess_batch(reqs: list[_AssessReq]) -> list[_Decision]:
    """:func:`_assess` of many requests: the safety test on stacked arrays (same values), the
    rest of the assessment per request where a branch comes near the axis."""
    out: list[_Decision] = [_SAFE] * len(reqs)
    for rows in _groups([(q.a.sel.size,) for q in reqs], _BATCH):
        if len(rows) == 1:
            q = reqs[rows[0]]
            out[rows[0]] = _assess(q.a, q.b, q.nb, q.at_div)
            continue
        for r, res in zip(rows, _assess_group([reqs[r] for r in rows]), strict=True):
            out[r] = res
    return out


def _assess_group(qs: list[_AssessReq]) -> list[_Decision]:
    B = len(qs)
    hs = [q.b.u - q.a.u for q in qs]
    floor = np.maximum(np.array([q.a.fl for q in qs]), np.array([q.b.fl for q in qs]))
    X = np.array([p.rs for q in qs for p in (q.a, q.b)]).reshape(B, 4, -1)  # r0, s0, r1, s1
    partial = [b for b, q in enumerate(qs) if not (q.a.allcx and q.b.allcx)]
    is_partial = set(partial)
    cxs = []
    for b in partial:
        cx = qs[b].a.cx & qs[b].b.cx
        X[b][:, ~cx] = [[-1.0], [0.0], [-1.0], [0.0]]  # not a flutter candidate
        cxs.append(cx)
    c = (_HM0 + np.array(hs)[:, None, None] * _HM1) @ X
    err = _errors([(q.a, q.b, q.nb) for q in qs], hs, c[:, 3], True)
    for b, cx in zip(partial, cxs, strict=True):
        err[b][~cx] = 0.0
    F = _TPOW_T @ c  # (B, T, n)
    F += _W_COL * err[:, None, :]
    danger = F.max(axis=1) > -floor
    out = []
    for b, (q, near) in enumerate(zip(qs, danger.any(axis=1).tolist(), strict=True)):
        cand = q.b.cand
        if near or b in is_partial or cand.unstable_complex or cand.unstable_real:
            out.append(_decide(q.a, q.b, q.at_div, hs[b], floor[b], c[b], F[b], danger[b],
                               b in is_partial))
        else:  # _decide's verdict
            out.append(_SAFE)
    return out


def _step_batch(reqs: list[_StepReq]) -> list[float]:
    """:func:`_next_step` of many requests; where all slots are complex, on stacked arrays."""
    out = [0.0] * len(reqs)
    keys: list[tuple[int, ...]] = [(q.use[-1].sel.size, len(q.use),
                                    int(all(p.allcx for p in q.use))) for q in reqs]
    for rows in _groups(keys, _BATCH):
        if len(rows) == 1 or not keys[rows[0]][2] or not keys[rows[0]][0]:
            for r in rows:
                out[r] = _next_step(reqs[r].use, math.nan)
            continue
        for r, hn in zip(rows, _step_group([reqs[r].use for r in rows]), strict=True):
            out[r] = hn
    return out


def _step_group(uses: list[list[_Point]]) -> list[float]:
    """:func:`_next_step` (and :func:`_predicted_crossing`) of searches whose last L points
    are all complex, with equal slot counts: element by element the same operations."""
    B, L = len(uses), len(uses[0])
    R = np.array([p.rs for use in uses for p in use]).reshape(B, L, 2, -1)  # Re lambda, slope
    hs = [use[-1].u - use[-2].u for use in uses]
    a, b = R[:, -2], R[:, -1]
    c3 = 2 * (a[:, 0] - b[:, 0]) + np.array(hs)[:, None] * (a[:, 1] + b[:, 1])
    err = _errors([(use[-2], use[-1], use[-3] if L == 3 else None) for use in uses], hs, c3,
                  True)
    fl = np.array([use[-1].fl for use in uses])
    qs = (err / (_THETA * np.abs(b[:, 0]) + fl)).max(axis=1).tolist()
    hn = []
    for q, h in zip(qs, hs, strict=True):
        rho = _RHO_MAX if q <= 0 else min(_RHO_MAX, max(0.25, 0.9 * q ** (-0.25)))
        hn.append(rho * h)
    # the predicted crossings (all slots)
    scale = [use[-1].u - use[0].u for use in uses]
    x = np.array([[(p.u - use[-1].u) / sc for p in use] for use, sc in zip(uses, scale,
                                                                          strict=True)])
    x = x[:, :, None]
    pw, pw1 = _PW[L], _PW1[L]
    V = np.empty((B, 2 * L, pw.size))  # rows: value, slope (per x) at each point
    V[:, 0::2] = x ** pw
    V[:, 1::2] = pw * x ** pw1 / np.array(scale)[:, None, None]
    try:
        coef = np.linalg.solve(V, R.reshape(B, 2 * L, -1))
    except np.linalg.LinAlgError:  # one of them: each on its own
        sc = [_predicted_crossing(use, None, h) for use, h in zip(uses, hn, strict=True)]
    else:
        P = (np.array([h / s_ for h, s_ in zip(hn, scale, strict=True)])[:, None, None]
             * _TGRID_COL) ** pw
        top = (np.swapaxes(coef, 1, 2) @ np.swapaxes(P, 1, 2)).max(axis=1)  # (B, T)
        sc = [_first_crossing(top[k], hn[k], uses[k][-1].re) for k in range(B)]
    out = []
    for k in range(B):
        h_next = hn[k]
        if sc[k] < h_next:
            h_next = sc[k] * 1.01 + 1e-4 * hs[k]
        out.append(float(h_next))
    return out


def _search(solver: StateSolver, i: int, u_max: float, h_init: float, start: _Point | None,
            u_div: float, zero_tol: float) -> _Gen:
    """The search for member i (a generator: yields speeds and receives their candidates
    (:class:`_Cand`), or yields requests and receives the answers; see :func:`_drive`)."""
    flag = 0
    if start is None:
        start, ok = _label_start((yield 0.0))
        if not ok:
            flag |= FLAG_DEGENERATE
    n_solves = 2  # the u = 0 solve and the small divergence solve
    u_lim = min(u_max, u_div)
    pts: list[_Point] = [start]
    k = 0  # (pts[0].u, pts[k].u] is verified free of onsets
    amb_fixes = 0
    checked: set[tuple[float, ...]] = set()
    why: list[str] = []

    def result(u: float, kind: int, mode: int, freq: float, fl: int) -> SearchResult:
        if _DEBUG is not None:
            _DEBUG.append(([p.u for p in pts], why))
        return SearchResult(u, kind, mode, freq, n_solves, fl)

    while True:
        if n_solves >= _MAX_SOLVES:
            return result(math.nan, KIND_NONE, 0, math.nan, flag | FLAG_BRACKET)
        if k == len(pts) - 1:
            if pts[k].u < u_lim:
                hn = h_init if len(pts) == 1 else (yield _StepReq(pts[-3:]))
                un = min(pts[k].u + hn, u_lim)
                if u_lim - un < 1e-3 * hn:
                    un = u_lim
                cd = yield un
                n_solves += 1
                why.append("step")
                sel, cost = yield _MatchReq(pts[k], cd, pts[k - 1] if k > 0 else None)
                pts.append(_Point(cd, sel, cost))
                continue
            if u_lim == u_max and u_div > u_max:
                return result(math.nan, KIND_NONE, 0, math.nan, flag)
            # divergence at u_div = pts[-1].u
            last = pts[-1]
            z = int(np.argmin(np.abs(last.cand.lam)))  # the eigenvalue at 0
            mine = np.flatnonzero(last.sel == z)
            if mine.size:
                j = int(mine[0])
                fix = yield _PathReq(pts, j, len(pts) - 1, checked)
            else:  # no branch was continued onto it: resolve the last step
                real = np.flatnonzero(last.real)
                j = int(real[np.argmin(np.abs(last.lam[real]))]) if real.size else -1
                fix = (len(pts) - 2, 0.5 * (pts[-2].u + last.u))
            onset = (u_div, KIND_DIVERGENCE, 0.0, last, z)
        else:
            a, b = pts[k], pts[k + 1]
            nb = pts[k - 1] if k > 0 else (pts[k + 2] if k + 2 < len(pts) else None)
            d = yield _AssessReq(a, b, nb, b.u >= u_div - 1e-12)
            if d.kind == "safe":
                k += 1
                continue
            if d.kind == "split":
                cand = yield d.u if a.u < d.u < b.u else 0.5 * (a.u + b.u)
                n_solves += 1
                why.append(d.why)
                yield from _insert(pts, k + 1, cand)
                continue
            j = d.slot
            if j < 0:
                return result(d.u, KIND_FLUTTER, 0, math.nan, flag | FLAG_BRACKET)
            fix = yield _PathReq(pts, j, k + 1 if abs(b.u - d.u) < abs(a.u - d.u) else k, checked)
            near = a if abs(a.u - d.u) <= abs(b.u - d.u) else b
            onset = (d.u, KIND_FLUTTER, d.frequency, near, int(near.sel[j]))
        # an onset: the critical branch's continuation must be unambiguous up to it
        if fix is not None and amb_fixes < _MAX_AMB_FIXES:
            m, um = fix
            amb_fixes += 1
            cand = yield um
            n_solves += 1
            why.append("mode")
            yield from _insert(pts, m + 1, cand)
            k = m
            continue
        if fix is not None:
            flag |= FLAG_AMBIGUOUS
        u_on, kind, freq, at, c = onset
        if kind == KIND_DIVERGENCE:
            bad = abs(at.cand.lam[c]) > zero_tol
        else:
            bad = solver.residual(i, at.cand, c) > _RESID_MAX
        if bad:
            flag |= FLAG_RESIDUAL
        return result(u_on, kind, j + 1, freq, flag)


def _insert(pts: list[_Point], pos: int, cd: _Cand) -> Generator[_Req, Any, None]:
    """Insert a solved speed at pts[pos] and re-continue the branches to its right."""
    sel, cost = yield _MatchReq(pts[pos - 1], cd, pts[pos - 2] if pos >= 2 else None)
    pts.insert(pos, _Point(cd, sel, cost))
    for m in range(pos + 1, len(pts)):
        sel, cost = yield _MatchReq(pts[m - 1], pts[m].cd, pts[m - 2] if m >= 2 else None)
        pts[m].cost = cost
        if sel.shape == pts[m].sel.shape and not (sel != pts[m].sel).any():
            break
        pts[m].set_sel(sel)


def _label_start(cd: _Cand) -> tuple[_Point, bool]:
    """Slots at u = 0 from a first-order solve (dampers present): label_modes' numbering."""
    lam = cd.lam
    mode, sign = label_modes(np.concatenate([lam, np.conj(lam[~cd.real])]))
    n = int(mode.max()) if mode.size else 0
    sel = np.full(n, -1, dtype=np.intp)
    for idx in range(lam.size):
        if sign[idx] == 1 and mode[idx] > 0:
            sel[mode[idx] - 1] = idx
    ok = bool((sel >= 0).all())
    if not ok:
        sel = np.arange(min(n, lam.size), dtype=np.intp)
    return _Point(cd, sel, None), ok


def _modal_start(parts: MatrixParts) -> tuple[list[_Point | None], BoolArray]:
    """u = 0 from the symmetric problem K0 phi = w^2 M phi where there are no dampers.

    lambda = i w and d lambda/du = -phi^T C1 phi / 2 (phi M-normalised; C1's skew part drops).
    A diagonal M (the unconstrained form) is scaled out directly before ``eigh``.
    """
    B, n = parts.M.shape[0], parts.n
    undamped = ~np.any(parts.C0 != 0, axis=(1, 2))
    starts: list[_Point | None] = [None] * B
    bad = np.zeros(B, dtype=bool)
    ids = np.flatnonzero(undamped)
    if ids.size == 0:
        return starts, bad
    if ids.size == B:
        M, K0, C1 = parts.M, parts.K0, parts.C1
    else:
        M, K0, C1 = parts.M[ids], parts.K0[ids], parts.C1[ids]
    dm = np.diagonal(M, axis1=1, axis2=2)
    if np.array_equal(M, dm[:, :, None] * np.eye(n)) and np.all(dm > 0):
        s = 1 / np.sqrt(dm)
        A = s[:, :, None] * K0
        A *= s[:, None, :]
        S = A + np.swapaxes(A, 1, 2)
        S *= 0.5
        w2, phi = np.linalg.eigh(S)
        phi *= s[:, :, None]
    else:
        from pipeline.dynamics.modal import symmetric_modes

        w2, phi = symmetric_modes(M, K0)
    d = -0.5 * np.einsum("bji,bji->bi", phi, C1 @ phi)
    good = np.all(w2 > 1e-12 * np.max(np.abs(w2), axis=1, keepdims=True), axis=1)  # no rigid
    bad[ids[~good]] = True  # body modes
    g = np.flatnonzero(good)
    ld = np.empty((g.size, 2, n), dtype=complex)  # lambda = i w and d lambda/du per member
    ld[:, 0] = 1j * np.sqrt(w2[g])
    ld[:, 1] = d[g]
    fl = REL_NOISE * np.abs(ld[:, 0]) + 1e-15
    real = np.zeros(n, dtype=bool)
    sel = np.arange(n, dtype=np.intp)
    cands = _cands([Candidates(0.0, ld[r, 0], ld[r, 1], real, ld=ld[r], fl=fl[r])
                    for r in range(g.size)])
    for cd, k in zip(cands, g.tolist(), strict=True):
        starts[int(ids[k])] = _Point(cd, sel, None)
    return starts, bad


def divergence_speeds(parts: MatrixParts, u_max: float) -> FloatArray:
    """Lowest u in (0, u_max] with det K(u) = 0 per member (inf if none).

    det(K0 + s K2) = det K0 prod(1 + s nu) over the eigenvalues nu of K0^-1 K2; only K2's
    nonzero columns matter, so the solve is on that (usually N x N) block.
    """
    cols = np.flatnonzero(np.any(parts.K2 != 0, axis=(0, 1)))
    out = np.full(parts.M.shape[0], np.inf)
    if cols.size == 0:
        return out
    try:
        X = np.linalg.solve(parts.K0, parts.K2[:, :, cols])[:, cols, :]
    except np.linalg.LinAlgError:  # a member with singular K0 (flagged elsewhere)
        X = np.zeros((out.size, cols.size, cols.size))
        for i in range(out.size):
            try:
                X[i] = np.linalg.solve(parts.K0[i], parts.K2[i][:, cols])[cols]
            except np.linalg.LinAlgError:
                pass
    nu = np.linalg.eigvals(X)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where((nu.imag == 0) & (nu.real < 0), -1.0 / nu.real, np.inf)
    s = np.where(s <= u_max**2, s, np.inf)
    return np.asarray(np.sqrt(np.min(s, axis=1)))


def _drive(gens: dict[int, _Gen], solver: StateSolver) -> dict[int, SearchResult]:
    """Run the searches in lock-step: one batched solve per round for all pending speeds.

    Between solves the searches' other requests are answered in batches of their kind
    (:data:`_BATCHED`) until every search waits for a solve.
    """
    results: dict[int, SearchResult] = {}
    speeds: dict[int, float] = {}
    work: dict[type, list[tuple[int, Any]]] = {}

    def send(i: int, value: object) -> None:
        try:
            req = gens[i].send(value)
        except StopIteration as stop:
            results[i] = stop.value
            return
        if isinstance(req, float):
            speeds[i] = req
        else:
            work.setdefault(type(req), []).append((i, req))

    for i in gens:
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
            for i, c in zip(idx.tolist(), _cands(solver.solve(idx, u)), strict=True):
                send(i, c)
    return results


_BATCHED: dict[type, Callable[[list[Any]], list[Any]]] = {
    _MatchReq: _match_batch, _AssessReq: _assess_batch, _StepReq: _step_batch,
    _PathReq: _path_batch}


def search_parts(parts: MatrixParts, u_max: float = 15.0, *, h_init: float | None = None
                 ) -> list[SearchResult]:
    """Critical speed of every member of pre-assembled (possibly reduced) parts."""
    if not (math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")
    solver = StateSolver(parts)
    B = parts.M.shape[0]
    starts, bad = _modal_start(parts)
    u_div = divergence_speeds(parts, u_max)
    zero_tol = 1e-10 * solver.scale(u_max)  # |lambda| of the divergence root at u_div
    h0 = u_max / 7 if h_init is None else min(float(h_init), u_max)
    gens = {i: _search(solver, i, u_max, h0, starts[i], float(u_div[i]),
                          float(zero_tol[i]))
            for i in range(B) if not bad[i]}
    res = _drive(gens, solver)
    return [res[i] if i in res else SearchResult(math.nan, KIND_NONE, 0, math.nan, 1,
                                                 FLAG_DEGENERATE) for i in range(B)]


def as_arrays(results: list[SearchResult]) -> dict[str, NDArray[np.generic]]:
    return {
        "u": np.array([r.u for r in results], dtype=float),
        "kind": np.array([r.kind for r in results], dtype=np.int8),
        "mode": np.array([r.mode for r in results], dtype=np.int64),
        "frequency": np.array([r.frequency for r in results], dtype=float),
        "n_solves": np.array([r.n_solves for r in results], dtype=np.int64),
        "flag": np.array([r.flag for r in results], dtype=np.int8),
    }


def first_step(parts: MatrixParts, u_max: float) -> float:
    """First step from the critical speed of the batch's mean train (the warm start).

    ~0.38 u_cr puts the second speed where the Hermite fit of the first two predicts the
    crossing well; without an onset below u_max, u_max / 7.
    """
    mean = MatrixParts(*(np.mean(x, axis=0, keepdims=True)
                         for x in (parts.M, parts.C0, parts.C1, parts.K0, parts.K2)))
    r = search_parts(mean, u_max)[0]
    return _WARM_FRACTION * r.u if math.isfinite(r.u) and r.u > 0 else u_max / 7


def critical_speeds(batch: TrainBatch | MatrixParts, u_max: float = 15.0, *,
                    warm_start: bool = True) -> dict[str, NDArray[np.generic]]:
    """Arrays ``u``, ``kind``, ``mode``, ``frequency``, ``n_solves``, ``flag`` over the batch."""
    if not (math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")
    parts = batch if isinstance(batch, MatrixParts) else solver_parts(batch)[0]
    h = first_step(parts, u_max) if warm_start and parts.M.shape[0] > 1 else None
    return as_arrays(search_parts(parts, u_max, h_init=h))


__all__ = ["FLAG_AMBIGUOUS", "FLAG_BRACKET", "FLAG_DEGENERATE", "FLAG_RESIDUAL", "KIND_DIVERGENCE",
           "KIND_FLUTTER", "KIND_NONE", "SearchResult", "as_arrays", "critical_speeds",
           "divergence_speeds", "first_step", "search_parts"]
