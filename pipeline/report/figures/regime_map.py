"""A statistic of mode 1 over the sweep: a regime map (heatmap) over two sweep dims, a line
with its interval against the value of a one-dim sweep, the axes labelled with the sweep's
description. The report's entries draw mean gamma N and mean u_cr;
:mod:`~pipeline.report.figures.regime_map_strong` P(strong)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.collections import QuadMesh

from pipeline import results
from pipeline.codes import FloatArray
from pipeline.report._common import (
    FigureArtists,
    FigureUnavailable,
    axes_list,
    mode_color,
    point_label,
)
from pipeline.report.registry import FigureContext, ReportFigure, summary_data

MAP_STATISTICS: dict[str, str] = {
    "gamma_n_mean": "mean γN",
    "strong_probability": "P(strong localization)",
    "localization_factor_mean": "mean γ (per car)",
    "participation_ratio_mean": "mean PR",
    "mac_ordered_mean": "mean MAC",
    "critical_speed_mean": "mean u_cr",
}


class RegimeMapArtists(FigureArtists):
    """What :func:`fig_regime_map` returns: the heatmap's ``mesh`` (None for a line) and the
    plotted ``values``."""

    mesh: QuadMesh | None
    values: FloatArray


def _labels(ds: xr.Dataset, dim: str) -> list[str]:
    vals = ds[dim].values if dim in ds.coords else np.arange(ds.sizes[dim])
    return [f"{v:g}" if isinstance(v, int | float | np.number) else str(v) for v in vals]


def _axis_label(s: xr.Dataset, dim: str) -> str:
    """'name: description (units)' of a sweep dim (the coordinate's ``long_name``, set by
    the report to :func:`pipeline.results.sweep_label`), or the name alone."""
    long = str(s[dim].attrs.get("long_name", "")) if dim in s.coords else ""
    return f"{dim}: {long}" if long and long != dim else dim


def fig_regime_map(summary: xr.Dataset, ax: Axes | None = None, *,
                   statistic: str = "gamma_n_mean", mode: int = 1, x: str | None = None,
                   y: str | None = None) -> RegimeMapArtists:
    """``statistic`` of ``mode`` over the sweep: a heatmap over two sweep dims (``x``, ``y``;
    default the first two; further dims at the shown point), each cell annotated, or a line
    with its confidence interval for a single sweep dim.

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of a store with sweep dims.
    ax : Axes or None
        Where to draw (None: a new figure).
    statistic : str
        One of :data:`MAP_STATISTICS`.
    mode : int
        The mode of per-mode statistics.
    x, y : str or None
        Sweep dims along the axes (None: the first two).

    Returns
    -------
    RegimeMapArtists
        ``axes``, ``mesh`` (the QuadMesh, or None for a line), ``values`` (the plotted 2-D or
        1-D array).
    """
    s = summary
    sweep = results.point_dims(s)
    if not sweep:
        raise FigureUnavailable("the store has no sweep dims")
    if statistic not in MAP_STATISTICS:
        raise ValueError(f"statistic: one of {sorted(MAP_STATISTICS)}, got {statistic!r}")
    if statistic not in s:
        raise FigureUnavailable(f"the summary has no {statistic}")
    da = s[statistic]
    if "mode" in da.dims:
        da = da.sel(mode=mode)
    label = MAP_STATISTICS[statistic] + (f", mode {mode}" if "mode" in s[statistic].dims else "")
    (a,) = axes_list(ax, 1, figsize=(6.4, 4.6))
    pt = results.default_point(s)
    if len(sweep) == 1:
        dim = sweep[0]
        raw = s[dim].values if dim in s.coords else np.arange(s.sizes[dim])
        numeric = np.issubdtype(np.asarray(raw).dtype, np.number)
        xs = np.asarray(raw, dtype=float) if numeric else np.arange(s.sizes[dim])
        if numeric and xs.min() > 0 and xs.max() / xs.min() >= 10:
            a.set_xscale("log")
        ci_name = f"{statistic}_ci" if f"{statistic}_ci" in s else f"{statistic}_mean_ci"
        if ci_name in s:
            ci = s[ci_name].sel(mode=mode) if "mode" in s[ci_name].dims else s[ci_name]
            a.fill_between(xs, ci.sel(bound="lower").values, ci.sel(bound="upper").values,
                           alpha=0.2, color=mode_color(mode),
                           label=f"{s.attrs.get('confidence', 0.95):.0%} CI")
        a.plot(xs, da.values, marker="o", color=mode_color(mode), label=label)
        if not numeric:
            a.set_xticks(xs, _labels(s, dim))
        a.set_xlabel(_axis_label(s, dim), fontsize=8)
        a.set_ylabel(label)
        if statistic.endswith("probability"):
            a.set_ylim(-0.03, 1.03)
        a.legend(fontsize=7)
        return {"axes": [a], "mesh": None, "values": np.asarray(da.values)}
    xd = x or sweep[0]
    yd = y or next(d for d in sweep if d != xd)
    rest = {k: v for k, v in pt.items() if k not in (xd, yd)}
    da = results.at_point(da.to_dataset(name="v"), rest)["v"].transpose(yd, xd)
    vals = np.asarray(da.values, dtype=float)
    prob = statistic.endswith("probability")
    mesh = a.pcolormesh(np.arange(vals.shape[1] + 1), np.arange(vals.shape[0] + 1), vals,
                        cmap="viridis", shading="flat", vmin=0 if prob else None,
                        vmax=1 if prob else None)
    cb = a.figure.colorbar(mesh, ax=a)
    cb.set_label(label)
    finite = vals[np.isfinite(vals)]
    mid = 0.5 * (np.nanmax(finite) + np.nanmin(finite)) if finite.size else 0.0
    for i in range(vals.shape[0]):
        for j in range(vals.shape[1]):
            v = vals[i, j]
            txt = "–" if not np.isfinite(v) else (f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}")
            a.text(j + 0.5, i + 0.5, txt, ha="center", va="center", fontsize=8,
                   color="white" if np.isfinite(v) and v < mid else "black")
    a.set_xticks(np.arange(vals.shape[1]) + 0.5, _labels(s, xd))
    a.set_yticks(np.arange(vals.shape[0]) + 0.5, _labels(s, yd))
    a.set_xlabel(_axis_label(s, xd), fontsize=8)
    a.set_ylabel(_axis_label(s, yd), fontsize=8)
    if rest:
        a.set_title(point_label(rest), fontsize=9, loc="left")
    return {"axes": [a], "mesh": mesh, "values": vals}


def has_sweep(ctx: FigureContext) -> bool:
    """Regime maps are part of the report of a store with sweep dims.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    bool
        True if the store has at least one sweep dimension.
    """
    return bool(results.sweep_dims(ctx.ds))


def has_plane(ctx: FigureContext) -> bool:
    """A regime map (a heatmap) needs two sweep dims or more.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    bool
        True with at least two sweep dims.
    """
    return len(results.sweep_dims(ctx.ds)) >= 2


def has_line(ctx: FigureContext) -> bool:
    """A one-dim sweep: its statistics are lines against the swept value.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    bool
        True with exactly one sweep dim.
    """
    return len(results.sweep_dims(ctx.ds)) == 1


def caption(ctx: FigureContext) -> str:
    """The caption of the statistics over the sweep: mode 1 over the sweep dims.

    Parameters
    ----------
    ctx : FigureContext
        The report's context (with at least one sweep dimension).

    Returns
    -------
    str
        E.g. ``"Mode 1 over the sweep (delta_max × n_cars), ..."``.
    """
    sweep = results.sweep_dims(ctx.ds)
    words = "; ".join(f"{d}: {results.sweep_label(ctx.ds, d)}" for d in sweep)
    if len(sweep) == 1:
        return (f"The statistic against {sweep[0]} with its 95 % interval (shaded); per-mode "
                f"statistics of mode 1. {words}.")
    rest = point_label(dict(list(ctx.point.items())[2:]))
    return (f"Regime map: the statistic at every cell of {' × '.join(sweep[:2])} (per-mode "
            "statistics of mode 1), annotated with its value"
            + (f"; further sweep dims at {rest}" if rest else "") + f". {words}.")


#: The statistics drawn over the sweep: statistic -> (title words, needs in the summary).
SWEEP_STATISTICS = {"gamma_n_mean": "mean γN of mode 1",
                    "strong_probability": "P(strong) of mode 1",
                    "critical_speed_mean": "mean u_cr"}


def _in_summary(statistic: str, test: Callable[[FigureContext], bool]
                ) -> Callable[[FigureContext], bool]:
    return lambda ctx: test(ctx) and statistic in ctx.summary


def _draw_for(statistic: str) -> Callable[[xr.Dataset], FigureArtists]:
    return lambda s: fig_regime_map(s, statistic=statistic)


def sweep_figures(statistic: str) -> tuple[ReportFigure, ReportFigure]:
    """The report's two figures of a statistic over the sweep: ``regime_map_<statistic>``
    (a heatmap, two sweep dims or more) and ``sweep_<statistic>`` (a line against the value
    of a one-dim sweep).

    Parameters
    ----------
    statistic : str
        A key of :data:`SWEEP_STATISTICS`.

    Returns
    -------
    tuple of ReportFigure
        The map and the line.
    """
    words = SWEEP_STATISTICS[statistic]
    plane = ReportFigure(
        key=f"regime_map_{statistic}", title=f"Regime map: {words}", caption=caption,
        data=summary_data, draw=_draw_for(statistic),
        applies=_in_summary(statistic, has_plane))
    line = ReportFigure(
        key=f"sweep_{statistic}",
        title=lambda ctx: (words[0].upper() + words[1:] + " against "
                           + results.sweep_dims(ctx.ds)[0]),
        caption=caption, data=summary_data, draw=_draw_for(statistic),
        applies=_in_summary(statistic, has_line))
    return plane, line


FIGURE, LINE = sweep_figures("gamma_n_mean")
SPEED_MAP, SPEED_LINE = sweep_figures("critical_speed_mean")

__all__ = ["FIGURE", "LINE", "MAP_STATISTICS", "SPEED_LINE", "SPEED_MAP", "SWEEP_STATISTICS",
           "RegimeMapArtists", "caption", "fig_regime_map", "has_line", "has_plane",
           "has_sweep", "sweep_figures"]
