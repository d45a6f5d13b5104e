"""The weak -> strong transition against the train length N (a ``model.n_cars`` sweep): gamma N
and P(strong) per N beside the infinite chain's prediction, and the critical speed per N."""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.container import ErrorbarContainer
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.report._common import FigureArtists, axes_list
from pipeline.report.registry import FigureContext, ReportFigure


class LengthSweepArtists(FigureArtists):
    """What :func:`fig_length_sweep` returns: the main ``lines`` (``gamma_n``, ``chain``:
    Line2D; ``strong``, ``speed``: ErrorbarContainer), those drawn."""

    lines: dict[str, Line2D | ErrorbarContainer]


def fig_length_sweep(data: xr.Dataset, ax: list[Axes] | None = None) -> LengthSweepArtists:
    """Three panels against N (log scale): gamma N (mean over realizations and modes, each
    mode thin) with the infinite chain's prediction and the strong threshold; the share of
    strongly localized modes with its Wilson interval and the predicted N*; the mean
    critical speed with its interval and the ordered train's.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.length_sweep`.
    ax : list of Axes or None
        Three axes (None: a new figure).

    Returns
    -------
    LengthSweepArtists
        ``axes`` and the main ``lines``.
    """
    dim = data.attrs["length_dim"]
    n = data[dim].values.astype(float)
    has_speed = "critical_speed_mean" in data
    axes = axes_list(ax, 3 if has_speed else 2, figsize=(6.4, 8.4))
    a, b = axes[0], axes[1]
    lines: dict[str, Line2D | ErrorbarContainer] = {}
    for k in range(data.sizes["mode"]):
        a.plot(n, data["gamma_n_mean"].isel(mode=k).values, color="0.75", linewidth=0.7)
    (lines["gamma_n"],) = a.plot(n, data["gamma_n_train"].values, "o-", color="C0",
                                 label=f"finite trains, mean of modes 1-{data.sizes['mode']}")
    if "chain_gamma_n_train" in data:
        (lines["chain"],) = a.plot(n, data["chain_gamma_n_train"].values, "s--", color="C1",
                                   label="infinite chain γ∞(ω) N")
    thr = float(data.attrs["strong_gamma_n"])
    a.axhline(thr, color="k", linewidth=0.8, linestyle=":", label=f"strong: γN = {thr:g}")
    a.set_xscale("log", base=2)
    a.set_yscale("log")
    a.set_xlabel("cars N")
    a.set_ylabel("γ N")
    a.legend(fontsize=7, loc="upper left")
    p = data["strong_fraction"].values
    ci = data["strong_fraction_ci"]
    yerr = np.abs(np.vstack([p - ci.sel(bound="lower").values, ci.sel(bound="upper").values - p]))
    lines["strong"] = b.errorbar(n, p, yerr=yerr, marker="o", capsize=3, color="C0",
                                 label="P(strong), modes 1-" f"{data.sizes['mode']}")
    if "n_strong_predicted" in data.attrs:
        ns = float(data.attrs["n_strong_predicted"])
        b.axvline(ns, color="C1", linestyle="--",
                  label=f"chain: N* = 8 ξ∞ = {ns:.0f} (ξ∞ = {data.attrs['xi_inf']:.1f})")
    b.set_xscale("log", base=2)
    b.set_ylim(-0.03, 1.03)
    b.set_xlabel("cars N")
    b.set_ylabel("P(strong localization)")
    b.legend(fontsize=7, loc="upper left")
    if has_speed:
        c = axes[2]
        u = data["critical_speed_mean"].values
        cu = data["critical_speed_ci"]
        err = np.abs(np.vstack([u - cu.sel(bound="lower").values,
                                cu.sel(bound="upper").values - u]))
        lines["speed"] = c.errorbar(n, u, yerr=err, marker="o", capsize=3, color="C0",
                                    label="disordered, mean")
        if "ordered_critical_speed" in data:
            c.plot(n, data["ordered_critical_speed"].values, "k^--", label="ordered train")
        c.set_xscale("log", base=2)
        c.set_xlabel("cars N")
        c.set_ylabel("critical speed u_cr")
        c.legend(fontsize=7, loc="upper right")
    return {"axes": axes, "lines": lines}


def _data(ctx: FigureContext) -> xr.Dataset:
    return results.length_sweep(ctx.ds, chain=ctx.chain).compute()


def _applies(ctx: FigureContext) -> bool:
    return results.length_coord(ctx.ds) is not None


def _caption(ctx: FigureContext) -> str:
    return ("Left: mean γN of the stored lowest modes against the number of cars (grey: each "
            "mode), the infinite chain's γ∞ at the realizations' frequencies times N, and the "
            "strong threshold. Middle: share of those modes strongly localized (95 % Wilson "
            "intervals) and the chain's predicted length N* = 8/γ∞ of mode 1. Right: mean "
            "critical speed of the unstable realizations (95 % t interval) and the ordered "
            "train's.")


FIGURE = ReportFigure(
    key="length_sweep",
    title="Train length: weak to strong localization",
    caption=_caption,
    needs=("localization_factor", "localization_class"),
    data=_data,
    draw=fig_length_sweep,
    applies=_applies,
)

__all__ = ["FIGURE", "LengthSweepArtists", "fig_length_sweep"]
