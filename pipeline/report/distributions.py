"""Ensemble figures: critical-speed distribution, localization measures per mode, P(strong),
Monte Carlo convergence."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import seaborn as sns
import xarray as xr
from matplotlib.axes import Axes

from pipeline import results
from pipeline.localization.measures import STRONG_GAMMA_N, STRONG_PR, WEAK_MAC
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureUnavailable,
    at_point,
    axes_list,
    default_point,
    kmh_axis,
    mode_color,
    need,
    point_label,
)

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
    on the top axes. Returns ``axes``, ``ordered_lines``, ``ecdf``, ``categories``."""
    d = at_point(ds, point)
    need(d, "critical_speed")
    df, n = _speed_frame(d)
    if n == 0:
        raise FigureUnavailable("no completed realization with a critical speed")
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


def _measure_frame(d: xr.Dataset, modes: Sequence[int], max_points: int = 400) -> pd.DataFrame:
    done = results.completed(d).values
    rows = []
    for name in ("localization_factor", "participation_ratio", "mac_ordered"):
        if name not in d:
            continue
        v = d[name].sel(mode=list(modes)).values[done]  # (R_done, modes)
        for j, m in enumerate(modes):
            col = v[:, j]
            col = col[np.isfinite(col)][:max_points]
            rows.append(pd.DataFrame({"measure": name, "mode": m, "value": col}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(
        columns=["measure", "mode", "value"])


def fig_localization(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                     point: Mapping[str, Any] | None = None, modes: Sequence[int] | None = None
                     ) -> dict[str, Any]:
    """Distributions per mode of gamma, PR and MAC (box plots with the realizations as dots,
    up to 400 per mode), the ordered train's values as black diamonds and the class
    thresholds of pipeline.localization (STRONG_GAMMA_N, STRONG_PR, WEAK_MAC) as dotted lines.
    Returns ``axes`` (gamma, PR, MAC) and ``thresholds`` {measure: Line2D}."""
    d = at_point(ds, point)
    need(d, "localization_factor", "participation_ratio", "mac_ordered")
    all_modes = [int(m) for m in d["mode"].values]
    modes = list(modes) if modes is not None else all_modes[:8]
    df = _measure_frame(d, modes)
    if df.empty:
        raise FigureUnavailable("no completed realization")
    axs = axes_list(ax, 3, ncols=3, figsize=(12.0, 3.6))
    n_cars = d.sizes["car"]
    spec = {
        "localization_factor": ("γ (per car)", STRONG_GAMMA_N / n_cars,
                                f"γN = {STRONG_GAMMA_N:g}: strong", "ordered_localization_factor"),
        "participation_ratio": ("participation ratio PR", STRONG_PR,
                                f"PR = {STRONG_PR:g}: strong", "ordered_participation_ratio"),
        "mac_ordered": ("MAC with the ordered mode", WEAK_MAC, f"MAC = {WEAK_MAC:g}: weak",
                        None),
    }
    pal = {m: mode_color(m) for m in modes}
    thresholds = {}
    for a, (name, (label, thr, thr_label, ordered)) in zip(axs, spec.items(), strict=True):
        sub = df[df["measure"] == name]
        if not sub.empty:
            groups = [sub.loc[sub["mode"] == m, "value"].to_numpy() for m in modes]
            keep = [i for i, g in enumerate(groups) if g.size]
            bp = a.boxplot([groups[i] for i in keep], positions=keep, widths=0.55,
                           patch_artist=True, showfliers=False,
                           medianprops={"color": "0.2"})
            for i, box in zip(keep, bp["boxes"], strict=True):
                box.set_facecolor(pal[modes[i]])
                box.set_alpha(0.35)
            sns.stripplot(data=sub, x="mode", y="value", hue="mode", palette=pal, order=modes,
                          hue_order=modes, ax=a, size=2.5, alpha=0.6, jitter=0.2,
                          legend=False)
        thresholds[name] = a.axhline(thr, color="0.35", linestyle=":", linewidth=1.2,
                                     label=thr_label)
        if ordered is not None and ordered in d:
            vals = d[ordered].sel(mode=modes).values
            a.plot(np.arange(len(modes)), vals, linestyle="none", marker="D", markersize=5,
                   color=ORDERED_COLOR, label="ordered train")
        elif name == "mac_ordered":
            a.plot(np.arange(len(modes)), np.ones(len(modes)), linestyle="none", marker="D",
                   markersize=5, color=ORDERED_COLOR, label="ordered train")
        a.set_xticks(np.arange(len(modes)), [str(m) for m in modes])
        a.set_xlim(-0.6, len(modes) - 0.4)
        a.set_xlabel("mode")
        a.set_ylabel(label)
        a.legend(fontsize=7, loc="best")
    axs[1].set_ylim(0, 1.05)
    axs[2].set_ylim(-0.02, 1.05)
    top = axs[0].get_ylim()[1]
    axs[0].set_ylim(-0.03 * top, top)
    return {"axes": axs, "thresholds": thresholds, "modes": modes}


def fig_strong_probability(ds: xr.Dataset, ax: Axes | None = None, *,
                           summary: xr.Dataset | None = None,
                           point: Mapping[str, Any] | None = None,
                           max_series: int = 6) -> dict[str, Any]:
    """P(strong localization) per mode with Wilson confidence intervals; with a sweep, one
    series per value of the first sweep dim (the other dims at the shown point).
    Returns ``axes``, ``errorbars`` [(label, ErrorbarContainer)]."""
    need(ds, "localization_class")
    s = summary if summary is not None else results.summarize(ds)
    sweep = results.sweep_dims(ds)
    (a,) = axes_list(ax, 1, figsize=(6.4, 3.6))
    pt = default_point(ds) if point is None else dict(point)
    series: list[tuple[str, xr.Dataset]] = []
    if sweep:
        first, rest = sweep[0], {k: v for k, v in pt.items() if k != sweep[0]}
        sub = at_point(s, rest)
        for v in sub[first].values[:max_series]:
            series.append((point_label({first: v}), sub.sel({first: v})))
    else:
        series.append(("disordered", s))
    bars = []
    k = len(series)
    for i, (label, si) in enumerate(series):
        p = si["strong_probability"]
        ci = si["strong_probability_ci"]
        modes = p["mode"].values
        x = modes + (i - (k - 1) / 2) * (0.6 / max(k, 1))
        yerr = np.abs(np.vstack([p.values - ci.sel(bound="lower").values,
                                 ci.sel(bound="upper").values - p.values]))
        eb = a.errorbar(x, p.values, yerr=yerr, marker="o", capsize=3, linestyle="-",
                        linewidth=1, label=label)
        bars.append((label, eb))
    a.set_xticks(s["mode"].values)
    a.set_xlabel("mode")
    a.set_ylabel("P(strong localization)")
    a.set_ylim(-0.03, 1.03)
    conf = s.attrs.get("confidence", 0.95)
    rest = {k: v for k, v in pt.items() if sweep and k != sweep[0]}
    a.set_title(f"with {conf:.0%} Wilson intervals" + (f"; {point_label(rest)}" if rest else ""),
                fontsize=9, loc="left")
    a.legend(fontsize=7, loc="best")
    return {"axes": [a], "errorbars": bars}


DEFAULT_CONVERGENCE: tuple[tuple[str, int | None], ...] = (
    ("localization_factor_mean", 1), ("strong_probability", 1),
    ("critical_speed_mean", None), ("below_ordered_probability", None))

_CONV_LABELS = {
    "localization_factor_mean": "mean γ (per car)",
    "gamma_n_mean": "mean γN",
    "participation_ratio_mean": "mean PR",
    "mac_ordered_mean": "mean MAC",
    "frequency_mean": "mean ω",
    "strong_probability": "P(strong)",
    "critical_speed_mean": "mean u_cr (unstable ones)",
    "unstable_probability": "P(unstable below u_max)",
    "below_ordered_probability": "P(u_cr < ordered u_cr)",
}


def _stopping_panel(a: Axes, n: np.ndarray, ci: xr.DataArray, final: float,
                    rule: Mapping[str, Any], label: str) -> None:
    """CI half-width against n (log-log) with the stopping rule's target and checkpoints."""
    half = 0.5 * (ci.sel(bound="upper").values - ci.sel(bound="lower").values)
    ok = np.isfinite(half) & (half > 0)
    a.loglog(n[ok], half[ok], color="#1f4e79", linewidth=1.5, label="CI half-width")
    goal = float(rule["target"]) * (abs(final) if rule.get("relative") else 1.0)
    a.axhline(goal, color="#b03a2e", linestyle="--", linewidth=1,
              label=f"target {goal:.3g}" + (" (relative)" if rule.get("relative") else ""))
    every = int(rule.get("check_every") or 500)
    top = int(n[ok].max()) if ok.any() else every
    checks = np.arange(every, top + 1, every)
    if checks.size <= 60:
        at = np.interp(checks, n[ok], half[ok]) if ok.any() else checks * np.nan
        a.plot(checks, at, "o", color="#b03a2e", markersize=3, label="checkpoints")
    a.set_xlabel("completed realizations n")
    a.set_ylabel(f"half-width: {label}", fontsize=8)
    a.legend(fontsize=7, loc="best")


def fig_convergence(ds: xr.Dataset, ax: Sequence[Axes] | None = None, *,
                    statistics: Sequence[tuple[str, int | None]] | None = None,
                    point: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Running Monte Carlo estimates (line) with their confidence band against the number of
    completed realizations, one panel per (statistic, mode); statistics whose variables the
    store lacks are left out. A study with a stopping rule gets its statistic first, with the
    target half-width around the final estimate (dashed). Returns ``axes``, ``lines``
    {statistic: Line2D}."""
    d = at_point(ds, point)
    wanted = list(statistics) if statistics is not None else list(DEFAULT_CONVERGENCE)
    rule = results.study_attrs(ds).get("stopping") or None
    ruled = None if not isinstance(rule, Mapping) else (str(rule["statistic"]), rule.get("mode"))
    if ruled is not None and statistics is None:
        wanted = [ruled] + [w for w in wanted if w != ruled]
    needs = {"strong_probability": "localization_class", "critical_speed_mean":
             "critical_speed", "below_ordered_probability": "ordered_critical_speed",
             "unstable_probability": "critical_speed"}
    usable = []
    for name, mode in wanted:
        var = needs.get(name, name[: -len("_mean")] if name.endswith("_mean") else name)
        if var == "gamma_n":
            var = "localization_factor"
        if var in d:
            usable.append((name, mode))
    if not usable:
        raise FigureUnavailable("the store has none of the variables the statistics need")
    if not results.completed(d).any():
        raise FigureUnavailable("no completed realization")
    panels = len(usable) + (ruled in usable)
    axs = axes_list(ax, panels, ncols=2, figsize=(11.0, 3.0 * ((panels + 1) // 2)))
    half_ax = axs[len(usable)] if ruled in usable else None
    lines = {}
    factor = results.kmh_per_u(ds)
    for a, (name, mode) in zip(axs, usable, strict=False):
        c = results.convergence(d, name)
        est, ci = c["estimate"], c["ci"]
        if mode is not None and "mode" in est.dims:
            est, ci = est.sel(mode=mode), ci.sel(mode=mode)
        n = c["n"].values
        good = np.isfinite(est.values)
        (ln,) = a.plot(n[good], est.values[good], color="#1f4e79", linewidth=1.5,
                       label="running estimate")
        a.fill_between(n, ci.sel(bound="lower").values, ci.sel(bound="upper").values,
                       color="#1f4e79", alpha=0.18, linewidth=0,
                       label=f"{c.attrs['confidence']:.0%} CI")
        if good.any():
            a.axhline(est.values[good][-1], color="0.4", linestyle=":", linewidth=1)
        lab = _CONV_LABELS.get(name, name) + (f", mode {mode}" if mode is not None else "")
        if good.any() and ruled == (name, mode) and rule is not None and half_ax is not None:
            _stopping_panel(half_ax, n, ci, float(est.values[good][-1]), rule, lab)
        a.set_ylabel(lab, fontsize=8)
        a.set_xlabel("completed realizations n")
        if name == "critical_speed_mean":
            kmh_axis(a, factor, which="y", label="km/h")
        if name.endswith("probability"):
            a.set_ylim(-0.03, 1.03)
        lines[name if mode is None else f"{name}[{mode}]"] = ln
    axs[0].legend(fontsize=7, loc="best")
    return {"axes": axs, "lines": lines}
