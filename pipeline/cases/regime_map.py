"""Regime map of weak versus strong localization: disorder strength x coupling ratio.

Reads the store of a two-dimensional sweep study (``studies/regime_map_ltb.toml``,
``studies/regime_map_leb.toml``: relative k_f, k_b disorder of standard deviation ``sigma`` x
coupler shear stiffness ``k_eta`` / k_f) and gives per grid cell, for mode 1 (the lowest):
the mean gamma N, P(strong) with its 95 % Wilson interval, P(one of the lowest three modes
strong) (the Table 2 rule), the median frequency of mode 1, and the infinite chain's
gamma N at that frequency (:func:`pipeline.localization.infinite_chain_gamma`, computed here
rather than stored: ~0.1 s per cell). Per coupling value: the effective coupling ratio R of
the ordered train (:func:`effective_coupling`) and the disorder sigma_c at which P(strong)
crosses 0.5.

The report's heatmap (:func:`pipeline.report.maps.fig_regime_map`) draws the maps;
:func:`fig_regime_map_marked` adds the paper's train, the line sigma = R and sigma_c.
``pipeline report STORE`` also draws the heatmap; its infinite-chain figure takes uniform
disorder only, so for these truncated-normal studies the chain gamma lives here.

Command line: ``python -m pipeline.cases.regime_map STORE [--png PATH] [--no-chain]``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from pipeline import results, stats

FloatArray = NDArray[np.float64]

#: The paper's train: delta uniform on [0, 0.1] (standard deviation 0.1 / sqrt 12), k_eta / k_f
#: of the LTB; the LEB's rigid joints are k_eta -> infinity (the largest grid value).
PAPER_SIGMA = 0.1 / math.sqrt(12.0)
PAPER_K_ETA = {"LTB": 0.027762, "LEB": math.inf}
STRONG = 2
MODE = 1
N_LOWEST = 3


def effective_coupling(omega_1: ArrayLike, omega_2: ArrayLike, n_cars: int) -> FloatArray:
    """R of the equivalent mono-coupled chain from the ordered modes 1 and 2.

    Near the bottom of its pass band the ordered train (free ends) has
    omega_n^2 = omega_0^2 [1 + 2 R (1 - cos(n pi / N))], n = 0, 1, ...; so
    R = (omega_2^2 - omega_1^2) / (omega_1^2 2 (1 - cos(pi / N))). For weak couplers
    R = k_eta / (k_f + k_b)."""
    w1 = np.asarray(omega_1, dtype=float)
    w2 = np.asarray(omega_2, dtype=float)
    return np.asarray((w2**2 - w1**2) / (w1**2 * 2.0 * (1.0 - np.cos(np.pi / n_cars))))


class TruncatedNormalDelta:
    """delta normal (mean, sigma) truncated to [low, high], sampled by the engine's inverse CDF
    (:func:`pipeline.study.disorder.delta_from_uniform`); duck-types the chain's distributions
    (``sample(rng, n)``, ``std``)."""

    def __init__(self, mean: float, sigma: float, low: float, high: float) -> None:
        from pipeline.study.config import TruncatedNormal

        self.dist = TruncatedNormal(type="truncated_normal", mean=mean, sigma=sigma, low=low,
                                    high=high)

    def sample(self, rng: np.random.Generator, n: int) -> FloatArray:
        from pipeline.study.disorder import delta_from_uniform

        u = rng.random(n) + 2.0**-54
        return np.asarray(delta_from_uniform(self.dist, u))

    @property
    def std(self) -> float:
        return float(self.dist.sigma)


def _set(node: Any, path: str, value: float) -> None:
    parts = path.replace("]", "").replace("[", ".").split(".")
    for key in parts[:-1]:
        node = node[int(key)] if key.isdigit() else node[key]
    node[parts[-1]] = value


def point_disorder(ds: xr.Dataset, point: Mapping[str, float]) -> dict[str, Any]:
    """The infinite chain's disorder spec {property: distribution} at one sweep point."""
    from pipeline.localization import chain

    study = results.study_attrs(ds)
    entries = [dict(e, distribution=dict(e.get("distribution", {})))
               for e in study.get("disorder", [])]
    holder = {"disorder": entries}
    for dim, value in point.items():
        paths = ds[dim].attrs.get("study_path", [])
        for p in paths if isinstance(paths, list) else []:
            if str(p).startswith("disorder"):
                _set(holder, str(p), float(value))
    spec: dict[str, Any] = {}
    for e in entries:
        if e.get("kind") != "distributed":
            raise ValueError("local disorder has no infinite-chain counterpart")
        d = e["distribution"]
        props = tuple(e.get("properties", ()))
        names = ("k_fb",) if set(props) == {"k_f", "k_b"} else props
        if d["type"] == "uniform":
            dist: Any = chain.Uniform(float(d["low"]), float(d["high"]))
        elif d["type"] == "truncated_normal":
            dist = TruncatedNormalDelta(float(d.get("mean", 0.0)), float(d["sigma"]),
                                        float(d["low"]), float(d["high"]))
        else:
            raise ValueError(f"no infinite-chain sampler for {d['type']!r} disorder")
        for name in names:
            spec[name] = dist
    return spec


