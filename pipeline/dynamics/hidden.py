"""The branches of a window that its dense search does not report.

The dense search of a window (:func:`pipeline.dynamics.windows.search_windows`) stops at the
window's first onset u_k: it bounds every branch of the window below u_k, and nothing above.
A second branch of the same window whose window onset lies a little above u_k can still be
the train's first onset, since a window moves each onset by its own window error: a mode that
has not decayed at the window's cuts (the LEB train's modes near the top of the flutter band
extend over 80 cars and more, against windows of 48) moves by 5e-2 in u, one that has decayed
by 1e-9. So past its first onset a window is scanned up to the ordering limit of the search
(:func:`scan_window`); each branch that turns unstable there is a candidate like a window's
first onset, refined on the full train (:mod:`pipeline.dynamics.long_search`).

What the scan bounds: the number of eigenvalues of the window with Re lambda > 0 at the
scan's speeds (steps of at most ``step``; eigenvectors where that number rises tell the new
branch from those already unstable). A branch that turns unstable and stable again between two
of them (a hump narrower than ``step``), or that crosses in the step in which another one
turns stable again, is not seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.codes import ComplexArray, FloatArray
from pipeline.dynamics.eigensolve import REL_NOISE
from pipeline.dynamics.tracking import state_eig
from pipeline.model.matrices import MatrixParts

#: an unstable eigenvector at one scan speed is the continuation of one at the previous speed
#: when their mass-weighted MAC is at least this (else it is a branch that has just crossed)
SAME_MAC = 0.5


@dataclass(frozen=True)
class Crossing:
    """A window branch through Re lambda = 0 found by :func:`scan_window`: the speed ``u`` of
    the crossing (linear in Re lambda between the two scanned speeds around it), and the
    branch's eigenvalue ``lam`` and displacement vector ``x`` (the window's DOFs) at the
    scanned speed ``u_pair`` just above it."""

    u: float
    u_pair: float
    lam: complex
    x: ComplexArray


def _unstable(lam: ComplexArray) -> np.ndarray:
    """Eigenvalues with Im >= 0 (one of a pair) and Re lambda beyond rounding."""
    return np.flatnonzero((lam.imag >= 0) & (lam.real > REL_NOISE * np.abs(lam) + 1e-15))


def _macs(a: ComplexArray, b: ComplexArray, M: FloatArray) -> FloatArray:
    """Mass-weighted MACs of the columns of a (n, p) against those of b (n, k): (p, k)."""
    Mb = M @ b
    g = np.abs(a.conj().T @ Mb) ** 2
    na = np.einsum("ip,ip->p", a.conj(), M @ a).real
    nb = np.einsum("ik,ik->k", b.conj(), Mb).real
    return np.asarray(g / np.outer(na, nb))


@dataclass(frozen=True)
class Deferred:
    """The ``count`` branches of a window unstable at speed ``u``, their vectors not solved
    for: a scan that goes on from ``u`` solves for them only if a branch crosses in its first
    step (the same solve, so the same vectors, as solving at the end of the earlier scan)."""

    u: float
    count: int


#: the branches unstable where a scan starts: their vectors, or :class:`Deferred`
Known = list[ComplexArray] | Deferred


def scan_window(parts: MatrixParts, known: Known, lo: float, hi: float,
                step: float) -> tuple[list[Crossing], Known, int]:
    """The branches of a window (batch of one) that turn unstable in (lo, hi].

    Parameters
    ----------
    parts
        The window's parts.
    known
        Displacement vectors of the branches unstable (or at their onset) at ``lo``, or the
        :class:`Deferred` an earlier scan up to ``lo`` returned.
    lo, hi
        The speeds scanned (lo: the window's first onset, or the end of an earlier scan).
    step
        Largest distance between two scanned speeds.

    Returns
    -------
    (list of Crossing, list of ndarray or Deferred, int)
        The crossings in (lo, hi], in order of u; the branches unstable at ``hi`` (the
        ``known`` of a scan that goes on from there: their vectors if the last step solved
        for them, else :class:`Deferred`); the eigen-solves spent.
    """
    if not hi > lo:
        return [], known if isinstance(known, Deferred) else list(known), 0
    if isinstance(known, Deferred) and known.u != lo:
        raise ValueError(f"known: deferred at u = {known.u}, the scan starts at {lo}")
    n, M = parts.n, parts.M[0]
    us = np.linspace(lo, hi, max(int(math.ceil((hi - lo) / step)), 1) + 1)
    # eigenvalues first; where the count of unstable ones rises, the vectors tell which is new
    n_known = known.count if isinstance(known, Deferred) else len(known)
    count = [n_known] + [_unstable(z).size for z in
                         state_eig(parts, us[1:], vectors=False)[0]]
    solves = us.size - 1
    out: list[Crossing] = []
    prev: list[ComplexArray] | None = None if isinstance(known, Deferred) else list(known)
    now: Known = Deferred(float(us[-1]), count[-1])
    solved: dict[int, tuple[ComplexArray, ComplexArray]] = {}

    def eig(i: int) -> tuple[ComplexArray, ComplexArray]:
        if i not in solved:
            solved[i] = _eig(parts, float(us[i]))
        return solved[i]

    for i in range(1, us.size):
        if not count[i] > count[i - 1]:
            prev = None  # (not needed unless the count rises next)
            continue
        lam_b, V_b = eig(i)
        a = float(us[i - 1])
        lam_a, V_a = eig(i - 1)
        if prev is None:
            prev = [V_a[:, j] for j in _unstable(lam_a).tolist()]
        old = np.stack(prev, axis=1) if prev else np.zeros((n, 0), dtype=complex)
        for j in _unstable(lam_b).tolist():
            x = V_b[:, j]
            if not old.shape[1] or not (_macs(old, x[:, None], M) >= SAME_MAC).any():
                out.append(_crossing(lam_a, V_a, M, a, float(us[i]), complex(lam_b[j]), x))
        prev = [V_b[:, j] for j in _unstable(lam_b).tolist()]
        if i == us.size - 1:
            now = prev
    return sorted(out, key=lambda c: c.u), now, solves + len(solved)


def _eig(parts: MatrixParts, u: float) -> tuple[ComplexArray, ComplexArray]:
    """Eigenvalues at u and the displacement parts of their vectors (columns)."""
    lam, V = state_eig(parts, u)
    assert V is not None
    return lam[0], V[0][:parts.n]


def _crossing(lam_a: ComplexArray, V_a: ComplexArray, M: FloatArray, a: float, b: float,
              lam: complex, x: ComplexArray) -> Crossing:
    """The crossing in (a, b] of the branch through (lam, x) at b: Re lambda linear between
    its value at b and that of its continuation at a (the eigenvector of largest MAC)."""
    cols = np.flatnonzero(lam_a.imag >= 0) if lam.imag != 0 else np.flatnonzero(
        lam_a.imag == 0)
    ra = lam.real
    if cols.size:
        j = int(cols[int(np.argmax(_macs(x[:, None], V_a[:, cols], M)[0]))])
        ra = float(lam_a[j].real)
    t = 1.0 if not ra < 0 else -ra / (lam.real - ra)
    return Crossing(a + t * (b - a), b, lam, x)


__all__ = ["SAME_MAC", "Crossing", "Deferred", "Known", "scan_window"]
