"""Pure estimators on arrays: confidence intervals, empirical quantiles and densities, running
Monte Carlo estimates, subset simulation of rare events and FORM design points, and the
registry of a study's Monte Carlo statistics (:data:`STATISTICS`: what each one reads from a
store and how its per-realization value is computed). No store access
(:mod:`pipeline.results` applies them to stores)."""

from __future__ import annotations

from pipeline.stats.empirical import histogram, quantiles
from pipeline.stats.form import (
    DesignPointSearch,
    FormResult,
    design_point_from_samples,
    form_design_point,
)
from pipeline.stats.importance import ImportanceResult
from pipeline.stats.intervals import (
    CONFIDENCE,
    binom_ci,
    bootstrap_ci,
    t_halfwidth,
    wilson_interval,
)
from pipeline.stats.running import RunningEstimate, estimate, running
from pipeline.stats.statistics import (
    CONVERGENCE_STATISTICS,
    STATISTICS,
    Statistic,
    StatisticError,
    speed_valid,
    statistic,
    statistic_kind,
)
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_run import subset_importance, subset_simulation
from pipeline.stats.subset_stats import ARRAY_KEYS as SUBSET_ARRAY_KEYS
from pipeline.stats.subset_stats import (
    SubsetError,
    SubsetOptions,
    SubsetResult,
    plain_mc_evaluations,
    subset_estimate,
)

__all__ = [
    "CONFIDENCE",
    "CONVERGENCE_STATISTICS",
    "STATISTICS",
    "SUBSET_ARRAY_KEYS",
    "DesignPointSearch",
    "FormResult",
    "ImportanceResult",
    "RunningEstimate",
    "Statistic",
    "StatisticError",
    "speed_valid",
    "SubsetError",
    "SubsetOptions",
    "SubsetResult",
    "SubsetSampler",
    "binom_ci",
    "bootstrap_ci",
    "design_point_from_samples",
    "estimate",
    "form_design_point",
    "histogram",
    "plain_mc_evaluations",
    "quantiles",
    "running",
    "statistic",
    "statistic_kind",
    "subset_estimate",
    "subset_importance",
    "subset_simulation",
    "t_halfwidth",
    "wilson_interval",
]
