"""Numerical guards of the kernel: every realization's results are checked before they are stored.

A realization that fails a check gets bits in ``solver_flag`` (documented in the variable's
attrs, ``SOLVER_FLAG_ATTRS`` in :mod:`pipeline.study.store.schema`) and the values of the affected
analysis are replaced by their invalid values (``VarSpec.invalid``): NaN, integers 0,
``instability_kind`` 3 (failed: a realization without a valid critical speed never reads as
stable). No number that failed a check is ever stored as a valid result. Bit 1 (modal values
invalid) and bit 2 (critical-speed values invalid) summarise the reasons in the higher bits.

The checks, all cheap next to the solves they check:

- modal residual: ``||K phi - w^2 M phi|| / ((||K|| + w^2 ||M||) ||phi||)`` of every stored
  mode (the backward error, ~1e-16 for a sound solve) must stay below
  :data:`MODAL_RESIDUAL_MAX` and every value must be finite;
- conditioning: ``max(||r||, eps ||K|| ||phi||) / (w^2 ||M phi||)`` estimates the relative
  error of each stored w^2. Above :data:`CONDITION_MAX` (one support ~1e12 stiffer than the
  rest, or w^2 <= 0) the realization is ill-conditioned: its modes and its critical speed
  are both unreliable. The paper's LEB shear penalty (k_eta ~ 2.8e9) estimates 1.5e-4 and
  passes; its onsets, though, drown in rounding (Re lambda of the critical pair is only known
  to ~3e-7 once K2 u^2 is added to the penalty's 1e10 entries, against a slope of 7.5e-5 per
  unit u: u_c to a few 1e-3; ``critical_speed`` on a train refines them in the penalty's
  coordinates, :mod:`pipeline.dynamics.penalty`, for every train with a penalty form, and the
  next check follows the onset's branch there too);
- onset consistency: at a reported onset u_c the train must be stable just below
  (u_c - h) and unstable just above (u_c + h, h = :data:`ONSET_STEP` u_c, relative so that
  onsets near u = 0 are checked on their own scale): at u_c + h the reported branch (the
  eigenvalue nearest i omega_c, so that a second mode crossing just after u_c does not
  stand in for it) must be unstable with |Im| within :data:`ONSET_FREQUENCY_TOL`
  (1 + |omega_c|) of the reported onset frequency (0 for divergence); "stable up to u_max"
  must hold at u_max and at :data:`STABLE_SPOT_CHECKS` of it (spot checks, not a proof: a
  narrow window of instability between them goes unseen);
- the search's own flags (the batched fast search returns one per realization);
- finiteness: an unflagged realization must have finite values wherever the schema does not
  give NaN a meaning (critical speed and onset frequency of a stable realization).

Which variables each summary bit invalidates, and what NaN means for each, are declared in
:data:`pipeline.study.store.schema.VARIABLES`; the guards derive them from there. The checks take
the block's matrix parts, assembled once by the kernel.
"""

from __future__ import annotations

import numpy as np

from pipeline.codes import BoolArray, ComplexArray, InstabilityKind, SearchFlag, SolverFlag
from pipeline.dynamics import ModalResult, System
from pipeline.dynamics.penalty import PenaltyProblems, refine_eigenpair
from pipeline.dynamics.tracking import state_eig
from pipeline.model.matrices import MatrixParts
from pipeline.study.store.schema import INVALIDATED, VARIABLES, Nan

Arrays = dict[str, np.ndarray]

MODAL_RESIDUAL_MAX = 1e-10
CONDITION_MAX = 1e-3
ONSET_STEP = 1e-5  # relative: u_c +- ONSET_STEP u_c (at least ONSET_U_FLOOR)
ONSET_U_FLOOR = 1e-9
ONSET_FREQUENCY_TOL = 1e-3
STABLE_RE_TOL = 1e-10  # absolute floor, as pipeline.dynamics.stability's threshold
STABLE_RE_REL = 1e-9  # ... or relative to the largest |lambda|
STABLE_SPOT_CHECKS = (0.25, 0.5, 0.75, 1.0)  # fractions of u_max where "stable" is checked

