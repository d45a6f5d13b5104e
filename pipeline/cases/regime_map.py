"""Regime map of weak versus strong localization: disorder strength x coupling ratio.

Reads the store of a two-dimensional sweep study (``studies/regime_map_ltb.toml``,
``studies/regime_map_leb.toml``: relative k_f, k_b disorder of standard deviation ``sigma`` x
coupler shear stiffness ``k_eta`` / k_f) and gives per grid cell, for mode 1 (the lowest):
the mean gamma N, P(strong) with its 95 % Wilson interval, P(one of the lowest three modes
strong) (the Table 2 rule), the median frequency of mode 1, and the infinite chain's
gamma N at that frequency (:func:`pipeline.results.chain_gamma`, computed here rather than
stored: ~0.1 s per cell). Per coupling value: the effective coupling ratio R of the ordered
train (:func:`effective_coupling`), the disorder sigma_c at which P(strong) crosses 0.5, and
the disorder at which the chain's gamma N reaches the strong threshold.

:func:`regime_table` gives the table as a Dataset, :func:`format_regime_map` as text. The
figure is drawn in the report layer (:func:`pipeline.report.fig_regime_map_marked`: the
report's heatmaps with the paper's train, the line sigma = R and sigma_c). ``pipeline report
STORE`` also draws the heatmaps and, at its sweep point, the infinite chain's gamma(omega)
beside the finite train; the chain gamma N of every cell lives here.

Command line: ``pipeline regime-map STORE [--png PATH] [--no-chain]``.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from pipeline import results, stats
from pipeline.codes import FloatArray, LocalizationClass
from pipeline.localization import STRONG_GAMMA_N
from pipeline.model import MODELS
from pipeline.study.store.schema import read_names_attr

#: The paper's train: delta uniform on [0, 0.1] (standard deviation 0.1 / sqrt 12); the
#: coupling of the paper's train of each model, from the model's ``paper_values`` (a rigid
#: joint is k_eta -> infinity: the largest grid value).
PAPER_SIGMA = 0.1 / math.sqrt(12.0)
PAPER_K_ETA = {name: m.paper_values["k_eta"] for name, m in MODELS.items()
               if "k_eta" in m.paper_values}
STRONG = LocalizationClass.STRONG
MODE = 1
N_LOWEST = 3


def effective_coupling(omega_1: ArrayLike, omega_2: ArrayLike, n_cars: int) -> FloatArray:
    """R of the equivalent mono-coupled chain from the ordered modes 1 and 2.

    Near the bottom of its pass band the ordered train (free ends) has
    omega_n^2 = omega_0^2 [1 + 2 R (1 - cos(n pi / N))], n = 0, 1, ...; so
    R = (omega_2^2 - omega_1^2) / (omega_1^2 2 (1 - cos(pi / N))). For weak couplers
    R = k_eta / (k_f + k_b).

    Parameters
    ----------
    omega_1, omega_2 : ArrayLike
        Angular frequencies (dimensionless) of the ordered train's modes 1 and 2; broadcast.
    n_cars : int
        N.

    Returns
    -------
    FloatArray
        R (dimensionless), of the broadcast shape.
    """
    w1 = np.asarray(omega_1, dtype=float)
    w2 = np.asarray(omega_2, dtype=float)
    return np.asarray((w2**2 - w1**2) / (w1**2 * 2.0 * (1.0 - np.cos(np.pi / n_cars))))


def _dims(ds: xr.Dataset) -> tuple[str, str]:
    """(disorder dim, coupling dim) of a two-dimensional sweep."""
    sweep = results.sweep_dims(ds)
    if len(sweep) != 2:
        raise results.DataUnavailable(f"a regime map needs two sweep dims, the store has "
                                      f"{list(sweep)}")
    def is_disorder(d: str) -> bool:
        paths = read_names_attr(ds[d].attrs.get("study_path"))
        return any(p.startswith("disorder") for p in paths)
    dis = [d for d in sweep if is_disorder(d)]
    if len(dis) != 1:
        raise results.DataUnavailable("a regime map needs exactly one sweep dim over the "
                                      "disorder")
    return dis[0], next(d for d in sweep if d != dis[0])


def _field(ds: xr.Dataset, dim: str) -> str:
    """The model field a sweep dim sets (the last name of its study path; else the dim)."""
    paths = read_names_attr(ds[dim].attrs.get("study_path")) if dim in ds.coords else ()
    return str(paths[0]).split(".")[-1].split("[")[0] if paths else dim


def regime_table(ds: xr.Dataset, *, chain: bool = True, n_cells: int = 4000,
                 n_chains: int = 4, seed: int = 0) -> xr.Dataset:
    """Per (disorder, coupling) cell: ``n``, ``gamma_n_mean`` (mode 1), ``p_strong`` (mode 1)
    with ``p_strong_lo`` / ``_hi`` (95 % Wilson), ``p_strong_any3``, ``omega_median`` (mode 1),
    ``chain_gamma_n`` (+ ``_err``; NaN without ``chain``), ``paper_train`` (True at the
    paper's cell, :func:`paper_cell`); per coupling ``R`` (ordered train), ``sigma_c``,
    ``sigma_c_over_R`` and ``chain_sigma_c`` (where ``chain_gamma_n`` reaches
    STRONG_GAMMA_N going up in disorder).

    Parameters
    ----------
    ds : xarray.Dataset
        The store of a (disorder x coupling) sweep (:func:`pipeline.results.open_store`).
    chain : bool
        Compute the infinite chain's gamma N per cell.
    n_cells, n_chains, seed : int
        Of :func:`pipeline.results.chain_gamma`.

    Returns
    -------
    xarray.Dataset
        The table; attrs ``disorder_dim``, ``coupling_dim``, ``coupling_field`` (the model
        field it sets), ``mode``, ``n_cars``, ``model``,
        ``study_name``.
    """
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
        xs, ys = ds[xd].values, ds[yd].values
        for i, j in np.ndindex(n.shape):
            if not np.isfinite(wmed[i, j]):
                continue
            pt = {xd: float(xs[i]), yd: float(ys[j])}
            res = results.chain_gamma(ds, pt, [wmed[i, j]], n_cells=n_cells,
                                      n_chains=n_chains, seed=seed)
            cg[i, j] = float(res["gamma"].values[0]) * n_cars
            ce[i, j] = float(res["gamma_err"].values[0]) * n_cars
    coords = {xd: ds[xd].values, yd: ds[yd].values}
    dims2 = (xd, yd)
    model = results.study_attrs(ds).get("model", {})
    preset = model.get("preset", "") if isinstance(model, dict) else ""
    out = xr.Dataset(
        {
            "n": (dims2, n), "gamma_n_mean": (dims2, gmean), "p_strong": (dims2, p1),
            "p_strong_lo": (dims2, lo), "p_strong_hi": (dims2, hi),
            "p_strong_any3": (dims2, p3), "omega_median": (dims2, wmed),
            "chain_gamma_n": (dims2, cg), "chain_gamma_n_err": (dims2, ce),
            "R": ((yd,), R),
        },
        coords=coords,
        attrs={"disorder_dim": xd, "coupling_dim": yd, "coupling_field": _field(ds, yd),
               "mode": MODE, "n_cars": n_cars,
               "model": str(preset),
               "study_name": str(ds.attrs.get("study_name", ""))},
    )
    out["sigma_c"] = ((yd,), transition(out[xd].values, out["p_strong"].values))
    out["sigma_c_over_R"] = out["sigma_c"] / out["R"]
    out["chain_sigma_c"] = ((yd,), transition(out[xd].values, cg, level=STRONG_GAMMA_N),
                            {"level": STRONG_GAMMA_N, "long_name": "disorder at which the "
                             "infinite chain's gamma N reaches the strong threshold"})
    paper = np.zeros(n.shape, dtype=bool)
    pi, pj = paper_cell(out)
    if pi is not None and pj is not None:
        paper[pi, pj] = True
    out["paper_train"] = (dims2, paper, {"long_name": "the paper's train (nearest cell in "
                                         "log; all False when off the grid)"})
    return out


def transition(sigma: ArrayLike, p: ArrayLike, level: float = 0.5) -> FloatArray:
    """Per column of ``p`` (disorder, coupling): the sigma where P(strong) first reaches
    ``level`` going up in sigma, by linear interpolation in log sigma (NaN if never crossed
    inside the grid, and also NaN if already at or above it at the grid's first sigma).

    Parameters
    ----------
    sigma : ArrayLike
        The disorder strengths, increasing and > 0, shape (n_sigma,).
    p : ArrayLike
        P(strong), shape (n_sigma, n_coupling).
    level : float, default 0.5
        The probability to reach.

    Returns
    -------
    FloatArray
        sigma_c per coupling column, shape (n_coupling,); NaN where the column never crosses
        ``level`` inside the grid or is already at or above it at the first sigma.
    """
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
    """The maps (rows: coupling, columns: disorder) and the transition per coupling.

    Parameters
    ----------
    t : xarray.Dataset
        :func:`regime_table` of a (disorder x coupling) sweep store.

    Returns
    -------
    str
        Multi-line text: the header, the grids of P(strong) (mode 1 and the Table 2 rule), mean
        gamma N and (when computed) the chain's gamma N, the transition sigma_c per coupling,
        and the paper's train's cell when it lies on the grid.
    """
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
        rigid = math.isinf(_paper_coupling(t))
        lines.append(
            f"paper's train ({xd} = {float(t[xd].values[i]):.5g}, {yd} = "
            f"{float(t[yd].values[j]):.5g}{' (rigid-joint limit)' if rigid else ''}): "
            f"P(strong) = {float(t['p_strong'].values[i, j]):.3f} "
            f"[{float(t['p_strong_lo'].values[i, j]):.3f}, "
            f"{float(t['p_strong_hi'].values[i, j]):.3f}], mean gamma N = "
            f"{float(t['gamma_n_mean'].values[i, j]):.2f}, chain gamma N = "
            f"{float(t['chain_gamma_n'].values[i, j]):.2f}, sigma / R = "
            f"{float(t[xd].values[i]) / float(t['R'].values[j]):.2f}")
    return "\n".join(lines)


def _paper_coupling(t: xr.Dataset) -> float:
    """The coupling dim's value for the paper's train of the table's model (NaN: none)."""
    model = MODELS.get(str(t.attrs.get("model", "")))
    field = str(t.attrs.get("coupling_field", t.attrs["coupling_dim"]))
    return math.nan if model is None else float(model.paper_values.get(field, math.nan))


def paper_cell(t: xr.Dataset) -> tuple[int | None, int | None]:
    """Grid indices of the paper's train (nearest in log), or None when off the grid.

    Parameters
    ----------
    t : xarray.Dataset
        :func:`regime_table` of a (disorder x coupling) sweep store.

    Returns
    -------
    i, j : int or None
        Indices along the disorder and the coupling dims; ``i`` None unless a disorder value lies
        within 1 % (in log) of the paper's sigma = 0.1 / sqrt(12); ``j`` None unless a coupling
        value lies within 1 % of the paper's (the largest one for the rigid-joint limit, inf),
        or when the model has no paper value for the coupling field.
    """
    xd, yd = t.attrs["disorder_dim"], t.attrs["coupling_dim"]
    xs = np.asarray(t[xd].values, dtype=float)
    ys = np.asarray(t[yd].values, dtype=float)
    i = int(np.argmin(np.abs(np.log(xs / PAPER_SIGMA))))
    target = _paper_coupling(t)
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


__all__ = ["MODE", "N_LOWEST", "PAPER_K_ETA", "PAPER_SIGMA", "effective_coupling",
           "format_regime_map", "paper_cell", "regime_table", "transition"]
