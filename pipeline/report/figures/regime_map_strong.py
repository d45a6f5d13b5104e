"""Regime map of P(strong localization) of mode 1 over the sweep
(:func:`~pipeline.report.figures.regime_map.fig_regime_map`)."""

from __future__ import annotations

from pipeline.report.figures.regime_map import caption, fig_regime_map, has_sweep
from pipeline.report.registry import ReportFigure, summary_data

FIGURE = ReportFigure(
    key="regime_map_strong_probability",
    title="Regime map: P(strong) of mode 1",
    caption=caption,
    data=summary_data,
    draw=lambda s: fig_regime_map(s, statistic="strong_probability"),
    applies=has_sweep,
)

__all__ = ["FIGURE"]