_F = SolverFlag
#: variables invalidated by each summary bit (the rest of a realization stays valid)
MODAL_VARIABLES = INVALIDATED[_F.MODAL_INVALID]
STABILITY_VARIABLES = INVALIDATED[_F.STABILITY_INVALID]
#: the reason bit added to a summary bit when a value is not finite where it must be
_NONFINITE_REASON = {_F.MODAL_INVALID: _F.MODAL_RESIDUAL,
                     _F.STABILITY_INVALID: _F.ONSET_INCONSISTENT}

#: the search's flag bits (pipeline.dynamics.search) -> solver_flag bits
_SEARCH_FLAG_MAP = {
    SearchFlag.RESIDUAL: _F.ONSET_INCONSISTENT | _F.STABILITY_INVALID,  # the critical pair's
    SearchFlag.BRACKET: _F.SEARCH_FAILED | _F.STABILITY_INVALID,  # bracket / budget spent
    SearchFlag.AMBIGUOUS: _F.MODE_AMBIGUOUS,  # mode number uncertain; u, frequency stay
    SearchFlag.DEGENERATE: _F.SEARCH_FAILED | _F.STABILITY_INVALID,  # no trusted u = 0 start
}
_SEARCH_KNOWN = int(sum(_SEARCH_FLAG_MAP))  # an int: ~ of an IntFlag stays within its bits


def _flags(mask: BoolArray, bits: int) -> np.ndarray:
    return np.where(mask, bits, 0).astype(np.int8)


def modal_flags(system: System, modal: ModalResult) -> np.ndarray:
    """Residual and conditioning bits of the stored modes, per realization.

    Parameters
    ----------
    system : System
        The block's trains: the solver parts (reduced by ``T`` for rigid joints) the modes
        were solved from.
    modal : ModalResult
        The block's modes (in the full 2N DOFs).

    Returns
    -------
    numpy.ndarray
        (B,) int8 solver_flag bits.
    """
    parts, T = system.parts, system.T
    q = np.asarray(modal.shapes, dtype=float)
    w2 = np.asarray(modal.omega, dtype=float) ** 2
    with np.errstate(all="ignore"):
        if T is not None:  # back to the reduced coordinates the solve used: q = T w
            Tt = np.swapaxes(T, -1, -2)
            q = np.linalg.solve(Tt @ T, Tt @ q)
        K, M = parts.K0, parts.M
        Mq = M @ q
        r = np.linalg.norm(K @ q - Mq * w2[:, None, :], axis=-2)
        nK = np.linalg.norm(K, axis=(-2, -1))[:, None]
        nM = np.linalg.norm(M, axis=(-2, -1))[:, None]
        nq = np.linalg.norm(q, axis=-2)
        backward = r / ((nK + w2 * nM) * nq)
        floor = np.finfo(float).eps * nK * nq
        relative = np.maximum(r, floor) / (w2 * np.linalg.norm(Mq, axis=-2))
    finite = (np.all(np.isfinite(modal.omega), axis=-1)
              & np.all(np.isfinite(modal.end_displacements), axis=(-3, -2, -1)))
    bad_residual = ~finite | ~np.all(backward <= MODAL_RESIDUAL_MAX, axis=-1)
    ill = ~np.all(relative <= CONDITION_MAX, axis=-1)  # NaN or w^2 <= 0 count as ill too
    return (_flags(bad_residual, _F.MODAL_RESIDUAL | _F.MODAL_INVALID)
            | _flags(ill & ~bad_residual, _F.ILL_CONDITIONED | _F.MODAL_INVALID))


