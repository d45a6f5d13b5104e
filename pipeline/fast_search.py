"""Critical speeds with few eigen-solves, batched over realizations.

Per realization the search keeps a sorted list of solved speeds. At each it holds, for every
mode ("slot": the mode's eigenvalue with Im >= 0, numbered by rank of frequency at u = 0),
lambda and d lambda/du (:mod:`pipeline.eigensolve`).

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
it needs; :func:`_drive` solves all requests of one round in one batch.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from pipeline.eigensolve import REL_NOISE, BoolArray, Candidates, ComplexArray, StateSolver
from pipeline.model.matrices import MatrixParts, TrainBatch, solver_parts
from pipeline.model.parameters import FloatArray
from pipeline.tracking import label_modes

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


class _Point:
    """A solved speed: its candidates, the slot -> candidate assignment and slot arrays."""

    __slots__ = ("u", "cand", "sel", "cost", "lam", "dlam", "re", "dre", "real", "cx", "fl",
                 "_rs", "_ld", "allcx")

    def __init__(self, cand: Candidates, sel: NDArray[np.intp], cost: FloatArray | None):
        self.u = cand.u
        self.cand = cand
        self.cost = cost
        self.set_sel(sel)

    def set_sel(self, sel: NDArray[np.intp]) -> None:
        self.sel = sel
        self.lam = self.cand.lam[sel]
        self.dlam = self.cand.dlam[sel]
        self.re = self.lam.real
        self.dre = self.dlam.real
        self.real = self.cand.real[sel]
        self.cx = ~self.real & np.isfinite(self.dre)
        self.allcx = bool(self.cx.all())
        self.fl = REL_NOISE * np.abs(self.lam) + 1e-15  # rounding level of Re lambda
        self._rs: FloatArray | None = None
        self._ld: ComplexArray | None = None

    @property
    def rs(self) -> FloatArray:
        """(2, n): Re lambda and its u-slope."""
        if self._rs is None:
            self._rs = np.empty((2, self.re.size))
            self._rs[0] = self.re
            self._rs[1] = self.dre
        return self._rs

    @property
    def ld(self) -> ComplexArray:
        """(2, n): lambda and its u-slope."""
        if self._ld is None:
            self._ld = np.empty((2, self.lam.size), dtype=complex)
            self._ld[0] = self.lam
            self._ld[1] = self.dlam
        return self._ld

    def amb(self, j: int) -> float:
        """Cost of slot j's assignment over the best alternative for its row or column."""
        if self.cost is None or self.cost.shape[0] < 2:
            return 0.0
        c = self.cost
        s = int(self.sel[j])
        best = c[j, s]
        row = c[j].copy()
        row[s] = np.inf
        col = c[:, s].copy()
        col[j] = np.inf
        other = min(row.min(), col.min())
        return float(best / other) if other > 0 else (0.0 if best == 0 else math.inf)


def _match(a: _Point, c: Candidates, prev: _Point | None) -> tuple[NDArray[np.intp], FloatArray]:
    """Assign a's slots to candidates c by the trapezoid residual (cost matrix returned).

    The residual of a true pair is -h^3 (d3 lambda / du3) / 12 + O(h^4); with a previous
    point the third derivative of the cubic on [prev, a] is taken out, leaving O(h^4).
    """
    h = c.u - a.u
    base = a.lam + (0.5 * h) * a.dlam
    if prev is not None:
        hp = a.u - prev.u
        d3 = (h**3 / (2 * hp**3)) * (2 * (prev.lam - a.lam) + hp * (prev.dlam + a.dlam))
        base = base - np.where(prev.cx & a.cx, d3, 0.0)
    cost = np.abs(c.lam - (0.5 * h) * c.dlam - base[:, None])
    if not np.isfinite(cost).all():
        cost[~np.isfinite(cost)] = 1e300
    rows, cols = linear_sum_assignment(cost)
    sel = cols if rows.size == a.lam.size else _full_sel(rows, cols, a.lam.size)
    newly = np.flatnonzero(~a.real & c.real[sel])
    if newly.size and c.lam.size > sel.size:
        sel = _larger_real(sel, newly, c)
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


