"""Confidence intervals on plain arrays: Wilson score (proportions), Student t and BCa
bootstrap (means). No store or xarray knowledge: :mod:`pipeline.results` applies these to a
store's Dataset."""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats as _st

from pipeline.codes import FloatArray
from pipeline.streams import fixed

CONFIDENCE = 0.95


def wilson_interval(k: ArrayLike, n: ArrayLike, confidence: float = CONFIDENCE
                    ) -> tuple[FloatArray, FloatArray]:
    """Vectorised Wilson score interval for k successes in n trials (NaN where n = 0); equal
    to ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="wilson")``.

    Parameters
    ----------
    k : ArrayLike
        Successes.
    n : ArrayLike
        Trials; broadcasts with ``k``.
    confidence : float, default CONFIDENCE (0.95)
        Two-sided confidence level.

    Returns
    -------
    lower, upper : FloatArray
        The bounds in [0, 1], of the broadcast shape; NaN where n = 0.
    """
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    z = float(_st.norm.ppf(0.5 + confidence / 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k / n
        den = 1 + z * z / n
        centre = (p + z * z / (2 * n)) / den
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
        lo = np.where(n > 0, np.clip(centre - half, 0, 1), np.nan)
        hi = np.where(n > 0, np.clip(centre + half, 0, 1), np.nan)
    return np.asarray(lo), np.asarray(hi)


def binom_ci(k: ArrayLike, n: ArrayLike, confidence: float) -> tuple[float, float]:
    """Wilson interval of one proportion k / n from ``scipy.stats.binomtest`` (scalars).

    Parameters
    ----------
    k : ArrayLike
        Successes (a scalar, converted with ``int``).
    n : ArrayLike
        Trials (a scalar, converted with ``int``).
    confidence : float
        Two-sided confidence level.

    Returns
    -------
    tuple[float, float]
        (lower, upper); (NaN, NaN) for n <= 0.
    """
    kk, nn = int(np.asarray(k)), int(np.asarray(n))
    if nn <= 0:
        return np.nan, np.nan
    ci = _st.binomtest(kk, nn).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def bootstrap_ci(x: FloatArray, confidence: float, rng: np.random.Generator | None = None
                 ) -> FloatArray:
    """BCa bootstrap interval of the mean of ``x``, NaN ignored (2000 resamples).

    Parameters
    ----------
    x : FloatArray
        Values, 1-D; NaN values are dropped.
    confidence : float
        Two-sided confidence level.
    rng : numpy.random.Generator, optional
        The resampling generator (default: the fixed stream ``"bootstrap"`` of
        :mod:`pipeline.streams`, so that the interval is reproducible).

    Returns
    -------
    FloatArray
        [lower, upper]; [NaN, NaN] for fewer than two values, [v, v] when all values equal v.
    """
    v = x[~np.isnan(x)]
    if v.size < 2 or np.all(v == v[0]):
        return np.array([np.nan, np.nan]) if v.size < 2 else np.array([v[0], v[0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = _st.bootstrap((v,), np.mean, confidence_level=confidence, n_resamples=2000,
                            method="BCa", rng=fixed("bootstrap") if rng is None else rng)
    return np.array([res.confidence_interval.low, res.confidence_interval.high])


def t_halfwidth(std: ArrayLike, n: ArrayLike, confidence: float = CONFIDENCE) -> FloatArray:
    """Student-t half-width t_{(1+c)/2, n-1} s / sqrt(n) (NaN where n < 2).

    Parameters
    ----------
    std : ArrayLike
        Sample standard deviations s.
    n : ArrayLike
        Sample sizes; broadcasts with ``std``.
    confidence : float, default CONFIDENCE (0.95)
        Two-sided confidence level.

    Returns
    -------
    FloatArray
        The half-widths, of the broadcast shape; NaN where n < 2.
    """
    s = np.asarray(std, dtype=float)
    nn = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(nn >= 2, _st.t.ppf(0.5 + confidence / 2, np.maximum(nn - 1, 1)), np.nan)
        return np.asarray(t * s / np.sqrt(nn))


__all__ = ["CONFIDENCE", "binom_ci", "bootstrap_ci", "t_halfwidth", "wilson_interval"]
