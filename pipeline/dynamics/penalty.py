"""Onsets of a penalty-constrained model to the accuracy of the model, not of its stiffest term.

The dense first-order solve of :mod:`pipeline.dynamics.eigensolve` gives every eigenvalue to
an absolute error of about eps ||A(u)||. With a stiff penalty (the LEB train's shear coupler,
k_eta = 2.8e9, ``rigid_joints=False``) ||A|| is ~1e10 and Re lambda of the soft modes is only
known to ~3e-7, against a slope dRe lambda/du of 7.5e-5: the onset to ~1e-3. The penalty's own
modelling error, O(1/k), is far smaller; the loss is rounding, already in the assembly
(K0 = K_soft + G^T k G rounds the soft terms to eps k).

Here the onset found by the search is refined in the coordinates of
:class:`pipeline.model.penalty.PenaltyForm`, q = T z + S g (G T = 0, G S = I), where the
penalty is exactly blockdiag(0, diag k) (plus lambda blockdiag(0, diag c)) and the soft parts
W^T X W never meet k. The g coordinates are scaled by 1 / sqrt(k_j), which turns the penalty
block into the identity and the matrix P~(lambda, u) = D P D into one of O(1) entries. So the
residual P~(lambda, u) x is evaluated to rounding relative to its terms, and a bordered Newton
iteration on (x, omega, u) with lambda = i omega (flutter; lambda = 0 and x real for
divergence), normalised by c^H x = 1, converges to the onset of the penalty form to ~1e-12.

When (:func:`refine_search_onset`, called by :func:`pipeline.dynamics.critical_speed` for every
method, for trains with a penalty form): a search's onset is refined when the dense
rounding estimate of it, ``eps ||A(u_c)|| / |dRe lambda/du|`` (:func:`dense_onset_error`, a
1-norm bound, 10^2-10^3 above the errors measured), exceeds :data:`REFINE_TOL` (1e-9, the
search's own accuracy). The slope comes from the eigenvector pair at the search's onset (one
inverse iteration each side in the penalty coordinates, no eigen-solve). The paper's LTB train
(k_eta = 0.028) estimates 1e-11 and keeps the search's numbers bit for bit; the LEB penalty
form estimates 2e-8 at k_eta = 100 and 0.6 at the paper's 2.8e9 (measured error 1.1e-3). The
search's mode number is kept: the iteration starts from its onset (u_c, i omega_c) with the
eigenvector of the eigenvalue nearest i omega_c there. A refinement that does not converge,
lands farther from the search's onset than :data:`ACCEPT_FACTOR` times the estimate, or on a
vector unlike the start's, keeps the search's values and the caller sets
``SearchFlag.RESIDUAL``.

Measured on the paper's LEB train (u_c of the rigid joint 16.2066669946): the refined penalty
onset is u_rigid - 0.393 / k_eta from k_eta = 1e3 to 1e12 (rounding ~1e-13 in u), 1.4e-10
below the rigid joint at the paper's k_eta; the dense eigenvalues differ from the refined
ones by ~2e-16 k_eta (1e-10 at k_eta = 1e6, 7e-7 at 2.8e9), the dense rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.codes import ComplexArray, FloatArray
from pipeline.model.matrices import MatrixParts
from pipeline.model.penalty import PenaltyForm

EPS = float(np.finfo(float).eps)
REFINE_TOL = 1e-9  # refine an onset whose dense rounding estimate in u exceeds this
MAX_ITERATIONS = 30
RESIDUAL_MAX = 1e-12  # relative residual of a converged refinement
ACCEPT_FACTOR = 10.0  # the refined onset within this x the dense estimate of the search's
SAME_MODE = 0.9  # |cos| of the angle between the search's and the refined eigenvector
#: a penalty is stiff when its springs exceed this x the largest soft stiffness (diagonal of
#: K0): the LEB shear penalty (k_eta ~ 2.8e9 against ~1) is, the LTB shear coupler
#: (k_eta = 0.028) is not
STIFF_RATIO = 1e3


def stiff(form: PenaltyForm) -> bool:
    """Whether any member's penalty is stiff (:data:`STIFF_RATIO`): the refinement's dense
    estimate costs O(n^3), which a long train pays only for a stiff penalty.

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.

    Returns
    -------
    bool
    """
    if form.stiffness.size == 0:
        return False
    soft = np.abs(np.diagonal(form.soft.K0, axis1=-2, axis2=-1)).max(axis=-1)
    return bool(np.any(form.stiffness.max(axis=-1) > STIFF_RATIO * soft))


@dataclass(frozen=True)
class RefinedOnset:
    """An onset refined in the penalty coordinates.

    ``u`` and ``frequency`` (omega, 0 for divergence) of the onset, ``slope`` dRe lambda/du
    there, ``iterations`` of the Newton iteration, ``residual`` its final relative residual
    ||P x|| / (sum of the terms' norms ||x||), ``converged`` (residual <= :data:`RESIDUAL_MAX`
    and the steps reached rounding) and ``vector`` the eigenvector in the full DOFs.
    """

    u: float
    frequency: float
    slope: float
    iterations: int
    residual: float
    converged: bool
    vector: ComplexArray


class PenaltyProblem:
    """P~(lambda, u) = D W^T P(lambda, u) W D of one member, the penalty on the diagonal.

    W = [T S] (:class:`~pipeline.model.penalty.PenaltyForm`), D = diag(1 on z, 1 / sqrt(k_j) on
    g_j (1 where k_j = 0)). The soft parts are dense; the penalty is the diagonal
    ``k~ + lambda c~`` (k~ = 1 on the stiff g, 0 on z).

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.
    member : int
        The member of the batch.
    """

    def __init__(self, form: PenaltyForm, member: int = 0) -> None:
        W = np.concatenate([form.T[member], form.S[member]], axis=-1)
        n = W.shape[-1]
        m = form.stiffness.shape[-1]
        k = form.stiffness[member]
        d = np.ones(n)
        d[n - m:] = np.where(k > 0, 1.0 / np.sqrt(np.where(k > 0, k, 1.0)), 1.0)
        WD = W * d[None, :]
        s = form.soft
        self.M, self.C0, self.C1, self.K0, self.K2 = (WD.T @ x[member] @ WD for x in (
            s.M, s.C0, s.C1, s.K0, s.K2))
        self.k = np.zeros(n)
        self.c = np.zeros(n)
        self.k[n - m:] = k * d[n - m:] ** 2
        self.c[n - m:] = form.damping[member] * d[n - m:] ** 2
        self.d = d
        self.W = W
        self.n = n

    def matrix(self, lam: complex, u: float) -> ComplexArray:
        """P~(lambda, u) (n, n).

        Parameters
        ----------
        lam : complex
            The eigenvalue.
        u : float
            The flow speed.

        Returns
        -------
        numpy.ndarray
            The scaled quadratic matrix.
        """
        P = lam**2 * self.M + lam * (self.C0 + u * self.C1) + self.K0 + u**2 * self.K2
        return P + np.diag(self.k + lam * self.c)

    def apply(self, lam: complex, u: float, x: ComplexArray | FloatArray) -> ComplexArray:
        """P~(lambda, u) x, term by term (the penalty a diagonal product).

        Parameters
        ----------
        lam : complex
            The eigenvalue.
        u : float
            The flow speed.
        x : numpy.ndarray
            (n,) a vector in the scaled (z, g) coordinates.

        Returns
        -------
        numpy.ndarray
            (n,) the residual vector.
        """
        return (lam**2 * (self.M @ x) + lam * (self.C0 @ x + u * (self.C1 @ x))
                + self.K0 @ x + u**2 * (self.K2 @ x) + (self.k + lam * self.c) * x)

    def d_lam(self, lam: complex, u: float) -> ComplexArray:
        """dP~/dlambda = 2 lambda M~ + C~(u) + diag(c~)."""
        return 2 * lam * self.M + self.C0 + u * self.C1 + np.diag(self.c)

    def d_u(self, lam: complex, u: float) -> ComplexArray:
        """dP~/du = lambda C1~ + 2 u K2~."""
        return lam * self.C1 + 2 * u * self.K2

    def scale(self, lam: complex, u: float) -> float:
        """The sum of the terms' norms of P~(lambda, u) (for relative residuals)."""
        a = abs(lam)
        return float(sum(c * np.abs(X).sum(axis=0).max() for c, X in (
            (a * a, self.M), (a, self.C0), (a * abs(u), self.C1), (1.0, self.K0),
            (u * u, self.K2))) + np.abs(self.k + lam * self.c).max())

    def residual(self, lam: complex, u: float, x: ComplexArray) -> float:
        """||P~ x|| / (scale ||x||).

        Parameters
        ----------
        lam : complex
            The eigenvalue.
        u : float
            The flow speed.
        x : numpy.ndarray
            (n,) the vector.

        Returns
        -------
        float
            The relative residual.
        """
        nx = float(np.linalg.norm(x))
        r = float(np.linalg.norm(self.apply(lam, u, x)))
        return r / (self.scale(lam, u) * nx) if nx > 0 else math.inf

    def null_vectors(self, lam: complex, u: float, steps: int = 3
                     ) -> tuple[ComplexArray, ComplexArray]:
        """Right and left vectors of the eigenvalue of P~(., u) nearest ``lam`` (inverse
        iteration, ``steps`` solves each side).

        Parameters
        ----------
        lam : complex
            The shift.
        u : float
            The flow speed.
        steps : int
            Solves per side.

        Returns
        -------
        tuple of numpy.ndarray
            x and y, P~ x ~ 0 and y^H P~ ~ 0, each of unit norm.
        """
        P = self.matrix(lam, u)
        if not np.all(np.isfinite(P)):
            raise np.linalg.LinAlgError("non-finite matrix")
        shift = 0.0
        for _ in range(4):
            try:
                lu = P + shift * np.eye(self.n)
                b = np.ones(self.n, dtype=complex) + 1j * np.linspace(0.0, 1.0, self.n)
                x, y = b / np.linalg.norm(b), b / np.linalg.norm(b)
                for _ in range(steps):
                    x = np.linalg.solve(lu, x)
                    x /= np.linalg.norm(x)
                    y = np.linalg.solve(lu.conj().T, y)
                    y /= np.linalg.norm(y)
                return x, y
            except np.linalg.LinAlgError:  # lam an exact eigenvalue: step off it
                shift = 1e-13 * self.scale(lam, u) if shift == 0 else 10 * shift
        raise np.linalg.LinAlgError("inverse iteration failed")

    def slope(self, lam: complex, u: float, x: ComplexArray, y: ComplexArray) -> complex:
        """d lambda/du = -y^H P~_u x / y^H P~_lambda x for the pair (x, y).

        Parameters
        ----------
        lam : complex
            The eigenvalue.
        u : float
            The flow speed.
        x, y : numpy.ndarray
            Right and left vectors.

        Returns
        -------
        complex
            The eigenvalue's velocity.
        """
        return complex(-(y.conj() @ (self.d_u(lam, u) @ x)) / (y.conj() @ (self.d_lam(lam, u) @ x)))

    def full_vector(self, x: ComplexArray) -> ComplexArray:
        """The vector in the full DOFs, q = W D x."""
        return np.asarray(self.W @ (self.d * x))