def conditioning_flags(modal_bits: np.ndarray) -> np.ndarray:
    """Ill-conditioning of the u = 0 problem, which makes the critical speed unreliable too.

    Parameters
    ----------
    modal_bits : numpy.ndarray
        :func:`modal_flags` of the block's modes.

    Returns
    -------
    numpy.ndarray
        (B,) int8 solver_flag bits.
    """
    # a failed modal check leaves the conditioning unknown: the critical speed goes too
    return (_flags((modal_bits & _F.ILL_CONDITIONED) != 0,
                   _F.ILL_CONDITIONED | _F.STABILITY_INVALID)
            | _flags((modal_bits & _F.MODAL_RESIDUAL) != 0,
                     _F.MODAL_RESIDUAL | _F.STABILITY_INVALID))


def search_flags(raw: np.ndarray, size: int) -> np.ndarray:
    """Map the batched search's per-realization flag to solver_flag bits.

    Parameters
    ----------
    raw : numpy.ndarray
        The search's ``flag`` (:class:`~pipeline.codes.SearchFlag` bits), (B,).
    size : int
        B.

    Returns
    -------
    numpy.ndarray
        (B,) int8 solver_flag bits (unknown search bits count as a failed search).
    """
    out = np.zeros(size, dtype=np.int8)
    raw = np.asarray(raw).astype(np.int64).reshape(size)
    for bit, mapped in _SEARCH_FLAG_MAP.items():
        out |= _flags((raw & bit) != 0, mapped)
    out |= _flags((raw & ~_SEARCH_KNOWN) != 0, _F.SEARCH_FAILED | _F.STABILITY_INVALID)
    return out


def onset_flags(system: System, cs: Arrays, u_max: float, skip: np.ndarray | None = None
                ) -> np.ndarray:
    """Consistency of each reported onset (or of "stable up to u_max") with A(u)'s spectrum.

    For a train with a penalty form (:attr:`System.penalty`) the reported branch is followed
    in the penalty's coordinates (the Newton iteration of
    :func:`pipeline.dynamics.penalty.refine_eigenpair`, for all checked members at once by
    :class:`pipeline.dynamics.penalty.PenaltyProblems`, one by one if a stacked solve fails),
    where its Re lambda is known to rounding; the dense solve, which knows Re lambda only to
    ~1e-9 |lambda|_max there, checks the other eigenvalues below the onset against that
    rounding level.

    Parameters
    ----------
    system : System
        The block's trains (their solver parts and penalty form).
    cs : dict
        ``critical_speed``, ``instability_kind`` and ``onset_frequency`` of the block.
    u_max : float
        Upper end of the searched speeds.
    skip : numpy.ndarray or None
        (B,) bool: realizations already invalid (not checked).

    Returns
    -------
    numpy.ndarray
        (B,) int8 solver_flag bits.
    """
    parts = system.parts
    u = np.asarray(cs["critical_speed"], dtype=float)
    kind = np.asarray(cs["instability_kind"])
    freq = np.asarray(cs["onset_frequency"], dtype=float)
    B = u.shape[0]
    bad = np.zeros(B, dtype=bool)
    todo = np.ones(B, dtype=bool) if skip is None else ~np.asarray(skip, dtype=bool)
    todo &= kind != InstabilityKind.FAILED  # nothing to check: guard() flags it
    none = kind == InstabilityKind.NONE
    with np.errstate(all="ignore"):
        onset = todo & ~none & np.isfinite(u)
        stable = todo & none
        bad |= todo & ~none & ~np.isfinite(u)
        if np.any(onset):
            idx = np.flatnonzero(onset)
            h = ONSET_STEP * np.maximum(ONSET_U_FLOOR, u[idx])
            want = np.where(kind[idx] == InstabilityKind.DIVERGENCE, 0.0, freq[idx])
            check = _penalty_onsets_ok if system.penalty is not None else _onsets_ok
            bad[idx] |= ~check(system, idx, u[idx], h, want)
        if np.any(stable):  # spot checks: a search can miss a window only between them
            idx = np.flatnonzero(stable)
            sub = _subset(parts, idx)
            for frac in STABLE_SPOT_CHECKS:
                lam, _ = state_eig(sub, np.full(idx.size, frac * float(u_max)), vectors=False)
                tol = np.maximum(STABLE_RE_TOL, STABLE_RE_REL * np.abs(lam).max(axis=-1))
                bad[idx] |= ~(lam.real.max(axis=-1) <= tol)
    return _flags(bad, _F.ONSET_INCONSISTENT | _F.STABILITY_INVALID)


