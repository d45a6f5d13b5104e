"""Sobol indices of a response with respect to independent uniform inputs, by SALib.

A study's global sensitivity analysis (``[analyses.sensitivity]``) evaluates its response on
the rows of a Saltelli design: ``N`` base samples of two independent scrambled Sobol sequences
A and B in the unit cube [0, 1)^d, and for each base sample the d matrices AB^(i) (A with its
column i from B), row order (A_j, AB^(1)_j, ..., AB^(d)_j, B_j) for j = 1..N, N (d + 2) rows
in all (:func:`saltelli_uniforms`, ``SALib.sample.sobol.sample`` without second-order rows).
From the responses, :func:`sobol_indices` gives every input's first-order index S_i (the share
of the response's variance explained by input i alone, Saltelli et al. 2010) and total index
S_Ti (the share that involves input i, with all its interactions; Jansen's estimator), each
with a bootstrap interval: ``SALib.analyze.sobol.analyze`` resamples the N base samples
``resamples`` times and gives the half-width ``z_(1 - alpha/2)`` x the bootstrap standard
deviation at the confidence level ``1 - alpha``; the interval is the estimate +- it.

Both take a generator (:mod:`pipeline.streams`): the design's scramble and the bootstrap's
resampling are functions of the study's seed alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.codes import FloatArray

#: a uniform is kept inside [EDGE, 1 - EDGE] so that every inverse CDF stays finite (2^-54)
EDGE = 2.0 ** -54


def _problem(d: int) -> dict[str, object]:
    return {"num_vars": int(d), "names": [f"x{i + 1}" for i in range(d)],
            "bounds": [[0.0, 1.0]] * int(d)}


def saltelli_rows(d: int, n_base: int) -> int:
    """Rows of the design: ``n_base`` (d + 2).

    Parameters
    ----------
    d : int
        Inputs.
    n_base : int
        Base samples N.

    Returns
    -------
    int
    """
    return int(n_base) * (int(d) + 2)


def saltelli_uniforms(d: int, n_base: int, rng: np.random.Generator) -> FloatArray:
    """The Saltelli design of d uniform inputs on (0, 1): (N (d + 2), d), rows as in the
    module docstring.

    Parameters
    ----------
    d : int
        Inputs (>= 1).
    n_base : int
        Base samples N (a power of two keeps the Sobol sequence balanced).
    rng : numpy.random.Generator
        The scramble's generator (a study's: ``pipeline.streams.stream``).

    Returns
    -------
    ndarray, shape (N (d + 2), d)
        The rows, in [EDGE, 1 - EDGE].
    """
    if d < 1 or n_base < 2:
        raise ValueError(f"saltelli_uniforms: need d >= 1 and n_base >= 2, got {d}, {n_base}")
    # SALib (and pandas) imported here, not with the module: a CLI run needs neither
    from SALib.sample import sobol as salib_sample  # type: ignore[import-untyped]

    x = salib_sample.sample(_problem(d), int(n_base), calc_second_order=False, scramble=True,
                            seed=rng)
    return np.asarray(np.clip(x, EDGE, 1.0 - EDGE), dtype=float)


@dataclass(frozen=True)
class SobolResult:
    """First-order and total indices of one response, per input, with their intervals.

    ``first``, ``total``: (d,); ``first_ci``, ``total_ci``: (d, 2) lower and upper bounds;
    ``mean``, ``variance``: of the response over every row; ``nonfinite``: rows whose response
    was not finite (the indices are then NaN: the design needs every row).
    """

    first: FloatArray
    first_ci: FloatArray
    total: FloatArray
    total_ci: FloatArray
    mean: float
    variance: float
    nonfinite: int

    def ranking(self) -> list[int]:
        """Inputs (0-based) by decreasing total index (NaN last)."""
        t = np.where(np.isfinite(self.total), self.total, -np.inf)
        return [int(i) for i in np.argsort(-t, kind="stable")]


def sobol_indices(y: FloatArray, d: int, n_base: int, confidence: float, resamples: int,
                  rng: np.random.Generator) -> SobolResult:
    """The indices of the responses ``y`` of a Saltelli design (:func:`saltelli_uniforms`).

    Parameters
    ----------
    y : ndarray, shape (N (d + 2),)
        The response at each row, in the design's order.
    d, n_base : int
        Inputs and base samples of the design.
    confidence : float
        Level of the intervals, in (0, 1).
    resamples : int
        Bootstrap resamples of the base samples.
    rng : numpy.random.Generator
        The bootstrap's generator.

    Returns
    -------
    SobolResult
        NaN indices (and ``nonfinite`` > 0) when a response is not finite, or when the
        response does not vary (zero variance: no share to apportion).
    """
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.size != saltelli_rows(d, n_base):
        raise ValueError(f"sobol_indices: {y.size} responses for a design of "
                         f"{saltelli_rows(d, n_base)} rows")
    bad = int(np.count_nonzero(~np.isfinite(y)))
    nan_d, nan_ci = np.full(d, np.nan), np.full((d, 2), np.nan)
    if bad:
        return SobolResult(nan_d, nan_ci, nan_d, nan_ci, float("nan"), float("nan"), bad)
    mean, var = float(np.mean(y)), float(np.var(y))
    if not var > 0:
        return SobolResult(nan_d, nan_ci, nan_d, nan_ci, mean, var, 0)
    with np.errstate(all="ignore"):
        from SALib.analyze import sobol as salib_analyze  # type: ignore[import-untyped]

        s = salib_analyze.analyze(_problem(d), y, calc_second_order=False,
                                  num_resamples=int(resamples), conf_level=float(confidence),
                                  seed=rng)
    first, total = np.asarray(s["S1"], dtype=float), np.asarray(s["ST"], dtype=float)
    h1, ht = np.asarray(s["S1_conf"], dtype=float), np.asarray(s["ST_conf"], dtype=float)
    return SobolResult(first, np.stack([first - h1, first + h1], axis=-1), total,
                       np.stack([total - ht, total + ht], axis=-1), mean, var, 0)


__all__ = ["EDGE", "SobolResult", "saltelli_rows", "saltelli_uniforms", "sobol_indices"]
