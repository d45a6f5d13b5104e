"""Importance sampling after subset simulation, guided by a surrogate of the response.

Why. Subset simulation (:mod:`pipeline.stats.subset`) at P ~ 1e-3 saves plain Monte Carlo's
evaluations by 3-5 times only: three levels of correlated chains (13 times at most even with
uncorrelated chains, p0 = 0.1). Its samples, though, trace the response from the bulk down to
the event. This stage fits a cheap surrogate to them and spends its evaluations where the
surrogate says the event is (multifidelity importance sampling: Peherstorfer, Cui, Marzouk &
Willcox 2016, Comput. Methods Appl. Mech. Engrg. 300, 490-509), with a defensive share from
the prior, so that the estimate is unbiased whatever the surrogate: a poor one only raises the
variance, and every weight is at most 1 / ALPHA.

Method, with u = Phi(z) (uniform on [0, 1]^d, the disorder's own probability scale):

1. Surrogate: a quadratic polynomial s(u) = c + b.u + u.A.u (full with at least PER_TERM
   samples per term, else with the squares only: 1 + 2d terms), fitted by weighted least
   squares to every distinct subset sample (responses y - b*, capped at ``cap``; weight
   1 / (1 + max(y - b*, 0) / sd(y)), so that the samples near the event count most).
2. Surrogate event F~ = {s(u) < m}: m is the largest leave-one-out prediction over the subset
   samples in the event (at least 0) plus the spread of the leave-one-out residuals over the
   lowest fifth of the responses. Leave-one-out, because in-sample residuals of a flexible
   fit are too small: with them the margin missed part of a linear event in d = 32 and the
   estimate came out at 0.78 of the truth.
3. Proposal: q = ALPHA phi + (1 - ALPHA) phi 1[F~] / P~ with fixed counts: the first
   n_prior = round(ALPHA n) samples from the prior, the other n - n_prior from the prior
   restricted to F~ (by rejection on s, no model evaluation). P~ is the fraction of the
   rejection draws inside F~ (at least SURROGATE_DRAWS of them).
4. Estimate: P = mean(w 1[y < b*]) with w = 1 / (ALPHA + (1 - ALPHA) 1[F~] / P~), the
   balance-heuristic weights of the two-component mixture (unbiased for any F~);
   CoV^2 = var(w 1[y < b*]) / (n P^2) + (1 - P~) / (draws P~); lognormal interval.

Diagnostics (:class:`ImportanceResult`): ``hits`` (samples in the event; below MIN_HITS the
result is not ``usable`` and the subset estimate stands: where a quadratic cannot follow the
event, e.g. outside a sphere, the restricted samples find nothing), ``outside`` (failing
samples outside F~: the surrogate missed part of the event there; they carry weight
1 / ALPHA) and ``surrogate_probability`` / P (the share of restricted samples that fail is
about P / P~).

Random numbers: the prior samples draw ``standard_normal((n_prior, d))`` from
``SeedSequence(seed, spawn_key=(*prefix, KEY, 0, 0))``; rejection batch b draws
``random((BATCH, d))`` from ``(*prefix, KEY, 1, b)``. Nothing depends on the workers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import special

from pipeline.codes import FloatArray
from pipeline.streams import stream

__all__ = ["ALPHA", "ImportanceError", "ImportancePlan", "ImportanceResult",
           "QuadraticSurrogate", "fit_surrogate", "importance_estimate", "importance_plan"]

ALPHA = 0.1  #: the prior's share of the samples (defensive mixture)
KEY = 1_000_000  #: spawn-key element of this stage's streams (levels use 0 .. max_levels - 1)
BATCH = 200_000  #: rejection draws per batch
SURROGATE_DRAWS = 1_000_000  #: at least this many draws estimate P~
MAX_DRAWS = 200_000_000  #: give up beyond this (F~ too small for its samples)
MIN_HITS = 10  #: fewer samples in the event: the estimate is not used
PER_TERM = 5.0  #: subset samples per term needed for the full quadratic surrogate


class ImportanceError(ValueError):
    """The stage cannot run (no failing subset sample, or F~ too small to sample)."""


@dataclass(frozen=True)
class QuadraticSurrogate:
    """s(u) = constant + linear.u + u.quadratic.u, and the surrogate event s(u) < margin."""

    constant: float
    linear: FloatArray
    quadratic: FloatArray
    margin: float
    residual_std: float

    def __call__(self, u: FloatArray) -> FloatArray:
        """s(u) of the rows of ``u`` (shape (m, d))."""
        u = np.asarray(u, dtype=float)
        return self.constant + u @ self.linear + np.einsum("ij,ij->i", u @ self.quadratic, u)


def _features(u: FloatArray) -> FloatArray:
    iu = np.triu_indices(u.shape[1])
    return np.hstack([np.ones((u.shape[0], 1)), u, u[:, iu[0]] * u[:, iu[1]]])


def fit_surrogate(z: FloatArray, y: FloatArray, *, cap: float, margin: str = "loo",
                  per_term: float = PER_TERM) -> QuadraticSurrogate:
    """Fit the quadratic surrogate of y (the response minus b*; y < 0 is the event).

    Parameters
    ----------
    z : ndarray, shape (n, d)
        The subset samples (standard-normal coordinates); repeated rows (chain states kept by
        a rejected move) count once.
    y : ndarray, shape (n,)
        Their responses minus the event's threshold; +inf (e.g. stable up to u_max) allowed.
    cap : float
        Responses above it (and +inf) count as ``cap``.
    margin : {"loo", "fit"}, default "loo"
        Leave-one-out or in-sample predictions and residuals set the margin ("fit" is
        unsafe: it let the surrogate miss part of a linear event in d = 32).
    per_term : float, default PER_TERM
        The full quadratic needs this many samples per term; else only the squares.

    Returns
    -------
    QuadraticSurrogate

    Raises
    ------
    ImportanceError
        Without failing samples, or with fewer samples than the surrogate's terms.
    """
    z, y = np.asarray(z, dtype=float), np.asarray(y, dtype=float)
    # a chain that rejects a move repeats its state: a repeated sample would make its own
    # leave-one-out prediction exact and the margin too small
    z, first = np.unique(z, axis=0, return_index=True)
    y = y[first]
    n, d = z.shape
    n_terms = 1 + d + d * (d + 1) // 2
    fail = y < 0
    if not fail.any():
        raise ImportanceError("no subset sample lies in the event")
    if n < 2 * (1 + 2 * d):
        raise ImportanceError(f"{n} subset samples fit no surrogate of {1 + 2 * d} "
                              f"terms (need >= {2 * (1 + 2 * d)})")
    u = special.ndtr(z)
    yc = np.minimum(y, cap)
    full = n >= per_term * n_terms
    x = _features(u) if full else np.hstack([np.ones((n, 1)), u, u * u])
    wt = 1.0 / (1.0 + np.maximum(yc, 0.0) / (float(np.std(yc)) + 1e-300))
    a = x * wt[:, None]
    q, r = np.linalg.qr(a)
    coef = np.linalg.solve(r, q.T @ (yc * wt))
    lev = np.minimum(np.einsum("ij,ij->i", q, q), 1.0 - 1e-12)
    s = x @ coef
    loo = yc - (yc - s) / (1.0 - lev) if margin == "loo" else s  # leave-one-out predictions
    near = yc <= np.quantile(yc, 0.2)
    res = float(np.std((loo - yc)[near]))
    quad = np.zeros((d, d))
    if full:
        iu = np.triu_indices(d)
        quad[iu] = coef[1 + d:]
        quad = (quad + quad.T) / 2
    else:
        quad[np.diag_indices(d)] = coef[1 + d:]
    return QuadraticSurrogate(float(coef[0]), coef[1:1 + d].copy(), quad,
                              max(float(loo[fail].max()), 0.0) + res, res)


@dataclass(frozen=True)
class ImportancePlan:
    """The importance samples: ``z`` (n, d), the first ``n_prior`` from the prior; ``inside``
    (n,) whether each lies in F~; ``surrogate_probability`` P~ from ``draws`` draws."""

    z: FloatArray
    n_prior: int
    inside: np.ndarray
    surrogate_probability: float
    draws: int


def importance_plan(surrogate: QuadraticSurrogate, n: int, dim: int, seed: int,
                    prefix: tuple[int, ...] = ()) -> ImportancePlan:
    """Draw the ``n`` importance samples (no model evaluation).

    Parameters
    ----------
    surrogate : QuadraticSurrogate
        From :func:`fit_surrogate`.
    n : int
        Samples; round(ALPHA n) of them from the prior.
    dim : int
        The dimension d.
    seed : int
        The study seed.
    prefix : tuple of int
        The spawn-key prefix (as the subset sampler's).

    Returns
    -------
    ImportancePlan

    Raises
    ------
    ImportanceError
        If F~ holds fewer than n - n_prior of ``MAX_DRAWS`` prior draws.
    """
    n_prior = round(ALPHA * n)
    prior = stream(seed, (*prefix, KEY, 0, 0)).standard_normal((n_prior, dim))
    need, kept, inside, draws, b = n - n_prior, [], 0, 0, 0
    while draws < SURROGATE_DRAWS or inside < need:
        if draws >= MAX_DRAWS:
            raise ImportanceError(f"the surrogate event holds {inside} of {draws} prior draws; "
                                  f"{need} are needed")
        u = stream(seed, (*prefix, KEY, 1, b)).random((BATCH, dim))
        hit = surrogate(u) < surrogate.margin
        if inside < need:
            kept.append(u[hit][:need - inside])
        inside += int(np.count_nonzero(hit))
        draws += BATCH
        b += 1
    restricted = special.ndtri(np.clip(np.vstack(kept), 1e-300, 1.0 - 2**-53))
    z = np.vstack([prior, restricted])
    ins = surrogate(special.ndtr(z)) < surrogate.margin
    ins[n_prior:] = True
    return ImportancePlan(z, n_prior, ins, inside / draws, draws)


@dataclass(frozen=True)
class ImportanceResult:
    """The estimate of the stage (see the module docstring); ``weights`` per sample."""

    probability: float
    cov: float
    ci: tuple[float, float]
    weights: FloatArray
    hits: int
    outside: int
    surrogate_probability: float

    @property
    def usable(self) -> bool:
        """At least ``MIN_HITS`` samples in the event (else the subset estimate stands)."""
        return self.hits >= MIN_HITS and self.probability > 0


def importance_estimate(plan: ImportancePlan, y: FloatArray, confidence: float,
                        interval: Callable[[float, float, float], tuple[float, float]]
                        ) -> ImportanceResult:
    """The estimate from the plan's responses.

    Parameters
    ----------
    plan : ImportancePlan
        The samples.
    y : ndarray, shape (n,)
        Their responses minus b* (event: y < 0).
    confidence : float
        Level of the interval.
    interval : callable
        ``interval(p, cov, confidence)`` -> (lower, upper), e.g. the lognormal one.

    Returns
    -------
    ImportanceResult
    """
    y = np.asarray(y, dtype=float)
    n, pt = y.size, plan.surrogate_probability
    w = 1.0 / (ALPHA + (1.0 - ALPHA) * plan.inside / pt)
    fail = y < 0
    f = np.where(fail, w, 0.0)
    p = float(f.mean())
    if p > 0:
        rel = float(np.var(f, ddof=1)) / (n * p * p) + (1.0 - pt) / (plan.draws * pt)
        cov = math.sqrt(rel)
        ci = interval(p, cov, confidence)
    else:
        cov, ci = math.inf, (0.0, math.nan)
    return ImportanceResult(p, cov, (float(ci[0]), float(ci[1])), w,
                            int(np.count_nonzero(fail)),
                            int(np.count_nonzero(fail & ~plan.inside)), pt)
