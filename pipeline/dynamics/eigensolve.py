"""Batched first-order eigen-solves with eigenvalue velocities d lambda / du.

For the quadratic problem (lambda^2 M + lambda C(u) + K(u)) x = 0 with C = C0 + u C1 and
K = K0 + u^2 K2, the first-order matrix is A(u) = [[0, I], [-P(u), -Q(u)]] with
P = M^-1 K and Q = M^-1 C, and A'(u) = [[0, 0], [-2u M^-1 K2, -M^-1 C1]]. For a simple
eigenvalue with right and left eigenvectors v, w of A: d lambda/du = w^H A' v / w^H v, the
first-order form of -y^H (lambda C1 + 2u K2) x / y^H (2 lambda M + C) x.

LAPACK's ``dgeev`` gives both eigenvector sets in one call; it is called per matrix on an
F-ordered view, in place (a batched ``numpy.linalg.eig`` computes right vectors only and then
converts all of them to complex, which costs about as much as the left vectors do here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from pipeline.codes import BoolArray, ComplexArray, FloatArray, IntArray
from pipeline.model.matrices import MatrixParts

REL_NOISE = 1e-13  # Re lambda within this x |lambda| (+ 1e-15) of 0 is rounding
_CHUNK = 8


@dataclass
class Candidates:
    """The eigenvalues of A(u) with Im >= 0 (one per complex pair, every real one).

    ``lam``, ``dlam`` (m,): eigenvalue and d lambda/du; ``real`` (m,): LAPACK's real flag;
    ``unstable_complex`` / ``unstable_real``: some complex / real eigenvalue has
    Re lambda > ``REL_NOISE`` |lambda| (beyond rounding). ``vr`` (2n, 2n) holds LAPACK's
    real-packed right eigenvectors as rows and ``cols`` (m,) each candidate's row in it.
    Optional, for the search: ``ld`` (2, m) stacks ``lam`` and ``dlam`` (which it may back)
    and ``fl`` (m,) is the rounding level ``REL_NOISE |lam| + 1e-15`` of Re lambda.
    """

    u: float
    lam: ComplexArray
    dlam: ComplexArray
    real: BoolArray
    unstable_complex: bool = False
    unstable_real: bool = False
    vr: FloatArray | None = None
    cols: IntArray | None = None
    ld: ComplexArray | None = None
    fl: FloatArray | None = None

    def vector(self, j: int) -> ComplexArray:
        """Right eigenvector of candidate j.

        Parameters
        ----------
        j
            Index of the candidate.

        Returns
        -------
        ndarray
            (2n,) the eigenvector (complex).
        """
        assert self.vr is not None and self.cols is not None
        c = int(self.cols[j])
        if self.real[j]:
            return self.vr[c].astype(complex)
        return self.vr[c] + 1j * self.vr[c + 1]


class StateSolver:
    """Eigen-solves of A(u) for members of a batch, each at its own speed.

    ``P0 = M^-1 K0``, ``P2 = M^-1 K2``, ``Q0 = M^-1 C0``, ``Q1 = M^-1 C1`` are formed once.
    ``solve(idx, u)`` returns one :class:`Candidates` per requested member; ``n_calls`` counts
    the solves.
    """

    def __init__(self, parts: MatrixParts):
        n = parts.n
        self.n = n
        # the transposes: A^T is what is assembled (see transposed_state); P2 and Q1 stacked
        # as Gt = [P2; Q1]^T, whose P2 part times 2u gives A' (see _state)
        self.Gt = np.empty(parts.K2.shape[:-2] + (2 * n, n))
        dm = np.diagonal(parts.M, axis1=-2, axis2=-1)
        if np.array_equal(parts.M, dm[..., :, None] * np.eye(n)) and np.all(dm != 0):
            d = dm[..., None, :]  # the unconstrained form's M is diagonal: column i / m_i
            self.P0t, self.Q0t = (np.divide(np.swapaxes(K, -1, -2), d, out=np.empty(K.shape))
                                  for K in (parts.K0, parts.C0))
            np.divide(np.swapaxes(parts.K2, -1, -2), d, out=self.Gt[..., :n, :])
            np.divide(np.swapaxes(parts.C1, -1, -2), d, out=self.Gt[..., n:, :])
        else:
            X = np.linalg.solve(parts.M, np.concatenate([parts.K0, parts.K2, parts.C0, parts.C1],
                                                        axis=-1))
            self.P0t, self.Q0t = (np.ascontiguousarray(np.swapaxes(X[..., i * n:(i + 1) * n],
                                                                   -1, -2)) for i in (0, 2))
            self.Gt[..., :n, :] = np.swapaxes(X[..., n:2 * n], -1, -2)
            self.Gt[..., n:, :] = np.swapaxes(X[..., 3 * n:], -1, -2)
        self.P2t, self.Q1t = self.Gt[..., :n, :], self.Gt[..., n:, :]
        self._q0 = bool(self.Q0t.any())  # else the -Q0 term (no dampers) is skipped
        self._scratch: FloatArray | None = None
        self._eye = np.eye(n)
        self._pair_cols = np.arange(0, 2 * n, 2)
        self._no_real = np.zeros(n, dtype=bool)
        self.lwork = int(lapack.dgeev_lwork(2 * n, compute_vl=1, compute_vr=1)[0])
        self.n_calls = np.zeros(parts.M.shape[0], dtype=np.int64)

    def scale(self, u_max: float) -> FloatArray:
        """Per member, a bound of the size of A over [0, u_max] (for rounding levels).

        Parameters
        ----------
        u_max
            Highest speed.

        Returns
        -------
        ndarray
            (B,) the bounds.
        """
        m = [np.abs(x).max(axis=(-2, -1)) for x in (self.P0t, self.P2t, self.Q0t, self.Q1t)]
        return np.asarray(1.0 + self.n * (m[0] + u_max**2 * m[1] + m[2] + u_max * m[3]))

    def transposed_state(self, idx: IntArray, u: FloatArray) -> FloatArray:
        """A^T for each member (C-ordered), so that ``At[k].T`` is A in Fortran order.

        Parameters
        ----------
        idx
            (k,) members.
        u
            (k,) their speeds.

        Returns
        -------
        ndarray
            (k, 2n, 2n) the transposed first-order matrices.
        """
        return self._state(idx, u)[0]

    def _state(self, idx: IntArray, u: FloatArray, At: FloatArray | None = None
               ) -> tuple[FloatArray, FloatArray]:
        """A^T as :meth:`transposed_state` (into ``At`` if given) and ``Gt`` = [2u P2; Q1]^T
        (for A'), per member."""
        n = self.n
        uu = u[:, None, None]
        Gt = self.Gt[idx]
        if At is None:
            At = np.empty((idx.size, 2 * n, 2 * n))
        At[:, :n, :n] = 0.0
        At[:, n:, :n] = self._eye
        top, bottom = At[:, :n, n:], At[:, n:, n:]
        np.multiply(Gt[:, :n], -uu**2, out=top)
        top -= self.P0t[idx]
        np.multiply(Gt[:, n:], -uu, out=bottom)
        if self._q0:
            bottom -= self.Q0t[idx]
        Gt[:, :n] *= 2 * uu
        return At, Gt

    def solve(self, idx: IntArray, u: FloatArray) -> list[Candidates]:
        """Eigenvalues, d lambda/du and right vectors of A(u[k]) for members idx[k].

        Parameters
        ----------
        idx
            (k,) members (repeats allowed).
        u
            (k,) their speeds.

        Returns
        -------
        list of Candidates
            One per request, in order.
        """
        idx = np.asarray(idx, dtype=np.intp)
        u = np.asarray(u, dtype=float)
        np.add.at(self.n_calls, idx, 1)
        out: list[Candidates] = []
        for s in range(0, idx.size, _CHUNK):  # chunks keep each solve's vectors in cache
            out.extend(self._solve_chunk(idx[s:s + _CHUNK], u[s:s + _CHUNK]))
        return out

    def _solve_chunk(self, idx: IntArray, u: FloatArray) -> list[Candidates]:
        n, k = self.n, idx.size
        if self._scratch is None or self._scratch.shape[0] < k:  # A, overwritten by dgeev
            self._scratch = np.empty((max(k, _CHUNK), 2 * n, 2 * n))
        At, Gt = self._state(idx, u, self._scratch[:k])
        dgeev, lw = lapack.dgeev, self.lwork
        res = [dgeev(a.T, compute_vl=1, compute_vr=1, lwork=lw, overwrite_a=1) for a in At]
        # stacked (F-ordered vectors: plain copies); rows: LAPACK's (real-packed) eigenvectors
        wr, wi = np.array([r[0] for r in res]), np.array([r[1] for r in res])
        vlt = np.array([r[2].T for r in res])
        vrt = np.array([r[3].T for r in res])  # (kept by the Candidates)
        for j, r in enumerate(res):
            if r[4] != 0:
                wr[j] = wi[j] = np.nan
        # d lambda = w^H A' v / w^H v with A' v = [0; -Y], Y = [2u P2, Q1] v, in real arithmetic
        # on LAPACK's packing: a pair (j, j+1) has v = a + ib (vectors j, j+1), w = c + id,
        # so w^H X v = c.Xa + d.Xb + i (c.Xb - d.Xa).
        if not (wi == 0).any():  # all pairs complex: vectors (0, 1), (2, 3), ...
            return self._pairs_only(u, Gt, wr, wi, vlt, vrt)
        Y = vrt @ Gt  # (k, 2n vectors, n)
        VLb = vlt[:, :, n:]
        D0 = np.einsum("kji,kji->kj", VLb, Y)
        D1 = np.einsum("kji,kji->kj", VLb[:, :-1], Y[:, 1:])
        D2 = np.einsum("kji,kji->kj", VLb[:, 1:], Y[:, :-1])
        E0 = np.einsum("kji,kji->kj", vlt, vrt)
        E1 = np.einsum("kji,kji->kj", vlt[:, :-1], vrt[:, 1:])
        E2 = np.einsum("kji,kji->kj", vlt[:, 1:], vrt[:, :-1])
        first = wi[:, :-1] > 0
        num = -D0.astype(complex)
        den = E0.astype(complex)
        num[:, :-1] = np.where(first, -(D0[:, :-1] + D0[:, 1:] + 1j * (D1 - D2)), num[:, :-1])
        den[:, :-1] = np.where(first, E0[:, :-1] + E0[:, 1:] + 1j * (E1 - E2), den[:, :-1])
        with np.errstate(divide="ignore", invalid="ignore"):
            dlam = num / den
        lam = wr + 1j * wi
        keep = wi >= 0
        real = wi == 0
        pos = wr > REL_NOISE * np.abs(lam) + 1e-15
        pos_c = (pos & ~real).any(axis=1).tolist()
        pos_r = (pos & real).any(axis=1).tolist()
        out = []
        for j in range(k):
            cols = np.flatnonzero(keep[j])
            out.append(Candidates(float(u[j]), lam[j, cols], dlam[j, cols], real[j, cols],
                                  pos_c[j], pos_r[j], vrt[j], cols))
        return out

    def _pairs_only(self, u: FloatArray, Gt: FloatArray, wr: FloatArray, wi: FloatArray,
                    vlt: FloatArray, vrt: FloatArray) -> list[Candidates]:
        n, k = self.n, u.size
        Y = vrt @ Gt  # rows: Ya, Yb of each pair
        e = np.einsum
        D = e("kji,kji->kj", vlt[:, :, n:], Y)  # cb.Ya, db.Yb of each pair
        E = e("kji,kji->kj", vlt, vrt)  # c.a, d.b
        # per pair with the vectors (a, b) swapped: cb.Yb, db.Ya and c.b, d.a
        Dx = e("kpsi,kpsi->kps", vlt[:, :, n:].reshape(k, n, 2, n),
               Y.reshape(k, n, 2, n)[:, :, ::-1])
        Ex = e("kpsi,kpsi->kps", vlt.reshape(k, n, 2, 2 * n),
               vrt.reshape(k, n, 2, 2 * n)[:, :, ::-1])
        num = -(D[:, 0::2] + D[:, 1::2] + 1j * (Dx[..., 0] - Dx[..., 1]))
        den = E[:, 0::2] + E[:, 1::2] + 1j * (Ex[..., 0] - Ex[..., 1])
        ld = np.empty((k, 2, n), dtype=complex)  # per member: lambda, d lambda/du
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(num, den, out=ld[:, 1])
        lam = ld[:, 0]
        np.add(wr[:, 0::2], 1j * wi[:, 0::2], out=lam)
        fl = REL_NOISE * np.abs(lam) + 1e-15
        pos: list[bool] = np.any(wr[:, 0::2] > fl, axis=1).tolist()
        cols = self._pair_cols
        real = self._no_real
        return [Candidates(float(u[j]), ld[j, 0], ld[j, 1], real, pos[j], False, vrt[j], cols,
                           ld[j], fl[j]) for j in range(k)]

    def residual(self, i: int, c: Candidates, j: int) -> float:
        """||A v - lambda v|| / (||A|| ||v||) for candidate j of member i (cheap, one matvec).

        Parameters
        ----------
        i
            The member.
        c
            Its candidates at a speed (from :meth:`solve`, with vectors).
        j
            Index of the candidate.

        Returns
        -------
        float
            The relative residual (inf for a zero vector).
        """
        n, u = self.n, c.u
        P = (self.P0t[i] + u**2 * self.P2t[i]).T
        Q = (self.Q0t[i] + u * self.Q1t[i]).T
        v = c.vector(j)
        x, y, lam = v[:n], v[n:], c.lam[j]
        r1 = y - lam * x
        r2 = -(P @ x + Q @ y) - lam * y
        nv = np.sqrt(np.vdot(v, v).real)
        nA = 1.0 + np.abs(P).sum(axis=0).max() + np.abs(Q).sum(axis=0).max()
        res = np.sqrt(np.vdot(r1, r1).real + np.vdot(r2, r2).real)
        return float(res / (nA * nv)) if nv > 0 else float("inf")


__all__ = ["REL_NOISE", "Candidates", "StateSolver"]