def _third(f0: ComplexArray | FloatArray, g0: ComplexArray | FloatArray,
           f1: ComplexArray | FloatArray, g1: ComplexArray | FloatArray, h: float) -> NDArray:
    """Third derivative (per u^3) of the cubic Hermite interpolant of each slot."""
    return 6 * (2 * (f0 - f1) + h * (g0 + g1)) / h**3


def _c3_row(h: float) -> FloatArray:
    """Row giving the Hermite cubic coefficient (t-units) from [f0, g0, f1, g1]."""
    return np.array([2.0, h, -2.0, h])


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
    Xn = np.concatenate((p.rs, q.rs) if re else (p.ld, q.ld))
    c3n = _c3_row(hn) @ Xn
    # |d3 - d3n| / ((h + hn) / 2) * h^4 / 384 * safety, with d3 = 6 c3 / h^3
    f = _ERR_SAFETY * 2 / 384 * h**4 / (h + hn)
    est = np.abs((6 / h**3) * c3 - (6 / hn**3) * c3n) * f
    if not (p.allcx and q.allcx):
        est = np.where(p.cx & q.cx, est, np.abs(c3) * (4 / 27))
    return np.asarray(est)


@dataclass
class _Decision:
    kind: str  # "safe" | "split" | "root"
    u: float = math.nan
    slot: int = -1
    frequency: float = math.nan
    why: str = ""


def _first_root(c: FloatArray) -> float:
    """First t in (0, 1] where the cubic c (4,) reaches 0, refined by bisection-Newton."""
    vals = c @ _TPOW
    hit = np.flatnonzero(vals >= 0)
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


def _assess(a: _Point, b: _Point, nb: _Point | None, at_div: bool) -> _Decision:
    """Is (a.u, b.u] free of flutter onsets? Else where to solve next, or the root."""
    h = b.u - a.u
    floor = np.maximum(a.fl, b.fl)
    X = np.concatenate((a.rs, b.rs))  # rows r0, s0, r1, s1
    r1 = b.re
    partial = not (a.allcx and b.allcx)
    if partial:
        cx = a.cx & b.cx
        X[:, ~cx] = [[-1.0], [0.0], [-1.0], [0.0]]  # real or undefined: not a flutter candidate
    c = np.array([[1.0, 0, 0, 0], [0, h, 0, 0], [-3.0, -2 * h, 3.0, -h], [2.0, h, -2.0, h]]) @ X
    err = _error(a, b, nb, c[3], True)
    if partial:
        err[~cx] = 0.0
    F = c.T @ _TPOW
    F += err[:, None] * _W
    Fmax = F.max(axis=1)
    danger = Fmax > -floor
    if not danger.any():
        # a branch that became real inside and is positive, or any positive eigenvalue that
        # no slot accounts for: bisect (the Hermite model does not hold there)
        stray = b.cand.unstable_complex or (b.cand.unstable_real and not at_div)
        if stray or ((a.real != b.real) & (r1 > floor)).any():
            if h < _H_MIN:
                return _Decision("root", b.u, -1, 0.0)
            return _Decision("split", 0.5 * (a.u + b.u), -1, why="bisect")
        return _Decision("safe")
    F += floor[:, None]
    sign = danger & (r1 > -floor)  # a branch within rounding of 0 at b has its root there
    roots = np.flatnonzero(sign)
    t_root = {int(j): _first_root(c[:, j]) for j in roots}
    if h < _H_MIN:
        if not t_root:
            return _Decision("safe")
        j = min(t_root, key=t_root.__getitem__)
        return _Decision("root", a.u + t_root[j] * h, j, _imag_at(a, b, j, t_root[j], h))
    bumps = np.flatnonzero(danger & ~sign)
    first_danger = np.argmax(F[bumps] > 0, axis=1) if bumps.size else np.zeros(0, int)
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
    jb = int(bumps[np.argmin(first_danger)])
    tm = min(max(float(_TGRID[np.argmax(F[jb])]), 0.05), 0.95)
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
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(n2 > 0, -(D0 * e.conj()).real / n2, 0.0), 0.0, 1.0)
    return np.asarray(np.abs(D0 + t * e))


