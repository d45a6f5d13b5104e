"""Figures and the HTML report of a results store (plotting lives only here).

Each ``fig_*`` function takes the store's Dataset (and an optional ``ax=``) and returns a dict
holding the axes and the artists it drew; :func:`build_report` assembles them into one page.
"""

from __future__ import annotations

from pipeline.report._common import FigureUnavailable
from pipeline.report.build import ReportResult, build_report
from pipeline.report.distributions import (
    fig_convergence,
    fig_critical_speed,
    fig_localization,
    fig_strong_probability,
)
from pipeline.report.maps import fig_infinite_chain, fig_regime_map
from pipeline.report.shapes import draw_train_shape, fig_argand, fig_mode_shapes
from pipeline.report.tables import instability_table, quantile_table, summary_table

__all__ = [
    "FigureUnavailable",
    "ReportResult",
    "build_report",
    "draw_train_shape",
    "fig_argand",
    "fig_convergence",
    "fig_critical_speed",
    "fig_infinite_chain",
    "fig_localization",
    "fig_mode_shapes",
    "fig_regime_map",
    "fig_strong_probability",
    "instability_table",
    "quantile_table",
    "summary_table",
]
