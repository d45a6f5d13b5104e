"""The derived dataset of a train-length sweep (a ``model.n_cars`` sweep axis): gamma N and
P(strong) against N beside the infinite chain's prediction, and the critical speed against N.

The infinite chain (:func:`pipeline.results.chain_gamma`, the transfer-matrix Lyapunov
exponent with the study's disorder) gives gamma_inf(omega) per car; at each N its prediction
for mode k is gamma_inf(omega_k) N, omega_k each realization's own frequency of that mode (the
ordered train's lowest frequencies lie below the disordered chain's band, where gamma_inf is an
evanescent decay, not localization). A mode
is strongly localized once gamma N >= :data:`~pipeline.localization.STRONG_GAMMA_N`, so the
chain predicts the transition at N* = STRONG_GAMMA_N / gamma_inf (xi = 1 / gamma_inf cars).
Kept apart from :mod:`pipeline.results.derived` for that module's size.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.codes import SolverFlag
from pipeline.localization.measures import STRONG, STRONG_GAMMA_N
from pipeline.results.dataset import completed, length_coord
from pipeline.results.derived import DataUnavailable, chain_gamma
from pipeline.stats.intervals import wilson_interval


def _chain(ds: xr.Dataset, dim: str, omega: xr.DataArray, n_omega: int, n_cells: int,
           n_chains: int, seed: int) -> tuple[xr.DataArray, str]:
    """gamma_inf at every stored (disordered) frequency, interpolated on ``n_omega`` chain
    frequencies spanning them; the chain's cell does not depend on N."""
    w = np.asarray(omega.values, dtype=float)
    lo, hi = np.nanmin(w), np.nanmax(w)
    grid = np.linspace(lo, hi, n_omega)
    g = chain_gamma(ds, {dim: omega[dim].values[0]}, grid, n_cells=n_cells,
                    n_chains=n_chains, seed=seed)
    at = np.interp(w, grid, np.asarray(g["gamma"].values, dtype=float))
    at = np.where(np.isfinite(w), at, np.nan)
    return xr.DataArray(at, dims=omega.dims, coords=omega.coords), str(g.attrs["disorder"])