def _dims(ds: xr.Dataset) -> tuple[str, str]:
    """(disorder dim, coupling dim) of a two-dimensional sweep."""
    sweep = results.sweep_dims(ds)
    if len(sweep) != 2:
        raise ValueError(f"a regime map needs two sweep dims, the store has {list(sweep)}")
    def is_disorder(d: str) -> bool:
        paths = ds[d].attrs.get("study_path", [])
        return any(str(p).startswith("disorder") for p in paths)
    dis = [d for d in sweep if is_disorder(d)]
    if len(dis) != 1:
        raise ValueError("a regime map needs exactly one sweep dim over the disorder")
    return dis[0], next(d for d in sweep if d != dis[0])


def regime_table(ds: xr.Dataset, *, chain: bool = True, n_cells: int = 4000,
                 n_chains: int = 4, seed: int = 0) -> xr.Dataset:
    """Per (disorder, coupling) cell: ``n``, ``gamma_n_mean`` (mode 1), ``p_strong`` (mode 1)
    with ``p_strong_lo`` / ``_hi`` (95 % Wilson), ``p_strong_any3``, ``omega_median`` (mode 1),
    ``chain_gamma_n`` (+ ``_err``; NaN without ``chain``); per coupling ``R`` (ordered train)."""
    from pipeline.results.store import ordered_parameters

    xd, yd = _dims(ds)
    done = np.asarray(results.completed(ds).transpose(xd, yd, "realization").values, bool)
    cls = np.asarray(ds["localization_class"].transpose(xd, yd, "realization", "mode").values)
    gam = np.asarray(ds["localization_factor"].transpose(xd, yd, "realization", "mode").values,
                     dtype=float)
    w = np.asarray(ds["frequency"].transpose(xd, yd, "realization", "mode").values, float)
    n_cars = int(ds.sizes["car"])
    n = done.sum(-1)
    s1 = ((cls[..., MODE - 1] == STRONG) & done).sum(-1)
    s3 = (np.any(cls[..., :N_LOWEST] == STRONG, axis=-1) & done).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        p1 = s1 / n
        p3 = s3 / n
        gn = np.where(done, gam[..., MODE - 1] * n_cars, np.nan)
        gmean = np.nansum(gn, -1) / n
    lo, hi = stats.wilson_interval(s1, n)
    wmed = np.full(n.shape, np.nan)
    for idx in np.ndindex(n.shape):
        if n[idx]:
            wmed[idx] = float(np.median(w[idx][done[idx], MODE - 1]))
    wo = np.asarray(ds["ordered_frequency"].transpose(xd, yd, "mode").values, float)
    R = effective_coupling(wo[0, :, 0], wo[0, :, 1], n_cars)
    cg = np.full(n.shape, np.nan)
    ce = np.full(n.shape, np.nan)
    if chain:
        from pipeline.localization import infinite_chain_gamma

        xs, ys = ds[xd].values, ds[yd].values
        for i, j in np.ndindex(n.shape):
            if not np.isfinite(wmed[i, j]):
                continue
            pt = {xd: float(xs[i]), yd: float(ys[j])}
            base = ordered_parameters(ds, pt)
            res = infinite_chain_gamma(base, [wmed[i, j]], point_disorder(ds, pt),
                                       n_cells=n_cells, n_chains=n_chains, seed=seed)
            cg[i, j] = float(res.gamma[0]) * n_cars
            ce[i, j] = float(res.gamma_err[0]) * n_cars
    coords = {xd: ds[xd].values, yd: ds[yd].values}
    dims2 = (xd, yd)
    out = xr.Dataset(
        {
            "n": (dims2, n), "gamma_n_mean": (dims2, gmean), "p_strong": (dims2, p1),
            "p_strong_lo": (dims2, lo), "p_strong_hi": (dims2, hi),
            "p_strong_any3": (dims2, p3), "omega_median": (dims2, wmed),
            "chain_gamma_n": (dims2, cg), "chain_gamma_n_err": (dims2, ce),
            "R": ((yd,), R),
        },
        coords=coords,
        attrs={"disorder_dim": xd, "coupling_dim": yd, "mode": MODE, "n_cars": n_cars,
               "model": str(results.study_attrs(ds).get("model", {}).get("preset", "")),
               "study_name": str(ds.attrs.get("study_name", ""))},
    )
    out["sigma_c"] = ((yd,), transition(out[xd].values, out["p_strong"].values))
    out["sigma_c_over_R"] = out["sigma_c"] / out["R"]
    return out


