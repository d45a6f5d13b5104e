"""Monte Carlo convergence: running estimates with their intervals against the number of
completed realizations, and the stopping rule's half-width when the study has one."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.report._common import FigureArtists, axes_list, kmh_axis, mode_color
from pipeline.report.registry import FigureContext, ReportFigure
from pipeline.stats import STATISTICS

#: Train-level statistics (u_cr) are drawn in dark grey; per-mode ones in their mode's colour.
TRAIN_COLOR = "#333333"


class ConvergenceArtists(FigureArtists):
    """What :func:`fig_convergence` returns: ``lines`` {panel: running estimate}."""

    lines: dict[str, Line2D]


def _stopping_panel(a: Axes, n: np.ndarray, ci: xr.DataArray, final: float, target: float,
                    relative: bool, every: int, label: str) -> None:
    """CI half-width against n (log-log) with the stopping rule's target (relative: times
    ``|final|``) and its checkpoints every ``every`` realizations."""
    half = 0.5 * (ci.sel(bound="upper").values - ci.sel(bound="lower").values)
    ok = np.isfinite(half) & (half > 0)
    a.loglog(n[ok], half[ok], color="#1f4e79", linewidth=1.5, label="CI half-width")
    goal = target * (abs(final) if relative else 1.0)
    a.axhline(goal, color="#b03a2e", linestyle="--", linewidth=1,
              label=f"target {goal:.3g}" + (" (relative)" if relative else ""))
    top = int(n[ok].max()) if ok.any() else every
    checks = np.arange(every, top + 1, every)
    if checks.size <= 60:
        at = np.interp(checks, n[ok], half[ok]) if ok.any() else checks * np.nan
        a.plot(checks, at, "o", color="#b03a2e", markersize=3, label="checkpoints")
    a.set_xlabel("completed realizations n")
    a.set_ylabel(f"half-width: {label}", fontsize=8)
    a.legend(fontsize=7, loc="best")


def fig_convergence(data: xr.Dataset, ax: Sequence[Axes] | None = None) -> ConvergenceArtists:
    """Running Monte Carlo estimates (line) with their confidence band against the number of
    completed realizations, one panel per (statistic, mode); with a stopping rule, one more
    panel with its statistic's CI half-width against n, the target and the checkpoints.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.convergence_panels`.
    ax : sequence of Axes or None
        One axes per panel (plus the stopping panel), or None for a new figure.

    Returns
    -------
    ConvergenceArtists
        ``axes``, ``lines`` {panel ("name" or "name[mode]"): Line2D}.
    """
    usable = [str(p) for p in data["panel"].values]
    ruled = data.attrs.get("stopping_panel")
    rule = data.attrs.get("stopping")
    panels = len(usable) + (ruled is not None)
    axs = axes_list(ax, panels, ncols=2, figsize=(11.0, 3.0 * ((panels + 1) // 2)))
    half_ax = axs[len(usable)] if ruled is not None else None
    lines: dict[str, Line2D] = {}
    factor = float(data.attrs["kmh_per_u"])
    n = data["n"].values
    for a, key in zip(axs, usable, strict=False):
        sel = data.sel(panel=key)
        name, mode = str(sel["statistic"].values), int(sel["mode"].values) or None
        est, ci = sel["estimate"], sel["ci"]
        good = np.isfinite(est.values)
        color = mode_color(mode) if mode is not None else TRAIN_COLOR  # a mode's own colour
        (ln,) = a.plot(n[good], est.values[good], color=color, linewidth=1.5,
                       label="running estimate")
        a.fill_between(n, ci.sel(bound="lower").values, ci.sel(bound="upper").values,
                       color=color, alpha=0.18, linewidth=0, rasterized=True,
                       label=f"{data.attrs['confidence']:.0%} CI")
        if good.any():
            a.axhline(est.values[good][-1], color="0.4", linestyle=":", linewidth=1)
        lab = STATISTICS[name].label + (f", mode {mode}" if mode is not None else "")
        if good.any() and ruled == key and rule is not None and half_ax is not None:
            _stopping_panel(half_ax, n, ci, float(est.values[good][-1]), float(rule["target"]),
                            bool(rule.get("relative")), int(rule.get("check_every") or 500),
                            lab)
        a.set_ylabel(lab, fontsize=8)
        a.set_xlabel("completed realizations n")
        if name == "critical_speed_mean":
            kmh_axis(a, factor, which="y", label="km/h")
        if STATISTICS[name].kind == "proportion":
            a.set_ylim(-0.03, 1.03)
        lines[key] = ln
    axs[0].legend(fontsize=7, loc="best")
    return {"axes": axs, "lines": lines}


def _caption(ctx: FigureContext) -> str:
    return ("Running estimates against the number of completed realizations with 95 % "
            "intervals (Student t for means, Wilson for probabilities; per-mode statistics in "
            "the mode's colour); statistics without an interval yet are left out; dotted: the "
            "final estimate. With a stopping rule, its statistic comes first and the last "
            "panel shows its CI half-width against n with the target and the "
            "checkpoints." + ctx.where)


FIGURE = ReportFigure(
    key="convergence",
    title="Monte Carlo convergence",
    caption=_caption,
    data=lambda ctx: results.convergence_panels(ctx.ds, point=ctx.point),
    draw=fig_convergence,
)

__all__ = ["FIGURE", "TRAIN_COLOR", "ConvergenceArtists", "fig_convergence"]
