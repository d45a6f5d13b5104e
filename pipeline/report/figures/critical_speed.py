"""Distribution of the critical speed u_cr: histogram of its bulk by kind and mode of the first
instability, and its empirical CDF, the ordered train's value marked."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pipeline import results
from pipeline.codes import InstabilityKind
from pipeline.report._common import (
    GROUPED_FROM,
    ORDERED_COLOR,
    FigureArtists,
    axes_list,
    data_layout,
    in_facet,
    kmh_axis,
    mode_color,
    point_label,
)
from pipeline.report.registry import FigureContext, ReportFigure, has_flow

#: Divergence onsets are hatched in their mode's colour (flutter ones are plain).
KIND_HATCH = {int(InstabilityKind.FLUTTER): "", int(InstabilityKind.DIVERGENCE): "////"}


class CriticalSpeedArtists(FigureArtists):
    """What :func:`fig_critical_speed` returns (its Returns section says what each is)."""

    ordered_lines: list[Line2D]
    ecdf: Line2D
    categories: list[str]
    n: int
    failed: int
    outside: str
    points: list[str]


class CriticalSpeedSweepArtists(CriticalSpeedArtists, total=False):
    """With a sweep also ``ecdfs`` {point label: Line2D}."""

    ecdfs: dict[str, Line2D]


def _histogram(a0: Axes, data: xr.Dataset, factor: float, title: str = ""
               ) -> tuple[list[str], list[Patch], str]:
    """The bulk of u_cr stacked by kind and onset mode on ``a0`` (one point's data; NaN
    padding of a stacked sweep ignored); its categories, legend handles and the note on the
    realizations outside the bulk."""
    edges = data["edges"].values
    edges = edges[np.isfinite(edges)]
    counts = np.nan_to_num(np.asarray(data["count"].values, dtype=float))[:, :edges.size - 1]
    n, stable = int(data["n"]), int(data["stable"])
    cats = [str(c) for c in data["category"].values]
    bottom = np.zeros(edges.size - 1)
    handles, drawn = [], []
    for i, cat in enumerate(cats):
        if not counts[i].any():
            continue
        m, k = int(data["category_mode"].values[i]), int(data["category_kind"].values[i])
        hatch = KIND_HATCH.get(k, "..")
        a0.bar(edges[:-1], counts[i], width=np.diff(edges), bottom=bottom, align="edge",
               color=mode_color(m), edgecolor="white", linewidth=0.4, hatch=hatch)
        handles.append(Patch(facecolor=mode_color(m), hatch=hatch, edgecolor="white",
                             label=cat))
        drawn.append(cat)
        bottom += counts[i]
    lo, hi = float(data["low"]), float(data["high"])
    below, above = int(data["below"]), int(data["above"])
    outside = ""
    if below or above:
        parts = ([f"{below} below {lo:.2f}"] if below else []) + (
            [f"{above} above {hi:.2f}"] if above else [])
        u_all = data["u"].values
        u_all = u_all[np.isfinite(u_all)]
        outside = (f"not shown: {' and '.join(parts)} (all u_cr within "
                   f"[{u_all[0]:.2f}, {u_all[-1]:.2f}])")
    a0.set_ylabel(f"realizations per bin ({np.diff(edges)[0]:.3g} wide)")
    failed = int(data["failed"])
    a0.set_title(title + f"u_cr of {n} realizations" + (f"; {stable} stable up to u_max"
                                                        if stable else "")
                 + (f"; {failed} failed (left out)" if failed else "")
                 + (f"\n{outside}" if outside else ""),
                 fontsize=9, loc="left")
    return drawn, handles, outside


def _as_point(data: xr.Dataset) -> xr.Dataset:
    """A single point's histogram data with its scalar attrs as variables (the layout a
    stacked sweep has at each point)."""
    out = data.copy()
    for key in POINT_ATTRS:
        if key in out.attrs:
            out[key] = ((), out.attrs[key])
    return out


#: The histogram's attrs that differ between sweep points.
POINT_ATTRS = ("n", "stable", "ordered", "low", "high", "below", "above", "failed")


def _at(data: xr.Dataset, i: int) -> xr.Dataset:
    """Point ``i`` of a stacked sweep, its attrs (``attr_<name>``) as plain variables."""
    d = data.isel(point=i, drop=True)
    return d.rename({f"attr_{k}": k for k in POINT_ATTRS if f"attr_{k}" in d})


def fig_critical_speed(data: xr.Dataset, ax: Sequence[Axes] | None = None
                       ) -> CriticalSpeedArtists:
    """Distribution of the critical speed u_cr: (left) histogram of the bulk stacked by kind
    and onset mode (one colour per mode, divergence hatched), the realizations outside the
    bulk counted in a note; (right) the ECDF over all completed realizations (stable ones
    never reach it, so it tops out at P(unstable below u_max)), on the same range; the
    ordered train's u_cr marked on both, km/h on the top axes. With a sweep (``data``
    stacked along ``point``) see :func:`fig_critical_speed_sweep`.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.critical_speed_histogram`, or those of the sweep points
        stacked along ``point``.
    ax : sequence of two Axes or None
        Where to draw (None: a new figure).

    Returns
    -------
    CriticalSpeedArtists
        ``axes``, ``ordered_lines``, ``ecdf``, ``categories``, ``n``, ``failed`` (completed
        without a valid critical speed), ``outside`` (the note,
        "" when every value is in the bulk), ``points`` ([""] without a sweep).
    """
    if "point" in data.dims:
        return fig_critical_speed_sweep(data, ax)
    a0, a1 = axes_list(ax, 2, ncols=2, figsize=(11.0, 3.9))
    d = _as_point(data)
    factor = float(data.attrs["kmh_per_u"])
    n = int(d["n"])
    cats, handles, outside = _histogram(a0, d, factor)
    u_ord = float(d["ordered"])
    lo, hi = float(d["low"]), float(d["high"])
    pad = 0.02 * (hi - lo)
    lines = []
    for a in (a0, a1):
        if np.isfinite(u_ord):
            lines.append(a.axvline(u_ord, color=ORDERED_COLOR, linestyle="--", linewidth=1.4,
                                   label=f"ordered u_cr = {u_ord:.3f} ({u_ord * factor:.0f} km/h)"))
        a.set_xlim(lo - pad, hi + pad)
        a.set_xlabel("critical flow speed u_cr (dimensionless)")
        kmh_axis(a, factor)
    if np.isfinite(u_ord) and lo <= u_ord <= hi:
        a0.annotate("ordered", (u_ord, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(-3, -4), textcoords="offset points", rotation=90, ha="right",
                    va="top", fontsize=7)
    a0.legend(handles=handles, title="first instability", fontsize=7, title_fontsize=7,
              frameon=False, loc="upper right", ncols=2 if len(handles) > 5 else 1)
    xs = data["u"].values
    y = np.arange(1, xs.size + 1) / n
    (ecdf,) = a1.step(np.r_[xs[:1], xs], np.r_[0.0, y], where="post", color="#333",
                      linewidth=1.5, label="disordered (ECDF)")
    a1.set_ylim(0, 1.02)
    a1.set_ylabel("P(u_cr ≤ u)")
    if np.isfinite(u_ord):
        below_ord = float(np.sum(xs < u_ord)) / n
        a1.set_title(f"P(u_cr < ordered) = {below_ord:.2f}", fontsize=9, loc="left")
    a1.legend(fontsize=7, loc="lower right")
    return {"axes": [a0, a1], "ordered_lines": lines, "ecdf": ecdf, "categories": cats,
            "n": n, "failed": int(d["failed"]), "outside": outside, "points": [""]}


#: Above this many sweep points the histograms are left out (the ECDFs show every point).
MAX_HISTOGRAMS = 8


def fig_critical_speed_sweep(data: xr.Dataset, ax: Sequence[Axes] | None = None
                             ) -> CriticalSpeedSweepArtists:
    """u_cr at every sweep point: the ECDF of each point in its colour (one colour per value
    of the first sweep dim, one panel per value of the others), the ordered train's u_cr of
    each point as a dashed line in its colour; above them, for up to
    :data:`MAX_HISTOGRAMS` points, each point's histogram stacked by kind and onset mode.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.critical_speed_histogram` of the points, stacked by
        :func:`pipeline.results.over_points` (attrs kept as variables along ``point``).
    ax : sequence of Axes or None
        The histogram panels (one per point, if drawn) then the ECDF panels (one per facet);
        None: a new figure.

    Returns
    -------
    CriticalSpeedArtists
        As :func:`fig_critical_speed`; ``ecdf`` is the first point's, ``ecdfs`` {point
        label: Line2D}, ``points`` the point labels drawn (those without an unstable
        realization are named in the last panel's title).
    """
    points, lay = data_layout(data)
    facets = lay["facets"]
    factor = float(data.attrs["kmh_per_u"])
    hist = len(points) <= MAX_HISTOGRAMS
    nh = len(points) if hist else 0
    ncols = max(min(len(points), 4) if hist else 1, min(len(facets), 3))
    hist_rows = int(np.ceil(nh / ncols)) if hist else 0
    ecdf_rows = int(np.ceil(len(facets) / ncols))
    axs = axes_list(ax, hist_rows * ncols + ecdf_rows * ncols, ncols=ncols,
                    figsize=(max(11.0, 3.6 * ncols), 3.3 * (hist_rows + ecdf_rows)))
    lo = float(np.nanmin(data["attr_low"].values))
    hi = float(np.nanmax(data["attr_high"].values))
    pad = 0.02 * (hi - lo) if hi > lo else 0.1
    cats: list[str] = []
    handles: dict[str, Patch] = {}
    notes = []
    for i in range(nh):
        a = axs[i]
        drawn, hs, note = _histogram(a, _at(data, i), factor,
                                     title=f"{point_label(points[i])}: ")
        cats += [c for c in drawn if c not in cats]
        handles.update({str(h.get_label()): h for h in hs})
        notes.append(note)
        a.set_xlim(lo - pad, hi + pad)
        a.set_xlabel("u_cr (dimensionless)", fontsize=8)
    for extra in axs[nh:hist_rows * ncols]:
        extra.set_axis_off()
    if hist and handles:
        axs[0].legend(handles=list(handles.values()), title="first instability", fontsize=7,
                      title_fontsize=7, frameon=False, loc="upper left",
                      ncols=2 if len(handles) > 5 else 1)
    ecdfs: dict[str, Line2D] = {}
    lines: list[Line2D] = []
    e_axes = axs[hist_rows * ncols:]
    for j, facet in enumerate(facets):
        a = e_axes[j]
        for i, p in enumerate(points):
            if not in_facet(p, facet):
                continue
            color = lay["colors"][point_label(p)]
            xs = data["u"].isel(point=i).values
            xs = xs[np.isfinite(xs)]
            n = int(data["attr_n"].isel(point=i))
            y = np.arange(1, xs.size + 1) / n
            hue_v = p[str(lay["hue"])]
            label = (f"{lay['hue']} = {hue_v:g}" if isinstance(hue_v, int | float)
                     else f"{lay['hue']} = {hue_v}")
            (ecdfs[point_label(p)],) = a.step(np.r_[lo - pad, xs[:1], xs],
                                              np.r_[0.0, 0.0, y], where="post", color=color,
                                              linewidth=1.4, label=label)
            u_ord = float(data["attr_ordered"].isel(point=i))
            if np.isfinite(u_ord):
                lines.append(a.axvline(u_ord, color=color, linestyle="--", linewidth=0.9))
        a.set_xlim(lo - pad, hi + pad)
        a.set_ylim(0, 1.02)
        a.set_xlabel("critical flow speed u_cr (dimensionless)")
        a.set_ylabel("P(u_cr ≤ u)")
        kmh_axis(a, factor)
        a.set_title("ECDF" + (f", {point_label(facet)}" if facet else "")
                    + "; dashed: the ordered train's u_cr", fontsize=9, loc="left")
        a.legend(fontsize=7, loc="upper left", ncols=2 if len(points) > 8 else 1)
    for extra in e_axes[len(facets):]:
        extra.set_axis_off()
    left = [str(x).split(":")[0] for x in data.attrs.get("points_left_out", [])]
    if left:
        e_axes[len(facets) - 1].text(
            0.99, 0.02, "no realization unstable below u_max at " + "; ".join(left),
            transform=e_axes[len(facets) - 1].transAxes, ha="right", va="bottom", fontsize=7,
            wrap=True)
    first = next(iter(ecdfs.values()))
    return {"axes": axs, "ordered_lines": lines, "ecdf": first, "ecdfs": ecdfs,
            "categories": cats, "n": int(data["attr_n"].sum()),
            "failed": int(data["attr_failed"].sum()),
            "outside": "; ".join(x for x in notes if x),
            "points": [point_label(p) for p in points] + left}


def _caption(ctx: FigureContext) -> str:
    hist = ("histogram of the bulk of u_cr (within 3 interquartile ranges of the "
            "quartiles; the realizations beyond are counted in its title) stacked by the "
            "kind and mode of the first instability: one colour per mode, as in every figure, "
            f"modes {GROUPED_FROM} and higher in one, divergence hatched")
    ecdf = ("the empirical CDF over all completed realizations (realizations stable up to "
            "u_max keep it below 1)")
    if not ctx.point:
        return (f"Left: {hist}. Right: {ecdf}. Dashed: the ordered train's u_cr. Top axes in "
                "km/h.")
    return (f"Top: at each sweep point (up to {MAX_HISTOGRAMS} points) the {hist}. Bottom: "
            f"{ecdf} of every point in its colour; dashed: each point's ordered train's u_cr. "
            "Top axes in km/h." + ctx.where)


def _data(ctx: FigureContext) -> xr.Dataset:
    if not results.point_dims(ctx.ds):
        return results.critical_speed_histogram(ctx.ds, {}, group_from=GROUPED_FROM)
    return results.over_points(
        ctx.ds, lambda p: results.critical_speed_histogram(ctx.ds, p, group_from=GROUPED_FROM),
        ctx.points, skip=(results.DataUnavailable,),
        attrs=POINT_ATTRS)


FIGURE = ReportFigure(
    key="critical_speed",
    title="Critical speed",
    caption=_caption,
    needs=("critical_speed",),
    data=_data,
    draw=fig_critical_speed,
    applies=has_flow,  # a model without flow has no loci and no critical speed
)

__all__ = ["FIGURE", "KIND_HATCH", "MAX_HISTOGRAMS", "CriticalSpeedArtists",
           "CriticalSpeedSweepArtists", "fig_critical_speed", "fig_critical_speed_sweep"]