def _path_check(pts: list[_Point], j: int, upto: int, cache: set[tuple[float, ...]]
                ) -> tuple[int, float] | None:
    """First interval on slot j's path (pts[0..upto]) whose continuation may be wrong.

    Either the assignment was ambiguous, or another branch's Hermite path passes closer to
    j's than their estimated errors (a crossing and a veering look alike at this step).
    Returns (interval index m, speed to solve) or None.
    """
    for m in range(min(upto, len(pts) - 1)):
        a, b = pts[m], pts[m + 1]
        key = (a.u, b.u, float(j), float(a.sel[j]), float(b.sel[j]))
        if key in cache:
            continue
        if a.real[j] != b.real[j]:  # the pair met on the real axis inside: no smooth path
            cache.add(key)
            continue
        if b.amb(j) > _AMB_MAX:
            return m, 0.5 * (a.u + b.u)
        # Hermite paths hold where a branch is complex at both ends or real at both ends
        ok = (a.real == b.real) & np.isfinite(a.dlam) & np.isfinite(b.dlam)
        if not ok[j]:
            cache.add(key)
            continue
        ok[j] = False
        h = b.u - a.u
        D0, D1 = a.lam - a.lam[j], b.lam - b.lam[j]
        G0, G1 = a.dlam - a.dlam[j], b.dlam - b.dlam[j]
        c3 = 2 * (a.lam - b.lam) + h * (a.dlam + b.dlam)
        nb = pts[m - 1] if m > 0 else (pts[m + 2] if m + 2 < len(pts) else None)
        e = _error(a, b, nb, c3, False)
        tol = _KAPPA * (e + e[j]) + 1e-13
        lower = _segment_distance(D0, D1) - (4 / 27) * h * (np.abs(G0) + np.abs(G1))
        near = np.flatnonzero(ok & (lower < tol))
        if near.size:
            dd = D1[near] - D0[near]
            cD = np.stack([D0[near], h * G0[near], 3 * dd - h * (2 * G0[near] + G1[near]),
                           -2 * dd + h * (G0[near] + G1[near])])
            dist = np.abs(cD.T @ _TPOW)
            close = dist.min(axis=1) < tol[near]
            if close.any():
                kk = int(np.argmin(np.where(close, dist.min(axis=1), np.inf)))
                t = min(max(float(_TGRID[int(np.argmin(dist[kk]))]), 0.1), 0.9)
                return m, a.u + t * h
        cache.add(key)
    return None


def _next_step(pts: list[_Point], h_init: float) -> float:
    """Step from the last point: error control on the last interval, aimed at a crossing."""
    b = pts[-1]
    if len(pts) == 1:
        return h_init
    a = pts[-2]
    h = b.u - a.u
    cx = a.cx & b.cx
    if not cx.any():
        return _RHO_MAX * h
    c3 = 2 * (a.re - b.re) + h * (a.dre + b.dre)
    err = _error(a, b, pts[-3] if len(pts) >= 3 else None, c3, True)
    q = float(np.max(np.where(cx, err / (_THETA * np.abs(b.re) + b.fl), 0.0)))
    rho = _RHO_MAX if q <= 0 else min(_RHO_MAX, max(0.25, 0.9 * q ** (-0.25)))
    hn = rho * h
    use = pts[-3:]
    ok = cx.copy()
    for p in use:
        ok &= p.cx
    sc = _predicted_crossing(use, ok, hn)
    if sc < hn:
        hn = sc * 1.01 + 1e-4 * h
    return float(hn)


