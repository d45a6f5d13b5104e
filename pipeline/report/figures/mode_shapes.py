"""Mode shapes drawn as the paper does (Figs 6-14, 16, 18): each car (site of the model) a
segment between its front and back end displacements; a model with one value per site draws a
level segment. The report's entry shows the stored shapes at u = 0;
:mod:`~pipeline.report.figures.mode_shapes_flow` the same figure with flow."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureArtists,
    axes_list,
    grid_shape,
    mode_color,
    point_label,
    points_of,
    tick_labels,
)
from pipeline.report.registry import FigureContext, ReportFigure
from pipeline.results.points import Point

#: Markers of the disordered realizations (drawn in their mode's colour), one per sample.
SAMPLE_MARKERS = ("o", "s", "^", "D")


class ModeShapesArtists(FigureArtists):
    """What :func:`fig_mode_shapes` returns (its Returns section says what each is)."""

    segments: dict[Any, list[LineCollection]]
    realizations: list[int]
    u: float
    points: list[str]


def _normalised(ends: np.ndarray) -> np.ndarray:
    peak = np.max(np.abs(ends))
    return ends / peak if peak > 0 else ends


def draw_train_shape(ax: Axes, ends: np.ndarray, *, color: str, filled: bool, marker: str = "o",
                     label: str | None = None, linestyle: str = "-") -> LineCollection:
    """One mode of one train: car j is a segment from (j - 1, front end) to (j, back end),
    the ends marked (open or filled symbols).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Where to draw.
    ends : numpy.ndarray
        (N, 2) front and back end displacements per car.
    color, filled, marker, label, linestyle
        Style of the segments and end markers (``label``: a legend entry).

    Returns
    -------
    matplotlib.collections.LineCollection
        The N segments.
    """
    n = ends.shape[0]
    x0 = np.arange(n, dtype=float)
    segs = np.stack([np.c_[x0, ends[:, 0]], np.c_[x0 + 1, ends[:, 1]]], axis=1)
    lc = LineCollection(list(segs), colors=color, linewidths=1.3, linestyles=linestyle,
                        zorder=2)
    ax.add_collection(lc, autolim=False)  # the callers set the limits (cheaper in big grids)
    face = color if filled else "white"
    xs, ys = np.r_[x0, x0 + 1], np.r_[ends[:, 0], ends[:, 1]]
    # the end markers as one marker-only line (a tenth of a scatter's cost in a grid of panels)
    ax.plot(xs, ys, linestyle="none", marker=marker, markersize=4.0, markeredgewidth=0.9,
            markeredgecolor=color, markerfacecolor=color if marker == "x" else face, zorder=3)
    if label:
        ax.plot([], [], color=color, marker=marker, markerfacecolor=face, linestyle=linestyle,
                label=label)
    return lc


def fig_mode_shapes(data: xr.Dataset, ax: Axes | Sequence[Axes] | None = None
                    ) -> ModeShapesArtists:
    """Modes of the ordered train (black open circles, dashed) and of sample disordered
    realizations (in the mode's colour: filled circles, crosses at u > 0; further samples
    other markers and line styles), one axes per mode, each car a segment between its front
    and back end displacements, every shape scaled to a peak of 1.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.flow_mode_shapes`.
    ax : Axes or sequence of Axes or None
        One axes per mode, or None for a new figure.

    Returns
    -------
    ModeShapesArtists
        ``axes``, ``segments`` {mode: [LineCollection, ...]} (ordered first, then one per
        realization), ``realizations``, ``u``.
    """
    if "point" in data.dims:
        return fig_mode_shapes_sweep(data, [ax] if isinstance(ax, Axes) else ax)
    u = float(data.attrs["u"])
    modes = [int(m) for m in data["mode"].values]
    reals = [int(r) for r in data["realization"].values]
    axs = axes_list(ax, len(modes), figsize=(7.0, 2.3 * len(modes)), sharex=True)
    segments: dict[int, list[LineCollection]] = {}
    n_cars = data.sizes["car"]
    site = str(data.attrs.get("site", "car"))
    labels = tick_labels(n_cars)
    for a, m in zip(axs, modes, strict=True):
        segs = []
        o = _normalised(data["ordered_shape"].sel(mode=m).values)
        segs.append(draw_train_shape(a, o, color=ORDERED_COLOR, filled=False, linestyle="--",
                                     label=f"ordered, u = {u:g}" if u > 0 else "ordered"))
        freqs = ([float(data["ordered_frequency"].sel(mode=m))]
                 if "ordered_frequency" in data else [])
        if "frequency" in data:
            freqs += [float(data["frequency"].sel(mode=m).isel(realization=k))
                      for k in range(len(reals))]
        color = mode_color(m)  # the mode's colour, as in every figure
        for k, r in enumerate(reals):
            e = _normalised(data["shape"].sel(mode=m).isel(realization=k).values)
            style = {"linestyle": ("-", "-.", ":", "-")[k % 4]}
            if u > 0:
                segs.append(draw_train_shape(a, e, color=color, filled=True,
                                             marker="x" if k == 0 else SAMPLE_MARKERS[k % 4],
                                             label=f"realization {r}, u = {u:g}", **style))
            else:
                segs.append(draw_train_shape(a, e, color=color, filled=True,
                                             marker=SAMPLE_MARKERS[k % 4],
                                             label=f"realization {r}", **style))
        segments[m] = segs
        a.axhline(0.0, color="0.6", linewidth=0.6, zorder=1)
        a.set_xlim(0, n_cars)
        a.set_ylim(-1.2, 1.2)
        a.set_xticks(np.asarray(labels) - 0.5, [str(j) for j in labels], fontsize=7)
        what = "Im λ" if u > 0 else "ω"
        names = ["ordered"] + [f"r{r}" for r in reals]
        ftxt = ", ".join(f"{n} {f:.4f}" for n, f in zip(names, freqs, strict=False))
        a.set_title(f"Mode {m}    {what}: {ftxt}", fontsize=9, loc="left")
        a.set_ylabel("end displacement\n(peak = 1)", fontsize=8)
    axs[-1].set_xlabel(f"{site} (1 = leading {site}); each segment spans one {site}, front to "
                       "back")
    axs[-1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.28),
                   ncols=1 + len(reals), frameon=False)
    return {"axes": axs, "segments": segments, "realizations": reals, "u": u, "points": [""]}


def fig_mode_shapes_sweep(data: xr.Dataset, ax: Sequence[Axes] | None = None
                          ) -> ModeShapesArtists:
    """The mode shapes at every sweep point, one panel per point (a 2-D sweep as a table:
    columns by the first sweep dim, rows by the others): the stored lowest modes overlaid,
    each in its colour, the ordered train's dashed and the first disordered realization's
    solid with filled markers, each scaled to a peak of 1.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.flow_mode_shapes` of every point, stacked by
        :func:`pipeline.results.over_points` (``u`` and the realization ids along ``point``).
    ax : sequence of Axes or None
        One axes per grid cell (None: a new figure).

    Returns
    -------
    ModeShapesArtists
        ``axes``, ``segments`` {point label: LineCollections, ordered and disordered per
        mode}, ``realizations`` (the realization drawn at each point), ``u`` (the largest
        speed), ``points`` (the point labels, one panel each).
    """
    points = points_of(data)
    nrows, ncols, cells = grid_shape(points)
    modes = [int(m) for m in data["mode"].values]
    panel = (2.0, 1.25) if nrows * ncols > 30 else (2.6, 1.55) if ncols > 3 else (4.6, 2.5)
    axs = axes_list(ax, nrows * ncols, ncols=ncols,
                    figsize=(panel[0] * ncols + 0.6, panel[1] * nrows + 0.9))
    site = str(data.attrs.get("site", "car"))
    segments: dict[str, list[LineCollection]] = {}
    used = set(cells)
    for k, a in enumerate(axs):
        if k not in used:
            a.set_axis_off()
    reals: list[int] = []
    for i, p in enumerate(points):
        a = axs[cells[i]]
        d = data.isel(point=i)
        ordered = d["ordered_shape"].values  # (mode, car, end), NaN past a shorter train
        n_cars = int(np.isfinite(ordered[0, :, 0]).sum())
        segs = []
        real = int(d["realization_id"].values[0]) if "realization_id" in d else 0
        reals.append(real)
        for j, m in enumerate(modes):
            o = ordered[j, :n_cars]
            if np.isfinite(o).all():
                segs.append(draw_train_shape(a, _normalised(o), color=mode_color(m),
                                             filled=False, linestyle="--"))
            e = d["shape"].isel(realization=0).values[j, :n_cars]
            if np.isfinite(e).all():
                segs.append(draw_train_shape(a, _normalised(e), color=mode_color(m),
                                             filled=True))
        segments[point_label(p)] = segs
        a.axhline(0.0, color="0.6", linewidth=0.6, zorder=1)
        a.set_xlim(0, max(n_cars, 1))
        a.set_ylim(-1.25, 1.25)
        a.set_yticks([-1, 0, 1])
        a.tick_params(labelsize=6)
        uu = float(d["u"]) if "u" in d else 0.0
        # a plane's two values on two lines: one line overruns the next panel's title
        a.set_title(point_label(p).replace(", ", "\n") + (f", u = {uu:g}" if uu > 0 else "")
                    + f" (r{real})", fontsize=7, loc="left")
    u = float(np.nanmax(data["u"].values)) if "u" in data else 0.0
    handles = [Line2D([], [], color=mode_color(m), label=f"mode {m}") for m in modes]
    handles += [Line2D([], [], color="0.3", linestyle="--", marker="o", markerfacecolor="white",
                       label="ordered"),
                Line2D([], [], color="0.3", marker="o", label="disordered realization")]
    fig = axs[0].figure
    fig.legend(handles=handles, loc="outside upper center", ncols=len(handles), fontsize=7,
               frameon=False)
    fig.supxlabel(f"{site} (1 = leading {site}); each segment one {site}, front to back end",
                  fontsize=8)
    fig.supylabel("end displacement (peak = 1)", fontsize=8)
    return {"axes": axs, "segments": segments, "realizations": reals, "u": u,
            "points": [point_label(p) for p in points]}


def shapes_data(ctx: FigureContext, u: float | None) -> xr.Dataset:
    """The mode shapes of the figure: at one speed without a sweep; at every sweep point,
    stacked along ``point``, with a sweep (``u`` None: each point's own flow speed,
    :func:`pipeline.results.flow_speed`).

    Parameters
    ----------
    ctx : FigureContext
        The report's context.
    u : float or None
        The flow speed (None: each point's :func:`pipeline.results.flow_speed`).

    Returns
    -------
    xarray.Dataset
        :func:`pipeline.results.flow_mode_shapes`, or those of every point stacked.
    """
    ds = ctx.ds
    if not results.point_dims(ds):
        return results.flow_mode_shapes(ds, results.flow_speed(ds, {}) if u is None else u,
                                        point={})

    def one(p: Point) -> xr.Dataset:
        d = results.flow_mode_shapes(ds, results.flow_speed(ds, p) if u is None else u,
                                     point=p)
        ids = d["realization"].values
        d = d.drop_vars("realization").assign({"realization_id": ("realization", ids)})
        return d.assign(u=((), float(d.attrs.pop("u"))))

    return results.over_points(ds, one, ctx.points, skip=(results.DataUnavailable,))


def _caption(ctx: FigureContext) -> str:
    model = results.store_model(ctx.ds)
    return (f"Lowest three modes of the ordered {model.noun} (open circles, dashed) and of a "
            f"disordered realization (filled circles), {model.shape_text}; shapes are scaled "
            "to a peak of 1."
            + (" With a sweep the modes are overlaid in their colours, ordered dashed."
               + ctx.grid_where if ctx.point else ""))


FIGURE = ReportFigure(
    key="mode_shapes_u0",
    title="Mode shapes at u = 0",
    caption=_caption,
    needs=("mode_shape", "ordered_mode_shape"),
    data=lambda ctx: shapes_data(ctx, 0.0),
    draw=fig_mode_shapes,
)

__all__ = ["FIGURE", "SAMPLE_MARKERS", "ModeShapesArtists", "draw_train_shape",
           "fig_mode_shapes", "fig_mode_shapes_sweep", "shapes_data"]
