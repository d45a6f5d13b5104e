"""Distribution of the critical speed u_cr: histogram of its bulk by kind and mode of the first
instability, and its empirical CDF, the ordered train's value marked."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pipeline import results
from pipeline.codes import InstabilityKind
from pipeline.report._common import (
    GROUPED_FROM,
    ORDERED_COLOR,
    FigureArtists,
    axes_list,
    kmh_axis,
    mode_color,
)
from pipeline.report.registry import FigureContext, ReportFigure, has_flow

#: Divergence onsets are hatched in their mode's colour (flutter ones are plain).
KIND_HATCH = {int(InstabilityKind.FLUTTER): "", int(InstabilityKind.DIVERGENCE): "////"}


class CriticalSpeedArtists(FigureArtists):
    """What :func:`fig_critical_speed` returns (its Returns section says what each is)."""

    ordered_lines: list[Line2D]
    ecdf: Line2D
    categories: list[str]
    n: int
    failed: int
    outside: str


def fig_critical_speed(data: xr.Dataset, ax: Sequence[Axes] | None = None
                       ) -> CriticalSpeedArtists:
    """Distribution of the critical speed u_cr: (left) histogram of the bulk stacked by kind
    and onset mode (one colour per mode, divergence hatched), the realizations outside the
    bulk counted in a note; (right) the ECDF over all completed realizations (stable ones
    never reach it, so it tops out at P(unstable below u_max)), on the same range; the
    ordered train's u_cr marked on both, km/h on the top axes.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.critical_speed_histogram`.
    ax : sequence of two Axes or None
        Where to draw (None: a new figure).

    Returns
    -------
    CriticalSpeedArtists
        ``axes``, ``ordered_lines``, ``ecdf``, ``categories``, ``n``, ``failed`` (completed
        without a valid critical speed), ``outside`` (the note,
        "" when every value is in the bulk).
    """
    a0, a1 = axes_list(ax, 2, ncols=2, figsize=(11.0, 3.9))
    factor = float(data.attrs["kmh_per_u"])
    n, stable = int(data.attrs["n"]), int(data.attrs["stable"])
    edges = data["edges"].values
    counts = data["count"].values
    cats = [str(c) for c in data["category"].values]
    bottom = np.zeros(edges.size - 1)
    handles = []
    for i, cat in enumerate(cats):
        m, k = int(data["category_mode"].values[i]), int(data["category_kind"].values[i])
        hatch = KIND_HATCH.get(k, "..")
        a0.bar(edges[:-1], counts[i], width=np.diff(edges), bottom=bottom, align="edge",
               color=mode_color(m), edgecolor="white", linewidth=0.4, hatch=hatch)
        handles.append(Patch(facecolor=mode_color(m), hatch=hatch, edgecolor="white",
                             label=cat))
        bottom += counts[i]
    u_ord = float(data.attrs["ordered"])
    lo, hi = float(data.attrs["low"]), float(data.attrs["high"])
    pad = 0.02 * (hi - lo)
    lines = []
    for a in (a0, a1):
        if np.isfinite(u_ord):
            lines.append(a.axvline(u_ord, color=ORDERED_COLOR, linestyle="--", linewidth=1.4,
                                   label=f"ordered u_cr = {u_ord:.3f} ({u_ord * factor:.0f} km/h)"))
        a.set_xlim(lo - pad, hi + pad)
        a.set_xlabel("critical flow speed u_cr (dimensionless)")
        kmh_axis(a, factor)
    if np.isfinite(u_ord) and lo <= u_ord <= hi:
        a0.annotate("ordered", (u_ord, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(-3, -4), textcoords="offset points", rotation=90, ha="right",
                    va="top", fontsize=7)
    a0.legend(handles=handles, title="first instability", fontsize=7, title_fontsize=7,
              frameon=False, loc="upper right", ncols=2 if len(handles) > 5 else 1)
    below, above = int(data.attrs["below"]), int(data.attrs["above"])
    outside = ""
    if below or above:
        parts = ([f"{below} below {lo:.2f}"] if below else []) + (
            [f"{above} above {hi:.2f}"] if above else [])
        u_all = data["u"].values
        outside = (f"not shown: {' and '.join(parts)} (all u_cr within "
                   f"[{u_all[0]:.2f}, {u_all[-1]:.2f}])")
    a0.set_ylabel(f"realizations per bin ({np.diff(edges)[0]:.3g} wide)")
    failed = int(data.attrs.get("failed", 0))
    a0.set_title(f"u_cr of {n} realizations" + (f"; {stable} stable up to u_max" if stable
                                                 else "")
                 + (f"; {failed} failed (left out)" if failed else "")
                 + (f"\n{outside}" if outside else ""),
                 fontsize=9, loc="left")
    xs = data["u"].values
    y = np.arange(1, xs.size + 1) / n
    (ecdf,) = a1.step(np.r_[xs[:1], xs], np.r_[0.0, y], where="post", color="#333",
                      linewidth=1.5, label="disordered (ECDF)")
    a1.set_ylim(0, 1.02)
    a1.set_ylabel("P(u_cr ≤ u)")
    if np.isfinite(u_ord):
        below_ord = float(np.sum(xs < u_ord)) / n
        a1.set_title(f"P(u_cr < ordered) = {below_ord:.2f}", fontsize=9, loc="left")
    a1.legend(fontsize=7, loc="lower right")
    return {"axes": [a0, a1], "ordered_lines": lines, "ecdf": ecdf, "categories": cats,
            "n": n, "failed": failed, "outside": outside}


def _caption(ctx: FigureContext) -> str:
    return ("Left: histogram of the bulk of u_cr (within 3 interquartile ranges of the "
            "quartiles; the realizations beyond are counted in its title) stacked by the "
            "kind and mode of the first instability: one colour per mode, as in every figure, "
            f"modes {GROUPED_FROM} and higher in one, divergence hatched. Right: the empirical "
            "CDF over all completed realizations (realizations stable up to u_max keep it "
            "below 1). Dashed: the ordered train's u_cr. Top axes in km/h." + ctx.where)


def _data(ctx: FigureContext) -> xr.Dataset:
    return results.critical_speed_histogram(ctx.ds, ctx.point, group_from=GROUPED_FROM)


FIGURE = ReportFigure(
    key="critical_speed",
    title="Critical speed",
    caption=_caption,
    needs=("critical_speed",),
    data=_data,
    draw=fig_critical_speed,
    applies=has_flow,  # a model without flow has no loci and no critical speed
)

__all__ = ["FIGURE", "KIND_HATCH", "CriticalSpeedArtists", "fig_critical_speed"]
