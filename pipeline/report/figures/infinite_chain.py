"""The infinite disordered chain's gamma(omega) (a Lyapunov exponent) beside the finite
train's (omega, gamma) of every completed realization and stored mode."""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes

from pipeline import results
from pipeline.report._common import FigureUnavailable, axes_list
from pipeline.report.registry import FigureContext, ReportFigure


def fig_infinite_chain(data: xr.Dataset, ax: Axes | None = None) -> dict[str, Any]:
    """gamma(omega) of the infinite chain with the study's disorder (line, band = +-2 standard
    errors over chains) beside the finite trains' (omega, gamma) of every completed
    realization and stored mode (dots, one colour per mode).

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.chain_and_train`.
    ax : Axes or None
        Where to draw (None: a new figure).

    Returns
    -------
    dict
        ``axes``, ``curve`` (Line2D), ``omega``, ``gamma``.

    Raises
    ------
    FigureUnavailable
        When ``data`` holds no chain (``chain_and_train(..., chain=False)``).
    """
    if "gamma" not in data:
        raise FigureUnavailable("no infinite-chain γ function run (chain=False)")
    omega = data["omega"].values
    gamma = data["gamma"].values
    n_cells, n_chains = int(data.attrs["n_cells"]), int(data.attrs["n_chains"])
    (a,) = axes_list(ax, 1, figsize=(6.8, 4.2))
    band = 2 * np.nan_to_num(data["gamma_err"].values)
    a.fill_between(omega, gamma - band, gamma + band, color="0.6", alpha=0.35,
                   linewidth=0, label="±2 s.e. over chains")
    (curve,) = a.plot(omega, gamma, color="black", linewidth=1.6,
                      label=f"infinite chain ({n_chains} × {n_cells} cells)")
    w = data["frequency"].values
    g = data["localization_factor"].values
    noun, site = str(data.attrs.get("noun", "train")), str(data.attrs.get("site", "car"))
    modes = np.broadcast_to(data["mode"].values, w.shape)
    ok = np.isfinite(w) & np.isfinite(g)
    dots = a.scatter(w[ok], g[ok], c=modes[ok], cmap="viridis", s=9, alpha=0.6,
                     linewidths=0, zorder=2,
                     label=f"finite {noun} ({data.attrs['n_cars']} {site}s), colour = mode")
    if modes.max() > modes.min():
        cb = a.figure.colorbar(dots, ax=a)
        cb.set_label("mode (rank by frequency)")
    curve.set_zorder(4)
    a.set_xlabel("ω (dimensionless circular frequency)")
    a.set_ylabel(f"localization factor γ (per {site})")
    a.set_ylim(bottom=0)
    a.legend(fontsize=7, loc="best")
    a.set_title(str(data.attrs["disorder"]), fontsize=9, loc="left")
    return {"axes": [a], "curve": curve, "omega": omega, "gamma": np.asarray(gamma)}


def _caption(ctx: FigureContext) -> str:
    return ("Localization factor of the infinite disordered chain (Lyapunov exponent, "
            "pipeline.localization; band ±2 standard errors over independent chains) with the "
            "finite train's (ω, γ) of every completed realization and stored mode." + ctx.where)


FIGURE = ReportFigure(
    key="infinite_chain",
    title="Infinite chain γ(ω) and the finite train",
    caption=_caption,
    needs=("frequency", "localization_factor"),
    data=lambda ctx: results.chain_and_train(ctx.ds, ctx.point, chain=ctx.chain),
    draw=fig_infinite_chain,
)

__all__ = ["FIGURE", "fig_infinite_chain"]
