"""Sweep figures: the regime map over two sweep dims, and the infinite-chain gamma(omega)
beside the finite-train values."""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes

from pipeline import results
from pipeline.report._common import (
    FigureUnavailable,
    at_point,
    axes_list,
    default_point,
    mode_color,
    need,
    point_label,
)
from pipeline.results.store import ordered_parameters

MAP_STATISTICS: dict[str, str] = {
    "gamma_n_mean": "mean γN",
    "strong_probability": "P(strong localization)",
    "localization_factor_mean": "mean γ (per car)",
    "participation_ratio_mean": "mean PR",
    "mac_ordered_mean": "mean MAC",
    "critical_speed_mean": "mean u_cr",
}


def _labels(ds: xr.Dataset, dim: str) -> list[str]:
    vals = ds[dim].values if dim in ds.coords else np.arange(ds.sizes[dim])
    return [f"{v:g}" if isinstance(v, int | float | np.number) else str(v) for v in vals]


def fig_regime_map(ds: xr.Dataset, ax: Axes | None = None, *, statistic: str = "gamma_n_mean",
                   mode: int = 1, summary: xr.Dataset | None = None, x: str | None = None,
                   y: str | None = None) -> dict[str, Any]:
    """``statistic`` of ``mode`` over the sweep: a heatmap over two sweep dims (``x``, ``y``;
    default the first two; further dims at the shown point), each cell annotated, or a line
    with its confidence interval for a single sweep dim. Returns ``axes``, ``mesh`` (the
    QuadMesh, or None for a line), ``values`` (the plotted 2-D or 1-D array)."""
    sweep = results.sweep_dims(ds)
    if not sweep:
        raise FigureUnavailable("the store has no sweep dims")
    if statistic not in MAP_STATISTICS:
        raise ValueError(f"statistic: one of {sorted(MAP_STATISTICS)}, got {statistic!r}")
    s = summary if summary is not None else results.summarize(ds)
    if statistic not in s:
        raise FigureUnavailable(f"the summary has no {statistic}")
    da = s[statistic]
    if "mode" in da.dims:
        da = da.sel(mode=mode)
    label = MAP_STATISTICS[statistic] + (f", mode {mode}" if "mode" in s[statistic].dims else "")
    (a,) = axes_list(ax, 1, figsize=(6.4, 4.6))
    pt = default_point(ds)
    if len(sweep) == 1:
        dim = sweep[0]
        xs = np.arange(ds.sizes[dim])
        ci_name = f"{statistic}_ci" if f"{statistic}_ci" in s else f"{statistic}_mean_ci"
        if ci_name in s:
            ci = s[ci_name].sel(mode=mode) if "mode" in s[ci_name].dims else s[ci_name]
            a.fill_between(xs, ci.sel(bound="lower").values, ci.sel(bound="upper").values,
                           alpha=0.2, color=mode_color(mode), label="95% CI")
        a.plot(xs, da.values, marker="o", color=mode_color(mode), label=label)
        a.set_xticks(xs, _labels(ds, dim))
        a.set_xlabel(dim)
        a.set_ylabel(label)
        a.legend(fontsize=7)
        return {"axes": [a], "mesh": None, "values": np.asarray(da.values)}
    xd = x or sweep[0]
    yd = y or next(d for d in sweep if d != xd)
    rest = {k: v for k, v in pt.items() if k not in (xd, yd)}
    da = at_point(da.to_dataset(name="v"), rest)["v"].transpose(yd, xd)
    vals = np.asarray(da.values, dtype=float)
    prob = statistic.endswith("probability")
    mesh = a.pcolormesh(np.arange(vals.shape[1] + 1), np.arange(vals.shape[0] + 1), vals,
                        cmap="viridis", shading="flat", vmin=0 if prob else None,
                        vmax=1 if prob else None)
    cb = a.figure.colorbar(mesh, ax=a)
    cb.set_label(label)
    finite = vals[np.isfinite(vals)]
    mid = 0.5 * (np.nanmax(finite) + np.nanmin(finite)) if finite.size else 0.0
    for i in range(vals.shape[0]):
        for j in range(vals.shape[1]):
            v = vals[i, j]
            txt = "–" if not np.isfinite(v) else (f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}")
            a.text(j + 0.5, i + 0.5, txt, ha="center", va="center", fontsize=8,
                   color="white" if np.isfinite(v) and v < mid else "black")
    a.set_xticks(np.arange(vals.shape[1]) + 0.5, _labels(ds, xd))
    a.set_yticks(np.arange(vals.shape[0]) + 0.5, _labels(ds, yd))
    a.set_xlabel(ds[xd].attrs.get("long_name", xd) if xd in ds.coords else xd, fontsize=8)
    a.set_ylabel(ds[yd].attrs.get("long_name", yd) if yd in ds.coords else yd, fontsize=8)
    if rest:
        a.set_title(point_label(rest), fontsize=9, loc="left")
    return {"axes": [a], "mesh": mesh, "values": vals}


def infinite_chain_function() -> Callable[..., Any] | None:
    """``infinite_chain_gamma`` of pipeline.localization (its __init__, else its chain module),
    or None when the package does not provide it."""
    for module in ("pipeline.localization", "pipeline.localization.chain"):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        fn = getattr(mod, "infinite_chain_gamma", None)
        if callable(fn):
            return fn
    return None


