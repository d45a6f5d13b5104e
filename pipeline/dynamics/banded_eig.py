"""Single eigenpairs of the full banded quadratic problem, in O(N) per solve.

P(lambda, u) = lambda^2 M + lambda C(u) + K(u), C = C0 + u C1, K = K0 + u^2 K2, all banded
(:class:`pipeline.model.banded.BandedParts`). A pair near a guess is refined by nonlinear
inverse iteration (Newton on P(lambda) x = 0 with the normalisation c^H x = 1): with the banded
LU of P(lambda_k) (LAPACK ``zgbtrf``), v = P^-1 P'(lambda_k) x_k, lambda_{k+1} = lambda_k -
1 / (c^H v), x_{k+1} = v / (c^H v); quadratic convergence from a good guess. The left vector
comes from one more solve with P^H, and d lambda/du = -y^H (lambda C1 + 2u K2) x /
y^H (2 lambda M + C) x. An onset (Re lambda = 0) is then found by Newton in u on Re lambda(u),
each step re-converging the pair: u is exact to rounding, not to a grid or a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from pipeline.codes import ComplexArray
from pipeline.model.banded import BandedParts, band_matvec

PAIR_TOL = 1e-14  # |d lambda| / |lambda| at which a pair has converged
U_TOL = 1e-13  # Newton step in u at which an onset has converged


@dataclass(frozen=True)
class Pair:
    """A converged eigenpair at speed ``u``: ``lam``, right ``x`` and left ``y`` vectors
    (displacement parts, n), ``dlam`` = d lambda/du, ``residual`` the backward error
    ||P x|| / ((|lambda|^2 ||M|| + |lambda| ||C|| + ||K||) ||x||), ``iterations``."""

    u: float
    lam: complex
    x: ComplexArray
    y: ComplexArray
    dlam: complex
    residual: float
    iterations: int


class BandedQuadratic:
    """P(lambda, u) of one member of banded parts, its LU and matvecs."""

    def __init__(self, parts: BandedParts, b: int = 0):
        self.p = parts.p
        self.M, self.C0, self.C1 = parts.M[b], parts.C0[b], parts.C1[b]
        self.K0, self.K2 = parts.K0[b], parts.K2[b]
        self.n = parts.n
        self.n_lu = 0  # LU factorizations done
        self._norm = [float(np.abs(a).sum(axis=0).max())
                      for a in (self.M, self.C0, self.C1, self.K0, self.K2)]

    def band(self, lam: complex, u: float) -> ComplexArray:
        """Band array (2p + 1, n) of P(lambda, u)."""
        return np.asarray(lam * lam * self.M + lam * (self.C0 + u * self.C1)
                          + (self.K0 + u * u * self.K2), dtype=complex)

    def dband(self, lam: complex, u: float) -> ComplexArray:
        """Band array of dP/dlambda = 2 lambda M + C(u)."""
        return np.asarray(2 * lam * self.M + self.C0 + u * self.C1, dtype=complex)

    def uband(self, lam: complex, u: float) -> ComplexArray:
        """Band array of dP/du = lambda C1 + 2u K2."""
        return np.asarray(lam * self.C1 + 2 * u * self.K2, dtype=complex)

    def lu(self, lam: complex, u: float) -> tuple[ComplexArray, np.ndarray]:
        """LU (``zgbtrf``) of P(lambda, u)."""
        p = self.p
        ab = np.zeros((3 * p + 1, self.n), dtype=complex)
        ab[p:] = self.band(lam, u)
        lu, piv, info = lapack.zgbtrf(ab, p, p)
        self.n_lu += 1
        if info < 0:
            raise ValueError(f"zgbtrf: illegal argument {-info}")
        return lu, piv

    def solve(self, f: tuple[ComplexArray, np.ndarray], rhs: ComplexArray, trans: int = 0
              ) -> ComplexArray:
        """P^-1 rhs (trans 0) or P^-H rhs (trans 2) with the LU f."""
        x, info = lapack.zgbtrs(f[0], self.p, self.p, rhs, f[1], trans=trans)
        return np.asarray(x)

    def mv(self, ab: ComplexArray, x: ComplexArray) -> ComplexArray:
        return np.asarray(band_matvec(ab, self.p, x))

    def residual(self, lam: complex, u: float, x: ComplexArray) -> float:
        """Backward error of (lambda, x) at u."""
        nM, nC0, nC1, nK0, nK2 = self._norm
        scale = abs(lam) ** 2 * nM + abs(lam) * (nC0 + u * nC1) + nK0 + u * u * nK2
        r = self.mv(self.band(lam, u), x)
        return float(np.linalg.norm(r) / (scale * np.linalg.norm(x)))

    def pair(self, lam: complex, x: ComplexArray, u: float, max_iter: int = 30) -> Pair:
        """The eigenpair near (lam, x) at u by nonlinear inverse iteration.

        Parameters
        ----------
        lam
            The guess of the eigenvalue.
        x
            The guess of the right vector (n,).
        u
            The speed.
        max_iter
            Iteration limit.

        Returns
        -------
        Pair
            The converged pair (``iterations`` = max_iter if it did not converge).
        """
        x = np.asarray(x, dtype=complex)
        c = x / np.vdot(x, x)  # c^H x = 1
        it = 0
        f = self.lu(lam, u)
        while it < max_iter:
            it += 1
            v = self.solve(f, self.mv(self.dband(lam, u), x))
            s = np.vdot(c, v)
            step = 1.0 / s
            lam = complex(lam - step)
            x = v / s
            f = self.lu(lam, u)
            if abs(step) <= PAIR_TOL * max(abs(lam), 1e-300):
                break
        # one more inverse step at the converged lambda sharpens x; the left vector likewise
        xn = self.solve(f, self.mv(self.dband(lam, u), x))
        if np.all(np.isfinite(xn)) and np.linalg.norm(xn) > 0:
            x = xn / np.vdot(c, xn)
        y = self.solve(f, self.mv(np.conj(self.dband(lam, u)), c), trans=2)
        num = np.vdot(y, self.mv(self.uband(lam, u), x))
        den = np.vdot(y, self.mv(self.dband(lam, u), x))
        dlam = complex(-num / den) if den != 0 else complex(math.nan)
        return Pair(u, complex(lam), x, y, dlam, self.residual(lam, u, x), it)

    def onset(self, lam: complex, x: ComplexArray, u: float, max_iter: int = 30
              ) -> tuple[Pair, int]:
        """Newton in u on Re lambda(u) = 0 along the branch through (lam, x) near u.

        Parameters
        ----------
        lam, x
            Guess of the branch's eigenpair at u.
        u
            Guess of the onset speed.
        max_iter
            Newton steps at most.

        Returns
        -------
        (Pair, int)
            The pair at the onset, and the Newton steps taken (max_iter: not converged).
        """
        pr = self.pair(lam, x, u)
        for k in range(1, max_iter + 1):
            if not (math.isfinite(pr.dlam.real) and pr.dlam.real != 0):
                return pr, max_iter
            du = -pr.lam.real / pr.dlam.real
            u_new = pr.u + du
            pr = self.pair(pr.lam + du * pr.dlam, pr.x, u_new)
            if abs(du) <= U_TOL * max(1.0, abs(u_new)):
                return pr, k
        return pr, max_iter

    def divergence(self, x: ComplexArray, u: float, max_iter: int = 30) -> tuple[Pair, int]:
        """The speed near u where K(u) = K0 + u^2 K2 is singular along the null vector near x
        (a real eigenvalue through 0): nonlinear inverse iteration in s = u^2.

        Parameters
        ----------
        x
            Guess of the null vector (n,).
        u
            Guess of the divergence speed.
        max_iter
            Iteration limit.

        Returns
        -------
        (Pair, int)
            The pair (lambda = 0) at the divergence speed, and the iterations (max_iter: not
            converged).
        """
        x = np.asarray(x, dtype=complex)
        c = x / np.vdot(x, x)
        s = u * u
        k = 0
        while k < max_iter:
            k += 1
            f = self.lu(0.0, math.sqrt(max(s, 0.0)))
            v = self.solve(f, self.mv(np.asarray(self.K2, dtype=complex), x))
            step = 1.0 / np.vdot(c, v)
            s_new = float((s - step).real)
            x = v / np.vdot(c, v)
            done = abs(s_new - s) <= U_TOL * max(abs(s_new), 1e-300)
            s = s_new
            if done:
                break
        else:
            k = max_iter
        ud = math.sqrt(max(s, 0.0))
        return Pair(ud, 0j, x, c, complex(math.nan), self.residual(0.0, ud, x), k), k


    def to_rest(self, pr: Pair, h_max: float = 0.25, max_steps: int = 2000) -> Pair | None:
        """The branch through ``pr`` (a refined onset) continued down to u = 0, where its
        label is the mode number, as the dense search continues its branches up from u = 0.

        Parameters
        ----------
        pr, h_max, max_steps
            As :meth:`continue_to` (``u_end`` = 0).

        Returns
        -------
        Pair or None
            The pair at u = 0; None where the continuation could not tell the branch.
        """
        return self.continue_to(pr, 0.0, h_max, max_steps)

    def continue_to(self, pr: Pair, u_end: float, h_max: float = 0.25, max_steps: int = 2000
                    ) -> Pair | None:
        """The branch through ``pr`` continued to speed ``u_end`` (up or down).

        Predictor d lambda/du, corrector :meth:`pair`; a step is halved (down to 1e-4) when
        the corrected pair is not the branch's (MAC of the vectors below ``CONT_MAC``, or a
        corrector move of more than a tenth of the predicted change: another branch near).

        Parameters
        ----------
        pr
            A converged pair.
        u_end
            The speed to reach.
        h_max
            The largest step in u.
        max_steps
            Corrector solves at most.

        Returns
        -------
        Pair or None
            The pair at ``u_end``; None where the continuation could not tell the branch.
        """
        h = h_max
        sign = 1.0 if u_end >= pr.u else -1.0
        for _ in range(max_steps):
            if sign * (u_end - pr.u) <= 0:
                return pr
            un = pr.u + sign * h
            un = min(un, u_end) if sign > 0 else max(un, u_end)
            guess = pr.lam + pr.dlam * (un - pr.u)
            q = self.pair(guess, pr.x, un)
            moved = abs(q.lam - guess)
            if (q.iterations < 30 and math.isfinite(moved) and self.mac(q.x, pr.x) >= CONT_MAC
                    and moved <= 0.1 * abs(pr.lam - guess) + 1e-12 * abs(pr.lam)):
                pr, h = q, min(1.5 * h, h_max)
            elif h > 1e-4:
                h *= 0.5
            else:
                return None
        return None

    def mac(self, a: ComplexArray, b: ComplexArray) -> float:
        """Mass-weighted MAC of two displacement vectors."""
        Ma, Mb = self.mv(self.M.astype(complex), a), self.mv(self.M.astype(complex), b)
        return float(abs(np.vdot(a, Mb)) ** 2 / (abs(np.vdot(a, Ma)) * abs(np.vdot(b, Mb))))


#: :meth:`BandedQuadratic.to_rest`: consecutive pairs of a branch have at least this MAC
CONT_MAC = 0.9

__all__ = ["CONT_MAC", "PAIR_TOL", "U_TOL", "BandedQuadratic", "Pair"]
