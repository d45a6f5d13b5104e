"""Rare-event store: level thresholds, probability by level with the final estimate and its
interval, the disorder pattern given the event per car, and the mode that flutters first."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline import results
from pipeline.report._common import FigureArtists, axes_list
from pipeline.report.registry import FigureContext, ReportFigure


def fig_rare_event(data: xr.Dataset) -> FigureArtists:
    """Four panels from :func:`pipeline.results.rare_event_data`.

    Parameters
    ----------
    data : xarray.Dataset
        The rare-event figure data.

    Returns
    -------
    FigureArtists
        ``axes`` (thresholds, probabilities, disorder pattern, modes).
    """
    a, b, c, d = axes_list(None, 4, ncols=2, figsize=(10.0, 6.6))
    lev = data["level"].values
    thr = float(data.attrs["threshold"])
    a.plot(lev, data["level_threshold"].values, "o-", label="level threshold b_k")
    a.axhline(thr, color="C3", ls="--", lw=1, label=f"event: u_cr < {thr:g}")
    if "ordered_critical_speed" in data and np.isfinite(float(data["ordered_critical_speed"])):
        a.axhline(float(data["ordered_critical_speed"]), color="0.4", ls=":", lw=1,
                  label="ordered train")
    a.set_xlabel("level")
    a.set_ylabel("u_cr threshold")
    a.set_xticks(lev)
    a.legend(fontsize=7)
    b.semilogy(lev, data["cumulative_probability"].values, "o-", label="P_k = p_0 ... p_k")
    p = float(data["event_probability"]) if "event_probability" in data else np.nan
    if np.isfinite(p) and p > 0:
        lo, hi = (float(x) for x in data["event_probability_ci"].values)
        conf = float(data.attrs.get("confidence", 0.95))
        stage = "importance_used" in data and int(data["importance_used"])
        b.errorbar([lev[-1]], [p], yerr=[[p - lo], [hi - p]], fmt="s", color="C3", capsize=4,
                   label=f"estimate{' (importance stage)' if stage else ''}, {conf:.0%} "
                   "interval")
        n_ev, n_mc = int(data["model_evaluations"]), float(data["plain_mc_evaluations"])
        b.set_title(f"P = {p:.3g} [{lo:.2g}, {hi:.2g}], CoV "
                    f"{float(data['event_cov_interval']):.2f}\n{n_ev} evaluations "
                    f"(plain MC: {n_mc:.2g})", fontsize=8, loc="left")
    b.set_xlabel("level")
    b.set_ylabel("probability")
    b.set_xticks(lev)
    b.legend(fontsize=7)
    if "event_disorder_mean" in data:
        m = data["event_disorder_mean"].values - 1.0
        se = data["event_disorder_se"].values
        x = np.arange(1, m.size + 1)
        c.bar(x, 100 * m, yerr=100 * np.nan_to_num(se), capsize=2, color="C1",
              label="given the event")
        c.plot(x, 100 * (data["disorder_mean"].values - 1.0), "k_", ms=12, mew=2,
               label="unconditional mean")
        c.axhline(0.0, color="0.4", lw=1, label="ordered train")
        c.set_xlabel("disordered element (car)")
        c.set_ylabel("mean delta [%]")
        c.legend(fontsize=7)
    if "event_mode_fraction" in data:
        f = data["event_mode_fraction"].values
        k = max(int(np.flatnonzero(f > 0).max()) + 1 if np.any(f > 0) else 1, 4)
        d.bar(np.arange(1, k + 1), f[:k], color="C2")
        d.set_xlabel("mode that loses stability first")
        d.set_ylabel("fraction of failing samples")
        d.set_xticks(np.arange(1, k + 1))
    return {"axes": [a, b, c, d]}


def _applies(ctx: FigureContext) -> bool:
    return ctx.ds.attrs.get("store_kind") == "rare_event"


FIGURE = ReportFigure(
    key="rare_event",
    title="Rare event: subset simulation",
    caption=("Top left: the level thresholds of u_cr (each level keeps the fraction p0 of its "
             "samples below it). Top right: the probability after each level and the final "
             "estimate with its interval (from the interval CoV, see docs/rare_events.md), "
             "with the model evaluations used and those plain Monte Carlo needs for the same "
             "CoV. Bottom left: the mean disorder delta per car given the event (bars, with "
             "lineage-clustered standard errors) against the unconditional mean and the "
             "ordered train. Bottom right: the mode that loses stability first in the "
             "failing samples."),
    needs=("level_threshold", "event_probability"),
    data=lambda ctx: results.rare_event_data(ctx.ds),
    draw=fig_rare_event,
    applies=_applies,
    store_kind="rare_event",
)

__all__ = ["FIGURE", "fig_rare_event"]
