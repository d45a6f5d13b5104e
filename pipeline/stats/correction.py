"""The correction stage of active learning: meta-model importance sampling (Meta-IS, Dubourg,
Sudret & Deheeger 2013) on the learned surrogate.

A surrogate's own estimate P_s = P[mu(z) < 0] is only as good as its classification, and where
the response levels off near the threshold (the train's critical speed does) the Gaussian
process cannot say on which side a large probability mass lies: its classification error stays
large however many points it learns. The correction stage turns the surrogate into an
importance-sampling density instead and measures the error with the true model:

- pi(z) = Phi(-mu(z) / sigma(z)), the surrogate's probability that z fails (sigma read
  inflated as in the learning rounds);
- P_eps = E[pi(z)] under N(0, I), by subset simulation of the augmented event
  mu(z) + sigma(z) xi < 0 in d + 1 standard-normal variables (z, xi): P[mu + sigma xi < 0] =
  E[Phi(-mu / sigma)] exactly;
- the last level's failing samples (z, xi) are samples of that event, so their z are drawn
  from the density h(z) = pi(z) phi(z) / P_eps; one state per chain (the chain's last failing
  one, chains in the order of a fixed permutation) gives the candidates, nearly independent;
- the true model on n of them gives alpha = mean(1[y_i < b*] / pi(z_i)), an unbiased estimate
  of P / P_eps whatever the surrogate's error, with CoV delta_alpha = sd(w) / (sqrt(n) alpha);
- P = P_eps alpha, CoV sqrt(delta_eps^2 + delta_alpha^2), lognormal interval.

delta_alpha is the samples' own estimate. Failing z that the surrogate calls safe with
confidence (pi << 1) carry weights 1/pi and are seldom drawn, so a run that drew none of them
reports a CoV without them: on the 16-car train, against plain Monte Carlo, the CoV 800 samples
really have was about three times the reported one (docs/rare_events.md, "What δ_α does not
see").

The classification error is thus measured, not modelled: M+ = P_eps mean(1[fails, mu >= 0] /
pi) is the probability the surrogate calls safe that fails, M- = P_eps mean(1[safe, mu < 0] /
pi) the one it calls failing that is safe (both unbiased). alpha's interval not containing 1
means the surrogate alone was wrong beyond its sampling error (``disagrees``).

Random numbers: the augmented subset simulation uses the subset streams under
``(*prefix, 0, ...)`` of the key the learner gives, the chains' order
``(*prefix, 1)``. Everything is a function of the surrogate and the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import ndtr, ndtri

from pipeline.codes import FloatArray
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import (
    SubsetOptions,
    SubsetResult,
    lognormal_interval,
    subset_estimate,
)
from pipeline.streams import stream

if TYPE_CHECKING:
    from pipeline.stats.active import Surrogate

__all__ = ["FUTILE_FAILING", "MIN_SAMPLES", "Augmented", "CorrectionEstimate", "Pool",
           "augmented_population", "correction_estimate"]

FUTILE_FAILING = 10  #: fewer failing samples expected in the budget: no correction stage
MIN_SAMPLES = 40  #: true evaluations of the correction stage before its CoV may stop the run


@dataclass(frozen=True)
class Pool:
    """A subset simulation on a surrogate (``subset``) and samples ``z`` drawn from it with
    the surrogate's ``mu``, ``sigma`` and a probability ``pi`` per sample."""

    subset: SubsetResult
    z: FloatArray
    mu: FloatArray
    sigma: FloatArray
    pi: FloatArray

    @property
    def probability(self) -> float:
        """The simulation's estimate (0 if it did not reach the event)."""
        return self.subset.probability if self.subset.converged else 0.0


@dataclass(frozen=True)
class Augmented(Pool):
    """Subset simulation of mu + sigma xi < 0 (``subset``, in d + 1 variables; its
    ``probability`` is P_eps) and the correction's candidates: ``z`` (n, d) in the order they
    are evaluated, with pi = Phi(-mu / sigma) there."""

    @property
    def cov(self) -> float:
        """delta_eps: the interval CoV of the simulation (inf if it did not converge)."""
        return self.subset.cov_interval if self.subset.converged else math.inf


