"""Cubic Hermite interpolation between solved speeds, and its error estimates.

On an interval [a, b] of length h, with t = (u - a) / h, a branch's value f is the cubic
c0 + c1 t + c2 t^2 + c3 t^3 of the end values and slopes, [c0, c1, c2, c3] =
(``HM0`` + h ``HM1``) @ [f0, f0', f1, f1']. Its error is estimated from the jump of the cubic's
third derivative to the neighbouring interval (:func:`errors`); ``TGRID`` is the grid of t on
which cubics and their bounds are evaluated.
"""

from __future__ import annotations

import numpy as np

from pipeline.codes import ComplexArray, FloatArray
from pipeline.dynamics.search.points import Point

ERR_SAFETY = 4.0
TGRID = np.linspace(0.0, 1.0, 33)[1:]
TPOW = np.stack([np.ones_like(TGRID), TGRID, TGRID**2, TGRID**3])  # (4, T)
W = 16 * TGRID**2 * (1 - TGRID) ** 2  # shape of the Hermite error (1 at t = 1/2)
# the Hermite basis in t-units: [c0, c1, c2, c3] = (HM0 + h HM1) @ [r0, s0, r1, s1]
HM0 = np.array([[1.0, 0, 0, 0], [0, 0, 0, 0], [-3.0, 0, 3.0, 0], [2.0, 0, -2.0, 0]])
HM1 = np.array([[0.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -2.0, 0, -1.0], [0, 1.0, 0, 1.0]])
TPOW_T = np.ascontiguousarray(TPOW.T)  # (T, 4)
W_COL = np.ascontiguousarray(W[:, None])  # (T, 1)
TGRID_COL = np.ascontiguousarray(TGRID[:, None])  # (T, 1)


def errors(ivals: list[tuple[Point, Point, Point | None]], hs: list[float],
           c3: FloatArray | ComplexArray, re: bool) -> FloatArray:
    """Max error estimate of the cubic Hermite interpolant per interval and slot.

    h^4 |d4| / 384 (times a safety factor), d4 from the jump of the third derivative to the
    neighbouring interval; the cubic term itself (4/27 |c3|) when there is no neighbour, and
    for the slots not complex at both ends of the neighbour.

    Parameters
    ----------
    ivals
        Intervals (a, b, neighbour), all with the same slot count n; the neighbour is the
        point before a or after b (None: none).
    hs
        b.u - a.u per interval.
    c3
        (len(ivals), n) cubic coefficients (t-units) of the intervals, of Re lambda (``re``)
        or of lambda.
    re
        Whether c3 is of Re lambda (the neighbours' third derivatives are cached per kind).

    Returns
    -------
    ndarray
        (len(ivals), n) error bounds.
    """
    s6: list[float] = []
    f: list[float] = []
    d3n = np.zeros(c3.shape, dtype=c3.dtype)
    rows: list[tuple[int, Point | None, Point | None]] = []  # not the usual estimate
    missing: list[tuple[int, Point, Point]] = []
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
        # |d3 - d3n| / ((h + hn) / 2) * h^4 / 384 * safety, with d3 = 6 c3 / h^3
        f.append(ERR_SAFETY * 2 / 384 * h**4 / (h + hn))
        got = q.c3_re if re else q.c3_cx
        if got is not None and got[0] is p and got[1] is p.sel and got[2] is q.sel:
            d3n[r] = got[3]
        else:
            missing.append((r, p, q))
        if not (p.allcx and q.allcx):
            rows.append((r, p, q))
    if missing:
        # the neighbours' d3 = 6 / hn^3 x [2, hn, -2, hn] @ [f0, f0', f1, f1'], cached on q
        hn_ = [q.u - p.u for _, p, q in missing]
        Xn = np.array([(p.rs, q.rs) if re else (p.ld, q.ld) for _, p, q in missing])
        rows4 = np.array([[2.0, h, -2.0, h] for h in hn_])[:, None, :]
        Xn = Xn.reshape(len(hn_), 4, c3.shape[1])
        d3 = np.array([6 / h**3 for h in hn_])[:, None] * (rows4 @ Xn)[:, 0]
        for k, (r, p, q) in enumerate(missing):
            d3n[r] = d3[k]
            if re:
                q.c3_re = (p, p.sel, q.sel, d3[k])
            else:
                q.c3_cx = (p, p.sel, q.sel, d3[k])
    est = np.abs(np.array(s6)[:, None] * c3 - d3n) * np.array(f)[:, None]
    for r, p_, q_ in rows:
        cubic = np.abs(c3[r]) * (4 / 27)
        est[r] = cubic if p_ is None or q_ is None else np.where(p_.cx & q_.cx, est[r], cubic)
    return est


def first_root(c: FloatArray) -> float:
    """First t in (0, 1] where a cubic reaches 0, refined by bisection-Newton.

    Parameters
    ----------
    c
        (4,) coefficients c0..c3 in t, with c0 < 0.

    Returns
    -------
    float
        The root (1.0 if the cubic is below 0 on the whole grid: its end value is 0 to
        rounding).
    """
    vals = c @ TPOW
    hit = (vals >= 0).nonzero()[0]
    if hit.size == 0:
        return 1.0  # the end value is 0 to rounding
    k = int(hit[0])
    lo = 0.0 if k == 0 else float(TGRID[k - 1])
    hi = float(TGRID[k])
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


__all__ = ["ERR_SAFETY", "HM0", "HM1", "TGRID", "TGRID_COL", "TPOW", "TPOW_T", "W", "W_COL",
           "errors", "first_root"]
