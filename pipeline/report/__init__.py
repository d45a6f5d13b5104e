"""Figures and the HTML report of a results store (plotting lives only here).

Each ``fig_*`` function draws data it is given (a store's Dataset, its summary, or a derived
dataset of :mod:`pipeline.results`) on an optional ``ax=`` and returns a dict holding the axes
and the artists it drew; it computes nothing. :func:`build_report` gets each figure's data
from :mod:`pipeline.results` and draws the figures of :data:`REPORT_FIGURES` into one page.
"""

from __future__ import annotations

from pipeline.report._common import FigureUnavailable
from pipeline.report.build import ReportResult, build_report
from pipeline.report.figures import (
    REPORT_FIGURES,
    draw_train_shape,
    fig_argand,
    fig_classes_side_by_side,
    fig_convergence,
    fig_critical_speed,
    fig_infinite_chain,
    fig_localization,
    fig_mode_shapes,
    fig_regime_map,
    fig_regime_map_marked,
    fig_strong_probability,
)
from pipeline.report.registry import FigureContext, ReportFigure
from pipeline.report.tables import instability_table, quantile_table, summary_table

__all__ = [
    "REPORT_FIGURES",
    "FigureContext",
    "FigureUnavailable",
    "ReportFigure",
    "ReportResult",
    "build_report",
    "draw_train_shape",
    "fig_argand",
    "fig_classes_side_by_side",
    "fig_convergence",
    "fig_critical_speed",
    "fig_infinite_chain",
    "fig_localization",
    "fig_mode_shapes",
    "fig_regime_map",
    "fig_regime_map_marked",
    "fig_strong_probability",
    "instability_table",
    "quantile_table",
    "summary_table",
]
