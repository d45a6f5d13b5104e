"""FORM design point (the most probable failing z) of P[y(z) < b*], z ~ N(0, I_d).

:func:`design_point_from_samples` takes the failing sample of smallest |z| (free: a subset
simulation's samples). :class:`DesignPointSearch` refines it by the HL-RF iteration
(Hasofer-Lind, Rackwitz-Fiessler) on g(z) = y(z) - b*, with forward-difference gradients: each
iteration asks for d + 1 points (z and z + h e_i) in one batch, so it runs through the same
ask/tell loop as :class:`pipeline.stats.subset.SubsetSampler`. A step that does not lower the
merit function |z|^2 / 2 + c |g| (c = 2 |z| / |grad g|, Zhang & Der Kiureghian 1995) is
halved, up to ``max_halvings`` times; when two successive steps point against each other (the
iteration oscillates, as it does for curvature times beta near 1) later steps are damped by
1/2, down to 1/8. Converged when z is within tol of the surface,
|g| <= tol |grad g|, and parallel to grad g within tol: |z - (alpha . z) alpha| <= tol (1 + |z|).
The forward differences move the fixed point by about h times the curvature, so ``step`` should
be below ``tol``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from pipeline.codes import FloatArray
from pipeline.stats.subset_stats import SubsetError


@dataclass(frozen=True)
class FormResult:
    """A design point: ``z`` (d,), ``beta`` = |z| with the sign of g(0) (the origin safe:
    beta > 0), ``alpha`` = -grad g / |grad g| (the importance direction: alpha_i^2 is the share
    of component i), ``probability`` = Phi(-beta), ``g`` = y(z) - b*, ``converged``,
    ``iterations`` and ``evaluations`` (model calls)."""

    z: FloatArray
    beta: float
    alpha: FloatArray
    probability: float
    g: float
    converged: bool
    iterations: int
    evaluations: int


def design_point_from_samples(z: FloatArray, y: FloatArray, threshold: float
                              ) -> tuple[FloatArray, float]:
    """The failing sample (y < threshold) of smallest |z|.

    Parameters
    ----------
    z : ndarray, shape (n, d) or (..., n, d)
        Samples in the standard-normal space.
    y : ndarray, shape (n,) or (..., n)
        Their responses.
    threshold : float
        b*.

    Returns
    -------
    z_star : ndarray, shape (d,)
        NaN when no sample fails.
    norm : float
        |z_star| (NaN when none).
    """
    za = np.asarray(z, dtype=float)
    ya = np.asarray(y, dtype=float)
    if za.shape[:-1] != ya.shape:
        raise SubsetError(f"z, y: shapes {za.shape} and {ya.shape} do not match (z: (..., d))")
    fz = za[ya < threshold]
    if fz.shape[0] == 0:
        return np.full(za.shape[-1], np.nan), math.nan
    best = fz[int(np.argmin(np.einsum("ij,ij->i", fz, fz)))].copy()
    return best, float(np.linalg.norm(best))


class DesignPointSearch:
    """HL-RF refinement of a design point, ask/tell (the algorithm: the module docstring).

    Parameters
    ----------
    z0 : ndarray, shape (d,)
        Start (e.g. ``SubsetResult.design_point``), finite.
    threshold : float
        b*: g(z) = y(z) - threshold.
    step : float
        Forward-difference step h in z, > 0.
    tol : float
        Convergence tolerance, > 0.
    max_iterations : int
        Gradient evaluations at most, >= 1.
    max_halvings : int
        Step halvings per iteration at most, >= 0.
    """

    def __init__(self, z0: FloatArray, threshold: float, *, step: float = 1e-3,
                 tol: float = 1e-3, max_iterations: int = 20, max_halvings: int = 6) -> None:
        z = np.asarray(z0, dtype=float).reshape(-1)
        if z.size == 0 or not np.all(np.isfinite(z)):
            raise SubsetError("z0: must be a non-empty finite vector (d,)")
        if not math.isfinite(threshold):
            raise SubsetError(f"threshold: {threshold!r} is not a finite number")
        for name, v in (("step", step), ("tol", tol)):
            if not 0 < v < math.inf:
                raise SubsetError(f"{name}: {v!r} is outside the allowed range (0, inf)")
        if isinstance(max_iterations, bool) or max_iterations < 1:
            raise SubsetError(f"max_iterations: {max_iterations!r} is not an integer >= 1")
        if isinstance(max_halvings, bool) or max_halvings < 0:
            raise SubsetError(f"max_halvings: {max_halvings!r} is not an integer >= 0")
        self.threshold, self.h, self.tol = float(threshold), float(step), float(tol)
        self.max_iterations, self.max_halvings = int(max_iterations), int(max_halvings)
        self._z = z  # point being evaluated
        self._prev: tuple[FloatArray, float, FloatArray, float] | None = None  # z, g, grad, merit
        self._halvings = 0
        self._damping = 1.0
        self._last_step: FloatArray | None = None
        self.iterations = 0
        self.evaluations = 0
        self.converged = False
        self.done = False

    def ask(self) -> FloatArray | None:
        """The next batch: z and z + h e_i, shape (d + 1, d); None when done.

        Returns
        -------
        FloatArray or None
            Points in standard-normal space, row 0 the current iterate z and row i its forward step
            along axis i (finite differences of the limit state); None once the search has ended.
        """
        if self.done:
            return None
        return np.vstack([self._z, self._z + self.h * np.eye(self._z.size)])

    def tell(self, y: FloatArray) -> None:
        """Responses of the asked batch, shape (d + 1,), finite.

        Parameters
        ----------
        y : ndarray, shape (d + 1,)
        """
        if self.done:
            raise SubsetError("tell: the search is done")
        d = self._z.size
        ya = np.asarray(y, dtype=float)
        if ya.shape != (d + 1,) or not np.all(np.isfinite(ya)):
            raise SubsetError(f"y: expected {d + 1} finite values, got shape {ya.shape}")
        self.evaluations += d + 1
        self.iterations += 1
        g = float(ya[0]) - self.threshold
        grad = (ya[1:] - ya[0]) / self.h
        gn = float(np.linalg.norm(grad))
        z = self._z
        zn = float(np.linalg.norm(z))
        c = 2.0 * max(zn, 1.0) / gn if gn > 0 else 0.0
        merit = 0.5 * zn * zn + c * abs(g)
        if (self._prev is not None and merit > self._prev[3] and
                self._halvings < self.max_halvings and self.iterations < self.max_iterations):
            self._halvings += 1  # worse: back off halfway toward the last accepted point
            self._z = 0.5 * (z + self._prev[0])
            return
        self._halvings = 0
        self._prev = (z, g, grad, merit)
        if gn == 0:
            self.done = True
            return
        alpha = -grad / gn
        g_ok = abs(g) <= self.tol * gn  # distance to the surface in z, about |g| / |grad g|
        par_ok = float(np.linalg.norm(z - (alpha @ z) * alpha)) <= self.tol * (1.0 + zn)
        if g_ok and par_ok:
            self.converged = self.done = True
            return
        if self.iterations >= self.max_iterations:
            self.done = True
            return
        step = (float(grad @ z) - g) / (gn * gn) * grad - z
        if self._last_step is not None and float(step @ self._last_step) < 0:
            self._damping = max(0.125, 0.5 * self._damping)  # oscillating (curvature beta > 1/2)
        self._last_step = step
        self._z = z + self._damping * step

    def result(self) -> FormResult:
        """The last accepted point (see :class:`FormResult`).

        Returns
        -------
        FormResult
        """
        if self._prev is None:
            raise SubsetError("result: nothing told yet")
        z, g, grad, _ = self._prev
        gn = float(np.linalg.norm(grad))
        alpha = -grad / gn if gn > 0 else np.full(z.size, np.nan)
        # sign: beta > 0 when the origin lies on the safe side of the linearised surface
        g_origin = g - float(grad @ z)
        beta = float(np.linalg.norm(z)) * (1.0 if g_origin >= 0 else -1.0)
        return FormResult(z=z.copy(), beta=beta, alpha=alpha, probability=float(ndtr(-beta)),
                          g=g, converged=self.converged, iterations=self.iterations,
                          evaluations=self.evaluations)


def form_design_point(fn: Callable[[FloatArray], FloatArray], z0: FloatArray, threshold: float,
                      *, step: float = 1e-3, tol: float = 1e-3, max_iterations: int = 20,
                      max_halvings: int = 6) -> FormResult:
    """Run :class:`DesignPointSearch` with a vectorised ``fn(z) -> y``.

    Parameters
    ----------
    fn : callable
        ``fn(z)``, z of shape (m, d), returns y of shape (m,).
    z0 : ndarray, shape (d,)
        Start.
    threshold : float
        b*.
    step, tol, max_iterations, max_halvings
        As in :class:`DesignPointSearch`.

    Returns
    -------
    FormResult
    """
    s = DesignPointSearch(z0, threshold, step=step, tol=tol, max_iterations=max_iterations,
                          max_halvings=max_halvings)
    while (z := s.ask()) is not None:
        s.tell(np.asarray(fn(z), dtype=float))
    return s.result()


__all__ = ["DesignPointSearch", "FormResult", "design_point_from_samples", "form_design_point"]
