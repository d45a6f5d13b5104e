"""The lowest modes at u = 0 of a long train in O(N) per mode, from the banded parts.

K0 phi = w^2 M phi with K0, M symmetric banded (bandwidth 3 in the car DOFs, M diagonal there;
bandwidth 2 in the rigid-joint DOFs, M tridiagonal). Per realization:

1. **Shift below the spectrum.** K0 - tau M is positive definite exactly when tau < w_1^2,
   which the banded Cholesky ``dpbtrf`` decides in O(N p^2). Bisection on tau, from
   [0, min_i K_ii / M_ii] (a Rayleigh quotient, so >= w_1^2), ends with sigma < w_1^2 within
   ``SHIFT_REL`` of it.
2. **Shift-invert Lanczos** (``scipy.sparse.linalg.eigsh``, ARPACK) on the standard symmetric
   form L^-1 M L^-T, L L^T = K0 - sigma M the banded Cholesky (two banded triangular solves
   and one banded product per step, O(N)): since sigma lies below every eigenvalue, the
   n_modes + 1 eigenvalues nearest sigma are the lowest ones, and in the transformed spectrum
   1 / (w^2 - sigma) the lowest modes are well separated even where the lowest pass band is
   dense (its N modes within a few per cent). The start vector is fixed, so results are
   reproducible bit for bit. The Ritz vectors w are orthonormal, so phi = L^-T w are
   (K0 - sigma M)-orthogonal and, being eigenvectors, M-orthogonal, within clusters too (no
   per-vector inverse iteration that would need reorthogonalising).
3. **Checks.** Residuals ``||K phi - w^2 M phi|| / ((||K|| + w^2 ||M||) ||phi||)`` (the study
   guard's backward error), M-orthonormality, and a Sylvester count: the number of negative
   pivots of an unpivoted LDL^T of K0 - tau M, tau midway between the n_modes-th and the next
   eigenvalue, must be n_modes (no eigenvalue missed). A member failing a check is solved
   again with a larger Krylov space, then densely (``fallback``).

Why not ``eig_banded(select='i')`` (LAPACK ``dsbevx``): its reduction to tridiagonal form
(``dsbtrd``) chases bulges through the whole band, O(N^2 p) even for eigenvalues only, and
with vectors forms the n x n orthogonal factor (O(N^2) memory) and back-transforms with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.linalg as sl
import scipy.sparse.linalg as sla
from scipy.linalg import blas, lapack

from pipeline.codes import BoolArray, FloatArray
from pipeline.dynamics.modal.base import ModalMethod, ModalResult, sign_of
from pipeline.dynamics.system import System
from pipeline.model.banded import (
    BandedParts,
    band_matvec,
    band_to_sparse,
    expand_joints,
    symmetric_lower,
)
from pipeline.model.trains import car_end_displacements
from pipeline.streams import fixed

#: the shift sigma ends within this x the bracket's top below w_1^2 (closer: no fewer Lanczos
#: steps, and K0 - sigma M worse conditioned)
SHIFT_REL = 1e-3
RESIDUAL_MAX = 1e-12  # backward error accepted per mode (dense eigh reaches ~1e-16)
ORTHO_MAX = 1e-10  # max |Phi^T M Phi - I|
LANCZOS_TOL = 1e-13  # ARPACK's relative tolerance on the Ritz values (the residual check is 1e-12)
DENSE_MAX_DOF = 256  # auto: batched dense eigh up to this many solver DOFs, banded above
# (bench_long: at 512 DOFs banded is 4x (LTB N = 256) faster, at 257 (LEB N = 256) even)


@dataclass(frozen=True)
class BandedModalInfo:
    """Per member: ``residual`` (B, n_modes) backward errors, ``orthogonality`` (B,),
    ``count_ok`` (B,) the Sylvester count matched, ``shift`` (B,) sigma, and ``fallback`` (B,)
    solved again (larger Krylov space) or densely."""

    residual: FloatArray
    orthogonality: FloatArray
    count_ok: BoolArray
    shift: FloatArray
    fallback: BoolArray


def _pd(sK: FloatArray, sM: FloatArray, tau: float) -> bool:
    """K - tau M positive definite (banded Cholesky succeeds)."""
    return int(lapack.dpbtrf(sK - tau * sM, lower=1)[1]) == 0


def lower_shift(sK: FloatArray, sM: FloatArray, rel: float = SHIFT_REL) -> float:
    """A shift sigma < w_1^2 within ``rel`` of the bracket [sigma, w_1^2], by bisection.

    Parameters
    ----------
    sK, sM
        Lower symmetric band storage (p + 1, n) of K and M (M positive definite).
    rel
        Bisection stops when the bracket is below rel x its initial upper end.

    Returns
    -------
    float
        sigma with K - sigma M positive definite.
    """
    hi = float(np.min(sK[0] / sM[0]))  # Rayleigh quotients of unit vectors: >= w_1^2
    lo = 0.0
    step = max(abs(hi), 1.0)
    while not _pd(sK, sM, lo):  # K singular or indefinite (e.g. no supports): go below
        lo -= step
        step *= 4
    width = rel * max(abs(hi), abs(lo), 1e-300)
    while hi - lo > width:
        mid = 0.5 * (lo + hi)
        if _pd(sK, sM, mid):
            lo = mid
        else:
            hi = mid
    return lo


def sylvester_count(parts: BandedParts, b: int, tau: float) -> int:
    """Number of eigenvalues of K0 phi = w^2 M phi below tau, or -1 if undecided.

    Negative pivots of an LDL^T of K0 - tau M without pivoting (SuperLU in natural order with
    diagonal pivots; Sylvester's law of inertia). -1 when SuperLU pivoted anyway or a pivot is
    zero: the count is then not the inertia.

    Parameters
    ----------
    parts
        The banded parts.
    b
        The member.
    tau
        The shift.

    Returns
    -------
    int
        The count, or -1.
    """
    A = band_to_sparse(parts.K0[b] - tau * parts.M[b], parts.p)
    try:
        lu = sla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
    except RuntimeError:  # exactly singular
        return -1
    n = A.shape[0]
    if not (np.array_equal(lu.perm_r, np.arange(n)) and np.array_equal(lu.perm_c, np.arange(n))):
        return -1
    d = lu.U.diagonal()
    if np.any(d == 0) or not np.all(np.isfinite(d)):
        return -1
    return int(np.count_nonzero(d < 0))


def _band_norm1(ab: FloatArray) -> float:
    """The 1-norm of a band matrix (max column sum of |a|)."""
    return float(np.abs(ab).sum(axis=0).max())


def _lanczos(sK: FloatArray, sM: FloatArray, k: int, sigma: float, ncv: int | None
             ) -> tuple[FloatArray, FloatArray]:
    """The k eigenpairs nearest sigma (< w_1^2) by shift-invert Lanczos, ascending.

    Standard form: with K0 - sigma M = L L^T (banded Cholesky), A = L^-1 M L^-T is symmetric
    with eigenvalues 1 / (w^2 - sigma) and eigenvectors L^T phi, so ARPACK runs in its regular
    mode (one operator call per Lanczos step: two banded triangular solves and a banded M
    product) rather than the generalized shift-invert mode (which adds M products and
    reverse-communication calls per step; half the cost at LEB N = 1024, bench_long).
    ``sK``, ``sM``: lower symmetric band storage (p + 1, n) of K0 and M (the caller's, which
    also placed sigma).
    """
    p, n = sK.shape[0] - 1, sK.shape[1]
    c, info = lapack.dpbtrf(sK - sigma * sM, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("K0 - sigma M not positive definite")

    def apply(v: FloatArray) -> FloatArray:
        x = blas.dtbsv(p, c, np.asarray(v, dtype=float).reshape(n), lower=1, trans=1)
        return np.asarray(blas.dtbsv(p, c, blas.dsbmv(p, 1.0, sM, x, lower=1), lower=1))

    op = sla.LinearOperator((n, n), matvec=apply, dtype=float)
    v0 = fixed("lanczos_start").standard_normal(n)  # reproducible modes
    theta, W = sla.eigsh(op, k, which="LA", v0=v0, ncv=ncv, tol=LANCZOS_TOL)
    o = np.argsort(-theta)  # largest 1 / (w^2 - sigma) first: ascending w^2
    X, info = lapack.dtbtrs(c, np.ascontiguousarray(W[:, o]), uplo="L", trans="T")
    if info != 0:
        raise np.linalg.LinAlgError("banded triangular solve failed")
    return sigma + 1.0 / theta[o], np.asarray(X)


def _checks(parts: BandedParts, b: int, w2: FloatArray, V: FloatArray
            ) -> tuple[FloatArray, float]:
    """Backward errors per mode and max |V^T M V - I|."""
    p = parts.p
    KV = band_matvec(parts.K0[b], p, V)
    MV = band_matvec(parts.M[b], p, V)
    nK, nM = _band_norm1(parts.K0[b]), _band_norm1(parts.M[b])
    r = np.linalg.norm(KV - MV * w2, axis=0)
    res = r / ((nK + np.abs(w2) * nM) * np.linalg.norm(V, axis=0))
    G = V.T @ MV
    return res, float(np.abs(G - np.eye(G.shape[0])).max())


def _dense_member(parts: BandedParts, b: int, k: int) -> tuple[FloatArray, FloatArray]:
    """The fallback: dense eigh of member b (O(N^3))."""
    d = parts.member(b).dense()
    w2, V = sl.eigh(d.K0[0], d.M[0], subset_by_index=(0, k - 1))
    return w2, V


def banded_modes(parts: BandedParts, n_modes: int) -> tuple[FloatArray, FloatArray,
                                                             BandedModalInfo]:
    """The n_modes lowest eigenpairs of K0 phi = w^2 M phi of every member, in O(N) each.

    Parameters
    ----------
    parts
        Banded parts (car or joint DOFs); dampers and flow terms ignored.
    n_modes
        Number of lowest modes (< n - 1).

    Returns
    -------
    (ndarray, ndarray, BandedModalInfo)
        w^2 (B, n_modes) ascending, M-normalised vectors (B, n, n_modes) in the parts' DOFs
        (signs as LAPACK/ARPACK leave them), and the checks.
    """
    B, n, k = parts.size, parts.n, int(n_modes)
    if not 1 <= k < n - 2:
        raise ValueError(f"n_modes: must be in [1, {n - 3}] for {n} DOFs, got {n_modes}")
    w2 = np.empty((B, k))
    V = np.empty((B, n, k))
    res = np.empty((B, k))
    orth = np.empty(B)
    count_ok = np.zeros(B, dtype=bool)
    shift = np.empty(B)
    fallback = np.zeros(B, dtype=bool)
    for b in range(B):
        sK, sM = symmetric_lower(parts.K0[b], parts.p), symmetric_lower(parts.M[b], parts.p)
        sigma = lower_shift(sK, sM)
        shift[b] = sigma
        ok = False
        for ncv in (None, min(n, 4 * (k + 1) + 20)):
            try:
                lam, X = _lanczos(sK, sM, k + 1, sigma, ncv)
            except (sla.ArpackNoConvergence, np.linalg.LinAlgError):
                continue
            X = X / np.sqrt(np.einsum("ik,ik->k", X, _mv(parts, "M", b, X)))
            r, o = _checks(parts, b, lam, X)
            cnt = sylvester_count(parts, b, 0.5 * (lam[k - 1] + lam[k]))
            ok = bool(np.all(r <= RESIDUAL_MAX) and o <= ORTHO_MAX and cnt == k)
            if ok:
                break
            fallback[b] = True
        if not ok:
            fallback[b] = True
            lam, X = _dense_member(parts, b, k + 1)
            r, o = _checks(parts, b, lam, X)
            cnt = sylvester_count(parts, b, 0.5 * (lam[k - 1] + lam[k]))
        w2[b], V[b], res[b], orth[b] = lam[:k], X[:, :k], r[:k], o
        count_ok[b] = cnt == k
    return w2, V, BandedModalInfo(res, orth, count_ok, shift, fallback)


def _mv(parts: BandedParts, name: str, b: int, X: FloatArray) -> FloatArray:
    return np.asarray(band_matvec(parts.part(name)[b], parts.p, X))


class BandedModal(ModalMethod):
    """Shift-invert Lanczos on the banded parts, O(N) per mode (the trains; the default above
    :data:`DENSE_MAX_DOF` solver DOFs when few modes are asked for)."""

    name: ClassVar[str] = "banded"

    @classmethod
    def suits(cls, system: System, n_modes: int | None) -> bool:
        """A banded model above :data:`DENSE_MAX_DOF` solver DOFs, with n_modes given and
        small against them (4 (n_modes + 3) <= n_dof)."""
        return (system.banded is not None and n_modes is not None
                and system.n_dof > DENSE_MAX_DOF and 4 * (n_modes + 3) <= system.n_dof)

    def solve(self, system: System, n_modes: int | None) -> ModalResult:
        """The lowest ``n_modes`` modes of every member (shapes in the 2N car DOFs,
        mass-normalised with the full mass matrix, signs as the dense method's).

        Parameters
        ----------
        system : System
            Trains of a banded model.
        n_modes : int
            How many (< n_dof - 2).

        Returns
        -------
        ModalResult
        """
        parts = system.banded
        if parts is None:
            raise ValueError(f"method: 'banded' needs a model with a banded assembly (the "
                             f"trains), not {system.model.name if system.model else 'parts'}")
        if n_modes is None:
            raise ValueError("n_modes: the banded method solves the lowest few modes; give "
                             "n_modes")
        hl = system.site_arrays("half_length")
        w2, V, _ = banded_modes(parts, n_modes)
        reduced = V
        if parts.joints:
            V = expand_joints(V, hl)
        omega = np.sqrt(np.clip(w2, 0.0, None))
        sign = sign_of(V, slice(0, None, 2))
        V = V * sign
        return ModalResult(omega, V, car_end_displacements(V, hl), V if not parts.joints
                           else reduced * sign, self.name)


__all__ = ["DENSE_MAX_DOF", "ORTHO_MAX", "RESIDUAL_MAX", "SHIFT_REL", "BandedModal",
           "BandedModalInfo", "banded_modes", "lower_shift", "sylvester_count"]
