"""Probability of strong localization per mode with its Wilson intervals, one series per
value of the first sweep dim."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.container import ErrorbarContainer

from pipeline import results
from pipeline.report._common import (
    FigureArtists,
    FigureUnavailable,
    axes_list,
    in_facet,
    point_label,
    sweep_layout,
    tick_labels,
)
from pipeline.report.registry import FigureContext, ReportFigure, summary_data


class StrongProbabilityArtists(FigureArtists):
    """What :func:`fig_strong_probability` returns: ``errorbars`` [(label, container)]."""

    errorbars: list[tuple[str, ErrorbarContainer]]
    points: list[str]


def fig_strong_probability(summary: xr.Dataset, ax: Axes | Sequence[Axes] | None = None
                           ) -> StrongProbabilityArtists:
    """P(strong localization) per mode with Wilson confidence intervals; with a sweep, one
    series per sweep point: one colour per value of the first sweep dim, one panel per value
    of the others.

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the store.
    ax : Axes, sequence of Axes or None
        One axes per panel (None: a new figure).

    Returns
    -------
    StrongProbabilityArtists
        ``axes``, ``errorbars`` [(label, ErrorbarContainer)] (one per sweep point),
        ``points`` (the point labels).
    """
    if "strong_probability" not in summary:
        raise FigureUnavailable("the summary has no strong_probability")
    s = summary
    points = results.sweep_points(s)
    lay = sweep_layout(points)
    facets = lay["facets"]
    axs = axes_list(ax, len(facets), ncols=min(len(facets), 3),
                    figsize=(6.4 * min(len(facets), 3), 3.6 * int(np.ceil(len(facets) / 3))))
    bars: list[tuple[str, ErrorbarContainer]] = []
    modes_all = [int(m) for m in s["mode"].values]
    conf = s.attrs.get("confidence", 0.95)
    for a, facet in zip(axs, facets, strict=True):
        members = [p for p in points if in_facet(p, facet)]
        k = len(members)
        for i, p in enumerate(members):
            si = results.at_point(s, p)
            pr, ci = si["strong_probability"], si["strong_probability_ci"]
            modes = pr["mode"].values
            x = modes + (i - (k - 1) / 2) * (0.6 / max(k, 1))
            yerr = np.abs(np.vstack([pr.values - ci.sel(bound="lower").values,
                                     ci.sel(bound="upper").values - pr.values]))
            hue = lay["hue"]
            label = ("disordered" if hue is None else
                     f"{hue} = {p[hue]:g}" if isinstance(p[hue], int | float | np.number)
                     else f"{hue} = {p[hue]}")
            eb = a.errorbar(x, pr.values, yerr=yerr, marker="o", capsize=2 if k > 4 else 3,
                            linestyle="-", linewidth=1, markersize=3 if k > 4 else 5,
                            color=lay["colors"][point_label(p)] if hue else None, label=label)
            bars.append((point_label(p) or "disordered", eb))
        a.set_xticks([modes_all[i - 1] for i in tick_labels(len(modes_all))])
        a.set_xlabel("mode")
        a.set_ylabel("P(strong localization)")
        a.set_ylim(-0.03, 1.03)
        a.set_title(f"with {conf:.0%} Wilson intervals"
                    + (f"; {point_label(facet)}" if facet else ""), fontsize=9, loc="left")
        a.legend(fontsize=7, loc="best", ncols=2 if k > 6 else 1)
    return {"axes": axs, "errorbars": bars, "points": [point_label(p) for p in points]}


def _caption(ctx: FigureContext) -> str:
    return ("P(strong) per mode with 95 % Wilson score intervals"
            + ("." + ctx.where if ctx.point else "."))


FIGURE = ReportFigure(
    key="strong_probability",
    title="Probability of strong localization",
    caption=_caption,
    needs=("localization_class",),
    data=summary_data,
    draw=fig_strong_probability,
)

__all__ = ["FIGURE", "StrongProbabilityArtists", "fig_strong_probability"]