class PenaltyProblems:
    """:class:`PenaltyProblem` of several members at once: the same scaled matrices stacked
    (B, n, n), and the batched steps of the onset estimate and of the study's onset check
    (null vectors, slopes, the eigenvalue by Newton), each member's numbers those of its own
    problem up to rounding (stacked solves and products).

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.
    members : array_like of int
        The members, in order.
    """

    def __init__(self, form: PenaltyForm, members: np.ndarray) -> None:
        idx = np.asarray(members, dtype=np.intp)
        W = np.concatenate([form.T[idx], form.S[idx]], axis=-1)
        n = W.shape[-1]
        m = form.stiffness.shape[-1]
        k = form.stiffness[idx]
        d = np.ones((idx.size, n))
        d[:, n - m:] = np.where(k > 0, 1.0 / np.sqrt(np.where(k > 0, k, 1.0)), 1.0)
        WD = W * d[:, None, :]
        WDt = np.swapaxes(WD, -1, -2)
        s = form.soft
        self.M, self.C0, self.C1, self.K0, self.K2 = (WDt @ x[idx] @ WD for x in (
            s.M, s.C0, s.C1, s.K0, s.K2))
        self.k = np.zeros((idx.size, n))
        self.c = np.zeros((idx.size, n))
        self.k[:, n - m:] = k * d[:, n - m:] ** 2
        self.c[:, n - m:] = form.damping[idx] * d[:, n - m:] ** 2
        self.n = n
        self._diag = np.arange(n)

    def matrix(self, lam: ComplexArray, u: FloatArray) -> ComplexArray:
        """P~(lambda_b, u_b) of every member, (B, n, n)."""
        lm, uu = lam[:, None, None], u[:, None, None]
        P = lm**2 * self.M + lm * (self.C0 + uu * self.C1) + self.K0 + uu**2 * self.K2
        P[:, self._diag, self._diag] += self.k + lam[:, None] * self.c
        return P

    def _mv(self, A: np.ndarray, x: ComplexArray) -> ComplexArray:
        return (A @ x[:, :, None])[:, :, 0]

    def apply(self, lam: ComplexArray, u: FloatArray, x: ComplexArray) -> ComplexArray:
        """P~(lambda_b, u_b) x_b of every member, (B, n)."""
        lm, uu = lam[:, None], u[:, None]
        return (lm**2 * self._mv(self.M, x) + lm * (self._mv(self.C0, x)
                                                    + uu * self._mv(self.C1, x))
                + self._mv(self.K0, x) + uu**2 * self._mv(self.K2, x)
                + (self.k + lm * self.c) * x)

    def null_vectors(self, lam: ComplexArray, u: FloatArray, steps: int = 3
                     ) -> tuple[ComplexArray, ComplexArray]:
        """Right and left vectors of the eigenvalue nearest lambda_b of every member, as
        :meth:`PenaltyProblem.null_vectors` (without its shift: a singular or non-finite
        matrix raises ``LinAlgError``, for the caller's per-member fallback)."""
        P = self.matrix(lam, u)
        if not np.all(np.isfinite(P)):
            raise np.linalg.LinAlgError("non-finite matrix")
        PH = np.conj(np.swapaxes(P, -1, -2))
        b = np.ones(self.n, dtype=complex) + 1j * np.linspace(0.0, 1.0, self.n)
        x = np.repeat((b / np.linalg.norm(b))[None], lam.size, axis=0)
        y = x.copy()
        for _ in range(steps):
            x = np.linalg.solve(P, x[:, :, None])[:, :, 0]
            x /= np.linalg.norm(x, axis=-1, keepdims=True)
            y = np.linalg.solve(PH, y[:, :, None])[:, :, 0]
            y /= np.linalg.norm(y, axis=-1, keepdims=True)
        return x, y

    def slope(self, lam: ComplexArray, u: FloatArray, x: ComplexArray, y: ComplexArray
              ) -> ComplexArray:
        """d lambda/du = -y^H P~_u x / y^H P~_lambda x of every member, (B,)."""
        lm, uu = lam[:, None, None], u[:, None, None]
        Pu = lm * self.C1 + 2 * uu * self.K2
        Pl = 2 * lm * self.M + self.C0 + uu * self.C1
        Pl[:, self._diag, self._diag] += self.c
        yc = np.conj(y)
        num = np.einsum("bi,bi->b", yc, self._mv(Pu, x))
        den = np.einsum("bi,bi->b", yc, self._mv(Pl, x))
        return np.asarray(-num / den)

    def eigenvalues(self, lam0: ComplexArray, u: FloatArray) -> ComplexArray:
        """The eigenvalue nearest lambda0_b at u_b of every member, by the Newton iteration on
        (x, lambda) of :func:`refine_eigenpair` (its eigenvalue only); ``LinAlgError`` where a
        solve fails (the caller falls back to :func:`refine_eigenpair` per member)."""
        n, B = self.n, lam0.size
        lam = np.asarray(lam0, dtype=complex).copy()
        x, _ = self.null_vectors(lam, u)
        c = np.conj(x / np.einsum("bi,bi->b", np.conj(x), x)[:, None])
        live = np.arange(B)
        for _ in range(MAX_ITERATIONS):
            if live.size == 0:
                break
            sub = _Subset(self, live)
            J = np.zeros((live.size, n + 1, n + 1), dtype=complex)
            J[:, :n, :n] = sub.matrix(lam[live], u[live])
            J[:, :n, n] = sub.d_lam_x(lam[live], u[live], x[live])
            J[:, n, :n] = c[live]
            g = np.einsum("bi,bi->b", c[live], x[live]) - 1.0
            rhs = -np.concatenate([sub.apply(lam[live], u[live], x[live]), g[:, None]], axis=1)
            st = np.linalg.solve(J, rhs[:, :, None])[:, :, 0]
            x[live] += st[:, :n]
            lam[live] += st[:, n]
            done = np.abs(st[:, n]) <= 4 * EPS * np.maximum(1.0, np.abs(lam[live]))
            live = live[~done]
        return lam


