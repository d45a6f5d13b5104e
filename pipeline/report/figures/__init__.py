"""The report's figures, one module each: a draw function (data in, artists out) and its
:class:`~pipeline.report.registry.ReportFigure` declaration ``FIGURE``.

To add a figure: write its module here (the draw function taking the data of a
:mod:`pipeline.results` call and an optional ``ax``, and ``FIGURE``), then list its ``FIGURE``
in :data:`REPORT_FIGURES`, whose order is the page's.
"""

from __future__ import annotations

from pipeline.report.figures import (
    argand,
    classes_side_by_side,
    convergence,
    critical_speed,
    infinite_chain,
    length_sweep,
    localization,
    mode_shapes,
    mode_shapes_flow,
    rare_event,
    regime_map,
    regime_map_strong,
    sensitivity,
    strong_probability,
)
from pipeline.report.figures.argand import fig_argand
from pipeline.report.figures.classes_side_by_side import fig_classes_side_by_side
from pipeline.report.figures.convergence import fig_convergence
from pipeline.report.figures.critical_speed import fig_critical_speed
from pipeline.report.figures.infinite_chain import fig_infinite_chain
from pipeline.report.figures.length_sweep import fig_length_sweep
from pipeline.report.figures.localization import fig_localization
from pipeline.report.figures.mode_shapes import draw_train_shape, fig_mode_shapes
from pipeline.report.figures.rare_event import fig_rare_event
from pipeline.report.figures.regime_map import MAP_STATISTICS, fig_regime_map
from pipeline.report.figures.regime_map_marked import fig_regime_map_marked
from pipeline.report.figures.sensitivity import fig_sensitivity
from pipeline.report.figures.strong_probability import fig_strong_probability
from pipeline.report.registry import ReportFigure

#: The figures of :func:`pipeline.report.build_report`, in page order.
REPORT_FIGURES: tuple[ReportFigure, ...] = (
    classes_side_by_side.FIGURE,
    mode_shapes.FIGURE,
    mode_shapes_flow.FIGURE,
    argand.FIGURE,
    critical_speed.FIGURE,
    localization.FIGURE,
    strong_probability.FIGURE,
    length_sweep.FIGURE,
    convergence.FIGURE,
    sensitivity.FIGURE,
    regime_map.FIGURE,
    regime_map.LINE,
    regime_map_strong.FIGURE,
    regime_map_strong.LINE,
    regime_map.SPEED_MAP,
    regime_map.SPEED_LINE,
    infinite_chain.FIGURE,
    rare_event.FIGURE,
)

__all__ = [
    "MAP_STATISTICS",
    "REPORT_FIGURES",
    "draw_train_shape",
    "fig_argand",
    "fig_classes_side_by_side",
    "fig_convergence",
    "fig_critical_speed",
    "fig_infinite_chain",
    "fig_length_sweep",
    "fig_localization",
    "fig_mode_shapes",
    "fig_rare_event",
    "fig_regime_map",
    "fig_regime_map_marked",
    "fig_sensitivity",
    "fig_strong_probability",
]
