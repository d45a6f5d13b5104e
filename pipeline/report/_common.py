"""Shared plotting helpers: axes without pyplot, mode colours, labels, the km/h axis, the
resolution figures are saved at, and the exception a figure raises when the store cannot
support it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypedDict, Unpack

import numpy as np
import xarray as xr
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.axes._secondary_axes import SecondaryAxis
from matplotlib.colors import to_hex
from matplotlib.figure import Figure

from pipeline import results
from pipeline.results.points import Point

#: One colour per mode, the same in every figure: modes 1 to 7 their own, modes 8 and higher
#: share the last one ("modes 8+"). Eight colours stay tellable apart (tab10 less grey and olive).
MODE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
               "#17becf")
#: The first mode that shares the last colour.
GROUPED_FROM = len(MODE_COLORS)
ORDERED_COLOR = "black"
#: PNG (and the SVGs' rasterized layers) resolution.
DPI = 200


class FigureUnavailable(results.DataUnavailable):
    """The store lacks what a figure needs (the message says what)."""


class FigureArtists(TypedDict):
    """What every figure function returns: its ``axes`` (the Figure drawn is the first one's);
    each figure's own dict adds the artists it drew."""

    axes: list[Axes]


class _AxesOptions(TypedDict, total=False):
    """The keywords of :func:`new_axes` beside ``n``."""

    ncols: int
    figsize: tuple[float, float] | None
    sharex: bool


def need(ds: xr.Dataset, *names: str) -> None:
    """FigureUnavailable unless every variable in ``names`` is in ``ds``.

    Parameters
    ----------
    ds : xarray.Dataset
        The store (or summary) the figure draws from.
    *names : str
        The variables the figure needs.

    Raises
    ------
    FigureUnavailable
        Naming the missing variables (the report then leaves the figure out).
    """
    missing = [n for n in names if n not in ds]
    if missing:
        raise FigureUnavailable(f"the store has no {', '.join(missing)}")


def mode_color(mode: int) -> str:
    """The colour of a mode (1-based), the same in every figure; modes from
    :data:`GROUPED_FROM` on share one.

    Parameters
    ----------
    mode : int
        The mode number, 1-based.

    Returns
    -------
    str
        A hex colour of :data:`MODE_COLORS` (the last one for modes 8 and higher).
    """
    return MODE_COLORS[min(max(int(mode), 1), GROUPED_FROM) - 1]


def mode_group(mode: int) -> str:
    """The legend label of a mode's colour.

    Parameters
    ----------
    mode : int
        The mode number, 1-based.

    Returns
    -------
    str
        "mode 3", or "modes 8+" for the modes that share the last colour.
    """
    return f"modes {GROUPED_FROM}+" if int(mode) >= GROUPED_FROM else f"mode {int(mode)}"


def new_axes(n: int = 1, *, ncols: int = 1, figsize: tuple[float, float] | None = None,
             sharex: bool = False) -> list[Axes]:
    """``n`` axes on a fresh (pyplot-free) Figure, row-major.

    Parameters
    ----------
    n : int, default 1
        Number of axes.
    ncols : int, default 1
        Columns of the grid; rows = ceil(n / ncols), unused cells removed.
    figsize : tuple[float, float] or None, default None
        Figure size in inches; None gives (6.4 ncols, 3.2 nrows).
    sharex : bool, default False
        Share the x axis.

    Returns
    -------
    list[Axes]
        The ``n`` axes of a new constrained-layout ``Figure``.
    """
    nrows = int(np.ceil(n / ncols))
    fig = Figure(figsize=figsize or (6.4 * ncols, 3.2 * nrows), layout="constrained")
    axs = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False).ravel().tolist()
    for extra in axs[n:]:
        extra.remove()
    return axs[:n]


