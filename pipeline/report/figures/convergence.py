"""Monte Carlo convergence: running estimates with their intervals against the number of
completed realizations, the stopping rule's threshold when the study has one, and one colour
per sweep point."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from pipeline import results
from pipeline.report._common import (
    FigureArtists,
    axes_list,
    data_layout,
    in_facet,
    kmh_axis,
    mode_color,
    point_label,
    points_of,
    sweep_layout,
)
from pipeline.report.registry import FigureContext, ReportFigure
from pipeline.stats import STATISTICS

#: Train-level statistics (u_cr) are drawn in dark grey; per-mode ones in their mode's colour.
TRAIN_COLOR = "#333333"
THRESHOLD_COLOR = "#b03a2e"


class ConvergenceArtists(FigureArtists):
    """What :func:`fig_convergence` returns: ``lines`` {panel: running estimate} (with a sweep
    {"panel @ point": ...}), ``thresholds`` {panel or "panel @ point": the stopping threshold's
    lines} and ``points`` (the sweep points drawn, one colour each; [""] without a sweep)."""

    lines: dict[str, Line2D]
    thresholds: dict[str, list[Line2D]]
    points: list[str]


def _goal(rule: Mapping[str, Any], est: np.ndarray) -> np.ndarray:
    """The half-width the rule asks for at each n (relative: times |running estimate|)."""
    target = float(rule["target"])
    return target * np.abs(est) if rule.get("relative") else np.full(est.shape, target)


def _half(ci: np.ndarray) -> np.ndarray:
    return 0.5 * (ci[..., 1] - ci[..., 0])


def _draw_estimate(a: Axes, n: np.ndarray, est: np.ndarray, ci: np.ndarray, color: str,
                   label: str, band_alpha: float) -> Line2D:
    good = np.isfinite(est)
    (ln,) = a.plot(n[good], est[good], color=color, linewidth=1.4, label=label)
    a.fill_between(n, ci[:, 0], ci[:, 1], color=color, alpha=band_alpha, linewidth=0,
                   rasterized=True)
    return ln


def _draw_threshold(a: Axes, n: np.ndarray, est: np.ndarray, rule: Mapping[str, Any],
                    color: str, stop: float | None, label: bool) -> list[Line2D]:
    """The rule's threshold around the running estimate (estimate ± target: the interval
    must lie inside it) and the n at which the point stopped."""
    goal = _goal(rule, est)
    good = np.isfinite(est)
    lab = ("stopping threshold: estimate ± " + (f"{float(rule['target']):g} × |estimate|"
                                                 if rule.get("relative")
                                                 else f"{float(rule['target']):g}"))
    lines = [a.plot(n[good], (est + goal)[good], color=color, linestyle="--", linewidth=0.9,
                    label=lab if label else None)[0],
             a.plot(n[good], (est - goal)[good], color=color, linestyle="--",
                    linewidth=0.9)[0]]
    if stop is not None and np.isfinite(stop) and stop > 0:
        lines.append(a.axvline(stop, color=color, linestyle=":", linewidth=1.0,
                               label=f"stopped at n = {int(stop)}" if label else None))
    return lines


def _halfwidth_panel(a: Axes, n: np.ndarray, halves: list[tuple[str, np.ndarray, np.ndarray]],
                     rule: Mapping[str, Any], label: str) -> list[Line2D]:
    """CI half-width against n (log-log), each point's goal (relative: times its running
    |estimate|) and the rule's checkpoints."""
    out: list[Line2D] = []
    every = int(rule.get("check_every") or 500)
    for i, (color, half, goal) in enumerate(halves):
        ok = np.isfinite(half) & (half > 0)
        a.loglog(n[ok], half[ok], color=color, linewidth=1.4,
                 label="CI half-width" if i == 0 else None)
        if rule.get("relative") or i == 0:
            g = np.isfinite(goal) & (goal > 0)
            out.append(a.plot(n[g], goal[g], color=color if rule.get("relative")
                              and len(halves) > 1 else THRESHOLD_COLOR, linestyle="--",
                              linewidth=1,
                              label=(f"target {float(rule['target']):.3g}"
                                     + (" × |estimate|" if rule.get("relative") else ""))
                              if i == 0 else None)[0])
        top = int(n[ok].max()) if ok.any() else every
        checks = np.arange(every, top + 1, every)
        if ok.any() and checks.size <= 60:
            a.plot(checks, np.interp(checks, n[ok], half[ok]), "o", color=color, markersize=3,
                   label="checkpoints" if i == 0 else None)
    a.set_xlabel("completed realizations n")
    a.set_ylabel(f"half-width: {label}", fontsize=8)
    a.legend(fontsize=7, loc="best")
    return out


