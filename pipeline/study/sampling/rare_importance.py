"""The importance-sampling stage of a rare-event study (``rare_event.importance_samples``).

After the subset levels converge, a surrogate of u_cr is fitted to every level's samples and
``importance_samples`` samples are drawn and evaluated (:mod:`pipeline.stats.importance`);
their estimate replaces the subset one when usable (at least 10 samples in the event). The
stage is written with the final values, so a run killed during it redoes it whole on resume,
with the same samples (they depend only on the levels and the seed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.stats.importance import (
    ImportanceError,
    ImportancePlan,
    ImportanceResult,
    fit_surrogate,
    importance_estimate,
    importance_plan,
)
from pipeline.stats.subset_stats import (
    SubsetOptions,
    SubsetResult,
    lognormal_interval,
    plain_mc_evaluations,
)
from pipeline.study.definition.resolve import ResolvedStudy

__all__ = ["ImportanceStage", "importance_values", "run_importance"]


@dataclass(frozen=True)
class ImportanceStage:
    """The stage's samples, their responses and the estimate (None: F~ could not be
    sampled, the subset estimate stands)."""

    plan: ImportancePlan | None
    y: np.ndarray
    aux: np.ndarray
    result: ImportanceResult | None

    @property
    def used(self) -> bool:
        """The stage's estimate replaces the subset one."""
        return self.result is not None and self.result.usable


def run_importance(rs: ResolvedStudy, options: SubsetOptions, levels: dict[str, np.ndarray],
                   evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
                   ) -> ImportanceStage:
    """Fit the surrogate to the levels' samples, draw and evaluate the stage's samples.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]`` and ``importance_samples`` > 0.
    options : SubsetOptions
        The sampler's options (dimension, threshold, seed, spawn prefix, confidence).
    levels : dict of str to ndarray
        :func:`pipeline.study.store.rare_store.read_levels` of the completed levels.
    evaluate : callable
        Rows of z -> (u_cr with +inf for none, aux), as the levels' evaluator.

    Returns
    -------
    ImportanceStage
    """
    re, cs = rs.study.rare_event, rs.study.analyses.critical_speed
    assert re is not None and cs is not None
    b, d = options.threshold, options.dim
    z = np.asarray(levels["z"]).reshape(-1, d)
    y = np.asarray(levels["y"], dtype=float).reshape(-1) - b
    try:
        plan = importance_plan(fit_surrogate(z, y, cap=cs.u_max - b), re.importance_samples,
                               d, options.seed, options.spawn_prefix)
    except ImportanceError:
        n = re.importance_samples
        return ImportanceStage(None, np.full(n, np.inf), np.zeros((n, 2)), None)
    u, aux = evaluate(plan.z)
    res = importance_estimate(plan, np.asarray(u, dtype=float) - b, options.confidence,
                              lognormal_interval)
    return ImportanceStage(plan, np.asarray(u, dtype=float), np.asarray(aux), res)


def importance_values(stage: ImportanceStage, r: SubsetResult) -> dict[str, np.ndarray]:
    """The stage's store variables, and the event variables it replaces when used.

    Parameters
    ----------
    stage : ImportanceStage
        From :func:`run_importance`.
    r : SubsetResult
        The subset simulation's result.

    Returns
    -------
    dict of str to ndarray
        ``importance_*`` and ``subset_*`` variables and ``model_evaluations`` (the levels'
        and the stage's); when the stage is used also
        ``event_probability``, ``event_probability_ci``, ``event_cov``,
        ``event_cov_interval`` and ``plain_mc_evaluations`` with its estimate.
    """
    n = stage.y.size
    res, plan = stage.result, stage.plan
    nan = math.nan
    out: dict[str, np.ndarray] = {
        "importance_critical_speed": np.where(np.isinf(stage.y), np.nan, stage.y),
        "importance_instability_mode": stage.aux[:, 0].astype(np.int16),
        "importance_solver_flag": stage.aux[:, 1].astype(np.int8),
        "importance_z": plan.z if plan is not None else np.full((n, r.final_z.shape[1]), nan),
        "importance_inside": (plan.inside if plan is not None else np.zeros(n)).astype(np.int8),
        "importance_weight": res.weights if res is not None else np.full(n, nan),
        "importance_probability": np.asarray(res.probability if res else nan),
        "importance_probability_ci": np.asarray(res.ci if res else (nan, nan)),
        "importance_cov": np.asarray(res.cov if res else nan),
        "importance_surrogate_probability": np.asarray(res.surrogate_probability if res
                                                       else nan),
        "importance_hits": np.asarray(res.hits if res else 0),
        "importance_outside": np.asarray(res.outside if res else 0),
        "importance_used": np.asarray(int(stage.used)),
        "subset_probability": np.asarray(r.probability),
        "subset_probability_ci": np.asarray(r.ci),
        "subset_cov_interval": np.asarray(r.cov_interval),
        "model_evaluations": np.asarray(r.evaluations + n),
    }
    if stage.used and res is not None:
        p, c = res.probability, res.cov
        out.update({"event_probability": np.asarray(p), "event_probability_ci":
                    np.asarray(res.ci), "event_cov": np.asarray(c),
                    "event_cov_interval": np.asarray(c),
                    "plain_mc_evaluations": np.asarray(plain_mc_evaluations(p, c))})
    return out
