"""Mode shapes drawn as the paper does (Figs 6-14, 16, 18) and Argand diagrams (Figs 15, 17)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D

from pipeline.dynamics.flow_modes import mode_shapes_at_speed
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureUnavailable,
    at_point,
    axes_list,
    completed_realizations,
    default_point,
    mode_color,
    need,
)
from pipeline.results.store import ordered_parameters, realization_parameters

SAMPLE_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd")


def _normalised(ends: np.ndarray) -> np.ndarray:
    peak = np.max(np.abs(ends))
    return ends / peak if peak > 0 else ends


def draw_train_shape(ax: Axes, ends: np.ndarray, *, color: str, filled: bool, marker: str = "o",
                     label: str | None = None, linestyle: str = "-") -> LineCollection:
    """One mode of one train: car j is a segment from (j - 1, front end) to (j, back end),
    the ends marked (open or filled symbols). ``ends`` (N, 2). Returns the segments."""
    n = ends.shape[0]
    x0 = np.arange(n, dtype=float)
    segs = np.stack([np.c_[x0, ends[:, 0]], np.c_[x0 + 1, ends[:, 1]]], axis=1)
    lc = LineCollection(list(segs), colors=color, linewidths=1.3, linestyles=linestyle,
                        zorder=2)
    ax.add_collection(lc)
    face = color if filled else "white"
    xs, ys = np.r_[x0, x0 + 1], np.r_[ends[:, 0], ends[:, 1]]
    if marker == "x":  # unfilled marker: colour via c=
        ax.scatter(xs, ys, s=16, marker=marker, c=color, linewidths=0.9, zorder=3)
    else:
        ax.scatter(xs, ys, s=16, marker=marker, facecolors=face, edgecolors=color,
                   linewidths=0.9, zorder=3)
    if label:
        ax.plot([], [], color=color, marker=marker, markerfacecolor=face, linestyle=linestyle,
                label=label)
    return lc


def fig_mode_shapes(ds: xr.Dataset, ax: Axes | Sequence[Axes] | None = None, *,
                    modes: Sequence[int] = (1, 2, 3), realizations: Sequence[int] | None = None,
                    n_samples: int = 1, u: float = 0.0,
                    point: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Lowest modes of the ordered train (open circles) and of sample disordered realizations
    (filled circles; crosses at u > 0), one axes per mode, each car a segment between its
    front and back end displacements, every shape scaled to a peak of 1.

    At u = 0 the stored shapes are drawn; at u > 0 the trains are rebuilt from the stored
    disorder factors and their modes tracked to u (:func:`pipeline.dynamics.flow_modes.
    mode_shapes_at_speed`). Returns ``axes``, ``segments`` {mode: [LineCollection, ...]}
    (ordered first, then one per realization), ``realizations``.
    """
    pt = default_point(ds) if point is None else dict(point)
    d = at_point(ds, pt)
    need(d, "mode_shape", "ordered_mode_shape")
    modes = [int(m) for m in modes if int(m) in d["mode"].values]
    reals = list(realizations) if realizations is not None else (
        completed_realizations(d)[:n_samples])
    if not reals:
        raise FigureUnavailable("no completed realization to draw")
    axs = axes_list(ax, len(modes), figsize=(7.0, 2.3 * len(modes)), sharex=True)
    if u > 0:
        top = max(modes)
        ordered_u, ordered_f = mode_shapes_at_speed(ordered_parameters(ds, pt), u, top)
        flow = [mode_shapes_at_speed(realization_parameters(ds, pt, r), u, top) for r in reals]
    segments: dict[int, list[LineCollection]] = {}
    n_cars = d.sizes["car"]
    for a, m in zip(axs, modes, strict=True):
        segs = []
        if u > 0:
            o = _normalised(ordered_u[m - 1])
            segs.append(draw_train_shape(a, o, color=ORDERED_COLOR, filled=False,
                                         linestyle="--", label=f"ordered, u = {u:g}"))
            freqs = [ordered_f[m - 1]] + [f[1][m - 1] for f in flow]
        else:
            o = _normalised(d["ordered_mode_shape"].sel(mode=m).values)
            segs.append(draw_train_shape(a, o, color=ORDERED_COLOR, filled=False,
                                         linestyle="--", label="ordered"))
            freqs = [float(d["ordered_frequency"].sel(mode=m))] if "ordered_frequency" in d \
                else []
            if "frequency" in d:
                freqs += [float(d["frequency"].sel(mode=m).isel(realization=r)) for r in reals]
        for k, r in enumerate(reals):
            color = SAMPLE_COLORS[k % len(SAMPLE_COLORS)]
            if u > 0:
                e = _normalised(flow[k][0][m - 1])
                lab = f"realization {r}, u = {u:g}"
                segs.append(draw_train_shape(a, e, color=color, filled=True, marker="x",
                                             label=lab))
            else:
                e = _normalised(d["mode_shape"].sel(mode=m).isel(realization=r).values)
                segs.append(draw_train_shape(a, e, color=color, filled=True,
                                             label=f"realization {r}"))
        segments[m] = segs
        a.axhline(0.0, color="0.6", linewidth=0.6, zorder=1)
        a.set_xlim(0, n_cars)
        a.set_ylim(-1.2, 1.2)
        a.set_xticks(np.arange(n_cars) + 0.5, [str(j) for j in range(1, n_cars + 1)],
                     fontsize=7)
        what = "Im λ" if u > 0 else "ω"
        names = ["ordered"] + [f"r{r}" for r in reals]
        ftxt = ", ".join(f"{n} {f:.4f}" for n, f in zip(names, freqs, strict=False))
        a.set_title(f"Mode {m}    {what}: {ftxt}", fontsize=9, loc="left")
        a.set_ylabel("end displacement\n(peak = 1)", fontsize=8)
    axs[-1].set_xlabel("car (1 = leading car); each segment spans one car, front to back")
    axs[-1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.28),
                   ncols=1 + len(reals), frameon=False)
    return {"axes": axs, "segments": segments, "realizations": reals, "u": u}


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
               point: Mapping[str, Any] | None = None, dot_every: float = 1.0
               ) -> dict[str, Any]:
    """Argand diagram (Re lambda, Im lambda) of the lowest modes' eigenvalues along u: ordered
    train dashed, sample disordered realizations solid, one colour per mode; dots every
    ``dot_every`` in u; stars where a branch crosses into Re lambda > 0 (onsets, annotated
    with u). Only the upper half plane (Im >= 0) is drawn.

    Returns ``axes``, ``lines`` {(label, mode): Line2D}, ``onsets`` [(label, mode, u, Im)].
    """
    d = at_point(ds, point)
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
