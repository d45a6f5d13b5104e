"""Subset simulation of a plain Python function: the ask/tell sampler driven to the end in
one call (the study engine drives :class:`~pipeline.stats.subset.SubsetSampler` itself), and
the same followed by surrogate-guided importance sampling (:func:`subset_importance`)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from pipeline.codes import FloatArray
from pipeline.stats.importance import (
    PER_TERM,
    ImportanceError,
    ImportanceResult,
    fit_surrogate,
    importance_estimate,
    importance_plan,
)
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import (
    SubsetOptions,
    SubsetResult,
    check_int,
    lognormal_interval,
)

__all__ = ["subset_importance", "subset_simulation"]


def subset_simulation(fn: Callable[[FloatArray], FloatArray | tuple[FloatArray, FloatArray]],
                      dim: int, threshold: float, *, samples_per_level: int = 2000,
                      p0: float = 0.1, max_levels: int = 8, seed: int = 0,
                      proposal: str = "adaptive", confidence: float = 0.95, n_aux: int = 0,
                      batch_size: int | None = None) -> SubsetResult:
    """Subset simulation of P[fn(z) < threshold] with a vectorised response function.

    Parameters
    ----------
    fn : callable
        ``fn(z)`` with z of shape (m, dim) returns y of shape (m,), or ``(y, aux)`` with aux
        of shape (m, n_aux) when ``n_aux`` > 0.
    dim, threshold, samples_per_level, p0, max_levels, seed, proposal, confidence, n_aux
        As in :class:`SubsetOptions`.
    batch_size : int, optional
        Evaluate each round in blocks of at most this many rows (the result does not depend
        on it).

    Returns
    -------
    SubsetResult
    """
    o = SubsetOptions(dim=dim, threshold=threshold, samples_per_level=samples_per_level, p0=p0,
                      max_levels=max_levels, seed=seed, proposal=proposal,
                      confidence=confidence, n_aux=n_aux)
    if batch_size is not None:
        check_int("batch_size", batch_size, 1)
    s = SubsetSampler(o)
    while (z := s.ask()) is not None:
        step = batch_size or max(z.shape[0], 1)
        ys, auxs = [], []
        for i in range(0, z.shape[0], step):
            out = fn(z[i:i + step])
            yb, ab = out if n_aux else (out, None)
            ys.append(np.asarray(yb, dtype=float).reshape(-1))
            auxs.append(np.asarray(ab, dtype=float).reshape(-1, n_aux) if n_aux else
                        np.empty((0, 0)))
        y = np.concatenate(ys) if ys else np.empty(0)
        s.tell(y, np.concatenate(auxs) if n_aux and auxs else None)
    return s.result()


def subset_importance(fn: Callable[[FloatArray], FloatArray], dim: int, threshold: float, *,
                      importance_samples: int = 1000, cap: float = math.inf,
                      samples_per_level: int = 500, p0: float = 0.1, max_levels: int = 8,
                      seed: int = 0, proposal: str = "acs", confidence: float = 0.95,
                      margin: str = "loo", per_term: float = PER_TERM
                      ) -> tuple[SubsetResult, ImportanceResult | None]:
    """Subset simulation, then importance sampling guided by a surrogate fitted to all its
    samples (:mod:`pipeline.stats.importance`).

    Parameters
    ----------
    fn : callable
        ``fn(z)`` with z of shape (m, dim) returns y of shape (m,); the event is y < threshold.
    dim, threshold, samples_per_level, p0, max_levels, seed, proposal, confidence
        As in :class:`SubsetOptions`.
    importance_samples : int, default 1000
        Model evaluations of the importance-sampling stage.
    cap : float, default inf
        Responses above threshold + cap count as threshold + cap in the surrogate's fit
        (e.g. u_max - below for critical speeds, whose +inf means stable up to u_max).
    margin, per_term
        As in :func:`~pipeline.stats.importance.fit_surrogate`.

    Returns
    -------
    subset : SubsetResult
        The subset simulation (its ``evaluations`` exclude the stage's).
    importance : ImportanceResult or None
        None when the subset simulation did not converge or the stage cannot run; read
        ``importance.usable`` before preferring it to the subset estimate.
    """
    check_int("importance_samples", importance_samples, 10)
    zs: list[FloatArray] = []
    ys: list[FloatArray] = []

    def recorded(z: FloatArray) -> FloatArray:
        y = np.asarray(fn(z), dtype=float).reshape(-1) - threshold
        zs.append(np.array(z, dtype=float))
        ys.append(y)
        return y

    r = subset_simulation(recorded, dim, 0.0, samples_per_level=samples_per_level, p0=p0,
                          max_levels=max_levels, seed=seed, proposal=proposal,
                          confidence=confidence)
    if not r.converged:
        return r, None
    try:
        plan = importance_plan(fit_surrogate(np.vstack(zs), np.concatenate(ys), cap=cap,
                                             margin=margin, per_term=per_term),
                               importance_samples, dim, seed)
    except ImportanceError:
        return r, None
    y = np.asarray(fn(plan.z), dtype=float).reshape(-1) - threshold
    return r, importance_estimate(plan, y, confidence, lognormal_interval)