def _predicted_crossing(use: list[_Point], ok: BoolArray, hmax: float) -> float:
    """Distance from use[-1] to the first zero of any slot's extrapolated Hermite fit."""
    if not ok.any():
        return math.inf
    b = use[-1]
    scale = b.u - use[0].u
    x = np.array([(p.u - b.u) / scale for p in use])
    pw = np.arange(2 * len(use))
    V = np.empty((2 * len(use), pw.size))  # rows: value, slope (per x) at each point
    V[0::2] = x[:, None] ** pw
    V[1::2] = pw * x[:, None] ** np.maximum(pw - 1, 0) / scale
    rhs = np.concatenate([p.rs for p in use])[:, ok]
    try:
        coef = np.linalg.solve(V, rhs)
    except np.linalg.LinAlgError:
        return math.inf
    s = hmax * _TGRID
    top = (((hmax / scale) * _TGRID)[:, None] ** pw @ coef).max(axis=1)
    hit = np.flatnonzero(top >= 0)
    if hit.size == 0:
        return math.inf
    k = int(hit[0])
    s_lo, t_lo = (0.0, float(b.re[ok].max())) if k == 0 else (float(s[k - 1]), float(top[k - 1]))
    t_hi = float(top[k])
    return s_lo + (float(s[k]) - s_lo) * (-t_lo) / (t_hi - t_lo) if t_hi > t_lo else float(s[k])


def _search(solver: StateSolver, i: int, u_max: float, h_init: float, start: _Point | None,
            u_div: float, zero_tol: float) -> Generator[float, Candidates, SearchResult]:
    """The search for member i (a generator: yields speeds, receives their Candidates)."""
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
            if pts[k].u >= u_lim:
                if u_lim == u_max and u_div > u_max:
                    return result(math.nan, KIND_NONE, 0, math.nan, flag)
                last = pts[-1]
                z = int(np.argmin(np.abs(last.cand.lam)))  # the eigenvalue at 0
                mine = np.flatnonzero(last.sel == z)
                if mine.size:
                    j = int(mine[0])
                    fix = _path_check(pts, j, len(pts) - 1, checked)
                else:  # no branch was continued onto it: resolve the last step
                    real = np.flatnonzero(last.real)
                    j = int(real[np.argmin(np.abs(last.lam[real]))]) if real.size else -1
                    fix = (len(pts) - 2, 0.5 * (pts[-2].u + last.u))
                if fix is not None and amb_fixes < _MAX_AMB_FIXES:
                    m, um = fix
                    amb_fixes += 1
                    cand = yield um
                    n_solves += 1
                    why.append("mode")
                    _insert(pts, m + 1, cand)
                    k = m
                    continue
                if fix is not None:
                    flag |= FLAG_AMBIGUOUS
                if abs(last.cand.lam[z]) > zero_tol:
                    flag |= FLAG_RESIDUAL
                return result(u_div, KIND_DIVERGENCE, j + 1, 0.0, flag)
            hn = _next_step(pts, h_init)
            un = min(pts[k].u + hn, u_lim)
            if u_lim - un < 1e-3 * hn:
                un = u_lim
            cand = yield un
            n_solves += 1
            why.append("step")
            sel, cost = _match(pts[k], cand, pts[k - 1] if k > 0 else None)
            pts.append(_Point(cand, sel, cost))
            continue
        a, b = pts[k], pts[k + 1]
        nb = pts[k - 1] if k > 0 else (pts[k + 2] if k + 2 < len(pts) else None)
        d = _assess(a, b, nb, b.u >= u_div - 1e-12)
        if d.kind == "safe":
            k += 1
            continue
        if d.kind == "split":
            cand = yield d.u if a.u < d.u < b.u else 0.5 * (a.u + b.u)
            n_solves += 1
            why.append(d.why)
            _insert(pts, k + 1, cand)
            continue
        j = d.slot
        if j < 0:
            return result(d.u, KIND_FLUTTER, 0, math.nan, flag | FLAG_BRACKET)
        # a converged root: the critical branch's continuation must be unambiguous up to it
        fix = _path_check(pts, j, k + 1 if abs(b.u - d.u) < abs(a.u - d.u) else k, checked)
        if fix is not None and amb_fixes < _MAX_AMB_FIXES:
            m, um = fix
            amb_fixes += 1
            cand = yield um
            n_solves += 1
            why.append("mode")
            _insert(pts, m + 1, cand)
            k = m
            continue
        if fix is not None:
            flag |= FLAG_AMBIGUOUS
        near = a if abs(a.u - d.u) <= abs(b.u - d.u) else b
        if solver.residual(i, near.cand, int(near.sel[j])) > _RESID_MAX:
            flag |= FLAG_RESIDUAL
        return result(d.u, KIND_FLUTTER, j + 1, d.frequency, flag)


