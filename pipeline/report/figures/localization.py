"""Localization measures per mode (gamma, PR, MAC) over the realizations, with the ordered
train's values and the class thresholds of :mod:`pipeline.localization`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import seaborn as sns
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pipeline import results
from pipeline.localization.measures import STRONG_GAMMA_N, STRONG_PR, WEAK_MAC
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureArtists,
    FigureUnavailable,
    axes_list,
    in_facet,
    mode_color,
    need,
    point_label,
    sweep_layout,
)
from pipeline.report.registry import FigureContext, ReportFigure, store_data
from pipeline.results.dataset import point_n_cars
from pipeline.results.points import Point


class LocalizationArtists(FigureArtists):
    """What :func:`fig_localization` returns: ``thresholds`` {measure: Line2D}, ``modes``."""

    thresholds: dict[str, Line2D]
    modes: list[int]
    points: list[str]


#: Up to this many sweep points per panel the measures are box plots with the realizations as
#: dots; beyond, each point's median (dot) and quartiles (bar), dodged as the boxes would be.
MAX_BOXES = 6


def _quartile_bars(a: Axes, sub: pd.DataFrame, modes: Sequence[int], members: Sequence[str],
                   colors: dict[str, str]) -> None:
    """Median and quartiles of each point's values per mode, in the point's colour, at the
    positions of seaborn's dodged boxes (mode k at k, the points side by side)."""
    k = len(members)
    offsets = (np.arange(k) - (k - 1) / 2) * (0.8 / k)
    for i, label in enumerate(members):
        q = (sub[sub["point"] == label].groupby("mode")["value"]
             .quantile([0.25, 0.5, 0.75]).unstack().reindex(list(modes)))
        if q.empty:
            continue
        x = np.arange(len(modes)) + offsets[i]
        a.vlines(x, q[0.25].to_numpy(), q[0.75].to_numpy(), color=colors[label], linewidth=1.6)
        a.plot(x, q[0.5].to_numpy(), "o", color=colors[label], markersize=2.5)
    a.set_xticks(range(len(modes)), [str(m) for m in modes])
    a.set_xlim(-0.5, len(modes) - 0.5)


