"""Distribution of the critical speed u_cr: histogram by kind and mode of the first
instability, and its empirical CDF, the ordered train's value marked."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import seaborn as sns
import xarray as xr
from matplotlib.axes import Axes

from pipeline import results
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureUnavailable,
    axes_list,
    kmh_axis,
    mode_color,
    need,
)
from pipeline.report.registry import FigureContext, ReportFigure, has_flow, store_data

KIND_LABELS = {1: "flutter", 2: "divergence"}


def _speed_frame(d: xr.Dataset) -> tuple[pd.DataFrame, int]:
    """Completed realizations with a successful search: u_cr, kind, onset mode; and their count."""
    done = results.speed_valid(d, results.completed(d)).values
    u = d["critical_speed"].values[done]
    kind = d["instability_kind"].values[done] if "instability_kind" in d else np.ones(u.size)
    mode = d["instability_mode"].values[done] if "instability_mode" in d else np.zeros(u.size)
    ok = np.isfinite(u)
    df = pd.DataFrame({"u": u[ok], "kind": kind[ok].astype(int), "mode": mode[ok].astype(int)})
    df["onset"] = [f"{KIND_LABELS.get(k, 'other')}, mode {m}"
                   for k, m in zip(df["kind"], df["mode"], strict=True)]
    return df, int(done.sum())


def fig_critical_speed(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                       point: Mapping[str, Any] | None = None, bins: int | None = None
                       ) -> dict[str, Any]:
    """Distribution of the critical speed u_cr: (left) histogram stacked by instability kind and
    onset mode, (right) the ECDF over all completed realizations (stable ones never reach it,
    so it tops out at P(unstable below u_max)); the ordered train's u_cr marked on both, km/h
    on the top axes.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with ``critical_speed``.
    ax : sequence of two Axes or None
        Where to draw (None: a new figure).
    point : mapping or None
        The sweep point (None: :func:`pipeline.results.default_point`).
    bins : int or None
        Histogram bins (None: from the sample size).

    Returns
    -------
    dict
        ``axes``, ``ordered_lines``, ``ecdf``, ``categories``, ``n``.
    """
    d = results.at_point(ds, point)
    need(d, "critical_speed")
    df, n = _speed_frame(d)
    if n == 0:
        raise FigureUnavailable("no completed realization with a critical speed")
    if df.empty:  # nothing to histogram, and the ECDF would be 0 everywhere
        raise FigureUnavailable(f"none of the {n} completed realizations loses stability "
                                "below u_max (all stable up to it)")
    a0, a1 = axes_list(ax, 2, ncols=2, figsize=(11.0, 3.9))
    factor = results.kmh_per_u(ds)
    cats = sorted(df["onset"].unique(), key=lambda c: (c.startswith("div"), int(c.split()[-1])))
    palette = {c: mode_color(int(c.split()[-1])) for c in cats}
    if not df.empty:
        nb = bins or int(np.clip(np.sqrt(len(df)) * 2, 8, 40))
        sns.histplot(data=df, x="u", hue="onset", hue_order=cats, multiple="stack", bins=nb,
                     palette=palette, ax=a0, edgecolor="white", linewidth=0.5)
        if a0.get_legend() is not None:
            sns.move_legend(a0, "upper right", title="first instability", fontsize=7,
                            title_fontsize=7, frameon=False)
    u_ord = float(d["ordered_critical_speed"]) if "ordered_critical_speed" in d else np.nan
    lines = []
    for a in (a0, a1):
        if np.isfinite(u_ord):
            lines.append(a.axvline(u_ord, color=ORDERED_COLOR, linestyle="--", linewidth=1.4,
                                   label=f"ordered u_cr = {u_ord:.3f} ({u_ord * factor:.0f} km/h)"))
        a.set_xlabel("critical flow speed u_cr (dimensionless)")
        kmh_axis(a, factor)
    if np.isfinite(u_ord):
        a0.annotate("ordered", (u_ord, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(-3, -4), textcoords="offset points", rotation=90, ha="right",
                    va="top", fontsize=7)
    stable = n - len(df)
    a0.set_ylabel("realizations")
    a0.set_title(f"u_cr of {n} realizations" + (f"; {stable} stable up to u_max" if stable
                                                 else ""), fontsize=9, loc="left")
    xs = np.sort(df["u"].to_numpy())
    y = np.arange(1, xs.size + 1) / n
    (ecdf,) = a1.step(np.r_[xs[:1], xs], np.r_[0.0, y], where="post", color="#333",
                      linewidth=1.5, label="disordered (ECDF)")
    a1.set_ylim(0, 1.02)
    a1.set_ylabel("P(u_cr ≤ u)")
    if np.isfinite(u_ord):
        below = float(np.mean(np.r_[xs < u_ord, np.zeros(stable, bool)]))
        a1.set_title(f"P(u_cr < ordered) = {below:.2f}", fontsize=9, loc="left")
    a1.legend(fontsize=7, loc="lower right")
    return {"axes": [a0, a1], "ordered_lines": lines, "ecdf": ecdf, "categories": cats,
            "n": n}


def _caption(ctx: FigureContext) -> str:
    return ("Left: histogram of u_cr stacked by the kind and mode of the first "
            "instability. Right: its empirical CDF over all completed realizations "
            "(realizations stable up to u_max keep it below 1). Dashed: the ordered "
            "train's u_cr. Top axes in km/h." + ctx.where)


FIGURE = ReportFigure(
    key="critical_speed",
    title="Critical speed",
    caption=_caption,
    needs=("critical_speed",),
    data=store_data,
    draw=fig_critical_speed,
    applies=has_flow,  # a model without flow has no loci and no critical speed
)

__all__ = ["FIGURE", "fig_critical_speed"]
