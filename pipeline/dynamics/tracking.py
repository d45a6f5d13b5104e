"""First-order eigen-solves and mode tracking along u (assignment on eigenvalue + MAC cost)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from pipeline.codes import ComplexArray, FloatArray, IntArray
from pipeline.model.matrices import MatrixParts


def state_matrix(M: FloatArray, C: FloatArray, K: FloatArray) -> FloatArray:
    """A = [[0, I], [-M^-1 K, -M^-1 C]] for stacks of (n, n) matrices.

    Parameters
    ----------
    M, C, K
        (..., n, n) mass, damping and stiffness matrices.

    Returns
    -------
    ndarray
        (..., 2n, 2n) the first-order matrices.
    """
    n = M.shape[-1]
    rhs = np.concatenate([K, C], axis=-1)
    MinvKC = np.linalg.solve(M, rhs)
    A = np.zeros(M.shape[:-2] + (2 * n, 2 * n))
    A[..., :n, n:] = np.eye(n)
    A[..., n:, :] = -MinvKC
    return A


def state_eig(parts: MatrixParts, u: FloatArray | float, *, vectors: bool = True
              ) -> tuple[ComplexArray, ComplexArray | None]:
    """Eigenvalues and right eigenvectors of A(u), batched over u / B.

    Parameters
    ----------
    parts
        Matrix parts (B, n, n); of batch size 1 they broadcast against a vector of speeds.
    u
        A speed, or speeds broadcastable against the batch axis.
    vectors
        Also compute the right eigenvectors.

    Returns
    -------
    (ndarray, ndarray or None)
        Eigenvalues (..., 2n) and, with ``vectors``, eigenvectors (..., 2n, 2n) as columns.
    """
    M, C, K = parts.at(u)
    A = state_matrix(M, C, K)
    if vectors:
        lam, vec = np.linalg.eig(A)  # complex already unless every eigenvalue is real
        return lam.astype(np.complex128, copy=False), vec.astype(np.complex128, copy=False)
    return np.linalg.eigvals(A).astype(np.complex128, copy=False), None


def _mac_matrix(X: ComplexArray, Y: ComplexArray) -> FloatArray:
    """MAC between columns of X (n, a) and Y (n, b) (Hermitian, unweighted)."""
    G = np.abs(X.conj().T @ Y) ** 2
    nx = np.sum(np.abs(X) ** 2, axis=0)
    ny = np.sum(np.abs(Y) ** 2, axis=0)
    return G / np.outer(nx, ny)


def match(lam_ref: ComplexArray, vec_ref: ComplexArray, lam: ComplexArray,
          vec: ComplexArray, lam_pred: ComplexArray | None = None) -> IntArray:
    """Permutation p so that lam[p[i]] continues branch i of (lam_ref, vec_ref).

    Cost: distance to the predicted eigenvalue (scaled by the typical eigenvalue spacing) plus
    (1 - MAC) of the displacement parts of the eigenvectors; solved by linear_sum_assignment.

    Parameters
    ----------
    lam_ref, vec_ref
        Eigenvalues (2n,) and eigenvectors (2n, 2n) of the branches at the previous speed.
    lam, vec
        Eigenvalues and eigenvectors at the new speed.
    lam_pred
        Predicted eigenvalues of the branches at the new speed (default lam_ref).

    Returns
    -------
    ndarray
        (2n,) the permutation.
    """
    n = vec_ref.shape[0] // 2
    target = lam_ref if lam_pred is None else lam_pred
    dist = np.abs(target[:, None] - lam[None, :])
    srt = np.sort(np.abs(np.diff(np.sort_complex(lam))))
    scale = max(float(np.median(srt)) if srt.size else 1.0, 1e-12)
    mac = _mac_matrix(vec_ref[:n], vec[:n])
    cost = dist / scale + 4.0 * (1.0 - mac)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty_like(cols)
    perm[rows] = cols
    return perm


@dataclass(frozen=True)
class Branches:
    """Eigenvalue loci tracked along u.

    ``eigenvalues`` (n_u, 2n): column b is branch b. ``mode`` (2n,): 1-based mode number (rank
    by |lambda| at u[0]); ``sign`` (2n,): +1 for the branch with Im lambda >= 0 at u[0]
    (the larger real part for a real pair), -1 for its partner.
    """

    u: FloatArray
    eigenvalues: ComplexArray
    mode: IntArray
    sign: IntArray
    vectors: ComplexArray | None = None  # (n_u, 2n, 2n) when kept


def label_modes(lam0: ComplexArray) -> tuple[IntArray, IntArray]:
    """Mode numbers and branch signs for the eigenvalues at the first speed.

    A complex pair is ranked by |lambda| (= omega when undamped); a real pair (overdamped) by
    sqrt(lambda_1 lambda_2), its undamped frequency. Real eigenvalues pair up in sorted order.

    Parameters
    ----------
    lam0
        (2n,) eigenvalues (conjugate pairs and real ones).

    Returns
    -------
    (ndarray, ndarray)
        Per eigenvalue its 1-based mode number and its sign (+1 for the eigenvalue with
        Im > 0, or the larger of a real pair; -1 for its partner).
    """
    idx = np.arange(lam0.size)
    upper = idx[lam0.imag > 0]
    lower = list(idx[lam0.imag < 0])
    real = idx[lam0.imag == 0]
    pairs: list[tuple[float, int, int]] = []
    for i in upper:
        j = min(lower, key=lambda k: abs(lam0[k] - np.conj(lam0[i])))
        lower.remove(j)
        pairs.append((float(abs(lam0[i])), int(i), int(j)))
    real = real[np.argsort(-lam0[real].real)]
    real = list(real) + lower  # unmatched lower-half values (should not occur) join the reals
    for a in range(0, len(real) - 1, 2):
        i, j = real[a], real[a + 1]
        pairs.append((float(np.sqrt(abs(lam0[i] * lam0[j]))), int(i), int(j)))
    pairs.sort()
    mode = np.zeros(lam0.size, dtype=np.intp)
    sign = np.ones(lam0.size, dtype=np.intp)
    for rank, (_, ip, im) in enumerate(pairs):
        mode[ip] = mode[im] = rank + 1
        sign[ip], sign[im] = 1, -1
    return mode, sign


def track(u: FloatArray, lam: ComplexArray, vec: ComplexArray, *, keep_vectors: bool = False
          ) -> Branches:
    """Order the columns of per-speed eigen-solutions into continuous branches.

    Parameters
    ----------
    u
        (n_u,) speeds, ascending.
    lam, vec
        Eigenvalues (n_u, 2n) and eigenvectors (n_u, 2n, 2n) at each speed, any order.
    keep_vectors
        Keep the tracked eigenvectors.

    Returns
    -------
    Branches
        The loci, numbered by rank of frequency at u[0].
    """
    n_u = lam.shape[0]
    out = np.empty_like(lam)
    outv = np.empty_like(vec) if keep_vectors else None
    out[0] = lam[0]
    cur_v = vec[0]
    if outv is not None:
        outv[0] = vec[0]
    for k in range(1, n_u):
        pred = out[k - 1]
        if k >= 2:
            h0, h1 = u[k - 1] - u[k - 2], u[k] - u[k - 1]
            if h0 > 0:
                pred = out[k - 1] + (out[k - 1] - out[k - 2]) * (h1 / h0)
        perm = match(out[k - 1], cur_v, lam[k], vec[k], pred)
        out[k] = lam[k][perm]
        cur_v = vec[k][:, perm]
        if outv is not None:
            outv[k] = cur_v
    mode, sign = label_modes(out[0])
    return Branches(np.asarray(u, dtype=float), out, mode, sign, outv)


__all__ = ["Branches", "label_modes", "match", "state_eig", "state_matrix", "track"]
