"""Solved speeds of the search, and the grouping that every batched step shares.

A solve's eigenvalues with Im >= 0 are its *candidates* (:class:`Cand`); a *point*
(:class:`Point`) is a solved speed whose candidates are assigned to the search's *slots* (one per
mode, numbered by rank of frequency at u = 0). Every step of the search works on stacks of equal
shapes: :func:`groups` forms them, first-seen order kept, at most ``size`` requests each.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import BoolArray, ComplexArray, FloatArray, IntArray
from pipeline.dynamics.eigensolve import REL_NOISE, Candidates

BATCH = 32  # requests per stacked batch (its arrays stay in cache)

_S = TypeVar("_S", bound=np.generic)


def groups(keys: list[tuple[int, ...]], size: int) -> list[list[int]]:
    """Indices of equal keys, grouped (first-seen order) in groups of at most size.

    Parameters
    ----------
    keys
        One key per request (the shapes its stacked arrays need equal).
    size
        Largest group.

    Returns
    -------
    list of list of int
        The groups of request indices, each in the requests' order.
    """
    out: dict[tuple[int, ...], list[int]] = {}
    for r, key in enumerate(keys):
        out.setdefault(key, []).append(r)
    return [rows[s:s + size] for rows in out.values() for s in range(0, len(rows), size)]


def stack(xs: list[NDArray[_S]]) -> NDArray[_S]:
    """np.array(xs) (a new leading axis), for one array a view: for reading only.

    Parameters
    ----------
    xs : list[NDArray]
        Arrays of one shape and dtype (at least one).

    Returns
    -------
    NDArray
        An array of shape (len(xs),) + xs[0].shape; for a single array a read-only-by-convention
        view of it (``xs[0][None]``), not a copy.
    """
    return xs[0][None] if len(xs) == 1 else np.array(xs)


_ARANGE: dict[int, IntArray] = {}


def arange(n: int) -> IntArray:
    """np.arange(n), cached.

    Parameters
    ----------
    n : int
        The length.

    Returns
    -------
    IntArray
        ``np.arange(n)``, shared between callers: do not modify it.
    """
    ar = _ARANGE.get(n)
    if ar is None:
        ar = _ARANGE.setdefault(n, np.arange(n))
    return ar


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


class Cand:
    """One solve's candidates and the per-candidate arrays that slot selections are taken of.

    ``ld`` (2, m): lambda and d lambda/du; ``rs`` its real part; ``cx``: complex with a finite
    slope; ``fin``: finite slope; ``fl``: the rounding level of Re lambda. Made by :func:`cands`.
    """

    __slots__ = ("c", "u", "lam", "dlam", "ld", "rs", "real", "any_real", "cx", "all_cx", "fin",
                 "all_fin", "fl")

    def __init__(self, c: Candidates, ld: ComplexArray, cx: BoolArray, fin: BoolArray):
        self.c = c
        self.u = c.u
        self.lam, self.dlam, self.real = c.lam, c.dlam, c.real
        self.ld = ld
        self.rs = ld.real  # (2, m): Re lambda and its u-slope
        m = c.lam.size
        self.any_real = bool(np.count_nonzero(c.real))
        self.cx, self.fin = cx, fin
        self.all_cx = np.count_nonzero(cx) == m
        self.all_fin = np.count_nonzero(fin) == m
        self.fl = REL_NOISE * np.abs(c.lam) + 1e-15 if c.fl is None else c.fl


def cands(cs: list[Candidates]) -> list[Cand]:
    """:class:`Cand` of many solves; the masks of equal candidate counts formed stacked.

    Parameters
    ----------
    cs
        The solves' candidates (:meth:`pipeline.dynamics.eigensolve.StateSolver.solve`).

    Returns
    -------
    list of Cand
        One per solve, in order.
    """
    lds: list[ComplexArray] = []
    for c in cs:
        ld = c.ld
        if ld is None:
            ld = np.empty((2, c.lam.size), dtype=complex)
            ld[0] = c.lam
            ld[1] = c.dlam
        lds.append(ld)
    out: list[Cand] = [None] * len(cs)  # type: ignore[list-item]
    for rows in groups([(ld.shape[1],) for ld in lds], 8 * BATCH):
        dl = np.array([lds[r] for r in rows])[:, 1]  # (B, m) d lambda/du
        cx = ~np.array([cs[r].real for r in rows]) & np.isfinite(dl.real)
        fin = np.isfinite(dl)
        for b, r in enumerate(rows):
            out[r] = Cand(cs[r], lds[r], cx[b], fin[b])
    return out


class Point:
    """A solved speed: its candidates, the slot -> candidate assignment and slot arrays.

    ``fl`` is the rounding level of Re lambda; ``fin``: d lambda/du finite; ``c3_re`` /
    ``c3_cx`` cache the scaled third derivative of the interval ending here, of Re lambda and
    of lambda (see :func:`pipeline.dynamics.search.hermite.errors`).
    """

    __slots__ = ("u", "cd", "cand", "sel", "cost", "lam", "dlam", "re", "dre", "real", "cx",
                 "fl", "fin", "rs", "ld", "allcx", "allfin", "c3_re", "c3_cx")

    def __init__(self, cd: Cand, sel: IntArray, cost: FloatArray | None):
        self.u = cd.u
        self.cd = cd
        self.cand = cd.c
        self.cost = cost
        self.set_sel(sel)

    def set_sel(self, sel: IntArray) -> None:
        """Assign the slots to the candidates ``sel`` and take the slot arrays.

        Parameters
        ----------
        sel : IntArray
            For each slot (tracked branch), the index of the candidate eigenvalue assigned to it.
        """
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
        # (the neighbour p, p.sel, self.sel, d3 of the interval p -> self)
        self.c3_re: tuple[Point, IntArray, IntArray, FloatArray] | None = None
        self.c3_cx: tuple[Point, IntArray, IntArray, ComplexArray] | None = None

    def amb(self, j: int) -> float:
        """Cost of slot j's assignment over the best alternative for its row or column.

        Parameters
        ----------
        j : int
            The slot.

        Returns
        -------
        float
            The ratio of the chosen cost to the cheapest alternative in its row or column of
            ``cost``; 0 without a cost matrix (or a single slot), inf if the alternative costs 0
            and the choice does not. Near 1: an ambiguous match.
        """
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


__all__ = ["BATCH", "Cand", "Point", "arange", "cands", "groups", "stack"]
