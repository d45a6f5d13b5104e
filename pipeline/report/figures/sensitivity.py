"""Sensitivity study: the first-order and total Sobol indices of each output per car, with
their bootstrap intervals."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline import results
from pipeline.report._common import FigureArtists, axes_list
from pipeline.report.registry import FigureContext, ReportFigure

#: how the panels name the outputs
OUTPUT_WORDS = {"critical_speed": "critical speed u_cr",
                "localization_factor": "localization factor of mode 1"}


def fig_sensitivity(data: xr.Dataset) -> FigureArtists:
    """One panel per output: bars of S_i and S_Ti per element, with their intervals.

    Parameters
    ----------
    data : xarray.Dataset
        :func:`pipeline.results.sensitivity_data` of the store.

    Returns
    -------
    FigureArtists
        ``axes`` (one per output).
    """
    outputs = [str(o) for o in data["sobol_output"].values.tolist()]
    n = len(outputs)
    labels = [str(v) for v in data["label"].values.tolist()]
    d = len(labels)
    axs = axes_list(None, n, ncols=1, figsize=(max(6.4, 0.42 * d + 2.0), 3.2 * n))
    x = np.arange(d)
    conf = float(data.attrs.get("confidence", 0.95))
    for k, (ax, name) in enumerate(zip(axs, outputs, strict=True)):
        for j, (key, words, color) in enumerate((("first", "first-order S_i", "C0"),
                                                 ("total", "total S_Ti", "C3"))):
            v = data[key].values[k]
            ci = data[f"{key}_ci"].values[k]
            err = np.abs(np.vstack([v - ci[:, 0], ci[:, 1] - v]))
            ax.bar(x + (j - 0.5) * 0.38, v, width=0.38, yerr=np.nan_to_num(err), capsize=2,
                   color=color, label=words, error_kw={"lw": 0.8})
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_xticks(x)
        ax.set_xticklabels([lab.replace("car ", "") for lab in labels], fontsize=7)
        ax.set_xlabel("car" if all(lab.startswith("car ") for lab in labels) else "element")
        ax.set_ylabel("Sobol index")
        bad, capped = int(data["nonfinite"].values[k]), int(data["capped"].values[k])
        title = (f"{OUTPUT_WORDS.get(name, name)}: {conf:.0%} bootstrap intervals"
                 + (f"; {capped} rows stable up to u_max counted as u_max" if capped else "")
                 + (f" (not computed: {bad} rows without a finite value)" if bad else ""))
        ax.set_title(title, fontsize=9, loc="left")
        ax.legend(fontsize=7)
    return {"axes": axs}


def _applies(ctx: FigureContext) -> bool:
    return "sobol_total" in ctx.ds


FIGURE = ReportFigure(
    key="sensitivity",
    title="Global sensitivity: Sobol indices per car",
    caption=lambda ctx: (
        "First-order (S_i: the share of the output's variance that car i's factor explains "
        "alone) and total (S_Ti: the share it has a part in, with every interaction) Sobol "
        "indices of each output with respect to each car's disorder factor, from the "
        f"study's Saltelli design ({int(ctx.ds.attrs.get('n_realizations', 0))} trains), "
        "with bootstrap intervals of the base samples; tables/sensitivity.csv holds the "
        "values and the rank by S_Ti."),
    needs=("sobol_first", "sobol_total"),
    data=lambda ctx: results.sensitivity_data(ctx.ds),
    draw=fig_sensitivity,
    applies=_applies,
)

__all__ = ["FIGURE", "OUTPUT_WORDS", "fig_sensitivity"]
