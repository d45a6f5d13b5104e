"""Stability along u: eigenvalue loci, onsets of flutter and divergence, critical speed.

Two ways to the same numbers. The dense one (``stability_events``, ``method="dense"``) solves
the first-order form lambda z = A(u) z (docs/model.md) on a grid of speeds, tracks the
eigenvalues into branches (mode number = rank by frequency at u = 0) and refines each sign change of
Re lambda on a branch by Brent's method to |du| <= 1e-9. The fast one (``critical_speed``,
``critical_speeds_batch``; :mod:`pipeline.dynamics.search`) finds only the lowest onset, with
about ten solves per realization instead of ~750. ``reference_critical_speeds`` is the plain
check: a 0.01-step scan of max Re lambda and Brent on it. For a train or batch with a stiff
penalty (the LEB penalty form) both refine the onset in the penalty's coordinates
(:mod:`pipeline.dynamics.penalty`), where the dense solve loses digits to the penalty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Literal, cast

import numpy as np
from scipy.optimize import brentq

from pipeline.codes import ComplexArray, FloatArray, InstabilityKind, SearchFlag
from pipeline.dynamics.eigensolve import StateSolver
from pipeline.dynamics.penalty import refine_search_onset
from pipeline.dynamics.search import critical_speeds, search_parts
from pipeline.dynamics.tracking import Branches, state_eig, track
from pipeline.model.matrices import MatrixParts, PenaltyForm, TrainBatch, penalty_form, solver_parts
from pipeline.model.parameters import TrainParameters

Kind = Literal["flutter", "divergence", "none", "failed"]
# the names of the InstabilityKind codes, indexed by code
KIND_NAMES = cast(tuple[Kind, ...], tuple(k.label for k in InstabilityKind))
EventKind = Literal["flutter", "divergence", "coalescence"]

DEFAULT_DU = 0.02  # grid step of the tracking scan (refinement makes u exact to 1e-9)
_RE_TOL = 1e-10  # Re lambda above this counts as unstable
_U_TOL = 1e-9


@dataclass(frozen=True)
class CriticalSpeed:
    """Lowest onset of instability in [0, u_max].

    ``u`` is nan and ``kind`` "none" (``mode`` 0, ``frequency`` nan) when stable up to u_max.
    ``kind`` "failed" (``u``, ``frequency`` nan, ``mode`` 0) when the fast search failed
    (``flag`` has ``SearchFlag.BRACKET`` or ``SearchFlag.DEGENERATE``): nothing is known about
    the train's stability. ``frequency`` is Im lambda at onset (0 for divergence).
    ``n_solves`` counts eigen-solves. ``flag``: 0, or the bits of
    :class:`pipeline.codes.SearchFlag` when a residual check, a bracket, the mode continuation
    or the u = 0 start of the fast search failed.
    """

    u: float
    kind: Kind
    mode: int
    frequency: float
    n_solves: int = 0
    flag: int = 0


@dataclass(frozen=True)
class StabilityEvent:
    """One onset ("flutter", "divergence") or a pair meeting on the real axis ("coalescence")."""

    u: float
    kind: EventKind
    mode: int
    frequency: float


def _parts(params: TrainParameters | MatrixParts) -> MatrixParts:
    """The matrix parts of an entry point's argument: as given, or assembled once here."""
    if isinstance(params, MatrixParts):
        return params
    return solver_parts(TrainBatch.from_parameters(params))[0]


def _penalty(params: TrainParameters | TrainBatch | MatrixParts) -> PenaltyForm | None:
    """The penalty form of a train or batch (None for matrix parts or without a penalty)."""
    return None if isinstance(params, MatrixParts) else penalty_form(params)


def _refined(cs: CriticalSpeed, form: PenaltyForm | None, parts: MatrixParts) -> CriticalSpeed:
    """``cs`` with its onset refined in the penalty coordinates where the dense one is too
    inaccurate (:mod:`pipeline.dynamics.penalty`); a failed refinement keeps the dense onset
    and sets ``SearchFlag.RESIDUAL``."""
    if form is None or cs.kind not in ("flutter", "divergence") or not math.isfinite(cs.u):
        return cs
    got = refine_search_onset(form, parts, 0, cs.u, cs.frequency, cs.kind == "divergence")
    if got is None:
        return cs
    u, f, ok = got
    return replace(cs, u=u, frequency=f, flag=cs.flag | (0 if ok else int(SearchFlag.RESIDUAL)))


