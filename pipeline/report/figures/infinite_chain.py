"""The infinite disordered chain's gamma(omega) (a Lyapunov exponent) over the density of the
finite train's (omega, gamma) of every completed realization and stored mode."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.colors import LogNorm
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.codes import FloatArray
from pipeline.report._common import (
    FigureArtists,
    FigureUnavailable,
    axes_list,
    grid_shape,
    mode_color,
    mode_group,
    point_label,
    points_of,
)
from pipeline.report.registry import FigureContext, ReportFigure
from pipeline.results.points import Point

BAND_COLOR = "#e6550d"


class InfiniteChainArtists(FigureArtists):
    """What :func:`fig_infinite_chain` returns (its Returns section says what each is)."""

    curve: Line2D
    band: PolyCollection
    density: PolyCollection
    omega: FloatArray
    gamma: FloatArray


def fig_infinite_chain(data: xr.Dataset, ax: Axes | None = None) -> InfiniteChainArtists:
    """gamma(omega) of the infinite chain with the study's disorder (black line, orange band
    = +-2 standard errors over chains) over the density of the finite trains' (omega, gamma)
    of every completed realization and stored mode (hexagonal bins, grey scale, rasterized),
    each mode's median marked in its colour.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.chain_and_train`.
    ax : Axes or None
        Where to draw (None: a new figure).

    Returns
    -------
    InfiniteChainArtists
        ``axes``, ``curve`` (Line2D), ``band`` (the PolyCollection), ``density`` (the hexbin
        PolyCollection), ``omega``, ``gamma``.

    Raises
    ------
    FigureUnavailable
        When ``data`` holds no chain (``chain_and_train(..., chain=False)``).
    """
    if "gamma" not in data:
        raise FigureUnavailable("no infinite-chain γ function run (chain=False)")
    omega = data["omega"].values
    gamma = np.asarray(data["gamma"].values)
    n_cells, n_chains = int(data.attrs["n_cells"]), int(data.attrs["n_chains"])
    (a,) = axes_list(ax, 1, figsize=(7.4, 4.4))
    w = data["frequency"].values.ravel()
    g = data["localization_factor"].values.ravel()
    noun, site = str(data.attrs.get("noun", "train")), str(data.attrs.get("site", "car"))
    ok = np.isfinite(w) & np.isfinite(g)
    top = max(float(np.nanmax(g[ok])) if ok.any() else 0.0, float(np.nanmax(gamma)))
    density = a.hexbin(w[ok], g[ok], gridsize=(60, 30), cmap="Greys", norm=LogNorm(),
                       mincnt=1, linewidths=0.2, extent=(omega[0], omega[-1], 0.0, top * 1.05),
                       rasterized=True, zorder=1)
    cb = a.figure.colorbar(density, ax=a, pad=0.01)
    cb.set_label(f"finite-{noun} modes per bin ({int(ok.sum())} in all)")
    err = 2 * np.nan_to_num(np.asarray(data["gamma_err"].values))
    widest = float(np.max(err)) if err.size else 0.0
    band = a.fill_between(omega, gamma - err, gamma + err, color=BAND_COLOR, alpha=0.6,
                          linewidth=1.6, edgecolor=BAND_COLOR, zorder=3,
                          label=f"infinite chain ±2 s.e. (at most ±{widest:.2g})")
    (curve,) = a.plot(omega, gamma, color="black", linewidth=1.0, zorder=4,
                      label=f"infinite chain γ(ω) ({n_chains} chains × {n_cells} cells)")
    handles: list[Artist] = [curve, band]
    seen: set[str] = set()
    for m, wm, gm in zip(data["mode"].values, data["mode_frequency"].values,
                         data["mode_gamma"].values, strict=True):
        if not (np.isfinite(wm) and np.isfinite(gm)):
            continue
        a.plot(wm, gm, marker="o", markersize=6, color=mode_color(int(m)),
               markeredgecolor="white", linestyle="none", zorder=5)
        group = mode_group(int(m))
        if group not in seen and len(seen) < 8:
            seen.add(group)
            handles.append(Line2D([], [], marker="o", linestyle="none",
                                  color=mode_color(int(m)), markeredgecolor="white",
                                  label=f"median, {group}"))
    a.set_xlim(omega[0], omega[-1])
    a.set_ylim(0, top * 1.05)
    a.set_xlabel("ω, circular frequency (dimensionless)")
    a.set_ylabel(f"localization factor γ (per {site})")
    a.legend(handles=handles, fontsize=7, loc="upper left", ncols=2, framealpha=0.85)
    a.set_title(f"Disorder: {data.attrs.get('disorder_words', data.attrs.get('disorder', ''))}"
                f"; finite {noun} of {data.attrs['n_cars']} {site}s", fontsize=9, loc="left")
    return {"axes": [a], "curve": curve, "band": band, "density": density, "omega": omega,
            "gamma": gamma}


class InfiniteChainSweepArtists(FigureArtists):
    """What :func:`fig_infinite_chain_sweep` returns: each point's panel."""

    panels: dict[str, InfiniteChainArtists]
    points: list[str]