def _insert(pts: list[_Point], pos: int, cand: Candidates) -> None:
    """Insert a solved speed at pts[pos] and re-continue the branches to its right."""
    sel, cost = _match(pts[pos - 1], cand, pts[pos - 2] if pos >= 2 else None)
    pts.insert(pos, _Point(cand, sel, cost))
    for m in range(pos + 1, len(pts)):
        sel, cost = _match(pts[m - 1], pts[m].cand, pts[m - 2] if m >= 2 else None)
        pts[m].cost = cost
        if np.array_equal(sel, pts[m].sel):
            break
        pts[m].set_sel(sel)


def _label_start(c: Candidates) -> tuple[_Point, bool]:
    """Slots at u = 0 from a first-order solve (dampers present): label_modes' numbering."""
    lam = c.lam
    mode, sign = label_modes(np.concatenate([lam, np.conj(lam[~c.real])]))
    n = int(mode.max()) if mode.size else 0
    sel = np.full(n, -1, dtype=np.intp)
    for idx in range(lam.size):
        if sign[idx] == 1 and mode[idx] > 0:
            sel[mode[idx] - 1] = idx
    ok = bool((sel >= 0).all())
    if not ok:
        sel = np.arange(min(n, lam.size), dtype=np.intp)
    return _Point(c, sel, None), ok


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
    M, K0, C1 = parts.M[ids], parts.K0[ids], parts.C1[ids]
    dm = np.diagonal(M, axis1=1, axis2=2)
    if np.array_equal(M, dm[:, :, None] * np.eye(n)) and np.all(dm > 0):
        s = 1 / np.sqrt(dm)
        A = s[:, :, None] * K0 * s[:, None, :]
        w2, psi = np.linalg.eigh(0.5 * (A + np.swapaxes(A, 1, 2)))
        phi = s[:, :, None] * psi
    else:
        from pipeline.modal import symmetric_modes

        w2, phi = symmetric_modes(M, K0)
    d = -0.5 * np.einsum("bji,bji->bi", phi, C1 @ phi)
    for k, b in enumerate(ids):
        if not np.all(w2[k] > 1e-12 * np.max(np.abs(w2[k]))):  # rigid-body modes
            bad[b] = True
            continue
        cand = Candidates(0.0, 1j * np.sqrt(w2[k]), d[k].astype(complex),
                          np.zeros(n, dtype=bool))
        starts[b] = _Point(cand, np.arange(n, dtype=np.intp), None)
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


def _drive(gens: dict[int, Generator[float, Candidates, SearchResult]], solver: StateSolver
           ) -> dict[int, SearchResult]:
    """Run the searches in lock-step: one batched solve per round for all pending requests."""
    results: dict[int, SearchResult] = {}
    pending: dict[int, float] = {}
    for i, g in gens.items():
        try:
            pending[i] = next(g)
        except StopIteration as stop:
            results[i] = stop.value
    while pending:
        idx = np.fromiter(pending.keys(), dtype=np.intp, count=len(pending))
        u = np.fromiter(pending.values(), dtype=float, count=len(pending))
        sols = solver.solve(idx, u)
        pending = {}
        for i, c in zip(idx.tolist(), sols, strict=True):
            try:
                pending[i] = gens[i].send(c)
            except StopIteration as stop:
                results[i] = stop.value
    return results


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