def axes_list(ax: Axes | Sequence[Axes] | None, n: int, **kw: Unpack[_AxesOptions]
              ) -> list[Axes]:
    """The caller's axes (one or a sequence of ``n``), or ``n`` new ones.

    Parameters
    ----------
    ax : Axes, Sequence[Axes] or None
        The caller's axes, or None for new ones.
    n : int
        The number of axes the figure draws on.
    **kw
        ``ncols``, ``figsize``, ``sharex``: passed to `new_axes` when ``ax`` is None.

    Returns
    -------
    list[Axes]
        ``n`` axes.

    Raises
    ------
    ValueError
        If the caller gave a number of axes other than ``n``.
    """
    if ax is None:
        return new_axes(n, **kw)
    axs = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axs) != n:
        raise ValueError(f"ax: this figure draws on {n} axes, got {len(axs)}")
    return axs


def tick_labels(n: int, max_labels: int = 20) -> list[int]:
    """1-based positions to label among ``n`` cars or modes: all of them up to
    ``max_labels``, else 1 and the multiples of a round step (1, 2, 5 x 10^k).

    Parameters
    ----------
    n : int
        Number of cars or modes.
    max_labels : int, default 20
        Most labels wanted.

    Returns
    -------
    list[int]
        The positions to label, increasing, starting at 1.
    """
    if n <= max_labels:
        return list(range(1, n + 1))
    step = next(s * 10**k for k in range(12) for s in (1, 2, 5) if n / (s * 10**k) <= max_labels)
    return [1] + list(range(step, n + 1, step))


def point_label(point: Point) -> str:
    """'dim = value, ...' of a sweep point.

    Parameters
    ----------
    point : Point
        Sweep dimension -> value; numbers are formatted with ``:g``.

    Returns
    -------
    str
        E.g. ``"delta_max = 0.1, n_cars = 16"``; empty for {}.
    """
    return ", ".join(f"{k} = {v:g}" if isinstance(v, int | float | np.number) else f"{k} = {v}"
                     for k, v in point.items())


def kmh_axis(ax: Axes, factor: float, which: str = "x", label: str = "train speed U (km/h)"
             ) -> SecondaryAxis:
    """A secondary axis showing dimensionless speeds in km/h.

    Parameters
    ----------
    ax : Axes
        Axes whose x (or y) data are dimensionless speeds u.
    factor : float
        km/h per unit of u (:func:`pipeline.results.kmh_per_u`).
    which : str, default "x"
        ``"x"`` for a secondary x axis on top, anything else for a secondary y axis on the right.
    label : str, default "train speed U (km/h)"
        The secondary axis' label.

    Returns
    -------
    matplotlib.axes._secondary_axes.SecondaryAxis
        The secondary axis.
    """
    fns = (lambda u: np.asarray(u) * factor, lambda k: np.asarray(k) / factor)
    sec = ax.secondary_xaxis("top", functions=fns) if which == "x" else ax.secondary_yaxis(
        "right", functions=fns)
    sec.set_xlabel(label) if which == "x" else sec.set_ylabel(label)
    return sec





def point_colors(n: int) -> list[str]:
    """``n`` colours for the values of a sweep dim, in order (a sequential palette: dark blue
    to orange), distinct from the mode colours' role (a legend names the values).

    Parameters
    ----------
    n : int
        Number of values.

    Returns
    -------
    list of str
        Hex colours, the first value darkest.
    """
    cmap = colormaps["plasma"]
    if n <= 1:
        return [to_hex(cmap(0.0))]
    return [to_hex(cmap(0.85 * i / (n - 1))) for i in range(n)]


class SweepLayout(TypedDict):
    """How a figure lays out the sweep points (:func:`sweep_layout`)."""

    hue: str | None
    hue_values: list[object]
    facets: list[Point]
    colors: dict[str, str]


