"""Argand diagram (the paper's Figs 15, 17): the lowest modes' eigenvalues along u from the
stored loci, ordered train dashed, disordered realizations solid, onsets starred."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.report._common import (
    FigureArtists,
    axes_list,
    grid_shape,
    mode_color,
    need,
    point_label,
)
from pipeline.report.registry import FigureContext, ReportFigure, has_flow, store_data
from pipeline.results.points import Point


class ArgandArtists(FigureArtists):
    """What :func:`fig_argand` returns: ``lines`` {(label, mode): Line2D} and ``onsets``
    [(label, mode, u, Im)]."""

    lines: dict[tuple[str, int], Line2D]
    onsets: list[tuple[str, int, float, float]]


def _onsets(u: np.ndarray, re: np.ndarray, im: np.ndarray, tol: float = 1e-9
            ) -> list[tuple[float, float]]:
    """(u, Im lambda) where Re lambda crosses zero upwards, linearly interpolated."""
    out = []
    for k in range(1, u.size):
        if re[k - 1] <= tol < re[k]:
            t = (0.0 - re[k - 1]) / (re[k] - re[k - 1])
            out.append((float(u[k - 1] + t * (u[k] - u[k - 1])),
                        float(im[k - 1] + t * (im[k] - im[k - 1]))))
    return out


def fig_argand(ds: xr.Dataset, ax: Axes | None = None, *, modes: Sequence[int] = (1, 2, 3),
               realizations: Sequence[int] | None = None, n_samples: int = 1,
               point: Point | None = None, dot_every: float = 1.0
               ) -> ArgandArtists:
    """Argand diagram (Re lambda, Im lambda) of the lowest modes' eigenvalues along u: ordered
    train dashed, sample disordered realizations solid, one colour per mode; dots every
    ``dot_every`` in u; stars where a branch crosses into Re lambda > 0 (onsets, annotated
    with u). Only the upper half plane (Im >= 0) is drawn.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with the loci (``ordered_loci_eigenvalue_real`` / ``_imag``, and
        ``loci_eigenvalue_real`` / ``_imag`` of the first realizations).
    ax : Axes or None
        Where to draw (None: a new figure).
    modes : sequence of int
        Modes drawn.
    realizations, n_samples
        Positions along ``loci_realization`` (None: the first ``n_samples``).
    point : mapping or None
        The sweep point (None: :func:`pipeline.results.default_point`).
    dot_every : float
        Spacing in u of the dots along the branches.

    Returns
    -------
    ArgandArtists
        ``axes``, ``lines`` {(label, mode): Line2D}, ``onsets`` [(label, mode, u, Im)].
    """
    d = results.at_point(ds, point)
    need(d, "ordered_loci_eigenvalue_real", "ordered_loci_eigenvalue_imag")
    (a,) = axes_list(ax, 1, figsize=(7.0, 4.6))
    u = d["u"].values
    bmode = d["branch_mode"].values
    bsign = d["branch_sign"].values
    series: list[tuple[str, np.ndarray, np.ndarray, str]] = [
        ("ordered", d["ordered_loci_eigenvalue_real"].values,
         d["ordered_loci_eigenvalue_imag"].values, "--")]
    if "loci_eigenvalue_real" in d:
        n_loci = d.sizes["loci_realization"]
        picks = list(realizations) if realizations is not None else list(
            range(min(n_samples, n_loci)))
        for r in picks:
            series.append((f"realization {int(d['loci_realization'].values[r])}",
                           d["loci_eigenvalue_real"].isel(loci_realization=r).values,
                           d["loci_eigenvalue_imag"].isel(loci_realization=r).values, "-"))
    lines: dict[tuple[str, int], Line2D] = {}
    onsets: list[tuple[str, int, float, float]] = []
    step = max(int(round(dot_every / (u[1] - u[0]))), 1) if u.size > 1 else 1
    for label, re, im, ls in series:
        for m in modes:
            cols = np.flatnonzero(bmode == m)
            if cols.size == 0:
                continue
            for c in cols:
                r_, i_ = re[:, c].copy(), im[:, c].copy()
                upper = i_ >= -1e-12
                if bsign[c] < 0 and not upper.any():
                    continue
                r_[~upper], i_[~upper] = np.nan, np.nan
                (ln,) = a.plot(r_, i_, linestyle=ls, color=mode_color(m), linewidth=1.3,
                               alpha=0.9 if ls == "-" else 0.7)
                a.plot(r_[::step], i_[::step], linestyle="none", marker=".", markersize=3,
                       color=mode_color(m))
                if bsign[c] > 0:
                    a.plot(r_[:1], i_[:1], linestyle="none", marker="o", markersize=5,
                           markerfacecolor="white", markeredgecolor=mode_color(m))
                if bsign[c] > 0:
                    lines[(label, m)] = ln
                for uc, ic in _onsets(u, re[:, c], im[:, c]):
                    if ic < -1e-12:
                        continue
                    onsets.append((label, m, uc, ic))
                    a.plot([0.0], [ic], marker="*", markersize=12, color=mode_color(m),
                           markeredgecolor="black", zorder=5)
                    a.annotate(f"u = {uc:.2f}", (0.0, ic), textcoords="offset points",
                               xytext=(6, 4), fontsize=7)
    a.axvline(0.0, color="0.3", linewidth=0.8)
    lo, hi = a.get_xlim()
    a.axvspan(0.0, max(hi, 1e-12), color="#d62728", alpha=0.06, zorder=0)
    a.set_xlim(lo, max(hi, -0.05 * lo))
    a.text(0.99, 0.02, "Re λ > 0: unstable", transform=a.transAxes, ha="right", fontsize=7,
           color="#a00")
    a.set_xlabel("Re λ (dimensionless growth rate)")
    a.set_ylabel("Im λ (dimensionless frequency)")
    a.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
    handles = [Line2D([], [], color=mode_color(m), label=f"mode {m}") for m in modes]
    handles += [Line2D([], [], color="0.3", linestyle="--", label="ordered"),
                Line2D([], [], color="0.3", linestyle="-", label="disordered"),
                Line2D([], [], color="0.3", marker="o", markerfacecolor="white",
                       linestyle="none", label="u = 0"),
                Line2D([], [], color="0.3", marker=".", linestyle="none",
                       label=f"every Δu = {dot_every:g}"),
                Line2D([], [], color="0.3", marker="*", linestyle="none", markersize=9,
                       label="onset (Re λ = 0)")]
    a.legend(handles=handles, fontsize=7, loc="best")
    return {"axes": [a], "lines": lines, "onsets": onsets}


class ArgandSweepArtists(FigureArtists):
    """What :func:`fig_argand_sweep` returns: each point's :func:`fig_argand` result."""

    panels: dict[str, ArgandArtists]
    points: list[str]


