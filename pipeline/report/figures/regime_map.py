"""Regime map: a statistic of mode 1 over the sweep (heatmap over two sweep dims, a line with
its interval over one). The report's entry maps mean gamma N;
:mod:`~pipeline.report.figures.regime_map_strong` maps P(strong)."""

from __future__ import annotations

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
        xs = np.arange(s.sizes[dim])
        ci_name = f"{statistic}_ci" if f"{statistic}_ci" in s else f"{statistic}_mean_ci"
        if ci_name in s:
            ci = s[ci_name].sel(mode=mode) if "mode" in s[ci_name].dims else s[ci_name]
            a.fill_between(xs, ci.sel(bound="lower").values, ci.sel(bound="upper").values,
                           alpha=0.2, color=mode_color(mode), label="95% CI")
        a.plot(xs, da.values, marker="o", color=mode_color(mode), label=label)
        a.set_xticks(xs, _labels(s, dim))
        a.set_xlabel(dim)
        a.set_ylabel(label)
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
    a.set_xlabel(s[xd].attrs.get("long_name", xd) if xd in s.coords else xd, fontsize=8)
    a.set_ylabel(s[yd].attrs.get("long_name", yd) if yd in s.coords else yd, fontsize=8)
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


def caption(ctx: FigureContext) -> str:
    """The caption of the regime maps: mode 1 over the sweep dims.

    Parameters
    ----------
    ctx : FigureContext
        The report's context (with at least one sweep dimension).

    Returns
    -------
    str
        E.g. ``"Mode 1 over the sweep (delta_max × n_cars)."``.
    """
    sweep = results.sweep_dims(ctx.ds)
    return ("Mode 1 over the sweep" + (f" ({sweep[0]} × {sweep[1]})" if len(sweep) > 1
                                       else f" ({sweep[0]})") + ".")


FIGURE = ReportFigure(
    key="regime_map_gamma_n_mean",
    title="Regime map: mean γN of mode 1",
    caption=caption,
    data=summary_data,
    draw=lambda s: fig_regime_map(s, statistic="gamma_n_mean"),
    applies=has_sweep,
)

__all__ = ["FIGURE", "MAP_STATISTICS", "RegimeMapArtists", "caption", "fig_regime_map",
           "has_sweep"]
