"""P(strong localization) of mode 1 over the sweep: the regime map of a plane, the line of a
one-dim sweep (:func:`~pipeline.report.figures.regime_map.sweep_figures`)."""

from __future__ import annotations

from pipeline.report.figures.regime_map import sweep_figures

FIGURE, LINE = sweep_figures("strong_probability")

__all__ = ["FIGURE", "LINE"]