#: Attrs of :func:`pipeline.results.chain_and_train` that differ between sweep points.
POINT_ATTRS = ("n_cars", "disorder_words", "n_cells", "n_chains", "disorder")


def fig_infinite_chain_sweep(data: xr.Dataset, ax: Sequence[Axes] | None = None
                             ) -> InfiniteChainSweepArtists:
    """:func:`fig_infinite_chain` at every sweep point, one panel each (a 2-D sweep as a
    table: columns by the first sweep dim, rows by the others).

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.chain_and_train` of every point, stacked by
        :func:`pipeline.results.over_points` (:data:`POINT_ATTRS` along ``point``).
    ax : sequence of Axes or None
        One axes per grid cell (None: a new figure).

    Returns
    -------
    InfiniteChainSweepArtists
        ``axes``, ``panels`` {point label: InfiniteChainArtists}, ``points``.
    """
    points = points_of(data)
    nrows, ncols, cells = grid_shape(points, max_cols=3)
    axs = axes_list(ax, nrows * ncols, ncols=ncols, figsize=(5.6 * ncols, 3.9 * nrows))
    panels: dict[str, InfiniteChainArtists] = {}
    for k, a in enumerate(axs):
        if k not in set(cells):
            a.set_axis_off()
    for i, p in enumerate(points):
        d = data.isel(point=i, drop=True)
        for key in POINT_ATTRS:
            if f"attr_{key}" in d:
                v = d[f"attr_{key}"].values
                d.attrs[key] = v.item() if hasattr(v, "item") else v
                d = d.drop_vars(f"attr_{key}")
        if "omega_at" in d:
            d = d.assign_coords(omega=d["omega_at"].values).drop_vars("omega_at")
        a = axs[cells[i]]
        panels[point_label(p)] = fig_infinite_chain(d, a)
        a.set_title(point_label(p) + "\n" + a.get_title(loc="left"), fontsize=7, loc="left")
        if i:
            legend = a.get_legend()
            if legend is not None:
                legend.remove()
    return {"axes": axs, "panels": panels, "points": [point_label(p) for p in points]}


def _draw(data: xr.Dataset) -> FigureArtists:
    return fig_infinite_chain_sweep(data) if "point" in data.dims else fig_infinite_chain(data)


#: Above this many sweep points each point's chain is run coarser (fewer cells and chains).
MANY_POINTS = 12


def _data(ctx: FigureContext) -> xr.Dataset:
    if not results.point_dims(ctx.ds):
        return results.chain_and_train(ctx.ds, {}, chain=ctx.chain)
    many = len(ctx.points) > MANY_POINTS

    def one(p: Point) -> xr.Dataset:
        d = results.chain_and_train(ctx.ds, p, chain=ctx.chain, n_omega=24 if many else 40,
                                    n_cells=2000 if many else 4000, n_chains=2 if many else 4)
        d = d.drop_vars("realization").assign_coords(realization=np.arange(d.sizes[
            "realization"]))
        if "omega" in d.dims:  # each point its own frequencies
            w = d["omega"].values
            d = d.assign(omega_at=("omega", w)).drop_vars("omega").assign_coords(
                omega=np.arange(w.size))
        return d

    data = results.over_points(ctx.ds, one, ctx.points, skip=(results.DataUnavailable,),
                               attrs=POINT_ATTRS)
    if "gamma" not in data:
        raise FigureUnavailable("no infinite-chain γ function run (chain=False)")
    return data


def _caption(ctx: FigureContext) -> str:
    return ("Localization factor of the infinite disordered chain (black: Lyapunov exponent, "
            "pipeline.localization; orange band: ±2 standard errors over independent chains, "
            "its widest half-width in the legend) "
            "over the density of the finite train's (ω, γ) of every completed realization and "
            "stored mode (grey hexagons, logarithmic scale); dots: each mode's median, in its "
            "colour."
            + (" Each sweep point runs its own chain"
               + (f" (above {MANY_POINTS} points a coarser one: 2 chains of 2000 cells)"
                  if len(ctx.points) > MANY_POINTS else "") + "." + ctx.grid_where
               if ctx.point else ""))


FIGURE = ReportFigure(
    key="infinite_chain",
    title="Infinite chain γ(ω) and the finite train",
    caption=_caption,
    needs=("frequency", "localization_factor"),
    data=_data,
    draw=_draw,
)

__all__ = ["BAND_COLOR", "FIGURE", "MANY_POINTS", "POINT_ATTRS", "InfiniteChainArtists",
           "InfiniteChainSweepArtists", "fig_infinite_chain", "fig_infinite_chain_sweep"]
