"""Probability of strong localization per mode with its Wilson intervals, one series per
value of the first sweep dim."""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.container import ErrorbarContainer

from pipeline import results
from pipeline.report._common import (
    FigureArtists,
    FigureUnavailable,
    axes_list,
    point_label,
    tick_labels,
)
from pipeline.report.registry import FigureContext, ReportFigure, summary_data
from pipeline.results.points import Point


class StrongProbabilityArtists(FigureArtists):
    """What :func:`fig_strong_probability` returns: ``errorbars`` [(label, container)]."""

    errorbars: list[tuple[str, ErrorbarContainer]]


def fig_strong_probability(summary: xr.Dataset, ax: Axes | None = None, *,
                           point: Point | None = None,
                           max_series: int = 6) -> StrongProbabilityArtists:
    """P(strong localization) per mode with Wilson confidence intervals; with a sweep, one
    series per value of the first sweep dim (the other dims at the shown point).

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the store.
    ax : Axes or None
        Where to draw (None: a new figure).
    point : mapping or None
        The sweep point of the other sweep dims (None: the last value of each).
    max_series : int
        At most this many values of the first sweep dim.

    Returns
    -------
    StrongProbabilityArtists
        ``axes``, ``errorbars`` [(label, ErrorbarContainer)].
    """
    if "strong_probability" not in summary:
        raise FigureUnavailable("the summary has no strong_probability")
    s = summary
    sweep = results.point_dims(s)
    (a,) = axes_list(ax, 1, figsize=(6.4, 3.6))
    pt = results.default_point(s) if point is None else dict(point)
    series: list[tuple[str, xr.Dataset]] = []
    if sweep:
        first, rest = sweep[0], {k: v for k, v in pt.items() if k != sweep[0]}
        sub = results.at_point(s, rest)
        for v in sub[first].values[:max_series]:
            series.append((point_label({first: v}), sub.sel({first: v})))
    else:
        series.append(("disordered", s))
    bars: list[tuple[str, ErrorbarContainer]] = []
    k = len(series)
    for i, (label, si) in enumerate(series):
        p = si["strong_probability"]
        ci = si["strong_probability_ci"]
        modes = p["mode"].values
        x = modes + (i - (k - 1) / 2) * (0.6 / max(k, 1))
        yerr = np.abs(np.vstack([p.values - ci.sel(bound="lower").values,
                                 ci.sel(bound="upper").values - p.values]))
        eb = a.errorbar(x, p.values, yerr=yerr, marker="o", capsize=3, linestyle="-",
                        linewidth=1, label=label)
        bars.append((label, eb))
    modes_all = [int(m) for m in s["mode"].values]
    a.set_xticks([modes_all[i - 1] for i in tick_labels(len(modes_all))])
    a.set_xlabel("mode")
    a.set_ylabel("P(strong localization)")
    a.set_ylim(-0.03, 1.03)
    conf = s.attrs.get("confidence", 0.95)
    rest = {k: v for k, v in pt.items() if sweep and k != sweep[0]}
    a.set_title(f"with {conf:.0%} Wilson intervals" + (f"; {point_label(rest)}" if rest else ""),
                fontsize=9, loc="left")
    a.legend(fontsize=7, loc="best")
    return {"axes": [a], "errorbars": bars}


def _caption(ctx: FigureContext) -> str:
    return ("P(strong) per mode with 95 % Wilson score intervals"
            + (" for each value of the first sweep dim." if ctx.point else "."))


FIGURE = ReportFigure(
    key="strong_probability",
    title="Probability of strong localization",
    caption=_caption,
    needs=("localization_class",),
    data=summary_data,
    draw=fig_strong_probability,
)

__all__ = ["FIGURE", "StrongProbabilityArtists", "fig_strong_probability"]
