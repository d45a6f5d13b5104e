"""Weak and strong localization side by side: per value of the first sweep dim, the
probability of each localization class per mode (stacked) and one mode shape of its usual
class."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.container import BarContainer
from matplotlib.patches import Patch

from pipeline import results
from pipeline.report._common import (
    ORDERED_COLOR,
    FigureArtists,
    mode_color,
    new_axes,
    tick_labels,
)
from pipeline.report.figures.mode_shapes import draw_train_shape
from pipeline.report.registry import FigureContext, ReportFigure

#: The classes' colours (not modes' colours: these are the three localization classes).
CLASS_COLORS = {"strong": "#7f2704", "weak": "#fd8d3c", "extended": "#c6dbef"}


class ClassesSideBySideArtists(FigureArtists):
    """What :func:`fig_classes_side_by_side` returns, each keyed by side."""

    bars: dict[str, list[BarContainer]]
    verdicts: dict[str, str]
    shapes: dict[str, LineCollection]


def _verdict(p: np.ndarray, labels: Sequence[str]) -> str:
    """'mostly strongly localized' from the mean class probabilities over the modes."""
    mean = np.nanmean(p, axis=0)
    top = str(labels[int(np.nanargmax(mean))])
    word = {"strong": "strongly localized", "weak": "weakly localized"}.get(top, "extended")
    return f"mostly {word} ({mean.max():.0%} of modes)"


def fig_classes_side_by_side(data: xr.Dataset, ax: Sequence[Axes] | None = None
                             ) -> ClassesSideBySideArtists:
    """Top row: P(class) per mode stacked (strong, weak, extended), one axes per value of the
    sweep dim; bottom row: one mode shape there (the mode weak at one value and strong at
    another most clearly, in a realization of its usual class, in the mode's colour; the
    ordered train dashed black).

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.localization_sides`.
    ax : sequence of Axes or None
        2 x sides axes, row by row (None: a new figure).

    Returns
    -------
    ClassesSideBySideArtists
        ``axes``, ``bars`` {side: [BarContainer per class]}, ``verdicts`` {side: text},
        ``shapes`` {side: LineCollection}.
    """
    sides = [str(s) for s in data["side"].values]
    k = len(sides)
    axes = list(ax) if ax is not None else new_axes(2 * k, ncols=k, figsize=(4.6 * k, 6.2))
    top, bottom = axes[:k], axes[k:]
    labels = [str(c) for c in data["localization_class"].values]
    modes = data["mode"].values.astype(int)
    m_shape = int(data.attrs["shape_mode"])
    bars: dict[str, list[BarContainer]] = {}
    verdicts: dict[str, str] = {}
    shapes: dict[str, LineCollection] = {}
    for i, side in enumerate(sides):
        a = top[i]
        p = data["probability"].isel(side=i).values  # (mode, class)
        base = np.zeros(modes.size)
        bars[side] = []
        for j, c in enumerate(labels):
            bars[side].append(a.bar(modes, p[:, j], bottom=base, width=0.8,
                                    color=CLASS_COLORS.get(c, "0.7"), edgecolor="white",
                                    linewidth=0.4, label=c))
            base += np.nan_to_num(p[:, j])
        verdicts[side] = _verdict(p, labels)
        a.set_title(f"{side}: {verdicts[side]}", fontsize=9, loc="left")
        a.set_ylim(0, 1.16)  # the band above 1 holds the class legend
        a.set_yticks(np.linspace(0, 1, 6))
        a.set_xticks([int(modes[t - 1]) for t in tick_labels(modes.size)])
        a.set_xlabel("mode")
        if i == 0:
            a.set_ylabel("probability of the class")
        a.axvline(m_shape, color="0.2", linewidth=0.8, linestyle=":")
        b = bottom[i]
        n = (int(data["shape_n_cars"].values[i]) if "shape_n_cars" in data
             else int(data.attrs["n_cars"]))  # the side's own cars (a length sweep pads)
        shape = data["shape"].isel(side=i).values[:n]
        shapes[side] = draw_train_shape(
            b, shape / np.nanmax(np.abs(shape)), color=mode_color(m_shape), filled=True,
            label=f"realization {int(data['shape_realization'].values[i])}")
        ordered = data["ordered_shape"].isel(side=i).values[:n]
        if np.isfinite(ordered).all() and np.abs(ordered).max() > 0:
            draw_train_shape(b, ordered / np.abs(ordered).max(), color=ORDERED_COLOR,
                             filled=False, linestyle="--", label="ordered train")
        b.axhline(0.0, color="0.6", linewidth=0.6, zorder=1)
        b.set_xlim(0, n)
        b.set_ylim(-1.1, 1.45)  # the band above 1 holds the legend
        b.set_yticks(np.linspace(-1, 1, 5))
        b.set_xlabel(f"{data.attrs['site']} position")
        if i == 0:
            b.set_ylabel(f"mode {m_shape}, end displacement (peak 1)")
        b.set_title(f"mode {m_shape}: {data['shape_class'].values[i]} "
                    f"(γN = {float(data['shape_gamma_n'].values[i]):.2g}, "
                    f"PR = {float(data['shape_pr'].values[i]):.2g})", fontsize=9, loc="left")
        b.legend(fontsize=7, loc="upper center", ncols=2, frameon=False)
    top[0].legend(handles=[Patch(color=CLASS_COLORS.get(c, "0.7"), label=c) for c in labels],
                  fontsize=7, loc="upper center", ncols=3, frameon=False)
    return {"axes": axes, "bars": bars, "verdicts": verdicts, "shapes": shapes}


def _caption(ctx: FigureContext) -> str:
    return ("Weak and strong localization side by side, one column per value of the first "
            "sweep dim. Top: the probability of each localization class per mode (strong: "
            "γN ≥ 8 or PR ≤ 0.15; weak: not strong but MAC with the ordered mode < 0.9; "
            "extended: the rest; docs/statistics.md). Bottom: the "
            "mode that is weakly localized in one column and strongly in another most clearly "
            "(dotted line above), in "
            "the first realization of the class it most often has there, beside the ordered "
            "train's (dashed).")


def _applies(ctx: FigureContext) -> bool:
    return bool(results.point_dims(ctx.ds))


FIGURE = ReportFigure(
    key="classes_side_by_side",
    title="Weak and strong localization side by side",
    caption=_caption,
    needs=("mode_shape", "localization_class"),
    data=lambda ctx: results.localization_sides(ctx.ds, ctx.summary),
    draw=fig_classes_side_by_side,
    applies=_applies,
)

__all__ = ["CLASS_COLORS", "FIGURE", "ClassesSideBySideArtists", "fig_classes_side_by_side"]