def augmented_population(s: Surrogate, *, dim: int, samples_per_level: int, p0: float,
                         max_levels: int, seed: int, key: tuple[int, ...], confidence: float,
                         inflate: float) -> Augmented:
    """P_eps and the correction's candidates on a fitted surrogate (module docstring).

    Parameters
    ----------
    s : Surrogate
        The learned surrogate (responses minus b*).
    dim : int
        d (the augmented simulation has d + 1 variables).
    samples_per_level, p0, max_levels : int, float, int
        Of the augmented subset simulation.
    seed : int
        The study's seed.
    key : tuple of int
        The streams' spawn prefix.
    confidence : float
        Of the simulation's interval.
    inflate : float
        Factor on the surrogate's sigma (>= 1).

    Returns
    -------
    Augmented
    """
    so = SubsetOptions(dim=dim + 1, threshold=0.0, samples_per_level=samples_per_level, p0=p0,
                       max_levels=max_levels, seed=seed, spawn_prefix=(*key, 0),
                       proposal="acs", confidence=confidence)
    ss = SubsetSampler(so)
    while (zq := ss.ask()) is not None:
        if zq.shape[0]:
            mu, sd = s.predict(zq[:, :dim], std=True)
            assert sd is not None
            ss.tell(mu + np.maximum(sd * inflate, 1e-12) * zq[:, dim])
        else:
            ss.tell(np.empty(0))
    arrays = ss.to_arrays()
    r = subset_estimate(arrays, 0.0, confidence=confidence, status=ss.status)
    y, z, chain = arrays["y"][-1], arrays["z"][-1], arrays["chain"][-1]
    rows = np.flatnonzero(y < 0.0)
    # each chain's last failing state (rows are grouped by chain, steps in order)
    rev = rows[::-1]
    chains, first = np.unique(chain[rev], return_index=True)
    last = rev[first]
    rank = np.empty(int(chain.max()) + 1 if chain.size else 0, dtype=np.int64)
    rank[stream(seed, (*key, 1)).permutation(rank.size)] = np.arange(rank.size)
    cand = z[last[np.argsort(rank[chains], kind="stable")], :dim]
    mu, sd = s.predict(cand, std=True) if cand.shape[0] else (np.empty(0), np.empty(0))
    assert sd is not None
    sd = np.maximum(sd * inflate, 1e-12)
    return Augmented(r, cand, mu, sd, ndtr(-mu / sd))


@dataclass(frozen=True)
class CorrectionEstimate:
    """The corrected estimate from the first n candidates' true responses: ``probability`` =
    P_eps alpha, ``augmented`` P_eps, ``alpha``, ``cov_eps`` (delta_eps), ``cov_alpha``
    (delta_alpha), ``cov``, ``ci``, ``misclassified`` (M+, M-), ``samples`` n, ``failing``
    of them, and ``disagrees``: alpha's interval excludes 1 (the surrogate alone is wrong)."""

    probability: float
    augmented: float
    alpha: float
    cov_eps: float
    cov_alpha: float
    cov: float
    ci: tuple[float, float]
    misclassified: tuple[float, float]
    samples: int
    failing: int
    disagrees: bool


def correction_estimate(aug: Augmented, fails: np.ndarray, confidence: float
                        ) -> CorrectionEstimate:
    """The corrected estimate from the true classification of the first candidates.

    Parameters
    ----------
    aug : Augmented
        The surrogate's augmented population and candidates.
    fails : ndarray of bool, shape (n,)
        y < b* for the first n candidates (true model).
    confidence : float
        Of the interval.

    Returns
    -------
    CorrectionEstimate
    """
    f = np.asarray(fails, dtype=bool)
    n = f.size
    pe, de = aug.probability, aug.cov
    pi = aug.pi[:n]
    w = f / pi
    alpha = float(w.mean()) if n else math.nan
    da = float(w.std(ddof=1) / (math.sqrt(n) * alpha)) if n > 1 and alpha > 0 else math.inf
    safe = aug.mu[:n] >= 0
    mp = pe * float(np.mean(np.where(f & safe, w, 0.0))) if n else math.nan
    mm = pe * float(np.mean(np.where(~f & ~safe, 1.0 / pi, 0.0))) if n else math.nan
    p = pe * alpha if n else math.nan
    cov = math.sqrt(de * de + da * da)
    if p > 0 and math.isfinite(cov):
        ci = lognormal_interval(p, cov, confidence)
        # alpha's own interval (not capped at 1: alpha > 1 when the surrogate under-calls)
        half = float(ndtri(0.5 + confidence / 2)) * math.sqrt(math.log1p(da * da))
        disagrees = abs(math.log(alpha)) > half
    else:  # no failing candidate yet: a bound from the largest weight (rule of three)
        hi = pe * 3.0 / max(n, 1) * float(np.max(1.0 / pi)) if n else 1.0
        ci, disagrees = (0.0, min(1.0, hi)), n >= MIN_SAMPLES
    return CorrectionEstimate(p, pe, alpha, de, da, cov, (float(ci[0]), float(ci[1])), (mp, mm),
                              n, int(f.sum()), bool(disagrees))