def _panel_label(sel: xr.Dataset) -> tuple[str, int | None, str]:
    name = str(sel["statistic"].values)
    mode = int(sel["mode"].values) or None
    return name, mode, STATISTICS[name].label + (f", mode {mode}" if mode is not None else "")


def fig_convergence(data: xr.Dataset, ax: Sequence[Axes] | None = None) -> ConvergenceArtists:
    """Running Monte Carlo estimates (line) with their confidence band against the number of
    completed realizations, one panel per (statistic, mode). With a stopping rule its panel
    also shows the rule's threshold, estimate ± target (the interval has to fit inside it)
    and the n where the point stopped, and one more panel its CI half-width against n with
    the target and the checkpoints. With a sweep (``data`` stacked along ``point``): one
    colour per value of the first sweep dim, one column of panels per value of the others.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.convergence_panels`, or those of every sweep point stacked by
        :func:`pipeline.results.over_points` (with ``stop_n`` along ``point``: where each point
        stopped).
    ax : sequence of Axes or None
        One axes per panel and column (plus the stopping panels), row by row, or None for a
        new figure.

    Returns
    -------
    ConvergenceArtists
        ``axes``, ``lines``, ``thresholds``, ``points``.
    """
    swept = "point" in data.dims
    points, lay = data_layout(data) if swept else ([{}], sweep_layout([{}]))
    facets = lay["facets"]
    rule = data.attrs.get("stopping")
    ruled = data.attrs.get("stopping_panel")
    usable = [str(p) for p in data["panel"].values]
    if ruled in usable:  # the rule's statistic first
        usable = [str(ruled)] + [p for p in usable if p != ruled]
    rows = len(usable) + (ruled is not None and rule is not None)
    cols = len(facets)
    one = cols == 1  # no sweep or a 1-D sweep: the panels in two columns
    nax = rows if one else rows * cols
    axs = axes_list(ax, nax, ncols=2 if one else cols,
                    figsize=(11.0, 3.0 * ((rows + 1) // 2)) if one
                    else (4.2 * cols, 2.7 * rows))
    lines: dict[str, Line2D] = {}
    thresholds: dict[str, list[Line2D]] = {}
    factor = float(data.attrs["kmh_per_u"])
    n = data["n"].values
    conf = float(data.attrs["confidence"])
    stops = data["stop_n"].values if "stop_n" in data else None
    for j, facet in enumerate(facets):
        members = [i for i, p in enumerate(points) if in_facet(p, facet)]
        band = 0.18 if len(members) <= 2 else 0.08
        halves: list[tuple[str, np.ndarray, np.ndarray]] = []
        rule_label = ""
        for r, key in enumerate(usable):
            a = axs[r] if one else axs[r * cols + j]
            name, mode, lab = _panel_label(data.sel(panel=key))
            for i in members:
                sel = data.sel(panel=key).isel(point=i) if swept else data.sel(panel=key)
                est = np.asarray(sel["estimate"].values, dtype=float)
                ci = np.asarray(sel["ci"].transpose("n", "bound").values, dtype=float)
                if not np.isfinite(est).any():
                    continue
                plabel = point_label(points[i])
                color = (lay["colors"][plabel] if swept else
                         mode_color(mode) if mode is not None else TRAIN_COLOR)
                tag = key if not swept else f"{key} @ {plabel}"
                lines[tag] = _draw_estimate(
                    a, n, est, ci, color,
                                plabel if swept else "running estimate", band)
                if not swept:
                    a.axhline(est[np.isfinite(est)][-1], color="0.4", linestyle=":",
                              linewidth=1, label="final estimate")
                if key == ruled and rule is not None:
                    stop = None if stops is None else float(stops[i] if swept else stops)
                    thresholds[tag] = _draw_threshold(
                        a, n, est, rule, THRESHOLD_COLOR if not swept else color, stop,
                        label=False)
                    halves.append((color if swept else "#1f4e79", _half(ci), _goal(rule, est)))
                    rule_label = lab
            a.set_ylabel(lab, fontsize=8)
            a.set_xlabel("completed realizations n", fontsize=8)
            if name == "critical_speed_mean":
                kmh_axis(a, factor, which="y", label="km/h")
            if STATISTICS[name].kind == "proportion":
                a.set_ylim(-0.03, 1.03)
            if swept and facet and r == 0:
                a.set_title(point_label(facet), fontsize=9, loc="left")
        if ruled is not None and rule is not None:
            a = axs[len(usable)] if one else axs[len(usable) * cols + j]
            if halves:
                _halfwidth_panel(a, n, halves, rule, rule_label)
            else:
                a.set_axis_off()
    handles: list[Any] = []
    if swept:  # every point's colour, whether or not its line reaches the first panel
        hue = lay["hue"]
        handles = [Line2D([], [], color=c, linewidth=1.4, label=f"{hue} = {v:g}"
                          if isinstance(v, int | float) else f"{hue} = {v}")
                   for v, c in zip(lay["hue_values"], dict.fromkeys(
                       lay["colors"][point_label(p)] for p in points), strict=True)]
    else:
        handles = list(axs[0].get_legend_handles_labels()[0])
    if rule is not None and ruled is not None:
        handles += [Line2D([], [], color="0.3", linestyle="--", linewidth=0.9,
                           label="stopping threshold: estimate ± " + (
                               f"{float(rule['target']):g} × |estimate|" if rule.get("relative")
                               else f"{float(rule['target']):g}")),
                    Line2D([], [], color="0.3", linestyle=":", linewidth=1.0,
                           label="n where the point stopped")]
    if handles:
        axs[0].legend(handles=handles, fontsize=7, loc="best",
                      ncols=2 if len(handles) > 6 else 1, title=f"{conf:.0%} CI shaded",
                      title_fontsize=7)
    return {"axes": axs, "lines": lines, "thresholds": thresholds,
            "points": [point_label(p) for p in points]}


def convergence_data(ctx: FigureContext) -> xr.Dataset:
    """The figure's data: :func:`pipeline.results.convergence_panels` of every sweep point
    (stacked along ``point`` for a sweep), with ``stop_n``, the realizations each point used,
    for a study with a stopping rule.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    xarray.Dataset
        What :func:`fig_convergence` draws.
    """
    ds = ctx.ds
    if not results.point_dims(ds):
        out = results.convergence_panels(ds, point={})
        if "stopping_realizations" in ds:
            out["stop_n"] = ds["stopping_realizations"].astype(float)
        return out
    out = results.over_points(ds, lambda p: results.convergence_panels(ds, point=p),
                              ctx.points, skip=(results.DataUnavailable,))
    if "stopping_realizations" in ds:
        out["stop_n"] = ("point", [float(results.at_point(ds, p)["stopping_realizations"])
                                   for p in points_of(out)])
    return out


def _caption(ctx: FigureContext) -> str:
    rule = results.study_attrs(ctx.ds).get("stopping")
    text = ("Running estimates against the number of completed realizations with 95 % "
            "intervals shaded (Student t for means, Wilson for probabilities); statistics "
            "without an interval yet are left out.")
    if not ctx.point:
        text += " Per-mode statistics in the mode's colour; dotted: the final estimate."
    if rule:
        text += (" Stopping rule: its statistic comes first, with the threshold dashed "
                 "(estimate ± target: the point stops at the first checkpoint where the "
                 "interval fits inside it) and the n where the point stopped dotted; the last "
                 "panel shows the CI half-width against n with the target and the "
                 "checkpoints.")
    return text + ctx.where


FIGURE = ReportFigure(
    key="convergence",
    title="Monte Carlo convergence",
    caption=_caption,
    data=convergence_data,
    draw=fig_convergence,
)

__all__ = ["FIGURE", "TRAIN_COLOR", "ConvergenceArtists", "convergence_data", "fig_convergence"]