def fig_argand_sweep(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                     modes: Sequence[int] = (1, 2, 3)) -> ArgandSweepArtists:
    """The Argand diagram of every sweep point, one panel each (a 2-D sweep as a table:
    columns by the first sweep dim, rows by the others), as :func:`fig_argand`.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with sweep dims and the loci.
    ax : sequence of Axes or None
        One axes per grid cell (None: a new figure).
    modes : sequence of int
        Modes drawn.

    Returns
    -------
    ArgandSweepArtists
        ``axes``, ``panels`` {point label: ArgandArtists}, ``points``.
    """
    points = results.sweep_points(ds)
    nrows, ncols, cells = grid_shape(points, max_cols=3)
    axs = axes_list(ax, nrows * ncols, ncols=ncols, figsize=(5.2 * ncols, 3.8 * nrows))
    panels: dict[str, ArgandArtists] = {}
    for k, a in enumerate(axs):
        if k not in set(cells):
            a.set_axis_off()
    for i, p in enumerate(points):
        a = axs[cells[i]]
        panels[point_label(p)] = fig_argand(ds, a, modes=modes, point=p)
        a.set_title(point_label(p), fontsize=9, loc="left")
        if i:
            legend = a.get_legend()
            if legend is not None:
                legend.remove()
    return {"axes": axs, "panels": panels, "points": [point_label(p) for p in points]}


def _draw(ds: xr.Dataset) -> FigureArtists:
    return fig_argand_sweep(ds) if results.point_dims(ds) else fig_argand(ds, point={})


def _caption(ctx: FigureContext) -> str:
    return ("Eigenvalues λ of the lowest three modes along u (Figs 15, 17): ordered train "
            "dashed, a disordered realization solid; open circles at u = 0, dots every "
            "Δu = 1, stars where a branch crosses into Re λ > 0 (flutter or divergence "
            "onset), annotated with u." + ctx.grid_where)


FIGURE = ReportFigure(
    key="argand",
    title="Argand diagram",
    caption=_caption,
    needs=("ordered_loci_eigenvalue_real", "ordered_loci_eigenvalue_imag"),
    data=store_data,
    draw=_draw,
    applies=has_flow,  # a model without flow has no loci and no critical speed
)

__all__ = ["FIGURE", "ArgandArtists", "ArgandSweepArtists", "fig_argand", "fig_argand_sweep"]