def transition(sigma: ArrayLike, p: ArrayLike, level: float = 0.5) -> FloatArray:
    """Per column of ``p`` (disorder, coupling): the sigma where P(strong) first reaches
    ``level`` going up in sigma, by linear interpolation in log sigma (NaN if never crossed
    inside the grid; the grid's first sigma if already above)."""
    s = np.log(np.asarray(sigma, dtype=float))
    P = np.asarray(p, dtype=float)
    out = np.full(P.shape[1], np.nan)
    for j in range(P.shape[1]):
        col = P[:, j]
        if col[0] >= level:
            out[j] = math.nan
            continue
        for i in range(1, col.size):
            if col[i] >= level > col[i - 1]:
                t = (level - col[i - 1]) / (col[i] - col[i - 1])
                out[j] = math.exp(s[i - 1] + t * (s[i] - s[i - 1]))
                break
    return out


def _grid(title: str, t: xr.Dataset, values: FloatArray, fmt: str) -> list[str]:
    xd, yd = t.attrs["disorder_dim"], t.attrs["coupling_dim"]
    corner = f"{yd} / {xd}"
    head = f"{corner:>16} " + " ".join(f"{v:>7.3g}" for v in t[xd].values)
    lines = [title, head]
    for j, y in enumerate(t[yd].values):
        row = " ".join(("      -" if not np.isfinite(v) else format(v, fmt))
                       for v in values[:, j])
        lines.append(f"{y:>16.5g} {row}")
    return lines


def format_regime_map(t: xr.Dataset) -> str:
    """The maps (rows: coupling, columns: disorder) and the transition per coupling."""
    xd, yd = t.attrs["disorder_dim"], t.attrs["coupling_dim"]
    model = t.attrs.get("model", "")
    n = np.asarray(t["n"].values)
    lines = [f"{t.attrs.get('study_name', '')} ({model}): mode {t.attrs['mode']}, "
             f"{int(n.min())}-{int(n.max())} realizations per cell"]
    lines += _grid("P(strong), mode 1", t, t["p_strong"].values, "7.3f")
    lines += _grid("P(one of modes 1-3 strong) (Table 2 rule)", t, t["p_strong_any3"].values,
                   "7.3f")
    lines += _grid("mean gamma N, mode 1", t, t["gamma_n_mean"].values, "7.2f")
    if np.any(np.isfinite(t["chain_gamma_n"].values)):
        lines += _grid("infinite chain gamma N at the median omega of mode 1", t,
                       t["chain_gamma_n"].values, "7.2f")
    lines.append(f"transition (P(strong) of mode 1 = 0.5) per {yd}:")
    lines.append(f"{yd:>16} {'R':>9} {'sigma_c':>9} {'sigma_c/R':>9}")
    for j, y in enumerate(t[yd].values):
        r, sc = float(t["R"].values[j]), float(t["sigma_c"].values[j])
        if np.isfinite(sc):
            lines.append(f"{y:>16.5g} {r:>9.4g} {sc:>9.4g} {sc / r:>9.3g}")
        else:
            where = ("below the grid" if float(t["p_strong"].values[0, j]) >= 0.5
                     else "above the grid")
            lines.append(f"{y:>16.5g} {r:>9.4g} {where:>19}")
    ratio = np.asarray(t["sigma_c_over_R"].values, dtype=float)
    ok = ratio[np.isfinite(ratio)]
    if ok.size:
        lines.append(f"sigma_c / R: median {np.median(ok):.2f}, range {ok.min():.2f}-"
                     f"{ok.max():.2f} over {ok.size} coupling values")
    px, py = paper_cell(t)
    if px is not None and py is not None:
        i, j = px, py
        lines.append(
            f"paper's train ({xd} = {float(t[xd].values[i]):.5g}, {yd} = "
            f"{float(t[yd].values[j]):.5g}{' (rigid-joint limit)' if model == 'LEB' else ''}): "
            f"P(strong) = {float(t['p_strong'].values[i, j]):.3f} "
            f"[{float(t['p_strong_lo'].values[i, j]):.3f}, "
            f"{float(t['p_strong_hi'].values[i, j]):.3f}], mean gamma N = "
            f"{float(t['gamma_n_mean'].values[i, j]):.2f}, chain gamma N = "
            f"{float(t['chain_gamma_n'].values[i, j]):.2f}, sigma / R = "
            f"{float(t[xd].values[i]) / float(t['R'].values[j]):.2f}")
    return "\n".join(lines)