def _onsets_ok(system: System, idx: np.ndarray, u: np.ndarray, h: np.ndarray,
               want: np.ndarray) -> BoolArray:
    """Stable at u - h, and the reported branch (the eigenvalue at u + h nearest 0 + i
    omega_c, not the one with the largest real part, which may be a second mode crossing
    between u_c and u_c + h) unstable at u + h with its frequency."""
    sub = _subset(system.parts, idx)
    lo, _ = state_eig(sub, u - h, vectors=False)
    hi, _ = state_eig(sub, u + h, vectors=False)
    re_lo = lo.real.max(axis=-1)
    j = np.argmin(np.abs(hi.real) + np.abs(np.abs(hi.imag) - want[:, None]), axis=-1)
    branch = hi[np.arange(idx.size), j]
    return np.asarray((branch.real > 0) & (re_lo < 0.5 * branch.real)
                      & (np.abs(np.abs(branch.imag) - want)
                         <= ONSET_FREQUENCY_TOL * (1.0 + np.abs(want))))


def _penalty_onsets_ok(system: System, idx: np.ndarray, u: np.ndarray, h: np.ndarray,
                       want: np.ndarray) -> BoolArray:
    """As :func:`_onsets_ok`, the reported branch followed in the penalty's coordinates
    (stable at u - h, unstable at u + h with its frequency); the other eigenvalues of the dense
    solve at u - h (all but the two nearest +-i omega_c) stable within its rounding."""
    form = system.penalty
    assert form is not None
    sub = _subset(system.parts, idx)
    lo, _ = state_eig(sub, u - h, vectors=False)
    ok = np.zeros(idx.size, dtype=bool)
    lam0 = 1j * want.astype(complex)
    try:  # all members at once; a failed solve: each on its own
        probs = PenaltyProblems(form, idx)
        below_all = probs.eigenvalues(lam0, u - h)
        above_all: ComplexArray | None = probs.eigenvalues(lam0, u + h)
    except np.linalg.LinAlgError:
        above_all = None
    for k, i in enumerate(idx.tolist()):
        if above_all is not None:
            below, above = complex(below_all[k]), complex(above_all[k])
        else:
            try:
                below = refine_eigenpair(form, float(u[k] - h[k]), 1j * want[k], member=i)[0]
                above = refine_eigenpair(form, float(u[k] + h[k]), 1j * want[k], member=i)[0]
            except np.linalg.LinAlgError:
                continue
        lam = lo[k]
        near = np.argsort(np.abs(np.abs(lam.imag) - want[k]) + np.abs(lam.real))[:2]
        rest = np.delete(lam, near)
        noise = max(STABLE_RE_TOL, STABLE_RE_REL * float(np.abs(lam).max()))
        ok[k] = bool(below.real < 0 < above.real
                     and (rest.size == 0 or rest.real.max() <= noise)
                     and abs(abs(above.imag) - want[k])
                     <= ONSET_FREQUENCY_TOL * (1.0 + abs(want[k])))
    return ok


def _subset(parts: MatrixParts, idx: np.ndarray) -> MatrixParts:
    return MatrixParts(parts.M[idx], parts.C0[idx], parts.C1[idx], parts.K0[idx], parts.K2[idx])


