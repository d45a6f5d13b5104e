"""Shared plotting helpers: axes without pyplot, mode colours, labels, the km/h axis, and the
exception a figure raises when the store cannot support it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pipeline import results

MODE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
               "#7f7f7f", "#bcbd22", "#17becf")
ORDERED_COLOR = "black"


class FigureUnavailable(results.DataUnavailable):
    """The store lacks what a figure needs (the message says what)."""


def need(ds: xr.Dataset, *names: str) -> None:
    """FigureUnavailable unless every variable in ``names`` is in ``ds``."""
    missing = [n for n in names if n not in ds]
    if missing:
        raise FigureUnavailable(f"the store has no {', '.join(missing)}")


def mode_color(mode: int) -> str:
    """The colour of a mode (1-based), the same in every figure."""
    return MODE_COLORS[(int(mode) - 1) % len(MODE_COLORS)]


def new_axes(n: int = 1, *, ncols: int = 1, figsize: tuple[float, float] | None = None,
             sharex: bool = False) -> list[Axes]:
    """``n`` axes on a fresh (pyplot-free) Figure, row-major."""
    nrows = int(np.ceil(n / ncols))
    fig = Figure(figsize=figsize or (6.4 * ncols, 3.2 * nrows), layout="constrained")
    axs = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False).ravel().tolist()
    for extra in axs[n:]:
        extra.remove()
    return axs[:n]


def axes_list(ax: Axes | Sequence[Axes] | None, n: int, **kw: Any) -> list[Axes]:
    """The caller's axes (one or a sequence of ``n``), or ``n`` new ones."""
    if ax is None:
        return new_axes(n, **kw)
    axs = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axs) != n:
        raise ValueError(f"ax: this figure draws on {n} axes, got {len(axs)}")
    return axs


def tick_labels(n: int, max_labels: int = 20) -> list[int]:
    """1-based positions to label among ``n`` cars or modes: all of them up to
    ``max_labels``, else 1 and the multiples of a round step (1, 2, 5 x 10^k)."""
    if n <= max_labels:
        return list(range(1, n + 1))
    step = next(s * 10**k for k in range(12) for s in (1, 2, 5) if n / (s * 10**k) <= max_labels)
    return [1] + list(range(step, n + 1, step))


def point_label(point: Mapping[str, Any]) -> str:
    """'dim = value, ...' of a sweep point."""
    return ", ".join(f"{k} = {v:g}" if isinstance(v, int | float | np.number) else f"{k} = {v}"
                     for k, v in point.items())


def kmh_axis(ax: Axes, factor: float, which: str = "x", label: str = "train speed U (km/h)"
             ) -> Any:
    """A secondary axis showing dimensionless speeds in km/h."""
    fns = (lambda u: np.asarray(u) * factor, lambda k: np.asarray(k) / factor)
    sec = ax.secondary_xaxis("top", functions=fns) if which == "x" else ax.secondary_yaxis(
        "right", functions=fns)
    sec.set_xlabel(label) if which == "x" else sec.set_ylabel(label)
    return sec


__all__ = ["MODE_COLORS", "ORDERED_COLOR", "FigureUnavailable", "axes_list", "kmh_axis",
           "mode_color", "need", "new_axes", "point_label", "tick_labels"]