def paper_cell(t: xr.Dataset) -> tuple[int | None, int | None]:
    """Grid indices of the paper's train (nearest in log), or None when off the grid."""
    xd, yd = t.attrs["disorder_dim"], t.attrs["coupling_dim"]
    xs = np.asarray(t[xd].values, dtype=float)
    ys = np.asarray(t[yd].values, dtype=float)
    i = int(np.argmin(np.abs(np.log(xs / PAPER_SIGMA))))
    target = PAPER_K_ETA.get(str(t.attrs.get("model", "")), math.nan)
    j: int | None
    if math.isinf(target):
        j = int(np.argmax(ys))
    elif math.isnan(target):
        j = None
    else:
        j = int(np.argmin(np.abs(np.log(ys / target))))
        if abs(math.log(ys[j] / target)) > 0.01:
            j = None
    if abs(math.log(xs[i] / PAPER_SIGMA)) > 0.01:
        return None, j
    return i, j


def fig_regime_map_marked(ds: xr.Dataset, table: xr.Dataset, path: str | Path | None = None
                          ) -> Any:
    """Two panels from the report's :func:`~pipeline.report.maps.fig_regime_map`: P(strong) and
    mean gamma N of mode 1 over (disorder, coupling), each with the paper's train (star),
    the line sigma = R (dashed) and sigma_c where P(strong) = 0.5 (white dots); and the
    infinite chain's gamma N = 8 crossing (red). Saves to ``path`` when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.report import fig_regime_map

    xd, yd = table.attrs["disorder_dim"], table.attrs["coupling_dim"]
    fig, axes = plt.subplots(1, 2, figsize=(13.5, 6.2), constrained_layout=True)
    summary = results.summarize(ds)
    xs = np.log(np.asarray(table[xd].values, dtype=float))

    def xpos(sig: FloatArray) -> FloatArray:  # index coordinates of the heatmap (cell centres)
        return np.asarray(np.interp(np.log(sig), xs, np.arange(xs.size)) + 0.5)

    from pipeline.localization import STRONG_GAMMA_N

    chain_c = transition(table[xd].values, np.asarray(table["chain_gamma_n"].values),
                         level=STRONG_GAMMA_N)
    for ax, stat in zip(axes, ("strong_probability", "gamma_n_mean"), strict=True):
        fig_regime_map(summary, ax, statistic=stat, mode=MODE, x=xd, y=yd)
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
            ax.plot(xpos(chain_c[ok]), yy[ok], "r^", ms=5, label="infinite chain γN = 8")
        i, j = paper_cell(table)
        if i is not None and j is not None:
            ax.plot(i + 0.5, j + 0.5, marker="*", ms=18, mfc="none", mec="red", mew=2,
                    label="paper's train")
        ax.tick_params(axis="x", labelrotation=45)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2,
                  facecolor="0.75")
    fig.suptitle(f"{table.attrs.get('study_name', '')}: mode {MODE}, "
                 f"{int(np.min(table['n'].values))} realizations per cell", fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.cases.regime_map",
                                     description="print (and draw) the regime map of a store")
    parser.add_argument("store")
    parser.add_argument("--png", help="also save the two-panel figure here")
    parser.add_argument("--no-chain", action="store_true",
                        help="skip the infinite-chain gamma (faster)")
    args = parser.parse_args(argv)
    from pipeline.results.store import open_store

    ds, _ = open_store(args.store)
    table = regime_table(ds, chain=not args.no_chain)
    print(format_regime_map(table))
    if args.png:
        fig_regime_map_marked(ds, table, args.png)
        print(f"figure: {args.png}")
    return 0


__all__ = ["PAPER_K_ETA", "PAPER_SIGMA", "TruncatedNormalDelta", "effective_coupling",
           "fig_regime_map_marked", "format_regime_map", "main", "paper_cell",
           "point_disorder", "regime_table", "transition"]

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