def sweep_layout(points: Sequence[Point], hue_values: Sequence[object] | None = None
                 ) -> SweepLayout:
    """Colour by the first sweep dim, one facet (panel) per value of the other dims.

    Parameters
    ----------
    points : sequence of Point
        The sweep points drawn (C order; [{}] without a sweep).
    hue_values : sequence or None
        Every value of the first dim (None: those of ``points``), so that a point has the
        same colour in every figure even where some points are left out.

    Returns
    -------
    SweepLayout
        ``hue`` (the first dim, None without a sweep), ``hue_values`` (its values in order),
        ``facets`` (the points of the other dims, [{}] for a 1-D sweep), ``colors``
        {point_label(point): colour}.
    """
    dims = list(points[0]) if points else []
    if not dims:
        return {"hue": None, "hue_values": [], "facets": [{}], "colors": {"": "#333333"}}
    hue = dims[0]
    values: list[object] = list(hue_values) if hue_values is not None else list(
        dict.fromkeys(p[hue] for p in points))
    rest = [{d: p[d] for d in dims[1:]} for p in points]
    facets: list[Point] = list({point_label(r): r for r in rest}.values())
    palette = dict(zip(range(len(values)), point_colors(len(values)), strict=True))
    colors = {point_label(p): palette[values.index(p[hue])] for p in points}
    return {"hue": hue, "hue_values": values, "facets": facets, "colors": colors}


def in_facet(point: Point, facet: Point) -> bool:
    """Whether a sweep point belongs to a facet (its values of the facet's dims).

    Parameters
    ----------
    point, facet : Point
        A sweep point and a facet of :func:`sweep_layout`.

    Returns
    -------
    bool
        True if every dim of ``facet`` has the same value at ``point``.
    """
    return all(point.get(k) == v for k, v in facet.items())


def grid_shape(points: Sequence[Point], max_cols: int = 4) -> tuple[int, int, list[int]]:
    """A grid of one panel per sweep point: a 2-D (or larger) sweep as a table (columns: the
    first dim's values, rows: the other dims'; a first dim of more than 6 values with fewer
    values of the others goes down the rows instead), a 1-D sweep wrapped at ``max_cols``.

    Parameters
    ----------
    points : sequence of Point
        The sweep points, C order.
    max_cols : int, default 4
        Columns of a 1-D sweep's grid.

    Returns
    -------
    nrows, ncols : int
        The grid.
    cells : list of int
        The row-major cell of each point.
    """
    dims = list(points[0]) if points else []
    if len(dims) <= 1:
        ncols = max(1, min(len(points), max_cols))
        return int(np.ceil(len(points) / ncols)), ncols, list(range(len(points)))
    first = list(dict.fromkeys(p[dims[0]] for p in points))
    rest = list(dict.fromkeys(point_label({d: p[d] for d in dims[1:]}) for p in points))
    col = [first.index(p[dims[0]]) for p in points]
    row = [rest.index(point_label({d: p[d] for d in dims[1:]})) for p in points]
    if len(first) > 6 and len(rest) < len(first):  # a long first dim: down the rows instead
        return len(first), len(rest), [c * len(rest) + r for r, c in zip(row, col, strict=True)]
    return len(rest), len(first), [r * len(first) + c for r, c in zip(row, col, strict=True)]


def data_layout(data: xr.Dataset) -> tuple[list[Point], SweepLayout]:
    """The points of a stacked result and their layout, coloured over every value of the
    first sweep dim (attr ``sweep_values``).

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.over_points`.

    Returns
    -------
    points : list of Point
        :func:`points_of`.
    layout : SweepLayout
        :func:`sweep_layout` of them.
    """
    points = points_of(data)
    values = data.attrs.get("sweep_values")
    return points, sweep_layout(points, values[0] if values else None)


def points_of(data: xr.Dataset) -> list[Point]:
    """The sweep points along a stacked result's ``point`` dim
    (:func:`pipeline.results.over_points`).

    Parameters
    ----------
    data : xarray.Dataset
        With a ``point`` dim and the sweep dims' coordinates along it (attr ``sweep_dims``).

    Returns
    -------
    list of Point
        One {dim: value} per point, in order.
    """
    dims = [str(d) for d in data.attrs.get("sweep_dims", [])]
    return [{d: data[d].values[i].item() if hasattr(data[d].values[i], "item")
             else data[d].values[i] for d in dims} for i in range(data.sizes["point"])]


__all__ = ["DPI", "GROUPED_FROM", "MODE_COLORS", "ORDERED_COLOR", "FigureArtists",
           "FigureUnavailable", "SweepLayout", "axes_list", "data_layout", "grid_shape", "in_facet",
           "kmh_axis", "mode_color", "mode_group", "need", "new_axes", "point_colors",
           "point_label", "points_of", "sweep_layout", "tick_labels"]
