"""The regime map of a (disorder x coupling) sweep with its landmarks: two panels of
:func:`~pipeline.report.figures.regime_map.fig_regime_map` (P(strong), mean gamma N of mode
1) marked with the paper's train, the line sigma = R, sigma_c and the infinite chain's
crossing. Drawn by ``pipeline regime-map STORE --png PATH`` from the table of
:func:`pipeline.cases.regime_map.regime_table`; not part of :func:`build_report`'s page (no
``FIGURE`` here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from pipeline.codes import FloatArray
from pipeline.report._common import FigureArtists
from pipeline.report.figures.regime_map import RegimeMapArtists, fig_regime_map


class RegimeMapMarkedArtists(FigureArtists):
    """What :func:`fig_regime_map_marked` returns: ``maps``, each panel's
    :func:`~pipeline.report.figures.regime_map.fig_regime_map` result."""

    maps: list[RegimeMapArtists]


def fig_regime_map_marked(table: xr.Dataset, summary: xr.Dataset, *,
                          path: str | Path | None = None) -> RegimeMapMarkedArtists:
    """Two heatmaps (P(strong), mean gamma N of the table's mode) over (disorder, coupling),
    each with the paper's train (star), the line sigma = R (dashed), sigma_c where
    P(strong) = 0.5 (white dots) and where the infinite chain's gamma N reaches the strong
    threshold (red triangles).

    Parameters
    ----------
    table : xarray.Dataset
        :func:`pipeline.cases.regime_map.regime_table` (``R``, ``sigma_c``,
        ``chain_sigma_c``, ``paper_train``, ``n``; attrs ``disorder_dim``, ``coupling_dim``,
        ``mode``, ``study_name``).
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the same store.
    path : str or Path or None
        Also save the figure here (PNG at 110 dpi).

    Returns
    -------
    RegimeMapMarkedArtists
        ``axes`` (the two panels), ``maps`` (what each panel's
        :func:`~pipeline.report.figures.regime_map.fig_regime_map` returned).
    """
    xd, yd = table.attrs["disorder_dim"], table.attrs["coupling_dim"]
    mode = int(table.attrs["mode"])
    fig = Figure(figsize=(13.5, 6.2), layout="constrained")
    axes = fig.subplots(1, 2)
    xs = np.log(np.asarray(table[xd].values, dtype=float))

    def xpos(sig: FloatArray) -> FloatArray:  # index coordinates of the heatmap (cell centres)
        return np.asarray(np.interp(np.log(sig), xs, np.arange(xs.size)) + 0.5)

    chain_c = np.asarray(table["chain_sigma_c"].values, dtype=float)
    level = float(table["chain_sigma_c"].attrs["level"])
    paper = np.argwhere(np.asarray(table["paper_train"].values, dtype=bool))
    maps = []
    for ax, stat in zip(axes, ("strong_probability", "gamma_n_mean"), strict=True):
        maps.append(fig_regime_map(summary, ax, statistic=stat, mode=mode, x=xd, y=yd))
        yy = np.arange(table.sizes[yd]) + 0.5
        R = np.asarray(table["R"].values, dtype=float)
        inside = (R >= np.exp(xs[0])) & (R <= np.exp(xs[-1]))
        ax.plot(xpos(R)[inside], yy[inside], "--", color="cyan", lw=1.5,
                label="σ = R (effective coupling)")
        sc = np.asarray(table["sigma_c"].values, dtype=float)
        ok = np.isfinite(sc)
        ax.plot(xpos(sc[ok]), yy[ok], "o", mfc="white", mec="black", ms=6,
                label="P(strong) = 0.5 (sigma_c)")
        ok = np.isfinite(chain_c)
        if ok.any():
            ax.plot(xpos(chain_c[ok]), yy[ok], "r^", ms=5,
                    label=f"infinite chain γN = {level:g}")
        for i, j in paper[:1]:
            ax.plot(i + 0.5, j + 0.5, marker="*", ms=18, mfc="none", mec="red", mew=2,
                    label="paper's train")
        ax.tick_params(axis="x", labelrotation=45)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2,
                  facecolor="0.75")
    fig.suptitle(f"{table.attrs.get('study_name', '')}: mode {mode}, "
                 f"{int(np.min(table['n'].values))} realizations per cell", fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=110)
    return {"axes": list(axes), "maps": maps}


__all__ = ["RegimeMapMarkedArtists", "fig_regime_map_marked"]
