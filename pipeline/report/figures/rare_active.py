"""Active-learning rare-event store: the rounds' estimates and classification error, the
critical speeds the rounds searched, the disorder pattern given the event with its spread and
the most probable failing sample, and each car's importance for the event."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.report._common import FigureArtists, axes_list
from pipeline.report.registry import FigureContext, ReportFigure


def fig_rare_active(data: xr.Dataset) -> FigureArtists:
    """Four panels of an active-learning store.

    Parameters
    ----------
    data : xarray.Dataset
        The store (its ``round_*``, ``sample_*`` and ``event_*`` variables).

    Returns
    -------
    FigureArtists
        ``axes`` (rounds, searches, pattern, importance).
    """
    a, b, c, d = axes_list(None, 4, ncols=2, figsize=(10.0, 6.6))
    n = int(np.count_nonzero(np.isfinite(data["sample_z"].values[:, 0, 0])))
    rounds = np.arange(n)
    thr = float(data.attrs["threshold"])
    ps = data["round_probability"].values[:n]
    ok = np.isfinite(ps) & (ps > 0)
    a.semilogy(rounds[ok], ps[ok], "o-", label="P_s of the round's surrogate (correction "
               "rounds: P_eps x alpha so far)")
    stage = data["round_stage"].values[:n] if "round_stage" in data else np.zeros(n)
    if (stage == 1).any():
        a.axvspan(float(np.argmax(stage == 1)) - 0.5, n - 0.5, color="C1", alpha=0.12,
                  label="correction stage")
    p = float(data["event_probability"])
    if np.isfinite(p) and p > 0:
        lo, hi = (float(x) for x in data["event_probability_ci"].values)
        a.errorbar([n - 1 + 0.3], [p], yerr=[[p - lo], [hi - p]], fmt="s", color="C3",
                   capsize=4, label="estimate, interval (sampling + classification)")
        a.set_title(f"P = {p:.3g} [{lo:.2g}, {hi:.2g}], CoV {float(data['event_cov']):.2f} "
                    f"(classification {float(data['event_cov_classification']):.2f})\n"
                    f"{int(data['model_evaluations'])} critical-speed searches",
                    fontsize=8, loc="left")
    a.set_xlabel("round")
    a.set_ylabel("probability")
    a.legend(fontsize=7, loc="lower left")
    a2 = a.twinx()
    dc = data["round_cov_classification"].values[:n]
    a2.semilogy(rounds[np.isfinite(dc)], dc[np.isfinite(dc)], "x:", color="C2")
    a2.set_ylabel("delta_c (x)", color="C2")
    u = data["sample_critical_speed"].values[:n]
    for r in range(n):
        b.plot(np.full(u.shape[1], r), u[r], ".", color="C0", ms=3, alpha=0.5)
    b.axhline(thr, color="C3", ls="--", lw=1, label=f"event: u_cr < {thr:g}")
    b.set_xlabel("round (the first: the initial design)")
    b.set_ylabel("u_cr of the searched samples")
    b.legend(fontsize=7)
    m = data["event_disorder_mean"].values - 1.0
    sd = data["event_disorder_std"].values
    x = np.arange(1, m.size + 1)
    c.bar(x, 100 * m, color="C1", alpha=0.8, label="mean given the event")
    c.errorbar(x, 100 * m, yerr=100 * np.nan_to_num(sd), fmt="none", ecolor="0.3",
               capsize=2, label="+- std given the event")
    c.plot(x, 100 * (data["disorder_mean"].values - 1.0), "k_", ms=12, mew=2,
           label="unconditional mean")
    dz = data["event_design_factor"].values - 1.0
    if np.isfinite(dz).all():
        c.plot(x, 100 * dz, "D", color="C4", ms=4, label="most probable failing sample")
    c.set_xlabel("disordered element (car)")
    c.set_ylabel("delta [%]")
    c.legend(fontsize=7)
    shift = data["event_z_mean"].values
    d.bar(x, shift, color=np.where(shift < 0, "C0", "C3"))
    d.axhline(0.0, color="0.4", lw=1)
    d.set_xlabel("disordered element (car)")
    d.set_ylabel("E[z | event] (shift in standard space)")
    return {"axes": [a, a2, b, c, d]}


def _applies(ctx: FigureContext) -> bool:
    return (ctx.ds.attrs.get("store_kind") == "rare_event"
            and ctx.ds.attrs.get("method") == "active_learning")


FIGURE = ReportFigure(
    key="rare_active",
    title="Rare event: active learning",
    caption=("Top left: the probability P_s each round's Gaussian-process surrogate gives "
             "(subset simulation on it, the same streams every round, so that rounds differ "
             "only by the surrogate), its classification error delta_c (crosses, right axis) "
             "and the final estimate with its interval, which combines the sampling error and "
             "the surrogate's misclassified probability (docs/rare_events.md); in the "
             "shaded correction rounds the points are the corrected estimate P_eps x alpha "
             "and the crosses alpha's CoV, both from the true searches. Top right: "
             "the critical speeds of the samples each round searched. Bottom left: the "
             "disorder delta per car given the event (bars: mean, whiskers: standard "
             "deviation) against the unconditional mean, and the most probable failing "
             "sample found (diamonds). Bottom right: each car's importance for the event, "
             "the mean of its standard-normal variable given the event (0: the car does not "
             "matter; negative: a soft car)."),
    needs=("round_probability", "event_probability"),
    data=lambda ctx: ctx.ds,
    draw=fig_rare_active,
    applies=_applies,
    store_kind="rare_event",
)

__all__ = ["FIGURE", "fig_rare_active"]
