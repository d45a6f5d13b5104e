"""Running Monte Carlo estimates with confidence intervals, in realization order.

:func:`running` gives the estimate and interval after every completed realization;
:class:`RunningEstimate` makes the same sums in the same order one segment at a time (the
stopping rule of a study uses it), so both give the same bits at the same n.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats as _st

from pipeline.codes import FloatArray
from pipeline.stats.intervals import CONFIDENCE, wilson_interval
from pipeline.stats.statistics import statistic_kind


def estimate(kind: str, n_done: FloatArray, m: FloatArray, s1: FloatArray, s2: FloatArray,
              confidence: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Estimate and CI from the counts and sums: n_done completed realizations, m of them with
    a value, s1 / s2 the sum of the values / of their squares (proportions: s1 = successes).

    Parameters
    ----------
    kind : str
        ``"proportion"`` (estimate s1 / n_done, Wilson interval) or anything else for a mean
        (estimate s1 / m, Student-t interval from s2).
    n_done, m, s1, s2 : FloatArray
        The counts and sums, broadcasting arrays.
    confidence : float
        Two-sided confidence level.

    Returns
    -------
    estimate, lower, upper : FloatArray
        Of the broadcast shape; NaN where there is no value (and the interval NaN for a mean
        with m < 2).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "proportion":
            est = s1 / n_done
            lo, hi = wilson_interval(s1, n_done, confidence)
        else:
            est = np.where(m > 0, s1 / m, np.nan)
            var = np.where(m > 1, (s2 - m * est * est) / (m - 1), np.nan)
            t = _st.t.ppf(0.5 + confidence / 2, np.maximum(m - 1, 1))
            hw = t * np.sqrt(np.clip(var, 0, None) / m)
            lo, hi = est - hw, est + hw
    return np.asarray(est), np.asarray(lo), np.asarray(hi)


def running(x: FloatArray, done: FloatArray, kind: str, confidence: float) -> FloatArray:
    """Running estimate and CI over completed realizations in realization order.

    x (..., R): value per realization (NaN: excluded from the mean); done (..., R) bool.
    Returns (..., R, 3): estimate, lower, upper at n = 1..R completed realizations.

    Parameters
    ----------
    x : FloatArray
        Value per realization, shape (..., R); NaN is excluded from a mean (a proportion counts
        it in n_done but not as a success).
    done : FloatArray
        Completed flags, shape (..., R), read as bool.
    kind : str
        ``"proportion"`` or ``"mean"``, as in `estimate`.
    confidence : float
        Two-sided confidence level.

    Returns
    -------
    FloatArray
        Shape (..., R, 3); entry n - 1 holds the estimate after n completed realizations (taken
        in realization order, incomplete ones skipped), NaN past the number completed.
    """
    order = np.argsort(~done.astype(bool), axis=-1, kind="stable")
    xs = np.take_along_axis(x, order, axis=-1)
    ds_ = np.take_along_axis(done.astype(bool), order, axis=-1)
    n_done = np.cumsum(ds_, axis=-1).astype(float)
    valid = ~np.isnan(xs) & ds_
    xv = np.where(valid, xs, 0.0)
    m = np.cumsum(valid, axis=-1).astype(float)
    est, lo, hi = estimate(kind, n_done, m, np.cumsum(xv, axis=-1),
                            np.cumsum(xv * xv, axis=-1), confidence)
    res = np.stack([est, lo, hi], axis=-1)
    return np.where(ds_[..., None], res, np.nan)


class RunningEstimate:
    """:func:`convergence` for one sample, fed in realization order, one segment at a time.

    ``extend(x, done)`` appends realizations (``x``: per-realization value, an indicator 0/1
    for probabilities, NaN for no value such as a stable train's u_cr; ``done``: completed);
    ``value()`` gives (estimate, lower, upper, n completed) over everything appended so far:
    the same sums in the same order as :func:`convergence`, so the same bits as its value at
    that ``n``. The stopping rule of a study (:mod:`pipeline.study.sampling.stopping`) uses it.
    """

    def __init__(self, statistic: str, confidence: float = CONFIDENCE):
        self.kind = statistic_kind(statistic)
        self.confidence = confidence
        self.n_done = 0
        self.m = 0
        self.s1 = 0.0
        self.s2 = 0.0

    def extend(self, x: ArrayLike, done: ArrayLike) -> None:
        """Append the next realizations, in realization order.

        Parameters
        ----------
        x : ArrayLike
            Value per realization (flattened); NaN: no value.
        done : ArrayLike
            Completed flags, the shape of ``x``; realizations not done are ignored.
        """
        xa = np.asarray(x, dtype=float).ravel()
        da = np.asarray(done, dtype=bool).ravel()
        valid = da & ~np.isnan(xa)
        xv = np.where(valid, xa, 0.0)
        self.n_done += int(np.count_nonzero(da))
        self.m += int(np.count_nonzero(valid))
        # np.cumsum adds left to right, as convergence's cumulative sums do
        self.s1 = float(np.cumsum(np.concatenate([[self.s1], xv]))[-1])
        self.s2 = float(np.cumsum(np.concatenate([[self.s2], xv * xv]))[-1])

    def value(self) -> tuple[float, float, float, int]:
        """The estimate over everything appended so far.

        Returns
        -------
        tuple[float, float, float, int]
            (estimate, lower, upper, n completed); (NaN, NaN, NaN, 0) before any completed
            realization, NaN bounds for a mean with fewer than two values.
        """
        if self.n_done == 0:
            return math.nan, math.nan, math.nan, 0
        n, m, s1, s2 = (np.asarray(v, dtype=float) for v in
                        (self.n_done, self.m, self.s1, self.s2))
        est, lo, hi = estimate(self.kind, n, m, s1, s2, self.confidence)
        return float(est), float(lo), float(hi), self.n_done


__all__ = ["RunningEstimate", "estimate", "running"]
