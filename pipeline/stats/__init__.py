"""Pure estimators on arrays: confidence intervals, empirical quantiles and densities, running
Monte Carlo estimates. No store knowledge (:mod:`pipeline.results` applies them to stores)."""

from __future__ import annotations

from pipeline.stats.empirical import histogram, quantiles
from pipeline.stats.intervals import (
    CONFIDENCE,
    binom_ci,
    bootstrap_ci,
    t_halfwidth,
    wilson_interval,
)
from pipeline.stats.running import (
    CONVERGENCE_STATISTICS,
    RunningEstimate,
    StatisticError,
    estimate,
    running,
    statistic_kind,
)

__all__ = [
    "CONFIDENCE",
    "CONVERGENCE_STATISTICS",
    "RunningEstimate",
    "StatisticError",
    "binom_ci",
    "bootstrap_ci",
    "estimate",
    "histogram",
    "quantiles",
    "running",
    "statistic_kind",
    "t_halfwidth",
    "wilson_interval",
]