def nonfinite_flags(out: Arrays, size: int) -> np.ndarray:
    """Bits for realizations holding a NaN (or inf) the schema gives no meaning.

    Parameters
    ----------
    out : dict
        A block's results, realization first.
    size : int
        B.

    Returns
    -------
    numpy.ndarray
        (B,) int8 solver_flag bits.
    """
    B = size
    bits = np.zeros(B, dtype=np.int8)
    stable = flutter = None
    if "instability_kind" in out:  # NaN means stable; a failed search's NaN is flagged already
        flutter = np.asarray(out["instability_kind"]) == InstabilityKind.FLUTTER
        stable = np.isin(np.asarray(out["instability_kind"]),
                         (InstabilityKind.NONE, InstabilityKind.FAILED))
    for summary, names in INVALIDATED.items():
        for name in names:
            if name not in out:
                continue
            arr = np.asarray(out[name])
            if arr.dtype.kind != "f":
                continue
            flat = arr.reshape(B, -1)
            nan = VARIABLES[name].nan
            if nan is Nan.FLAT:  # inf is a value (gamma = 0), NaN is not
                good = ~np.isnan(flat).any(axis=1)
            elif nan is Nan.NO_FLUTTER and flutter is not None:
                good = np.where(flutter, np.isfinite(flat).all(axis=1),
                                np.isnan(flat).all(axis=1))
            elif nan is Nan.STABLE and stable is not None:
                good = np.where(stable, np.isnan(flat).all(axis=1),
                                np.isfinite(flat).all(axis=1))
            else:
                good = np.isfinite(flat).all(axis=1)
            bits |= _flags(~good, summary | _NONFINITE_REASON[summary])
    return bits


def invalidate(out: Arrays, flag: np.ndarray) -> Arrays:
    """Invalid values (NaN for floats, 0 for integers, 3 for ``instability_kind``) where each
    realization's flag says.

    Parameters
    ----------
    out : dict
        A block's results, realization first.
    flag : numpy.ndarray
        (B,) solver_flag of the block.

    Returns
    -------
    dict
        ``out``, the invalidated variables replaced by copies.
    """
    for bit, names in INVALIDATED.items():
        mask = (flag & bit) != 0
        if not np.any(mask):
            continue
        for name in names:
            if name not in out:
                continue
            arr = np.array(out[name], copy=True)
            arr[mask] = VARIABLES[name].invalid
            out[name] = arr
    return out


def guard(out: Arrays, flag: np.ndarray) -> Arrays:
    """Add the finiteness bits and those of a failed search (``instability_kind`` 3),
    invalidate what the flags say and store ``solver_flag``.

    Parameters
    ----------
    out : dict
        A block's results, realization first.
    flag : numpy.ndarray
        (B,) solver_flag bits found so far.

    Returns
    -------
    dict
        ``out`` with invalid values replaced and ``solver_flag`` added.
    """
    flag = flag | nonfinite_flags(out, flag.shape[0])
    if "instability_kind" in out:  # a failed search is always flagged as one
        failed = np.asarray(out["instability_kind"]) == InstabilityKind.FAILED
        flag = flag | _flags(failed, _F.SEARCH_FAILED | _F.STABILITY_INVALID)
    out = invalidate(out, flag)
    out["solver_flag"] = flag.astype(np.int8)
    return out


__all__ = [
    "CONDITION_MAX",
    "MODAL_RESIDUAL_MAX",
    "MODAL_VARIABLES",
    "ONSET_FREQUENCY_TOL",
    "ONSET_STEP",
    "ONSET_U_FLOOR",
    "STABILITY_VARIABLES",
    "STABLE_RE_REL",
    "STABLE_RE_TOL",
    "STABLE_SPOT_CHECKS",
    "conditioning_flags",
    "guard",
    "invalidate",
    "modal_flags",
    "nonfinite_flags",
    "onset_flags",
    "search_flags",
]