def chain_disorder(ds: xr.Dataset, point: Mapping[str, Any]) -> dict[str, Any]:
    """The study's distributed disorder as the chain function's spec ({property: Uniform}).

    FigureUnavailable when the study has local disorder or non-uniform distributions, which
    the infinite-chain function does not model."""
    chain = importlib.import_module("pipeline.localization.chain")
    study = results.study_attrs(ds)
    entries = list(study.get("disorder", []))
    # sweep values replace study keys; the chain needs the point's own disorder
    for dim, value in point.items():
        path = ds[dim].attrs.get("study_path") if dim in ds.coords else None
        if isinstance(path, list) and len(path) == 1 and isinstance(path[0], str):
            parts = path[0].replace("]", "").replace("[", ".").split(".")
            if parts[0] == "disorder":
                node: Any = entries
                for key in parts[1:-1]:
                    node = node[int(key)] if key.isdigit() else node[key]
                node[parts[-1]] = float(value)
    spec: dict[str, Any] = {}
    for e in entries:
        if e.get("kind") != "distributed":
            raise FigureUnavailable("local disorder has no infinite-chain counterpart")
        dist = e.get("distribution", {})
        if dist.get("type") != "uniform":
            raise FigureUnavailable(f"the infinite-chain function takes uniform or normal "
                                    f"disorder, not {dist.get('type')!r}")
        props = tuple(e.get("properties", ()))
        names = ("k_fb",) if set(props) == {"k_f", "k_b"} else props
        for name in names:
            if name not in chain.CELL_PROPERTIES:
                raise FigureUnavailable(f"property {name!r} has no infinite-chain counterpart")
            spec[name] = chain.Uniform(float(dist["low"]), float(dist["high"]))
    return spec


def fig_infinite_chain(ds: xr.Dataset, ax: Axes | None = None, *,
                       point: Mapping[str, Any] | None = None, n_omega: int = 40,
                       n_cells: int = 4000, n_chains: int = 4, seed: int = 0
                       ) -> dict[str, Any]:
    """gamma(omega) of the infinite chain with the study's disorder (line, band = +-2 standard
    errors over chains) beside the finite trains' (omega, gamma) of every completed
    realization and stored mode (dots, one colour per mode). Returns ``axes``, ``curve``,
    ``omega``, ``gamma``."""
    fn = infinite_chain_function()
    if fn is None:
        raise FigureUnavailable("pipeline.localization provides no infinite-chain γ function")
    pt = default_point(ds) if point is None else dict(point)
    d = at_point(ds, pt)
    need(d, "frequency", "localization_factor")
    spec = chain_disorder(ds, pt)
    base = ordered_parameters(ds, pt)
    uniform = all(np.ptp(np.asarray(getattr(base, f))) == 0 for f in
                  ("half_length", "mass", "k_f", "k_b", "k_eta", "k_alpha"))
    if not uniform:
        raise FigureUnavailable("the ordered train is not uniform (no periodic cell)")
    done = results.completed(d).values
    if not done.any():
        raise FigureUnavailable("no completed realization")
    w = d["frequency"].values[done]
    g = d["localization_factor"].values[done]
    lo, hi = np.nanmin(w), np.nanmax(w)
    pad = 0.05 * (hi - lo) + 1e-3
    omega = np.linspace(lo - pad, hi + pad, n_omega)
    res = fn(base, omega, spec, n_cells=n_cells, n_chains=n_chains, seed=seed)
    (a,) = axes_list(ax, 1, figsize=(6.8, 4.2))
    band = 2 * np.nan_to_num(res.gamma_err)
    a.fill_between(omega, res.gamma - band, res.gamma + band, color="0.6", alpha=0.35,
                   linewidth=0, label="±2 s.e. over chains")
    (curve,) = a.plot(omega, res.gamma, color="black", linewidth=1.6,
                      label=f"infinite chain ({n_chains} × {n_cells} cells)")
    modes = np.broadcast_to(d["mode"].values, w.shape)
    ok = np.isfinite(w) & np.isfinite(g)
    dots = a.scatter(w[ok], g[ok], c=modes[ok], cmap="viridis", s=9, alpha=0.6,
                     linewidths=0, zorder=2,
                     label=f"finite train ({d.sizes['car']} cars), colour = mode")
    if modes.max() > modes.min():
        cb = a.figure.colorbar(dots, ax=a)
        cb.set_label("mode (rank by frequency)")
    curve.set_zorder(4)
    a.set_xlabel("ω (dimensionless circular frequency)")
    a.set_ylabel("localization factor γ (per car)")
    a.set_ylim(bottom=0)
    a.legend(fontsize=7, loc="best")
    a.set_title(", ".join(f"{k}: U[{v.low:g}, {v.high:g}]" for k, v in spec.items()),
                fontsize=9, loc="left")
    return {"axes": [a], "curve": curve, "omega": omega, "gamma": np.asarray(res.gamma)}


def study_summary_text(ds: xr.Dataset) -> str:
    """The resolved study, pretty-printed JSON (for the report's reproducibility section)."""
    return json.dumps(results.study_attrs(ds), indent=2, sort_keys=True)
