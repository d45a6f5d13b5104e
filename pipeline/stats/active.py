"""Active learning of a small probability P = P[y(z) < b*], z ~ N(0, I_d), on a Gaussian-process
surrogate (AK-MCS, Echard, Gayton & Lemaire 2011, with the population drawn by subset
simulation on the surrogate: AK-SS).

Like :mod:`pipeline.stats.subset` the learner works in the standard-normal space only and
never evaluates y: it is an ask/tell state, and :func:`active_learning` drives it with a
vectorised function.

Algorithm, round by round (a round is ``batch`` evaluations of the true y):

1. Initial design: ``initial`` samples from N(0, I) (rounds 0 .. ceil(initial / batch) - 1).
2. Surrogate, on x = z (``space = "normal"``) or x = Phi(z) (``"uniform"``): a trend
   c + a.x + b.x^2 fitted by least squares, plus a Gaussian process on its residuals
   (scikit-learn's ``GaussianProcessRegressor``, a constant times an anisotropic Matern-5/2
   kernel, one length scale per variable, ``normalize_y``). Responses above
   b* + ``cap`` (and +inf) count as b* + cap. The hyperparameters are optimised (fixed
   ``random_state``, ``RESTARTS`` restarts, on the last ``HYPER_POINTS`` samples) every
   ``refit_every`` rounds (warm-started, at most ``MAX_ITER`` iterations) and kept between;
   every fit and prediction runs on one BLAS thread (threadpoolctl), so a refit from the
   stored samples is bit-identical.
3. Population: subset simulation of the event mu(z) < b* on the surrogate's mean mu
   (``samples_per_level`` per level, ``p0``, adaptive conditional sampling; streams
   ``(*prefix, KEY, 1, round, ...)``): its estimate P_s and CoV delta_s.
4. Classification error: on the last two levels' samples (each standing for probability
   w = P(conditioning event) / N), pi = Phi(-|mu - b*| / sigma) is the probability that the
   surrogate puts the sample on the wrong side (U = |mu - b*| / sigma, Echard et al.); the
   expected misclassified probability splits into M+ (called safe, may fail) and M- (called
   failing, may be safe), each with its variance V = sum w^2 pi (1 - pi).
   delta_c = (M+ + M-) / P_s.
5. Stop when delta_c <= ``target_cov`` / 2 in two consecutive rounds (or the next round would
   pass ``max_evaluations``). Else the next ``batch`` points are the population samples of
   largest w pi, chosen greedily, each pick damping its neighbours' scores by
   1 - rho^2 (rho: the kernel's correlation) so that one batch spreads over the limit state.
6. Final estimate: the last surrogate's subset simulation rerun with N' = N (delta_s / s)^2
   samples per level (at most ``FINAL_GROWTH`` N), s^2 = target_cov^2 - delta_c^2 (streams
   ``(*prefix, KEY, 2, ...)``). Its interval is the lognormal one of delta_s widened by the
   classification error: [lo (1 - e-), hi (1 + e+)], e+- = (M+- + z_c sqrt(V+-)) / P_s; its
   CoV sqrt(delta_s^2 + delta_c^2).

What it cannot see: a failure region the surrogate's population never visits (the GP predicts
the trend there with a large sigma, so its samples carry large pi only if subset simulation
on the surrogate reaches them), and a limit state with a jump (the GP smooths it: the
classification error stays large and the run ends at ``max_evaluations`` with delta_c
reported). ``ActiveResult`` keeps the diagnostics: the rounds' estimates, delta_c, the
misclassified probability and the population's failing samples.

Random numbers: initial sample i draws ``standard_normal(d)`` from
``SeedSequence(seed, spawn_key=(*prefix, KEY, 0, i))``; round r's population uses the subset
streams under ``(*prefix, KEY, 1, r)``, the final one ``(*prefix, KEY, 2, 0)``. The learning
points are a function of the stored evaluations only, so nothing depends on the workers, the
blocks or an interruption (:meth:`ActiveLearner.from_arrays`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr, ndtri

from pipeline.codes import FloatArray
from pipeline.stats.correction import (
    FUTILE_FAILING,
    MIN_SAMPLES,
    Augmented,
    CorrectionEstimate,
    Pool,
    augmented_population,
    correction_estimate,
)
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import (
    SubsetError,
    SubsetOptions,
    SubsetResult,
    check_int,
    lognormal_interval,
    subset_estimate,
)
from pipeline.streams import stream

__all__ = ["AUGMENTED_GROWTH", "CALIBRATION_ROUNDS", "FINAL_GROWTH", "HYPER_POINTS", "KEY",
           "MAX_ITER", "RESTARTS", "SPACES", "ActiveError", "ActiveLearner", "ActiveOptions",
           "ActiveResult", "Population", "RoundEstimate", "Surrogate", "active_learning",
           "fit_surrogate", "inflation", "population_estimate"]

KEY = 2_000_000  #: spawn-key element of the learner's streams (subset levels: 0 .. 29)
RESTARTS = 1  #: random restarts of the first hyperparameter optimisation (later: warm starts)
MAX_ITER = 40  #: L-BFGS-B iterations of one hyperparameter optimisation
HYPER_POINTS = 200  #: the hyperparameters are fitted on at most the last this many samples
FINAL_GROWTH = 8  #: the final population has at most this many times the samples per level
AUGMENTED_GROWTH = 16  #: the correction's augmented population: this many times as many
CALIBRATION_ROUNDS = 3  #: rounds whose prediction errors calibrate sigma (:func:`inflation`)
GP_SEED = 20111201  #: random_state of the hyperparameter restarts (fixed: refits are identical)
NUGGET = 1e-8
#: the surrogate's input spaces: name -> (map from z, initial length scale, its bounds)
SPACES: dict[str, tuple[Callable[[FloatArray], FloatArray], float, tuple[float, float]]] = {
    "normal": (lambda z: z, 2.0, (5e-2, 1e3)),
    "uniform": (lambda z: ndtr(z), 0.5, (1e-2, 1e2)),
}  #: GP nugget (relative to the normalised responses)


_CONTROLLER: list[object] = []


def _one_thread() -> AbstractContextManager[object]:
    """A context of one BLAS thread (threadpoolctl), its library scan done once per process
    (a fresh ``threadpool_limits`` reads the process's maps every time: 18 % of a small run's
    time in a profile)."""
    if not _CONTROLLER:
        import scipy.linalg  # noqa: F401  (load every BLAS the fits use before the scan)
        import sklearn.gaussian_process  # noqa: F401
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)  # type: ignore[attr-defined]


class ActiveError(ValueError):
    """Invalid options or arrays of an active-learning run."""


@dataclass(frozen=True)
class ActiveOptions:
    """Settings of one active-learning run (validated on construction).

    ``dim`` d; ``threshold`` b*; ``initial`` samples of the initial design; ``batch``
    evaluations per learning round; ``max_evaluations`` in all; ``target_cov`` the CoV the
    run aims at (the classification share stops it at target_cov / 2); the surrogate's
    subset simulation: ``samples_per_level``, ``p0``, ``max_levels``; ``cap``: responses
    above b* + cap count as b* + cap; ``refit_every``: hyperparameters optimised every this
    many rounds; ``space``: the surrogate's inputs, ``"normal"`` z itself or ``"uniform"``
    u = Phi(z) (the probability scale, bounded: where a response that levels off in the
    tails of z, as a function of a bounded disorder does, stays smooth); ``seed``,
    ``spawn_prefix`` the streams; ``confidence`` of the interval;
    ``n_aux`` values per sample the caller keeps along (instability mode, flag);
    ``correction``: evaluations kept for the correction stage (:mod:`pipeline.stats.correction`,
    0: none, the surrogate's own estimate is the answer): learning stops when the rest of
    ``max_evaluations`` is spent (or its stopping rule holds), then the true model on samples
    of the surrogate's importance density corrects the estimate until its CoV is
    ``target_cov`` or the budget is spent.
    """

    dim: int
    threshold: float
    initial: int = 40
    batch: int = 10
    max_evaluations: int = 500
    target_cov: float = 0.1
    samples_per_level: int = 10_000
    p0: float = 0.1
    max_levels: int = 12
    cap: float = math.inf
    refit_every: int = 3
    space: str = "normal"
    seed: int = 0
    spawn_prefix: tuple[int, ...] = ()
    confidence: float = 0.95
    n_aux: int = 0
    correction: int = 0

    def __post_init__(self) -> None:
        try:
            check_int("dim", self.dim, 1)
            check_int("correction", self.correction, 0)
            check_int("initial", self.initial, 2)
            check_int("batch", self.batch, 1)
            check_int("refit_every", self.refit_every, 1)
            check_int("n_aux", self.n_aux, 0)
            SubsetOptions(dim=self.dim, threshold=self.threshold,
                          samples_per_level=self.samples_per_level, p0=self.p0,
                          max_levels=self.max_levels, confidence=self.confidence)
        except SubsetError as e:
            raise ActiveError(str(e)) from None
        if self.max_evaluations < self.initial:
            raise ActiveError(f"max_evaluations: {self.max_evaluations} must be at least the "
                              f"initial design's {self.initial} samples")
        if self.correction and self.max_evaluations - self.correction < self.initial:
            raise ActiveError(f"correction: {self.correction} leaves fewer than the initial "
                              f"design's {self.initial} of max_evaluations = "
                              f"{self.max_evaluations} for learning")
        if not (0 < self.target_cov <= 10):
            raise ActiveError(f"target_cov: {self.target_cov} must lie in (0, 10]")
        if not self.cap > 0:
            raise ActiveError(f"cap: {self.cap} must be > 0")
        if self.space not in SPACES:
            raise ActiveError(f"space: {self.space!r} is not one of {', '.join(SPACES)}")

    @property
    def initial_rounds(self) -> int:
        """Rounds of the initial design: ceil(initial / batch)."""
        return -(-self.initial // self.batch)

    @property
    def max_rounds(self) -> int:
        """Rounds at most: the initial ones, then the learning rounds ``max_evaluations``
        allows."""
        return self.initial_rounds + max(0, (self.max_evaluations - self.initial) // self.batch)

    def round_size(self, r: int) -> int:
        """Evaluations of round r (the initial design's last round may be short)."""
        if r < self.initial_rounds:
            return min(self.batch, self.initial - r * self.batch)
        return self.batch


# ------------------------------------------------------------------ the surrogate
def _kernel(dim: int, theta: FloatArray | None, space: str) -> object:
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern

    _, ls0, bounds = SPACES[space]
    k = ConstantKernel(1.0, (1e-4, 1e6)) * Matern(length_scale=np.full(dim, ls0),
                                                  length_scale_bounds=bounds, nu=2.5)
    return k if theta is None else k.clone_with_theta(np.asarray(theta, dtype=float))


def _trend_features(z: FloatArray) -> FloatArray:
    """The trend's regressors: 1, z_j and z_j^2 (1 + 2d)."""
    return np.hstack([np.ones((z.shape[0], 1)), z, z * z])


def _lbfgs(obj: object, theta: FloatArray, bounds: FloatArray) -> tuple[FloatArray, float]:
    """L-BFGS-B on the log marginal likelihood, at most MAX_ITER iterations (a warm start
    from the last round's hyperparameters needs few)."""
    from scipy.optimize import minimize

    r = minimize(obj, theta, method="L-BFGS-B", jac=True, bounds=bounds,
                 options={"maxiter": MAX_ITER})
    return np.asarray(r.x, dtype=float), float(r.fun)


@dataclass
class Surrogate:
    """mu(z) = c + a.z + GP(z) and its standard deviation; ``theta`` the kernel's log
    hyperparameters (log amplitude, then the d log length scales)."""

    trend: FloatArray
    gp: object
    theta: FloatArray
    cap: float
    space: str = "normal"
    _l_inverse: FloatArray | None = field(default=None, repr=False)

    def predict(self, z: FloatArray, std: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """mu (and sigma) at the rows of ``z``; one BLAS thread, in chunks of 2048 rows."""
        z = SPACES[self.space][0](np.atleast_2d(np.asarray(z, dtype=float)))
        gp = self.gp
        mu = np.empty(z.shape[0])
        sd = np.empty(z.shape[0]) if std else None
        ls = np.exp(self.theta[1:])
        amp = math.exp(self.theta[0])
        xs = gp.X_train_ / ls  # type: ignore[attr-defined]
        x2 = np.einsum("ij,ij->i", xs, xs)
        coef = gp.alpha_ * amp * gp._y_train_std  # type: ignore[attr-defined]
        with _one_thread():
            for i in range(0, z.shape[0], 2048):
                zi = z[i:i + 2048]
                q = zi / ls
                r = np.einsum("ij,ij->i", q, q)[:, None] + x2[None, :] - 2.0 * (q @ xs.T)
                np.maximum(r, 0.0, out=r)
                np.sqrt(r, out=r)
                r *= math.sqrt(5.0)
                k = 1.0 + r + r * r / 3.0
                np.negative(r, out=r)
                np.exp(r, out=r)
                k *= r
                mu[i:i + 2048] = (k @ coef + gp._y_train_mean  # type: ignore[attr-defined]
                                  + _trend_features(zi) @ self.trend)
                if std:  # sigma^2 = amp - |L^-1 amp k|^2 (sklearn's, by one product)
                    assert sd is not None
                    w = (amp * k) @ self._linv_t()
                    v = amp - np.einsum("ij,ij->i", w, w)
                    sd[i:i + 2048] = np.sqrt(np.maximum(v, 0.0)) * gp._y_train_std  # type: ignore[attr-defined]
        return mu, sd

    def _linv_t(self) -> FloatArray:
        """(L^-1)^T, L the Cholesky factor of the training points' K (nugget included)."""
        if self._l_inverse is None:
            from scipy.linalg import solve_triangular

            lf = self.gp.L_  # type: ignore[attr-defined]
            with _one_thread():
                self._l_inverse = np.ascontiguousarray(
                    solve_triangular(lf, np.eye(lf.shape[0]), lower=True).T)
        return self._l_inverse

    def correlation(self, z: FloatArray, z0: FloatArray) -> FloatArray:
        """The kernel's correlation between the rows of ``z`` and the point ``z0``."""
        ls = np.exp(self.theta[1:])
        f = SPACES[self.space][0]
        x, x0 = f(np.asarray(z, dtype=float)), f(np.asarray(z0, dtype=float))
        r = np.sqrt(np.sum(((x - x0) / ls) ** 2, axis=1)) * math.sqrt(5.0)
        return (1.0 + r + r * r / 3.0) * np.exp(-r)


def fit_surrogate(z: FloatArray, y: FloatArray, *, cap: float = math.inf,
                  theta: FloatArray | None = None, optimize: bool = True,
                  space: str = "normal") -> Surrogate:
    """Fit the trend and the GP to the samples (y: responses minus b*, +inf allowed).

    Parameters
    ----------
    z : ndarray, shape (n, d)
        Samples (standard-normal coordinates).
    y : ndarray, shape (n,)
        Their responses minus the threshold; values above ``cap`` count as ``cap``.
    cap : float
        See above.
    theta : ndarray, optional
        Log hyperparameters to start from (or to keep, ``optimize=False``).
    optimize : bool
        Optimise the hyperparameters (on the last :data:`HYPER_POINTS` samples, from
        ``theta`` and :data:`RESTARTS` random starts); else keep ``theta``.
    space : str
        The inputs (:data:`SPACES`): z itself or Phi(z).

    Returns
    -------
    Surrogate
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor

    z = SPACES[space][0](np.asarray(z, dtype=float))
    yc = np.minimum(np.asarray(y, dtype=float), cap)
    n, d = z.shape
    with _one_thread(), warnings.catch_warnings():
        # a bound reached by the optimiser is a fit, not an error (theta is stored)
        warnings.simplefilter("ignore", ConvergenceWarning)
        x = _trend_features(z)
        trend = np.linalg.lstsq(x, yc, rcond=None)[0] if n > 2 * x.shape[1] else \
            np.r_[float(np.mean(yc)), np.zeros(2 * d)]
        res = yc - x @ trend
        if optimize or theta is None:
            h = slice(max(0, n - HYPER_POINTS), n)
            gp = GaussianProcessRegressor(_kernel(d, theta, space), alpha=NUGGET,
                                          normalize_y=True,
                                          n_restarts_optimizer=RESTARTS if theta is None else 0,
                                          optimizer=_lbfgs, random_state=GP_SEED)
            gp.fit(z[h], res[h])
            theta = np.asarray(gp.kernel_.theta, dtype=float)
        gp = GaussianProcessRegressor(_kernel(d, theta, space), alpha=NUGGET,
                                      normalize_y=True, optimizer=None)
        gp.fit(z, res)
    return Surrogate(np.asarray(trend, dtype=float), gp, np.asarray(theta, dtype=float), cap,
                     space)


# ------------------------------------------------------------------ the population
@dataclass(frozen=True)
class Population(Pool):
    """Subset simulation on the surrogate's mean (``probability``: P_s), and the pool of the
    last two levels' samples (``z``, ``mu``, ``sigma``, weight ``w`` each) with their
    misclassification probabilities ``pi``."""

    w: FloatArray = field(default_factory=lambda: np.empty(0))

    def misclassified(self) -> tuple[float, float, float, float]:
        """M+, V+ (called safe, may fail) and M-, V- (called failing, may be safe)."""
        safe = self.mu >= 0
        wp = self.w * self.pi
        wv = self.w * self.w * self.pi * (1 - self.pi)
        return (float(wp[safe].sum()), float(wv[safe].sum()), float(wp[~safe].sum()),
                float(wv[~safe].sum()))

    @property
    def delta_c(self) -> float:
        """(M+ + M-) / P_s: the classification error relative to the estimate (inf: P_s = 0)."""
        mp, _, mm, _ = self.misclassified()
        p = self.probability
        return (mp + mm) / p if p > 0 else math.inf


def population_estimate(s: Surrogate, o: ActiveOptions, key: tuple[int, ...],
                        samples_per_level: int, inflate: float = 1.0) -> Population:
    """Subset simulation of mu(z) < 0 on the surrogate, and its classification pool.

    Parameters
    ----------
    s : Surrogate
        The fitted surrogate (responses minus b*).
    o : ActiveOptions
        The run's options.
    key : tuple of int
        The streams' spawn prefix.
    samples_per_level : int
        N of this simulation.
    inflate : float
        sigma is multiplied by this (>= 1: the surrogate's calibration, :func:`inflation`).

    Returns
    -------
    Population
    """
    so = SubsetOptions(dim=o.dim, threshold=0.0, samples_per_level=samples_per_level, p0=o.p0,
                       max_levels=o.max_levels, seed=o.seed, spawn_prefix=key,
                       proposal="acs", confidence=o.confidence)
    ss = SubsetSampler(so)
    while (zq := ss.ask()) is not None:
        ss.tell(s.predict(zq)[0] if zq.shape[0] else np.empty(0))
    arrays = ss.to_arrays()
    r = subset_estimate(arrays, 0.0, confidence=o.confidence, status=ss.status)
    m, n = arrays["y"].shape
    p_cond = np.concatenate([[1.0], np.cumprod(r.conditional_probabilities)])
    zs, ws = [], []
    for k in range(max(0, m - 2), m):
        zk = arrays["z"][k]
        if k < m - 1:  # the samples outside the next level: they are called safe there
            zk = zk[arrays["y"][k] >= arrays["threshold"][k]]
        zk, count = np.unique(zk, axis=0, return_counts=True)
        zs.append(zk)
        ws.append(count * p_cond[k] / n)
    z = np.vstack(zs)
    mu, sd = s.predict(z, std=True)
    assert sd is not None
    sd = np.maximum(sd * inflate, 1e-12)
    pi = ndtr(-np.abs(mu) / sd)
    return Population(r, z, mu, sd, pi, np.concatenate(ws))


def inflation(calibrations: list[float]) -> float:
    """The factor on sigma: max(1, RMS of the last :data:`CALIBRATION_ROUNDS` rounds'
    calibrations), so that a GP whose sigma undershoots its errors on the limit state (where
    the learning points are) is read with the errors it makes there.

    Parameters
    ----------
    calibrations : list of float
        :attr:`RoundEstimate.calibration` of every round so far (NaN ignored).

    Returns
    -------
    float
    """
    c = np.array([v for v in calibrations if math.isfinite(v)][-CALIBRATION_ROUNDS:])
    return max(1.0, float(np.sqrt(np.mean(c * c)))) if c.size else 1.0


# ------------------------------------------------------------------ the learner
@dataclass(frozen=True)
class RoundEstimate:
    """What round r's surrogate says: P_s, delta_s (the subset interval CoV), delta_c, M+ and
    M-, its hyperparameters theta, and ``calibration``: the RMS of (y - mu) / sigma of the
    round's points under the previous round's surrogate (NaN: no previous surrogate).
    ``stage`` 1: a correction round; then probability is the corrected P_eps alpha,
    cov_sampling delta_eps, cov_classification delta_alpha and M+, M- the measured
    misclassified probabilities (:mod:`pipeline.stats.correction`)."""

    probability: float
    cov_sampling: float
    cov_classification: float
    misclassified_safe: float
    misclassified_failing: float
    theta: FloatArray
    calibration: float = math.nan
    stage: int = 0


@dataclass(frozen=True)
class ActiveResult:
    """The estimate of an active-learning run (module docstring).

    ``probability`` P_s of the final population, ``ci`` its interval (sampling and
    classification), ``cov`` sqrt(delta_s^2 + delta_c^2), ``cov_sampling`` delta_s,
    ``cov_classification`` delta_c; ``misclassified`` (M+, M-); ``converged``: the stopping
    rule held (else ``max_evaluations`` ended the run and the interval is still reported);
    ``evaluations`` of the true y; ``rounds``: every round's :class:`RoundEstimate` (NaN
    before the first fit); ``final_z`` / ``failing``: the final population's last level and
    its failing mask (on the surrogate); ``best_z``: the evaluated failing sample of smallest
    |z| (the most probable failing sample found; NaN if none), ``best_y`` its response.
    """

    probability: float
    ci: tuple[float, float]
    cov: float
    cov_sampling: float
    cov_classification: float
    misclassified: tuple[float, float]
    converged: bool
    evaluations: int
    samples_per_level: int
    rounds: list[RoundEstimate]
    final_z: FloatArray
    failing: np.ndarray
    best_z: FloatArray
    best_y: float
    inflation: float
    population: Population = field(repr=False)
    pattern: SubsetResult = field(repr=False)
    correction: CorrectionEstimate | None = None

    def conditional(self, values: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Mean, std and standard error of ``values`` (one row per ``final_z`` row) over the
        failing population (:meth:`SubsetResult.conditional`)."""
        return self.pattern.conditional(values)


class ActiveLearner:
    """Ask/tell state of one active-learning run (the algorithm: the module docstring).

    ``ask()`` gives the current round's points (None when done); evaluate them in any split
    and order and pass the responses, in the rows' order, to ``tell(y, aux)``; +inf allowed
    (capped), NaN refused. Each told round is a checkpoint (:meth:`round_arrays`);
    :meth:`from_arrays` resumes from the stored rounds, refitting the surrogate from them.

    Parameters
    ----------
    options : ActiveOptions
    """

    def __init__(self, options: ActiveOptions) -> None:
        self.options = options
        self.z = np.empty((0, options.dim))
        self.y = np.empty(0)
        self.aux = np.empty((0, options.n_aux))
        self.rounds: list[RoundEstimate] = []
        self._pending: FloatArray | None = None
        self._surrogate: Surrogate | None = None
        self._population: Population | None = None
        self._met = 0
        self._done = False
        self._aug: Augmented | None = None
        self._released = False  # the correction's reserve given back to the learning
        self._c0 = 0  # evaluations when the correction stage began
        self._corr: CorrectionEstimate | None = None

    # -- progress ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True once the stopping rule held or the budget is spent."""
        return self._done

    @property
    def rounds_completed(self) -> int:
        """Rounds told (each a checkpoint)."""
        return len(self.rounds)

    @property
    def evaluations(self) -> int:
        """Evaluations of the true y told so far."""
        return int(self.y.size)

    @property
    def learning_converged(self) -> bool:
        """The learning's stopping rule held (two consecutive rounds with delta_c <=
        target_cov / 2)."""
        return self._met >= 2

    @property
    def converged(self) -> bool:
        """With a correction stage: its CoV reached target_cov; else the learning's rule."""
        if self._corr is not None:
            return self._corr.cov <= self.options.target_cov
        return self.learning_converged

    # -- ask / tell ----------------------------------------------------------------------
    def ask(self) -> FloatArray | None:
        """The current round's points, shape (m, d); the same ones until told."""
        if self._done:
            return None
        if self._pending is None:
            self._pending = self._next_points()
        return self._pending.copy()

    def tell(self, y: FloatArray, aux: FloatArray | None = None) -> bool:
        """Responses of the asked points (in their order); returns True when the run stopped.

        Parameters
        ----------
        y : ndarray, shape (m,)
            The true responses (+inf allowed, NaN refused).
        aux : ndarray, shape (m, n_aux), optional
            The caller's values per point, kept with them.

        Returns
        -------
        bool
        """
        o = self.options
        if self._pending is None:
            raise ActiveError("tell: nothing asked" + (" (the run is done)" if self._done
                                                       else "; call ask() first"))
        m = self._pending.shape[0]
        ya = np.asarray(y, dtype=float).reshape(-1)
        if ya.shape != (m,) or np.isnan(ya).any():
            raise ActiveError(f"y: shape {ya.shape} or NaN; the round asked for {m} values")
        aa = np.empty((m, 0)) if o.n_aux == 0 else np.asarray(aux, dtype=float).reshape(m,
                                                                                       o.n_aux)
        self.z = np.vstack([self.z, self._pending])
        self.y = np.concatenate([self.y, ya])
        self.aux = np.vstack([self.aux, aa])
        self._pending = None
        self._after_round()
        return self._done

    # -- rounds --------------------------------------------------------------------------
    def _next_points(self) -> FloatArray:
        o = self.options
        r = len(self.rounds)
        if r < o.initial_rounds:
            i0 = r * o.batch
            return np.vstack([stream(o.seed, (*o.spawn_prefix, KEY, 0, i)).standard_normal(
                o.dim) for i in range(i0, i0 + o.round_size(r))])
        if self._aug is not None:  # the correction's candidates, in their order
            i0 = self.evaluations - self._c0
            return self._aug.z[i0:i0 + o.batch].copy()
        pop, s = self._population, self._surrogate
        assert pop is not None and s is not None
        score = pop.w * pop.pi
        picks: list[int] = []
        for _ in range(min(o.batch, score.size)):
            j = int(np.argmax(score))
            if score[j] <= 0 and picks:
                break
            picks.append(j)
            score = score * (1.0 - s.correlation(pop.z, pop.z[j]) ** 2)
            score[j] = -1.0
        z = pop.z[np.array(picks, dtype=np.int64)]
        if z.shape[0] < o.batch:  # a degenerate pool: fill with prior samples
            extra = [stream(o.seed, (*o.spawn_prefix, KEY, 3, r, i)).standard_normal(o.dim)
                     for i in range(o.batch - z.shape[0])]
            z = np.vstack([z, *extra])
        return z

    def _after_round(self) -> None:
        o = self.options
        r = len(self.rounds)
        nan = math.nan
        if r < o.initial_rounds - 1:
            self.rounds.append(RoundEstimate(nan, nan, nan, nan, nan,
                                             np.full(o.dim + 1, nan)))
            return
        calibration = nan
        old = self._surrogate
        if old is not None:  # how well the last surrogate predicted this round's points
            m = o.round_size(r)
            mu, sd = old.predict(self.z[-m:], std=True)
            assert sd is not None
            yc = np.minimum(self.y[-m:] - o.threshold, o.cap)
            e = (yc - mu) / np.maximum(sd, 1e-12)
            calibration = float(np.sqrt(np.mean(e * e)))
        if self._aug is not None:
            self._correction_round(calibration)
            return
        learning = r - (o.initial_rounds - 1)
        prev = old.theta if old is not None else None
        s = fit_surrogate(self.z, self.y - o.threshold, cap=o.cap, theta=prev,
                          optimize=prev is None or learning % o.refit_every == 0,
                          space=o.space)
        cal = [e.calibration for e in self.rounds] + [calibration]
        pop = population_estimate(s, o, (*o.spawn_prefix, KEY, 1, 0), o.samples_per_level,
                                  inflation(cal))
        mp, _, mm, _ = pop.misclassified()
        est = RoundEstimate(pop.probability, pop.subset.cov_interval, pop.delta_c, mp, mm,
                            s.theta, calibration, stage=2 if self._released else 0)
        self._count(est)
        self.rounds.append(est)
        self._surrogate, self._population = s, pop
        self._after_learning_round()

    def _after_learning_round(self) -> None:
        """Stop, start the correction stage, or go on learning (also when the correction
        would be futile: then its reserve is learned with, the rounds after marked stage 2)."""
        o = self.options
        reserve = 0 if self._released else o.correction
        if not (self.learning_converged
                or self.evaluations + o.batch > o.max_evaluations - reserve):
            return
        if reserve and self.evaluations + o.batch <= o.max_evaluations:
            self._start_correction()
            if not self._futile():
                return
            self._aug, self._released = None, True
            self._done = (self.learning_converged
                          or self.evaluations + o.batch > o.max_evaluations)
        else:
            self._done = True

    def _futile(self) -> bool:
        """The correction would see fewer than :data:`FUTILE_FAILING` failing samples in its
        budget: P_s / P_eps (the expected failing share of its samples) x the searches left;
        the surrogate's failure density is then far broader than the event (a 1e-6 event
        that the learning has not resolved)."""
        o, aug = self.options, self._aug
        assert aug is not None
        if self._done or aug.probability <= 0:
            return True
        share = self.rounds[-1].probability / aug.probability
        return bool(share * (o.max_evaluations - self.evaluations) < FUTILE_FAILING)

    def _start_correction(self) -> None:
        """The augmented population of the last surrogate (its candidates, P_eps)."""
        o, s = self.options, self._surrogate
        assert s is not None
        n = int(round(math.ceil(AUGMENTED_GROWTH * o.samples_per_level * o.p0) / o.p0))
        self._aug = augmented_population(
            s, dim=o.dim, samples_per_level=n, p0=o.p0, max_levels=o.max_levels, seed=o.seed,
            key=(*o.spawn_prefix, KEY, 4), confidence=o.confidence,
            inflate=inflation([e.calibration for e in self.rounds]))
        self._c0 = self.evaluations
        if self._aug.z.shape[0] < o.batch:
            self._done = True  # the surrogate finds no failure density to sample

    def _correction_round(self, calibration: float) -> None:
        o, s, aug = self.options, self._surrogate, self._aug
        assert s is not None and aug is not None
        c = correction_estimate(aug, self.y[self._c0:] < o.threshold, o.confidence)
        self._corr = c
        self.rounds.append(RoundEstimate(c.probability, c.cov_eps, c.cov_alpha,
                                         c.misclassified[0], c.misclassified[1], s.theta,
                                         calibration, stage=1))
        self._done = self._correction_over()

    def _correction_over(self) -> bool:
        o, c, aug = self.options, self._corr, self._aug
        assert c is not None and aug is not None
        enough = c.samples >= max(MIN_SAMPLES, 2 * o.batch) and c.cov <= o.target_cov
        return (enough or self.evaluations + o.batch > o.max_evaluations
                or c.samples + o.batch > aug.z.shape[0])

    def _count(self, est: RoundEstimate) -> None:
        """The stopping rule's count of consecutive rounds that met it: delta_c <= target / 2
        and P_s within target / 2 of the last round's (the same streams: only the surrogate
        differs)."""
        o = self.options
        last = self.rounds[-1].probability if self.rounds else math.nan
        p = est.probability
        stable = p > 0 and last > 0 and abs(p - last) <= o.target_cov / 2 * p
        ok = est.cov_classification <= o.target_cov / 2 and stable
        self._met = self._met + 1 if ok else 0

    # -- checkpoints ---------------------------------------------------------------------
    def round_arrays(self, r: int) -> dict[str, np.ndarray]:
        """Round r's points, responses and aux values, and its estimate."""
        o = self.options
        start = sum(o.round_size(k) for k in range(r))
        sl = slice(start, start + o.round_size(r))
        e = self.rounds[r]
        return {"z": self.z[sl].copy(), "y": self.y[sl].copy(), "aux": self.aux[sl].copy(),
                "probability": np.asarray(e.probability), "cov_sampling":
                np.asarray(e.cov_sampling), "cov_classification":
                np.asarray(e.cov_classification), "misclassified_safe":
                np.asarray(e.misclassified_safe), "misclassified_failing":
                np.asarray(e.misclassified_failing), "theta": e.theta.copy(),
                "calibration": np.asarray(e.calibration), "stage": np.asarray(e.stage)}

    @classmethod
    def from_arrays(cls, options: ActiveOptions, rounds: list[dict[str, np.ndarray]]
                    ) -> ActiveLearner:
        """Resume from stored rounds (:meth:`round_arrays` of each, in order).

        The points of each round are asked again and compared with the stored ones (they
        depend on the earlier rounds only); the surrogate of the last stored round is refitted
        with its stored hyperparameters. A mismatch raises :class:`ActiveError`.

        Parameters
        ----------
        options : ActiveOptions
        rounds : list of dict

        Returns
        -------
        ActiveLearner
            Where the uninterrupted run was after the last stored round.
        """
        a = cls(options)
        o = options
        for r, arr in enumerate(rounds):
            z = np.asarray(arr["z"], dtype=float)
            stage = int(arr.get("stage", 0))
            if stage == 1 and a._aug is None:  # the learning ended with round r - 1
                a._restore(r - 1)
                a._after_learning_round()
                if a._aug is None:
                    raise ActiveError(f"round {r}: stored as a correction round, but the "
                                      "learning does not end before it (other options?)")
            if r < o.initial_rounds or stage == 1:
                want = a._next_points()
                if not np.array_equal(want, z):
                    raise ActiveError(f"round {r}: the stored points are not the ones the "
                                      "earlier rounds and the streams give (other seed or "
                                      "options?)")
            a.z = np.vstack([a.z, z])
            a.y = np.concatenate([a.y, np.asarray(arr["y"], dtype=float)])
            a.aux = np.vstack([a.aux, np.asarray(arr["aux"], dtype=float).reshape(
                z.shape[0], o.n_aux)])
            est = RoundEstimate(float(arr["probability"]), float(arr["cov_sampling"]),
                                float(arr["cov_classification"]),
                                float(arr["misclassified_safe"]),
                                float(arr["misclassified_failing"]),
                                np.asarray(arr["theta"], dtype=float),
                                float(arr["calibration"]), stage)
            if stage == 1:
                assert a._aug is not None
                a._corr = correction_estimate(a._aug, a.y[a._c0:] < o.threshold,
                                              o.confidence)
                if a._corr.probability != est.probability and not (
                        math.isnan(est.probability) and math.isnan(a._corr.probability)):
                    raise ActiveError(f"round {r}: the correction gives P = "
                                      f"{a._corr.probability!r}, the store "
                                      f"{est.probability!r}")
            elif r >= o.initial_rounds - 1:
                a._count(est)
            a._released = a._released or stage == 2
            a.rounds.append(est)
        r = len(rounds) - 1
        if a._aug is not None:
            a._done = a._correction_over()
        elif r >= o.initial_rounds - 1:
            a._restore(r)
            a._after_learning_round()
        return a

    def _restore(self, r: int) -> None:
        """Refit round r's surrogate (a learning round, all samples so far) with its stored
        hyperparameters and check its population against the stored delta_c."""
        o = self.options
        s = fit_surrogate(self.z, self.y - o.threshold, cap=o.cap, theta=self.rounds[r].theta,
                          optimize=False, space=o.space)
        self._surrogate = s
        self._population = population_estimate(
            s, o, (*o.spawn_prefix, KEY, 1, 0), o.samples_per_level,
            inflation([e.calibration for e in self.rounds[:r + 1]]))
        dc, want = self._population.delta_c, self.rounds[r].cov_classification
        if dc != want and not (math.isnan(dc) and math.isnan(want)):
            raise ActiveError(f"round {r}: the refitted surrogate gives delta_c = {dc!r}, the "
                              f"store {want!r}")

    # -- the estimate --------------------------------------------------------------------
    def result(self) -> ActiveResult:
        """The final estimate: the correction stage's when there is one, else the final
        population's (module docstring step 6)."""
        o = self.options
        s, pop = self._surrogate, self._population
        if s is None or pop is None:
            raise ActiveError("result: no surrogate yet (the initial design is not complete)")
        best_z, best_y = self._best()
        infl = inflation([e.calibration for e in self.rounds])
        if self._aug is not None and self._corr is not None:
            c, aug = self._corr, self._aug
            return ActiveResult(c.probability, c.ci, c.cov, c.cov_eps, c.cov_alpha,
                                c.misclassified, self.converged, self.evaluations,
                                aug.subset.final_z.shape[0], list(self.rounds),
                                aug.subset.final_z[:, :o.dim], aug.subset.failing, best_z,
                                best_y, infl, pop, aug.subset, c)
        dc = pop.delta_c
        n = o.samples_per_level
        ds = pop.subset.cov_interval
        room = o.target_cov ** 2 - dc ** 2 if math.isfinite(dc) else 0.0
        if pop.subset.converged and math.isfinite(ds) and ds > 0:
            want = n * (ds * ds / room) if room > 0 else FINAL_GROWTH * n
            n = int(min(FINAL_GROWTH * o.samples_per_level, max(n, math.ceil(want))))
        n = max(o.samples_per_level, int(round(math.ceil(n * o.p0) / o.p0)))
        fin = population_estimate(s, o, (*o.spawn_prefix, KEY, 2, 0), n, infl)
        p = fin.probability
        mp, vp, mm, vm = fin.misclassified()
        dc = fin.delta_c
        ds = fin.subset.cov_interval if fin.subset.converged else math.inf
        zc = float(ndtri(0.5 + o.confidence / 2))
        if p > 0:
            lo, hi = lognormal_interval(p, ds, o.confidence)
            ep = (mp + zc * math.sqrt(vp)) / p
            em = (mm + zc * math.sqrt(vm)) / p
            ci = (lo * max(0.0, 1.0 - em), min(1.0, hi * (1.0 + ep)))
            cov = math.sqrt(ds * ds + dc * dc)
        else:
            ci, cov = (0.0, min(1.0, fin.subset.bound + mp + zc * math.sqrt(vp))), math.inf
        return ActiveResult(p, (float(ci[0]), float(ci[1])), cov, ds, dc, (mp, mm),
                            self.converged, self.evaluations, n, list(self.rounds),
                            fin.subset.final_z, fin.subset.failing, best_z, best_y, infl, fin,
                            fin.subset)

    def _best(self) -> tuple[FloatArray, float]:
        """The evaluated failing sample of smallest |z| and its response (NaN: none)."""
        fail = self.y < self.options.threshold
        if not fail.any():
            return np.full(self.options.dim, math.nan), math.nan
        zf = self.z[fail]
        i = int(np.argmin(np.einsum("ij,ij->i", zf, zf)))
        return zf[i].copy(), float(self.y[fail][i])


def active_learning(fn: Callable[[FloatArray], FloatArray], dim: int, threshold: float,
                    **options: object) -> ActiveResult:
    """Run the learner on a vectorised function ``fn(z) -> y`` (event y < threshold).

    Parameters
    ----------
    fn : callable
        ``fn(z)`` with z of shape (m, dim) returns y of shape (m,).
    dim, threshold : int, float
        d and b*.
    **options
        The other fields of :class:`ActiveOptions`.

    Returns
    -------
    ActiveResult
    """
    o = ActiveOptions(dim=dim, threshold=threshold, **options)  # type: ignore[arg-type]
    a = ActiveLearner(o)
    while (z := a.ask()) is not None:
        a.tell(np.asarray(fn(z), dtype=np.float64).reshape(-1))
    return a.result()