def _measure_frame(d: xr.Dataset, modes: Sequence[int], max_points: int = 400) -> pd.DataFrame:
    done = results.completed(d).values
    rows = []
    for name in ("localization_factor", "participation_ratio", "mac_ordered"):
        if name not in d:
            continue
        v = d[name].sel(mode=list(modes)).values[done]  # (R_done, modes)
        for j, m in enumerate(modes):
            col = v[:, j]
            col = col[np.isfinite(col)][:max_points]
            rows.append(pd.DataFrame({"measure": name, "mode": m, "value": col}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(
        columns=["measure", "mode", "value"])


def fig_localization(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                     point: Point | None = None, modes: Sequence[int] | None = None
                     ) -> LocalizationArtists:
    """Distributions per mode of gamma, PR and MAC (box plots with the realizations as dots,
    up to 400 per mode), the ordered train's values as black diamonds and the class
    thresholds of pipeline.localization (STRONG_GAMMA_N, STRONG_PR, WEAK_MAC) as dotted lines.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with the per-mode measures.
    ax : sequence of three Axes or None
        Where to draw (None: a new figure).
    point : mapping or None
        The sweep point (None: :func:`pipeline.results.default_point`).
    modes : sequence of int or None
        Modes shown (None: the lowest eight stored).

    Returns
    -------
    LocalizationArtists
        ``axes`` (gamma, PR, MAC), ``thresholds`` {measure: Line2D}, ``modes``.
    """
    if point is None and results.point_dims(ds):
        return fig_localization_sweep(ds, ax, modes=modes)
    d = results.at_point(ds, point)
    need(d, "localization_factor", "participation_ratio", "mac_ordered")
    all_modes = [int(m) for m in d["mode"].values]
    modes = list(modes) if modes is not None else all_modes[:8]
    df = _measure_frame(d, modes)
    if df.empty:
        raise FigureUnavailable("no completed realization")
    axs = axes_list(ax, 3, ncols=3, figsize=(12.0, 3.6))
    n_cars = point_n_cars(d)  # a model.n_cars sweep: the point's own N
    spec = {
        "localization_factor": ("γ (per car)", STRONG_GAMMA_N / n_cars,
                                f"γN = {STRONG_GAMMA_N:g}: strong", "ordered_localization_factor"),
        "participation_ratio": ("participation ratio PR", STRONG_PR,
                                f"PR = {STRONG_PR:g}: strong", "ordered_participation_ratio"),
        "mac_ordered": ("MAC with the ordered mode", WEAK_MAC, f"MAC = {WEAK_MAC:g}: weak",
                        None),
    }
    pal = {m: mode_color(m) for m in modes}
    thresholds: dict[str, Line2D] = {}
    for a, (name, (label, thr, thr_label, ordered)) in zip(axs, spec.items(), strict=True):
        sub = df[df["measure"] == name]
        if not sub.empty:
            groups = [sub.loc[sub["mode"] == m, "value"].to_numpy() for m in modes]
            keep = [i for i, g in enumerate(groups) if g.size]
            bp = a.boxplot([groups[i] for i in keep], positions=keep, widths=0.55,
                           patch_artist=True, showfliers=False,
                           medianprops={"color": "0.2"})
            for i, box in zip(keep, bp["boxes"], strict=True):
                box.set_facecolor(pal[modes[i]])
                box.set_alpha(0.35)
            sns.stripplot(data=sub, x="mode", y="value", hue="mode", palette=pal, order=modes,
                          hue_order=modes, ax=a, size=2.5, alpha=0.6, jitter=0.2,
                          legend=False, rasterized=True)  # dense: a bitmap in the SVG
        thresholds[name] = a.axhline(thr, color="0.35", linestyle=":", linewidth=1.2,
                                     label=thr_label)
        if ordered is not None and ordered in d:
            vals = d[ordered].sel(mode=modes).values
            a.plot(np.arange(len(modes)), vals, linestyle="none", marker="D", markersize=5,
                   color=ORDERED_COLOR, label="ordered train")
        elif name == "mac_ordered":
            a.plot(np.arange(len(modes)), np.ones(len(modes)), linestyle="none", marker="D",
                   markersize=5, color=ORDERED_COLOR, label="ordered train")
        a.set_xticks(np.arange(len(modes)), [str(m) for m in modes])
        a.set_xlim(-0.6, len(modes) - 0.4)
        a.set_xlabel("mode")
        a.set_ylabel(label)
        a.legend(fontsize=7, loc="best")
    axs[1].set_ylim(0, 1.05)
    axs[2].set_ylim(-0.02, 1.05)
    top = axs[0].get_ylim()[1]
    axs[0].set_ylim(-0.03 * top, top)
    return {"axes": axs, "thresholds": thresholds, "modes": modes, "points": [""]}


def fig_localization_sweep(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                           modes: Sequence[int] | None = None,
                           max_points: int = 200) -> LocalizationArtists:
    """γ, PR and MAC per mode at every sweep point: box plots (quartiles, whiskers to 1.5
    IQR) with one colour per value of the first sweep dim (seaborn's hue), one row of the
    three measures per value of the other sweep dims, and the class thresholds (the γ
    threshold 8/N of each point's N where N is swept). With more than :data:`MAX_BOXES`
    points in a row, each point's median (dot) and quartiles (bar) instead of boxes.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with sweep dims.
    ax : sequence of Axes or None
        Three axes per row (None: a new figure).
    modes : sequence of int or None
        Modes shown (None: the lowest eight stored).
    max_points : int
        Realizations per mode and point in the boxes (the first completed ones).

    Returns
    -------
    LocalizationArtists
        ``axes``, ``thresholds`` {measure: the first row's Line2D}, ``modes``, ``points``
        (the point labels, one hue level each).
    """
    need(ds, "localization_factor", "participation_ratio", "mac_ordered")
    points = results.sweep_points(ds)
    lay = sweep_layout(points)
    all_modes = [int(m) for m in ds["mode"].values]
    modes = list(modes) if modes is not None else all_modes[:8]
    frames, cars = [], {}
    for p in points:
        d = results.at_point(ds, p)
        f = _measure_frame(d, modes, max_points)
        f["point"] = point_label(p)
        frames.append(f)
        cars[point_label(p)] = point_n_cars(d)
    df = pd.concat(frames, ignore_index=True)
    if df.empty:
        raise FigureUnavailable("no completed realization")
    facets = lay["facets"]
    axs = axes_list(ax, 3 * len(facets), ncols=3, figsize=(13.0, 3.4 * len(facets) + 0.6))
    spec = {"localization_factor": "γ (per car)", "participation_ratio": "participation ratio PR",
            "mac_ordered": "MAC with the ordered mode"}
    thresholds: dict[str, Line2D] = {}
    labels = [point_label(p) for p in points]
    for r, facet in enumerate(facets):
        members = [point_label(p) for p in points if in_facet(p, facet)]
        sub_all = df[df["point"].isin(members)]
        for c, (name, label) in enumerate(spec.items()):
            a = axs[3 * r + c]
            sub = sub_all[sub_all["measure"] == name]
            if not sub.empty and len(members) > MAX_BOXES:
                _quartile_bars(a, sub, modes, members, lay["colors"])
            elif not sub.empty:
                sns.boxplot(data=sub, x="mode", y="value", hue="point", order=modes,
                            hue_order=members, palette=lay["colors"], ax=a, showfliers=False,
                            linewidth=0.6, legend=False, boxprops={"alpha": 0.55})
                sns.stripplot(data=sub, x="mode", y="value", hue="point", order=modes,
                              hue_order=members, palette=lay["colors"], ax=a, dodge=True,
                              size=2.0, alpha=0.8, jitter=0.1, legend=False,
                              rasterized=True)  # each point's colour, also with one realization
            if name == "localization_factor":
                ns = sorted({cars[m] for m in members})
                for k, n in enumerate(ns):
                    ln = a.axhline(STRONG_GAMMA_N / n, color="0.35", linestyle=":",
                                   linewidth=1.1, label=f"γN = {STRONG_GAMMA_N:g}: strong"
                                   + (f" (N = {n})" if len(ns) > 1 else "") if k == 0 else None)
                    thresholds.setdefault(name, ln)
            else:
                thr, tl = ((STRONG_PR, f"PR = {STRONG_PR:g}: strong") if name ==
                           "participation_ratio" else (WEAK_MAC, f"MAC = {WEAK_MAC:g}: weak"))
                thresholds.setdefault(name, a.axhline(thr, color="0.35", linestyle=":",
                                                      linewidth=1.1, label=tl))
            a.set_xlabel("mode")
            a.set_ylabel(label)
            if r == 0:  # the same thresholds in every row ("best" is dear with many boxes)
                a.legend(fontsize=7, loc="best")
            if facet and c == 0:
                a.set_title(point_label(facet), fontsize=9, loc="left")
        axs[3 * r + 1].set_ylim(0, 1.05)
        axs[3 * r + 2].set_ylim(-0.02, 1.05)
    hue = str(lay["hue"])
    handles = [Patch(facecolor=col, label=f"{hue} = {v:g}" if isinstance(v, int | float)
                     else f"{hue} = {v}")
               for v, col in zip(lay["hue_values"], dict.fromkeys(
                   lay["colors"][lab] for lab in labels), strict=True)]
    axs[0].figure.legend(handles=handles, loc="outside upper center",
                         ncols=min(len(handles), 8), fontsize=7, frameon=False)
    return {"axes": axs, "thresholds": thresholds, "modes": modes, "points": labels}


def _rows_of(ctx: FigureContext) -> list[list[Point]]:
    """The sweep points of each row (facet) of the sweep figure."""
    points = results.sweep_points(ctx.ds)
    return [[p for p in points if in_facet(p, f)] for f in sweep_layout(points)["facets"]]


def _caption(ctx: FigureContext) -> str:
    many = ctx.point and max(len(r) for r in _rows_of(ctx)) > MAX_BOXES
    what = ("each sweep point's median (dot) and quartiles (bar)" if many else
            "boxes (quartiles, whiskers to 1.5 IQR) and dots of the first 200 realizations "
            "of each sweep point" if ctx.point else
            "boxes (quartiles), dots (realizations), black diamonds (ordered train)")
    return ("γ (decay rate of the mode envelope per car), participation ratio and MAC "
            f"with the ordered mode of the same rank, per mode: {what}, dotted lines (class "
            f"thresholds of pipeline.localization: strong if γN ≥ {STRONG_GAMMA_N:g} or "
            f"PR ≤ {STRONG_PR:g}; weak if not strong and MAC < {WEAK_MAC:g})." + ctx.where)


FIGURE = ReportFigure(
    key="localization",
    title="Localization measures per mode",
    caption=_caption,
    needs=("localization_factor", "participation_ratio", "mac_ordered"),
    data=store_data,
    draw=fig_localization,
)

__all__ = ["FIGURE", "LocalizationArtists", "fig_localization", "fig_localization_sweep"]
