"""Stability along u: eigenvalue loci and every onset of flutter or divergence (and every
coalescence) of one train.

The first-order form lambda z = A(u) z (docs/model.md) is solved on a grid of speeds, the
eigenvalues are tracked into branches (mode number = rank by frequency at u = 0) and each sign
change of Re lambda on a branch is refined by Brent's method to |du| <= 1e-9. The lowest onset
alone, with far fewer solves, is :func:`pipeline.dynamics.critical_speed`'s question (its
``"tracking"`` method is this scan).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import brentq

from pipeline.codes import ComplexArray, FloatArray
from pipeline.dynamics.system import System, Trains
from pipeline.dynamics.tracking import Branches, state_eig, track
from pipeline.model.base import MatrixParts

EventKind = Literal["flutter", "divergence", "coalescence"]

DEFAULT_DU = 0.02  # grid step of the tracking scan (refinement makes u exact to 1e-9)
_RE_TOL = 1e-10  # Re lambda above this counts as unstable
_U_TOL = 1e-9


@dataclass(frozen=True)
class StabilityEvent:
    """One onset ("flutter", "divergence") or a pair meeting on the real axis ("coalescence")."""

    u: float
    kind: EventKind
    mode: int
    frequency: float


def grid(u_max: float, du: float) -> FloatArray:
    """The tracking grid linspace(0, u_max, n + 1), n = max(ceil(u_max / du), 2).

    Parameters
    ----------
    u_max : float
        Highest speed (finite, > 0).
    du : float
        Largest step.

    Returns
    -------
    numpy.ndarray
    """
    if not (math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")
    n = max(int(math.ceil(u_max / du)), 2)
    return np.linspace(0.0, u_max, n + 1)


def eigenvalue_loci(train: Trains, u: FloatArray, *, keep_vectors: bool = False
                    ) -> Branches:
    """Tracked eigenvalues of one train's first-order form at the speeds ``u`` (its loci: the
    paper's Argand diagrams, Figs 15 and 17).

    Parameters
    ----------
    train
        One train (or a system of one).
    u
        Speeds, ascending from 0.
    keep_vectors
        Keep the tracked eigenvectors (``Branches.vectors``).

    Returns
    -------
    Branches
        The eigenvalue loci (``eigenvalues`` (n_u, 2 n_dof), ``mode``, ``sign``), numbered by
        rank of frequency at u[0]; :func:`branch_values` picks one branch.
    """
    system = System.of(train)
    if system.size != 1:
        raise ValueError(f"eigenvalue_loci: one train, got a batch of {system.size}")
    return track_parts(system.parts, u, keep_vectors=keep_vectors)


def track_parts(parts: MatrixParts, u: FloatArray, *, keep_vectors: bool = False
                ) -> Branches:
    """:func:`eigenvalue_loci` of matrix parts of batch size 1."""
    u = np.asarray(u, dtype=float)
    lam, vec = state_eig(parts, u)
    assert vec is not None
    return track(u, lam, vec, keep_vectors=keep_vectors)

class _BranchSolver:
    """Eigenvalue of one branch at any u in a bracket, by nearest match to the interpolation."""

    def __init__(self, parts: MatrixParts, u0: float, lam0: complex, u1: float, lam1: complex):
        self.parts, self.u0, self.lam0, self.u1, self.lam1 = parts, u0, lam0, u1, lam1
        self.n_solves = 0

    def __call__(self, u: float) -> complex:
        if u == self.u0:  # the tracked ends, so that the bracket's signs are the scan's
            return complex(self.lam0)
        if u == self.u1:
            return complex(self.lam1)
        lam, _ = state_eig(self.parts, u, vectors=False)
        self.n_solves += 1
        lam = lam[0]
        t = (u - self.u0) / (self.u1 - self.u0)
        target = self.lam0 + t * (self.lam1 - self.lam0)
        # the target's half plane, and the real axis (a branch that coalesces in the bracket)
        same_half = lam if target.imag == 0 else lam[
            (np.sign(lam.imag) == np.sign(target.imag)) | (lam.imag == 0)]
        if same_half.size == 0:
            same_half = lam
        return complex(same_half[np.argmin(np.abs(same_half - target))])


def events_from_branches(parts: MatrixParts, br: Branches) -> tuple[list[StabilityEvent], int]:
    """Every onset and coalescence along tracked loci, each refined to 1e-9; and the solves
    the refinement spent.

    Parameters
    ----------
    parts : MatrixParts
        The member's parts (batch size 1).
    br : Branches
        Its tracked loci (:func:`eigenvalue_loci`).

    Returns
    -------
    tuple
        The events sorted by (u, mode), and the eigen-solves of the refinement.
    """
    u, lam = br.u, br.eigenvalues
    events: list[StabilityEvent] = []
    solves = 0
    re = lam.real
    for b in range(lam.shape[1]):
        mode = int(br.mode[b])
        for k in range(2, u.size):
            a_, b_ = lam[k - 1, b], lam[k, b]
            if re[k - 1, b] <= _RE_TOL < re[k, b]:
                if b_.imag < 0 or (a_.imag < 0 and b_.imag != 0):
                    continue  # the conjugate partner reports the flutter onset
                # (b_ real: a divergence, even when the branch coalesced within this step)
                f = _BranchSolver(parts, u[k - 1], a_, u[k], b_)
                uc = brentq(lambda x, f=f: f(x).real, u[k - 1], u[k], xtol=_U_TOL, rtol=1e-15)
                lc = f(uc)
                solves += f.n_solves
                kind: EventKind = "divergence" if abs(lc.imag) <= 1e-9 else "flutter"
                events.append(StabilityEvent(float(uc), kind, mode, abs(lc.imag)))
            if br.sign[b] == 1 and a_.imag > 0 and b_.imag == 0:
                f = _BranchSolver(parts, u[k - 1], a_, u[k], b_)
                lo, hi = float(u[k - 1]), float(u[k])
                while hi - lo > _U_TOL:
                    mid = 0.5 * (lo + hi)
                    lm, _ = state_eig(parts, mid, vectors=False)
                    solves += 1
                    near = lm[0][np.argmin(np.abs(lm[0] - f.lam0 - (f.lam1 - f.lam0)
                                                  * (mid - lo) / (f.u1 - lo)))]
                    if near.imag == 0:
                        hi = mid
                    else:
                        lo = mid
                events.append(StabilityEvent(0.5 * (lo + hi), "coalescence", mode, 0.0))
    events.sort(key=lambda e: (e.u, e.mode))
    return events, solves


def stability_events(train: Trains, u_max: float = 15.0, *, du: float = DEFAULT_DU
                     ) -> list[StabilityEvent]:
    """Every onset of flutter or divergence in [0, u_max] per mode, and every coalescence.

    Parameters
    ----------
    train
        One train (or a system of one).
    u_max
        Highest speed scanned (finite, > 0).
    du
        Grid step of the tracking scan; each event is refined to |du| <= 1e-9.

    Returns
    -------
    list of StabilityEvent
        Sorted by u. Each has ``u``, ``kind`` ("flutter" | "divergence" | "coalescence"),
        ``mode`` (1-based, rank by frequency at u = 0) and ``frequency`` (Im lambda there).
    """
    system = System.of(train)
    if system.size != 1:
        raise ValueError(f"stability_events: one train, got a batch of {system.size}")
    parts = system.parts
    return events_from_branches(parts, track_parts(parts, grid(u_max, du)))[0]


def branch_values(br: Branches, mode: int, sign: int = 1) -> ComplexArray:
    """Eigenvalues along u of one branch of ``mode``.

    Parameters
    ----------
    br
        Tracked loci (:func:`eigenvalue_loci`).
    mode
        1-based mode number.
    sign
        +1: the branch with Im lambda >= 0 at u = 0 (the larger of a real pair); -1: its
        partner.

    Returns
    -------
    ndarray
        (n_u,) the branch's eigenvalues.
    """
    cols = np.flatnonzero((br.mode == mode) & (br.sign == sign))
    return br.eigenvalues[:, cols[0]]


#: relative gap below which two branches are tied at the onset (:func:`onset_gaps`)
TIE_GAP = 1e-3


def onset_gaps(parts: MatrixParts, u: FloatArray, frequency: FloatArray,
               flutter: np.ndarray) -> FloatArray:
    """Per train, how near the critical branch's nearest neighbour is at the onset.

    At a flutter onset u_c with frequency omega_c the critical eigenvalue lambda_c of A(u_c)
    is the one nearest i omega_c; the gap is ``min |lambda - lambda_c| / |lambda_c|`` over
    the other eigenvalues with Im lambda >= 0 (the conjugate half is the mirror image). Below
    :data:`TIE_GAP` the two branches are tied there: the eigenvectors of a nearly double
    eigenvalue mix, so the branch continued from u = 0 that carries the onset, and with it
    the mode number (the rank at u = 0), is not determined by the train (a perturbation of
    relative size ~ the gap swaps them). The u_c and omega_c found stand. A divergence onset
    (lambda_c = 0 has no scale) and a train without an onset get NaN.

    Parameters
    ----------
    parts : MatrixParts
        The trains' solver parts (B, n, n).
    u, frequency : ndarray, shape (B,)
        The onset speeds and frequencies (NaN: none).
    flutter : ndarray, shape (B,)
        True where the onset is a flutter onset.

    Returns
    -------
    ndarray, shape (B,)
        The relative gaps (NaN where not defined).
    """
    u = np.asarray(u, dtype=float)
    w = np.asarray(frequency, dtype=float)
    out = np.full(u.shape, np.nan)
    idx = np.flatnonzero(np.asarray(flutter, dtype=bool) & np.isfinite(u) & np.isfinite(w)
                        & (w > 0))
    if not idx.size:
        return out
    sub = MatrixParts(parts.M[idx], parts.C0[idx], parts.C1[idx], parts.K0[idx],
                      parts.K2[idx])
    lam, _ = state_eig(sub, u[idx], vectors=False)
    rows = np.arange(idx.size)
    c = np.argmin(np.abs(lam - 1j * w[idx, None]), axis=-1)
    lc = lam[rows, c]
    dist = np.abs(lam - lc[:, None])
    dist[rows, c] = np.inf
    dist[lam.imag < 0] = np.inf
    out[idx] = dist.min(axis=-1) / np.abs(lc)
    return out


__all__ = ["DEFAULT_DU", "TIE_GAP", "EventKind", "StabilityEvent", "branch_values",
           "eigenvalue_loci", "events_from_branches", "grid", "onset_gaps", "stability_events",
           "track_parts"]