def length_sweep(ds: xr.Dataset, *, chain: bool = True, n_omega: int = 40, n_cells: int = 4000,
                 n_chains: int = 4, seed: int = 0, confidence: float = 0.95) -> xr.Dataset:
    """gamma N, P(strong) and the critical speed against the train length N.

    Parameters
    ----------
    ds : xarray.Dataset
        A store with a ``model.n_cars`` sweep (other sweep dims: their first value).
    chain : bool
        Run the infinite chain for the prediction (False: the finite trains only).
    n_omega : int
        Chain frequencies spanning the stored ones (gamma_inf interpolated between them).
    n_cells, n_chains, seed : int
        See :func:`pipeline.results.chain_gamma`.
    confidence : float
        Of the Wilson intervals of P(strong) and the Student-t one of the mean critical speed.

    Returns
    -------
    xarray.Dataset
        Over the length dim (named as the sweep), and ``mode``: ``gamma_n_mean`` (N, mode)
        and ``gamma_n_train`` (N, mean over the stored modes); ``strong_probability`` (N,
        mode) and ``strong_fraction`` (N, all stored modes) with ``strong_fraction_ci``
        (bound, N); with ``chain``: ``chain_gamma`` (N, mode: the mean over the realizations of
        gamma_inf at each realization's own frequency of the mode), ``chain_gamma_n`` (N,
        mode) and ``chain_gamma_n_train`` (N, mean over the modes), attrs ``xi_inf``
        (1 / chain_gamma of mode 1 of the longest train, cars) and ``n_strong_predicted``
        (STRONG_GAMMA_N xi_inf); ``n_strong_observed``: the
        smallest N with strong_fraction >= 1/2 (NaN if none); with critical speeds:
        ``critical_speed_mean`` and ``_ci`` (N), ``unstable_probability`` (N),
        ``ordered_critical_speed`` (N).

    Raises
    ------
    DataUnavailable
        No ``model.n_cars`` sweep, or no localization measures.
    """
    dim = length_coord(ds)
    if dim is None:
        raise DataUnavailable("the store has no model.n_cars sweep")
    if "localization_factor" not in ds or "localization_class" not in ds:
        raise DataUnavailable("the store has no localization measures")
    other = {d: 0 for d in ds["solver_flag"].dims if d not in (dim, "realization")}
    d = ds.isel(other) if other else ds
    n = d[dim].astype(float)
    done = completed(d)
    gn = (d["localization_factor"] * n).where(done)
    out = xr.Dataset(coords={dim: d[dim].values, "mode": d["mode"].values})
    out["gamma_n_mean"] = gn.mean("realization").assign_attrs(
        units="1", long_name="mean gamma N of the mode over the realizations")
    out["gamma_n_train"] = gn.mean(("realization", "mode")).assign_attrs(
        units="1", long_name="mean gamma N over realizations and stored modes")
    strong = (d["localization_class"] == STRONG).where(done)
    k_mode = strong.sum("realization")
    n_mode = done.sum("realization")
    out["strong_probability"] = (k_mode / n_mode).assign_attrs(
        units="1", long_name="P(strong localization) of the mode")
    k, m = k_mode.sum("mode"), n_mode * d.sizes["mode"]
    out["strong_fraction"] = (k / m).assign_attrs(
        units="1", long_name="share of the stored modes (all realizations) strongly localized")
    lo, hi = wilson_interval(k.values, m.values, confidence)
    out["strong_fraction_ci"] = xr.DataArray(np.stack([lo, hi]), dims=("bound", dim),
                                             coords={"bound": ["lower", "upper"]})
    frac = out["strong_fraction"].values
    above = np.flatnonzero(frac >= 0.5)
    out.attrs["n_strong_observed"] = float(d[dim].values[above[0]]) if above.size else np.nan
    out.attrs.update(strong_gamma_n=STRONG_GAMMA_N, confidence=confidence, length_dim=dim)
    if chain:
        g_all, disorder = _chain(ds, dim, d["frequency"].where(done), n_omega, n_cells,
                                 n_chains, seed)
        g = g_all.mean("realization")
        out["chain_gamma"] = g.assign_attrs(
            units="1/car", long_name="infinite chain's gamma at the realizations' frequencies "
            "of the mode (mean)")
        out["chain_gamma_n"] = (g * n).assign_attrs(
            units="1", long_name="infinite chain's prediction of gamma N")
        out["chain_gamma_n_train"] = (g * n).mean("mode").assign_attrs(
            units="1", long_name="infinite chain's prediction of gamma N, mean over the modes")
        edge = float(g.isel({dim: -1, "mode": 0}))
        out.attrs.update(xi_inf=1.0 / edge, n_strong_predicted=STRONG_GAMMA_N / edge,
                         chain_disorder=disorder)
    if "critical_speed" in d:
        _critical(out, d, done, dim, confidence)
    return out


def _critical(out: xr.Dataset, d: xr.Dataset, done: xr.DataArray, dim: str,
              confidence: float) -> None:
    from scipy import stats

    ok = done & ((d["solver_flag"] & int(SolverFlag.STABILITY_INVALID)) == 0)
    u = d["critical_speed"].where(ok)
    cnt = u.count("realization")
    mean, std = u.mean("realization"), u.std("realization", ddof=1)
    t = stats.t.ppf(0.5 + confidence / 2, np.maximum(cnt.values - 1, 1))
    half = std * t / np.sqrt(cnt)
    out["critical_speed_mean"] = mean.assign_attrs(
        units="1", long_name="mean critical speed u_cr of the unstable realizations")
    out["critical_speed_ci"] = xr.concat([mean - half, mean + half], dim="bound").assign_coords(
        bound=["lower", "upper"])
    valid = ok.sum("realization")
    out["unstable_probability"] = (cnt / valid.where(valid > 0)).assign_attrs(
        units="1", long_name="share of valid realizations unstable below u_max")
    if "ordered_critical_speed" in d:
        out["ordered_critical_speed"] = d["ordered_critical_speed"].astype(float)


__all__ = ["length_sweep"]