class _Subset(PenaltyProblems):
    """The rows ``live`` of a :class:`PenaltyProblems` (views for one Newton step)."""

    def __init__(self, full: PenaltyProblems, live: np.ndarray) -> None:  # noqa: D107
        self.M, self.C0, self.C1, self.K0, self.K2 = (a[live] for a in (
            full.M, full.C0, full.C1, full.K0, full.K2))
        self.k, self.c = full.k[live], full.c[live]
        self.n = full.n
        self._diag = full._diag

    def d_lam_x(self, lam: ComplexArray, u: FloatArray, x: ComplexArray) -> ComplexArray:
        """(2 lambda M~ + C~(u) + diag(c~)) x of every member, (B, n)."""
        lm, uu = lam[:, None], u[:, None]
        return (2 * lm * self._mv(self.M, x) + self._mv(self.C0, x)
                + uu * self._mv(self.C1, x) + self.c * x)


def onset_errors(form: PenaltyForm, parts: MatrixParts, members: np.ndarray, u: FloatArray,
                 frequency: FloatArray, divergence: np.ndarray) -> FloatArray:
    """The rounding estimates :func:`dense_onset_error` of many search onsets at once, as
    :func:`refine_search_onset` computes each (the slope from one inverse iteration each
    side in the penalty coordinates), up to rounding; inf where a solve fails.

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.
    parts : MatrixParts
        The parts the search used.
    members : array_like of int
        The members.
    u, frequency : numpy.ndarray
        Their onsets and onset frequencies.
    divergence : numpy.ndarray
        (k,) bool: the onset is a divergence (lambda = 0).

    Returns
    -------
    numpy.ndarray
        (k,) the estimates.
    """
    idx = np.asarray(members, dtype=np.intp)
    if idx.size == 0:
        return np.zeros(0)
    u = np.asarray(u, dtype=float)
    lam0 = np.where(divergence, 0.0, 1j * np.abs(frequency)).astype(complex)
    probs = PenaltyProblems(form, idx)
    try:
        x, y = probs.null_vectors(lam0, u)
    except np.linalg.LinAlgError:
        return np.full(idx.size, math.inf)
    slope = probs.slope(lam0, u, x, y).real
    n = parts.M.shape[-1]
    uu = u[:, None, None]
    C = parts.C0[idx] + uu * parts.C1[idx]
    K = parts.K0[idx] + uu**2 * parts.K2[idx]
    X = np.linalg.solve(parts.M[idx], np.concatenate([K, C], axis=-1))
    norm = 1.0 + np.abs(X[..., :n]).sum(axis=-2).max(axis=-1) + np.abs(
        X[..., n:]).sum(axis=-2).max(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        est = EPS * norm / np.abs(slope)
    return np.where(np.isfinite(slope) & (slope != 0), est, math.inf)


def _flutter_step(pb: PenaltyProblem, x: ComplexArray, w: float, u: float, c: ComplexArray
                  ) -> tuple[ComplexArray, float, float]:
    """One bordered Newton step on P~(i w, u) x = 0, c^H x = 1 (x complex, w and u real)."""
    n = pb.n
    lam = 1j * w
    r = pb.apply(lam, u, x)
    P = pb.matrix(lam, u)
    a = 1j * (pb.d_lam(lam, u) @ x)
    b = pb.d_u(lam, u) @ x
    J = np.zeros((2 * n + 2, 2 * n + 2))
    J[:n, :n], J[:n, n:2 * n] = P.real, -P.imag
    J[n:2 * n, :n], J[n:2 * n, n:2 * n] = P.imag, P.real
    J[:n, 2 * n], J[n:2 * n, 2 * n] = a.real, a.imag
    J[:n, 2 * n + 1], J[n:2 * n, 2 * n + 1] = b.real, b.imag
    J[2 * n, :n], J[2 * n, n:2 * n] = c.real, c.imag
    J[2 * n + 1, :n], J[2 * n + 1, n:2 * n] = -c.imag, c.real
    g = complex(c.conj() @ x) - 1.0
    rhs = -np.concatenate([r.real, r.imag, [g.real, g.imag]])
    s = np.linalg.solve(J, rhs)
    return x + s[:n] + 1j * s[n:2 * n], w + float(s[2 * n]), u + float(s[2 * n + 1])


def _divergence_step(pb: PenaltyProblem, x: FloatArray, u: float, c: FloatArray
                     ) -> tuple[FloatArray, float]:
    """One bordered Newton step on K~(u) x = 0, c^T x = 1 (x real)."""
    n = pb.n
    r = pb.apply(0.0, u, x).real
    J = np.zeros((n + 1, n + 1))
    J[:n, :n] = pb.matrix(0.0, u).real
    J[:n, n] = (pb.d_u(0.0, u) @ x).real
    J[n, :n] = c
    s = np.linalg.solve(J, -np.concatenate([r, [c @ x - 1.0]]))
    return x + s[:n], u + float(s[n])


def refine_onset(form: PenaltyForm, u0: float, frequency0: float, *, member: int = 0,
                 divergence: bool = False) -> RefinedOnset:
    """The onset of the penalty form nearest (u0, i frequency0), by bordered Newton.

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form (:func:`pipeline.model.matrices.penalty_form`).
    u0 : float
        Start speed: the search's onset, or any close guess (the rigid-joint onset for a
        stiff penalty).
    frequency0 : float
        Start omega (Im lambda >= 0) of the mode going unstable.
    member : int
        The member of the batch.
    divergence : bool
        A real eigenvalue through 0 (lambda = 0) instead of flutter (lambda = i omega).

    Returns
    -------
    RefinedOnset
        The refined onset (``converged`` False if the iteration failed; its values are then
        the last iterate's).
    """
    pb = PenaltyProblem(form, member)
    w = 0.0 if divergence else abs(float(frequency0))
    u = float(u0)
    x, _ = pb.null_vectors(1j * w, u)
    if divergence:
        x = (x * np.exp(-1j * np.angle(x[np.argmax(np.abs(x))]))).real.astype(complex)
    c = x / np.vdot(x, x)
    steps: list[float] = []
    with np.errstate(all="ignore"):
        try:
            for _ in range(MAX_ITERATIONS):
                if divergence:
                    xr, un = _divergence_step(pb, x.real, u, c.real)
                    xn, wn = xr.astype(complex), 0.0
                else:
                    xn, wn, un = _flutter_step(pb, x, w, u, c)
                step = max(abs(un - u) / max(1.0, abs(u)), abs(wn - w) / max(1.0, abs(w)))
                x, w, u = xn, wn, un
                steps.append(step)
                if not (math.isfinite(u) and math.isfinite(w)):
                    break
                if step <= 4 * EPS or (len(steps) >= 3 and step >= steps[-2] and step < 1e-10):
                    break
        except np.linalg.LinAlgError:
            pass
    lam = 1j * w
    ok = math.isfinite(u) and math.isfinite(w) and bool(np.all(np.isfinite(x)))
    res = pb.residual(lam, u, x) if ok else math.inf
    slope = math.nan
    if ok:
        try:
            xl, yl = pb.null_vectors(lam, u)
            slope = pb.slope(lam, u, xl, yl).real
        except np.linalg.LinAlgError:
            pass
    converged = ok and res <= RESIDUAL_MAX and bool(steps) and steps[-1] < 1e-10
    return RefinedOnset(u, abs(w), slope, len(steps), res, converged,
                        pb.full_vector(x) if ok else np.full(pb.n, np.nan, dtype=complex))


def refine_eigenpair(form: PenaltyForm, u: float, lam0: complex, *, member: int = 0
                     ) -> tuple[complex, ComplexArray, complex]:
    """The eigenvalue nearest ``lam0`` at speed u, by Newton on (x, lambda), and its velocity.

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.
    u : float
        The flow speed.
    lam0 : complex
        Start eigenvalue.
    member : int
        The member of the batch.

    Returns
    -------
    tuple
        lambda, its right vector in the full DOFs and d lambda/du.
    """
    pb = PenaltyProblem(form, member)
    lam = complex(lam0)
    x, _ = pb.null_vectors(lam, u)
    c = x / np.vdot(x, x)
    n = pb.n
    for _ in range(MAX_ITERATIONS):
        J = np.zeros((n + 1, n + 1), dtype=complex)
        J[:n, :n] = pb.matrix(lam, u)
        J[:n, n] = pb.d_lam(lam, u) @ x
        J[n, :n] = c.conj()
        s = np.linalg.solve(J, -np.concatenate([pb.apply(lam, u, x), [c.conj() @ x - 1.0]]))
        x, lam = x + s[:n], lam + complex(s[n])
        if abs(s[n]) <= 4 * EPS * max(1.0, abs(lam)):
            break
    xl, yl = pb.null_vectors(lam, u)
    return lam, pb.full_vector(x), pb.slope(lam, u, xl, yl)


def state_norm(parts: MatrixParts, member: int, u: float) -> float:
    """A bound of ||A(u)|| of the first-order form, 1 + ||M^-1 K(u)||_1 + ||M^-1 C(u)||_1.

    Parameters
    ----------
    parts : MatrixParts
        The parts the dense solve uses.
    member : int
        The member.
    u : float
        The flow speed.

    Returns
    -------
    float
        The bound.
    """
    M = parts.M[member]
    C = parts.C0[member] + u * parts.C1[member]
    K = parts.K0[member] + u**2 * parts.K2[member]
    X = np.linalg.solve(M, np.concatenate([K, C], axis=-1))
    n = M.shape[-1]
    return float(1.0 + np.abs(X[:, :n]).sum(axis=0).max() + np.abs(X[:, n:]).sum(axis=0).max())


def dense_onset_error(parts: MatrixParts, member: int, u: float, slope: float) -> float:
    """The rounding estimate of a dense onset in u, eps ||A(u)|| / |dRe lambda/du|.

    Parameters
    ----------
    parts : MatrixParts
        The parts the dense solve used.
    member : int
        The member.
    u : float
        The onset.
    slope : float
        dRe lambda/du of the critical eigenvalue there.

    Returns
    -------
    float
        The estimate (inf for a zero or non-finite slope).
    """
    if not (math.isfinite(slope) and slope != 0):
        return math.inf
    return EPS * state_norm(parts, member, u) / abs(slope)


def refine_search_onset(form: PenaltyForm, parts: MatrixParts, member: int, u: float,
                        frequency: float, divergence: bool, estimate: float | None = None
                        ) -> tuple[float, float, bool] | None:
    """A search's onset refined where its dense rounding estimate exceeds :data:`REFINE_TOL`.

    Parameters
    ----------
    form : PenaltyForm
        The batch's penalty form.
    parts : MatrixParts
        The parts the search used (for the rounding estimate).
    member : int
        The member.
    u : float
        The search's onset.
    frequency : float
        Its onset frequency (Im lambda, 0 for divergence).
    divergence : bool
        The onset is a divergence (lambda = 0), not flutter.
    estimate : float or None
        The rounding estimate if already computed (:func:`onset_errors`, stacked over a
        batch): at most half :data:`REFINE_TOL` it decides (the stacked estimate differs
        from this function's by rounding); otherwise the estimate is made here.

    Returns
    -------
    tuple or None
        None when :func:`dense_onset_error` <= :data:`REFINE_TOL` (the search's values stand);
        else (u, frequency, True) refined, or the search's (u, frequency, False) when the
        refinement did not converge, landed farther than :data:`ACCEPT_FACTOR` times the
        estimate from the search's onset or on another mode (its eigenvector's |cos| with the
        search's below :data:`SAME_MODE`).
    """
    if estimate is not None and estimate <= 0.5 * REFINE_TOL:
        return None
    pb = PenaltyProblem(form, member)
    lam0 = 0.0 if divergence else 1j * abs(frequency)
    try:
        x, y = pb.null_vectors(lam0, u)
        est = dense_onset_error(parts, member, u, pb.slope(lam0, u, x, y).real)
    except np.linalg.LinAlgError:
        est = math.inf
    if est <= REFINE_TOL:
        return None
    ref = refine_onset(form, u, frequency, member=member, divergence=divergence)
    x0, v = pb.full_vector(x), ref.vector
    with np.errstate(all="ignore"):
        same = abs(np.vdot(x0, v)) / (np.linalg.norm(x0) * np.linalg.norm(v))
    if ref.converged and abs(ref.u - u) <= ACCEPT_FACTOR * est and same >= SAME_MODE:
        return ref.u, ref.frequency, True
    return u, frequency, False


__all__ = ["ACCEPT_FACTOR", "REFINE_TOL", "RESIDUAL_MAX", "SAME_MODE", "STIFF_RATIO",
           "PenaltyProblem", "PenaltyProblems", "RefinedOnset", "dense_onset_error",
           "onset_errors", "refine_eigenpair",
           "refine_onset", "refine_search_onset", "state_norm", "stiff"]