def _grid(u_max: float, du: float) -> FloatArray:
    if not (math.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")
    n = max(int(math.ceil(u_max / du)), 2)
    return np.linspace(0.0, u_max, n + 1)


def eigenvalue_loci(params: TrainParameters | MatrixParts, u: FloatArray, *,
                    keep_vectors: bool = False) -> Branches:
    """Tracked eigenvalues of the first-order form at the speeds ``u``.

    Parameters
    ----------
    params
        One train, or its matrix parts (batch size 1).
    u
        Speeds, ascending from 0.
    keep_vectors
        Keep the tracked eigenvectors (``Branches.vectors``).

    Returns
    -------
    Branches
        The eigenvalue loci, numbered by rank of frequency at u[0].
    """
    u = np.asarray(u, dtype=float)
    lam, vec = state_eig(_parts(params), u)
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


def _events_from_branches(parts: MatrixParts, br: Branches) -> tuple[list[StabilityEvent], int]:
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


def stability_events(params: TrainParameters | MatrixParts, u_max: float = 15.0, *,
                     du: float = DEFAULT_DU) -> list[StabilityEvent]:
    """Every onset of flutter or divergence in [0, u_max] per mode, and every coalescence.

    Parameters
    ----------
    params
        One train, or its matrix parts (batch size 1).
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
    parts = _parts(params)
    br = eigenvalue_loci(parts, _grid(u_max, du))
    return _events_from_branches(parts, br)[0]


def critical_speed(params: TrainParameters | MatrixParts, u_max: float = 15.0, *,
                   du: float = DEFAULT_DU, method: Literal["fast", "dense"] = "fast"
                   ) -> CriticalSpeed:
    """Lowest critical u in [0, u_max] with its kind, mode and onset frequency.

    Parameters
    ----------
    params
        One train, or its matrix parts (batch size 1).
    u_max
        Highest speed searched (finite, > 0).
    du
        Grid step of the dense method (unused by the fast one).
    method
        "fast" (default): the adaptive search of :mod:`pipeline.dynamics.search`, u to
        |du| <= 1e-6 (typically 1e-9). "dense": tracking on a grid of step ``du`` with Brent
        refinement of every onset (about 750 solves for u_max = 15).

    Returns
    -------
    CriticalSpeed
        The lowest onset; ``kind`` "none" and ``u`` nan if stable up to u_max, "failed" (``u``
        nan) if the fast search failed. For a train whose model has a penalty form
        (``rigid_joints=False``) ``u`` and ``frequency`` are refined in the penalty's
        coordinates where the dense rounding estimate exceeds 1e-9
        (:func:`pipeline.dynamics.penalty.refine_search_onset`; ``n_solves`` counts the
        search's eigen-solves only; ``SearchFlag.RESIDUAL`` if the refinement failed).
    """
    parts = _parts(params)
    if method == "fast":
        if not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"u_max: must be a finite number > 0, got {u_max!r}")
        r = search_parts(parts, u_max)[0]
        return _refined(CriticalSpeed(r.u, KIND_NAMES[r.kind], r.mode, r.frequency, r.n_solves,
                                      int(r.flag)), _penalty(params), parts)
    if method != "dense":
        raise ValueError(f"method: must be 'fast' or 'dense', got {method!r}")
    grid = _grid(u_max, du)
    br = eigenvalue_loci(parts, grid)
    events, solves = _events_from_branches(parts, br)
    onsets = [e for e in events if e.kind != "coalescence"]
    n = grid.size + solves
    if not onsets:
        return CriticalSpeed(math.nan, "none", 0, math.nan, n)
    e = onsets[0]
    return _refined(CriticalSpeed(e.u, e.kind, e.mode, e.frequency, n),  # type: ignore[arg-type]
                    _penalty(params), parts)


def critical_speeds_batch(batch: TrainBatch | MatrixParts, u_max: float = 15.0, *,
                          warm_start: bool = True) -> dict[str, np.ndarray]:
    """Lowest critical speed of every realization of ``batch``, all searched in lock-step.

    Parameters
    ----------
    batch
        The realizations, or their pre-assembled (possibly reduced) matrix parts.
    u_max
        Highest speed searched (finite, > 0).
    warm_start
        Size the first step from the critical speed of the batch's mean train (one extra
        search for the whole batch, not counted in ``n_solves``). Off, each realization's
        result is independent of the others in the batch.

    Returns
    -------
    dict
        Arrays over the batch: ``u`` (nan if stable up to u_max or failed), ``kind`` (int8,
        :class:`pipeline.codes.InstabilityKind`; 3 = failed), ``mode`` (rank by frequency at
        u = 0, tracked; 0 if none), ``frequency`` (Im lambda at onset, 0 for divergence),
        ``n_solves`` (eigen-solves of the realization) and ``flag`` (int8,
        :class:`pipeline.codes.SearchFlag`; 0 = ok). Given a batch (not matrix parts), the
        onsets refined as :func:`critical_speed`'s.
    """
    if isinstance(batch, MatrixParts):
        return critical_speeds(batch, u_max, warm_start=warm_start)
    parts = solver_parts(batch)[0]
    out = critical_speeds(parts, u_max, warm_start=warm_start)
    form = _penalty(batch)
    if form is None:
        return out
    for i in np.flatnonzero(np.isin(out["kind"], (InstabilityKind.FLUTTER,
                                                  InstabilityKind.DIVERGENCE))).tolist():
        got = refine_search_onset(form, parts, i, float(out["u"][i]),
                                  float(out["frequency"][i]),
                                  out["kind"][i] == InstabilityKind.DIVERGENCE)
        if got is not None:
            out["u"][i], out["frequency"][i] = got[0], got[1]
            if not got[2]:
                out["flag"][i] |= int(SearchFlag.RESIDUAL)
    return out


def reference_critical_speeds(params: TrainBatch | TrainParameters | MatrixParts,
                              u_max: float = 15.0, *, du: float = 0.01
                              ) -> dict[str, np.ndarray]:
    """The plain check of the fast search: a ``du`` scan of max Re lambda, then Brent.

    max over all eigenvalues of Re lambda(u) is continuous; its first sign change on the grid
    (from u = du on) is refined by Brent's method to 1e-12. No mode numbers.

    Parameters
    ----------
    params
        The realizations (a batch or one train), or their matrix parts.
    u_max
        Highest speed scanned.
    du
        Grid step of the scan.

    Returns
    -------
    dict
        Arrays over the batch: ``u``, ``kind`` (as :func:`critical_speeds_batch`),
        ``frequency`` and ``n_solves``.
    """
    if isinstance(params, MatrixParts):
        parts = params
    else:
        b = TrainBatch.from_parameters(params) if isinstance(params, TrainParameters) else params
        parts = solver_parts(b)[0]
    solver = StateSolver(parts)
    B = parts.M.shape[0]
    grid = np.arange(1, int(math.floor(u_max / du + 1e-9)) + 1) * du
    out = {"u": np.full(B, np.nan), "kind": np.zeros(B, np.int8),
           "frequency": np.full(B, np.nan), "n_solves": np.zeros(B, np.int64)}
    for i in range(B):
        count = [0]

        def eigs(u: Any, i: int = i, count: list[int] = count) -> Any:
            u = np.atleast_1d(np.asarray(u, dtype=float))
            count[0] += u.size
            # eigenvalues of A^T are those of A
            return np.linalg.eigvals(solver.transposed_state(np.full(u.size, i), u))

        for s in range(0, grid.size, 50):
            g = grid[s:s + 50]
            pos = np.flatnonzero(eigs(g).real.max(axis=1) > 0)
            if pos.size:
                k = s + int(pos[0])
                lo = float(grid[k - 1]) if k > 0 else 0.0

                def g_max(x: float) -> float:
                    return float(eigs(x)[0].real.max())

                uc = lo if g_max(lo) >= 0 else brentq(
                    g_max, lo, float(grid[k]), xtol=1e-12, rtol=4 * np.finfo(float).eps)
                lam = eigs(uc)[0]
                top = lam[np.argmax(lam.real)]
                out["u"][i] = uc
                out["kind"][i] = (InstabilityKind.DIVERGENCE if abs(top.imag) < 1e-8
                                  else InstabilityKind.FLUTTER)
                out["frequency"][i] = abs(top.imag) if abs(top.imag) >= 1e-8 else 0.0
                break
        out["n_solves"][i] = count[0]
    return out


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


__all__ = ["DEFAULT_DU", "KIND_NAMES", "CriticalSpeed", "EventKind", "Kind", "StabilityEvent",
           "branch_values", "critical_speed", "critical_speeds_batch", "eigenvalue_loci",
           "reference_critical_speeds", "stability_events"]
