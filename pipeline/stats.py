"""Ensemble statistics of a results store: per-mode localization measures, critical speeds,
probabilities with confidence intervals, and Monte Carlo convergence.

Works on the Dataset the engine writes (``xarray.open_zarr`` of a store, dask-backed or not),
on in-memory Datasets of the same layout, and on partly complete stores: a realization counts
once it is complete (all its ``frequency`` values are set and, when the store carries a
per-realization completion ledger, the ledger says so). Sweep dims (every dim of
``critical_speed`` before ``realization``) stay dims of every output.

Confidence intervals
--------------------
- Means: Student-t interval mean +- t_{(1+c)/2, n-1} s / sqrt(n) (normal approximation with
  the small-sample t quantile) by default; ``ci_method="bootstrap"`` uses
  ``scipy.stats.bootstrap`` (BCa, 2000 resamples, fixed seed) per cell instead.
- Proportions: Wilson score interval, ``scipy.stats.binomtest(k, n).proportion_ci(
  method="wilson")`` in :func:`summarize`; the same closed form, vectorised, in
  :func:`convergence` (:func:`wilson_interval`).

Critical speeds are censored at the study's u_max: ``critical_speed`` is NaN for a realization
that stays stable up to u_max. Means and deviations are taken over the realizations that lost
stability (conditional on instability below u_max; ``unstable_probability`` gives the share);
quantiles count stable realizations as u_cr = +inf, so a quantile above the unstable share is
reported as inf ("> u_max").
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike, NDArray
from scipy import stats as _st

from pipeline.model import Scales, TrainParameters

FloatArray = NDArray[np.float64]
CIMethod = Literal["t", "bootstrap"]

QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)
CONFIDENCE = 0.95
STRONG = 2  # localization_class code of strong localization
KIND_NAMES: tuple[str, str, str] = ("none", "flutter", "divergence")
CLASS_NAMES: tuple[str, str, str] = ("extended", "weak", "strong")

#: Per-mode measures summarised: store variable (or derived name) -> (units, description).
MEASURES: dict[str, tuple[str, str]] = {
    "localization_factor": ("1/car", "localization factor gamma (envelope decay rate per car)"),
    "gamma_n": ("1", "gamma N (decay of the envelope over the whole train)"),
    "participation_ratio": ("1", "participation ratio PR (1/N: one car, ~2/3: extended)"),
    "mac_ordered": ("1", "MAC against the ordered mode of the same rank"),
    "frequency": ("1", "dimensionless circular frequency omega at u = 0"),
}

#: Fixed histogram bin edges (the same for every store and sweep point, so densities compare).
DEFAULT_BINS: dict[str, FloatArray] = {
    "localization_factor": np.linspace(0.0, 3.0, 61),
    "gamma_n": np.linspace(0.0, 48.0, 49),
    "participation_ratio": np.linspace(0.0, 1.0, 41),
    "mac_ordered": np.linspace(0.0, 1.0, 41),
}

#: Statistics :func:`convergence` can follow.
CONVERGENCE_STATISTICS: dict[str, tuple[str, str]] = {
    "localization_factor_mean": ("1/car", "running mean of gamma"),
    "gamma_n_mean": ("1", "running mean of gamma N"),
    "participation_ratio_mean": ("1", "running mean of PR"),
    "mac_ordered_mean": ("1", "running mean of the MAC"),
    "frequency_mean": ("1", "running mean of omega"),
    "strong_probability": ("1", "running probability of strong localization"),
    "critical_speed_mean": ("1", "running mean of u_cr over unstable realizations"),
    "unstable_probability": ("1", "running probability of instability below u_max"),
    "below_ordered_probability": ("1", "running probability that u_cr < the ordered u_cr"),
}


class StatisticError(ValueError):
    """A statistic name is unknown, or the dataset lacks the variables it needs."""


# ----------------------------------------------------------------------------- store helpers
def sweep_dims(ds: xr.Dataset) -> tuple[str, ...]:
    """Sweep dims of the store: the dims of ``critical_speed`` in front of ``realization``."""
    for name in ("critical_speed", "frequency", "solver_flag"):
        if name in ds:
            dims = ds[name].dims
            return tuple(str(d) for d in dims[: dims.index("realization")])
    raise StatisticError("sweep dims: the dataset has no per-realization variable "
                         "(critical_speed, frequency or solver_flag)")


def completed(ds: xr.Dataset) -> xr.DataArray:
    """Boolean (sweep..., realization): realizations whose results are in the store.

    A realization is complete when its ``frequency`` values are all set (without a modal
    analysis: its ``n_solves`` is positive, else its disorder factors are set) and, when the
    Dataset carries a ``realization_done`` mask (the report derives one from the store's
    block ledger), that mask says so.
    """
    if "frequency" in ds:
        done = ds["frequency"].notnull().all("mode")
    elif "n_solves" in ds:
        done = ds["n_solves"] > 0
    else:
        factors = [v for k, v in ds.data_vars.items() if str(k).startswith("factor_")]
        if not factors:
            raise StatisticError("completion: the dataset has neither 'frequency', "
                                 "'n_solves' nor factor_<property> variables")
        other = [d for d in factors[0].dims if d not in (*sweep_dims(ds), "realization")]
        done = factors[0].notnull().all(other)
    if "realization_done" in ds:
        done = done & ds["realization_done"].astype(bool)
    used = used_realizations(ds)
    if used is not None:
        done = done & (ds["realization"] < used)
    return done.rename("completed")


def used_realizations(ds: xr.Dataset) -> xr.DataArray | None:
    """(sweep...) realizations each grid point uses under the study's stopping rule (its
    ``stopping_realizations``, the full count while undecided); None without a rule."""
    if "stopping_realizations" not in ds:
        return None
    n = ds["stopping_realizations"]
    return xr.where(n > 0, n, ds.sizes["realization"])


def speed_valid(ds: xr.Dataset, done: xr.DataArray) -> xr.DataArray:
    """Completed realizations whose critical-speed search did not fail (solver_flag bit 2)."""
    if "solver_flag" not in ds:
        return done
    return done & ((ds["solver_flag"].astype(int) & 2) == 0)


def completion(ds: xr.Dataset, block_writes: ArrayLike | None = None) -> dict[str, int | None]:
    """Realizations done / planned, blocks done / planned from the store's ledger
    ``block_writes`` (point, block) when given (None otherwise), and how many written
    realizations carry a solver flag. ``planned`` is the product of the realization and sweep
    sizes (under a stopping rule: the realizations each grid point uses, see
    :func:`used_realizations`); ``done`` counts the ledger's ``realization_done`` mask when the
    Dataset has one (written realizations, flagged or not), else :func:`completed`.
    ``stopping_points`` / ``stopping_stopped_early`` / ``stopping_target_met``: grid points
    with a stopping rule, those stopped before the maximum, those whose target was met (None
    without a rule)."""
    written = (ds["realization_done"].astype(bool) if "realization_done" in ds
               else completed(ds))
    flagged = 0
    if "solver_flag" in ds:
        flagged = int(((ds["solver_flag"] != 0) & written).sum())
    planned = int(np.prod([ds.sizes[d] for d in (*sweep_dims(ds), "realization")]))
    used = used_realizations(ds)
    stop: dict[str, int | None] = {"points": None, "stopped_early": None, "target_met": None}
    if used is not None:
        written = written & (ds["realization"] < used)
        planned = int(used.sum())
        n = ds["stopping_realizations"]
        stop = {"points": int(n.size), "stopped_early": int(((n > 0) & (n < ds.sizes[
            "realization"])).sum()), "target_met": int((ds["stopping_target_met"] > 0).sum())}
    bw = None if block_writes is None else np.asarray(block_writes)
    return {
        "realizations_done": int(written.sum()),
        "realizations_planned": planned,
        "realizations_flagged": flagged,
        "blocks_done": None if bw is None else int(np.count_nonzero(bw)),
        "blocks_planned": None if bw is None else int(bw.size),
        "stopping_points": stop["points"],
        "stopping_stopped_early": stop["stopped_early"],
        "stopping_target_met": stop["target_met"],
    }


def study_attrs(ds: xr.Dataset) -> dict[str, Any]:
    """The resolved study stored in the root attrs (a JSON string or a mapping), or {}."""
    raw = ds.attrs.get("study", {})
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return {"text": raw}
    return dict(raw) if isinstance(raw, Mapping) else {}


def _json_attr(ds: xr.Dataset, key: str) -> Any:
    raw = ds.attrs.get(key)
    if isinstance(raw, str):
        try:
            return json.loads(raw)
        except json.JSONDecodeError:
            return None
    return raw


def store_scales(ds: xr.Dataset) -> Scales:
    """SI scales of the store: a ``scales`` root attr, else those of the first ordered train
    (root attr ``ordered_trains``), else the paper's (``TrainParameters.paper().scales``)."""
    scales = _json_attr(ds, "scales")
    trains = _json_attr(ds, "ordered_trains")
    if scales is None and isinstance(trains, list) and trains and isinstance(trains[0], Mapping):
        scales = trains[0].get("scales")
    if isinstance(scales, Mapping):
        known = {k: float(v) for k, v in scales.items()
                 if k in ("car_radius", "k_ref", "mass_per_length")}
        return Scales(**known)
    return TrainParameters.paper().scales


def kmh_per_u(ds: xr.Dataset) -> float:
    """km/h per unit of dimensionless u (:func:`store_scales`)."""
    return float(store_scales(ds).u_to_kmh(1.0))


def measure(ds: xr.Dataset, name: str) -> xr.DataArray:
    """A per-mode measure from the store, ``gamma_n`` derived as gamma times the car count."""
    if name == "gamma_n":
        return ds["localization_factor"] * ds.sizes["car"]
    if name not in ds:
        names = sorted(map(str, ds.data_vars))
        raise StatisticError(f"{name}: not in the dataset (variables: {names})")
    return ds[name]


# ----------------------------------------------------------------------------- numerics
def wilson_interval(k: ArrayLike, n: ArrayLike, confidence: float = CONFIDENCE
                    ) -> tuple[FloatArray, FloatArray]:
    """Vectorised Wilson score interval for k successes in n trials (NaN where n = 0); equal
    to ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="wilson")``."""
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    z = float(_st.norm.ppf(0.5 + confidence / 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k / n
        den = 1 + z * z / n
        centre = (p + z * z / (2 * n)) / den
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
        lo = np.where(n > 0, np.clip(centre - half, 0, 1), np.nan)
        hi = np.where(n > 0, np.clip(centre + half, 0, 1), np.nan)
    return np.asarray(lo), np.asarray(hi)


def _binom_ci(k: ArrayLike, n: ArrayLike, confidence: float) -> tuple[float, float]:
    kk, nn = int(np.asarray(k)), int(np.asarray(n))
    if nn <= 0:
        return np.nan, np.nan
    ci = _st.binomtest(kk, nn).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _quantiles(x: FloatArray, q: FloatArray) -> FloatArray:
    """Linear-interpolation quantiles along the last axis; NaN = missing, +inf allowed."""
    xs = np.sort(x, axis=-1)  # NaN sorts last, after +inf
    n = np.sum(~np.isnan(x), axis=-1)
    out = np.full(x.shape[:-1] + (q.size,), np.nan)
    for i, qi in enumerate(q):
        h = (n - 1) * qi
        lo = np.floor(h).astype(int)
        hi = np.ceil(h).astype(int)
        frac = h - lo
        lo_c = np.clip(lo, 0, x.shape[-1] - 1)[..., None]
        hi_c = np.clip(hi, 0, x.shape[-1] - 1)[..., None]
        a = np.take_along_axis(xs, lo_c, axis=-1)[..., 0]
        b = np.take_along_axis(xs, hi_c, axis=-1)[..., 0]
        with np.errstate(invalid="ignore"):
            v = np.where(frac == 0, a, np.where(np.isinf(b), np.inf, a + (b - a) * frac))
        out[..., i] = np.where(n > 0, v, np.nan)
    return out


def _histogram(x: FloatArray, edges: FloatArray) -> FloatArray:
    """Density on fixed bins along the last axis (counts / (n * width)); values outside the
    edges count in n but in no bin (see the ``_fraction_outside`` variables)."""
    n = np.sum(~np.isnan(x), axis=-1)
    idx = np.searchsorted(edges, x, side="right") - 1
    idx = np.where(x == edges[-1], edges.size - 2, idx)  # right edge closed
    nb = edges.size - 1
    inside = (idx >= 0) & (idx < nb) & ~np.isnan(x)
    counts = np.stack([np.sum(inside & (idx == b), axis=-1) for b in range(nb)], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(counts / (n[..., None] * np.diff(edges)))


def _bootstrap_ci(x: FloatArray, confidence: float) -> FloatArray:
    v = x[~np.isnan(x)]
    if v.size < 2 or np.all(v == v[0]):
        return np.array([np.nan, np.nan]) if v.size < 2 else np.array([v[0], v[0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = _st.bootstrap((v,), np.mean, confidence_level=confidence, n_resamples=2000,
                            method="BCa", rng=np.random.default_rng(20100101))
    return np.array([res.confidence_interval.low, res.confidence_interval.high])


def _t_halfwidth(std: Any, n: Any, confidence: float) -> Any:
    def f(s: FloatArray, nn: FloatArray) -> FloatArray:
        nn = np.asarray(nn, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(nn >= 2, _st.t.ppf(0.5 + confidence / 2, np.maximum(nn - 1, 1)), np.nan)
            return np.asarray(t * s / np.sqrt(nn))
    return xr.apply_ufunc(f, std, n, dask="parallelized", output_dtypes=[float])


def _along(func: Any, x: xr.DataArray, new_dim: str, size: int, vectorize: bool = False,
           **kw: Any) -> xr.DataArray:
    """Apply ``func`` over the realization axis, producing ``new_dim`` of ``size``."""
    return xr.apply_ufunc(
        func, x, input_core_dims=[["realization"]], output_core_dims=[[new_dim]],
        dask="parallelized", vectorize=vectorize, output_dtypes=[float], kwargs=kw,
        dask_gufunc_kwargs={"output_sizes": {new_dim: size}, "allow_rechunk": True},
    )


def _bound(lo: xr.DataArray, hi: xr.DataArray) -> xr.DataArray:
    return xr.concat([lo, hi], dim="bound").assign_coords(bound=["lower", "upper"]).transpose(
        ..., "bound")


def _proportion(k: xr.DataArray, n: xr.DataArray, confidence: float
                ) -> tuple[xr.DataArray, xr.DataArray]:
    p = (k / n.where(n > 0)).astype(float)
    lo, hi = xr.apply_ufunc(_binom_ci, k, n, kwargs={"confidence": confidence},
                            vectorize=True, dask="parallelized", output_dtypes=[float, float],
                            output_core_dims=[[], []])
    return p, _bound(lo, hi)


def _attrs(da: xr.DataArray, units: str, description: str) -> xr.DataArray:
    da.attrs = {"units": units, "description": description}
    return da


# ----------------------------------------------------------------------------- summarize
def summarize(ds: xr.Dataset, *, confidence: float = CONFIDENCE,
              quantiles: Sequence[float] = QUANTILES,
              bins: Mapping[str, ArrayLike] | None = None,
              ci_method: CIMethod = "t") -> xr.Dataset:
    """Ensemble statistics of a store (see the module docstring for the CI methods).

    Per mode, for gamma (``localization_factor``), gamma N, PR, MAC and omega: ``<m>_mean``,
    ``<m>_std``, ``<m>_mean_ci`` (bound), ``<m>_quantile`` (quantile); for all but omega
    ``<m>_density`` on the fixed bins ``<m>_bin`` (edges in the ``<m>_bin_edges`` attr) and
    ``<m>_fraction_outside``. Per mode and class: ``class_probability`` (+ ``_ci``) and
    ``strong_probability`` (+ ``_ci``). Critical speed: ``critical_speed_mean/std/mean_ci/
    quantile``, ``unstable_probability``, ``below_ordered_probability`` (+ ``_ci``),
    ``instability_count`` / ``instability_fraction`` (instability_kind, onset_mode).
    ``n_completed`` counts the realizations used. Lazy on dask-backed input except the
    onset-mode coordinate, which needs the largest stored onset mode.
    """
    if ci_method not in ("t", "bootstrap"):
        raise StatisticError(f"ci_method: must be 't' or 'bootstrap', got {ci_method!r}")
    if not 0 < confidence < 1:
        raise StatisticError(f"confidence: must lie in (0, 1), got {confidence!r}")
    qs = np.asarray(quantiles, dtype=float)
    edges_all = {**DEFAULT_BINS, **{k: np.asarray(v, float) for k, v in (bins or {}).items()}}
    done = completed(ds)
    n = done.sum("realization")
    out = xr.Dataset()
    out["n_completed"] = _attrs(n, "1", "completed realizations used in the statistics")

    for name, (units, desc) in MEASURES.items():
        if name != "gamma_n" and name not in ds:
            continue
        x = measure(ds, name).where(done).astype(float)
        _describe(out, name, x, units, desc, qs, confidence, ci_method)
        if name in edges_all:
            edges = edges_all[name]
            centres = 0.5 * (edges[1:] + edges[:-1])
            dens = _along(_histogram, x, f"{name}_bin", centres.size, edges=edges)
            dens = dens.assign_coords({f"{name}_bin": centres})
            dens.attrs = {"units": f"1/({units})" if units != "1" else "1",
                          "description": f"probability density of the {desc}",
                          "bin_edges": edges.tolist()}
            out[f"{name}_density"] = dens
            outside = ((x < edges[0]) | (x > edges[-1])).where(x.notnull())
            out[f"{name}_fraction_outside"] = _attrs(
                outside.sum("realization") / x.count("realization").where(
                    x.count("realization") > 0), "1",
                f"share of values outside the density's bins [{edges[0]:g}, {edges[-1]:g}]")

    if "localization_class" in ds:
        cls = ds["localization_class"]
        nm = done.sum("realization")
        ks = xr.concat([(cls == c).where(done, False).sum("realization") for c in range(3)],
                       dim="localization_class").assign_coords(
            localization_class=list(CLASS_NAMES))
        p, ci = _proportion(ks, nm.broadcast_like(ks), confidence)
        out["class_probability"] = _attrs(p, "1", "probability of each localization class")
        out["class_probability_ci"] = _attrs(ci, "1", f"{confidence:.0%} Wilson interval")
        out["strong_probability"] = _attrs(
            p.sel(localization_class="strong", drop=True), "1",
            "probability of strong localization (localization_class = 2)")
        out["strong_probability_ci"] = _attrs(
            ci.sel(localization_class="strong", drop=True), "1",
            f"{confidence:.0%} Wilson interval of the strong-localization probability")

    if "critical_speed" in ds:
        _critical(out, ds, done, n, qs, confidence, ci_method)

    out.attrs = {
        "confidence": confidence,
        "mean_ci_method": ("Student t (normal approximation)" if ci_method == "t"
                           else "scipy.stats.bootstrap, BCa, 2000 resamples"),
        "proportion_ci_method": "Wilson score (scipy.stats.binomtest.proportion_ci)",
        "sweep_dims": list(sweep_dims(ds)),
        "kmh_per_u": kmh_per_u(ds),
        "source_schema_version": ds.attrs.get("schema_version", ""),
    }
    return out


def _describe(out: xr.Dataset, name: str, x: xr.DataArray, units: str, desc: str,
              qs: FloatArray, confidence: float, ci_method: CIMethod,
              note: str = "") -> None:
    cnt = x.count("realization")
    # sum / count rather than nanmean: no all-NaN warnings for empty cells
    mean = x.sum("realization", skipna=True) / cnt.where(cnt > 0)
    dev2 = ((x - mean) ** 2).sum("realization", skipna=True)
    std = (dev2 / (cnt - 1).where(cnt >= 2)) ** 0.5
    out[f"{name}_mean"] = _attrs(mean, units, f"mean {desc}{note}")
    out[f"{name}_std"] = _attrs(std, units, f"standard deviation (ddof=1) of the {desc}{note}")
    if ci_method == "t":
        hw = _t_halfwidth(std, cnt, confidence)
        ci = _bound(mean - hw, mean + hw)
    else:
        ci = _along(_bootstrap_ci, x, "bound", 2, vectorize=True, confidence=confidence)
        ci = ci.assign_coords(bound=["lower", "upper"])
    out[f"{name}_mean_ci"] = _attrs(ci, units, f"{confidence:.0%} confidence interval of the "
                                    f"mean ({'Student t' if ci_method == 't' else 'bootstrap'})")
    q = _along(_quantiles, x, "quantile", qs.size, q=qs).assign_coords(quantile=qs)
    out[f"{name}_quantile"] = _attrs(q, units, f"quantiles of the {desc}{note}")


def _critical(out: xr.Dataset, ds: xr.Dataset, done: xr.DataArray, n: xr.DataArray,
              qs: FloatArray, confidence: float, ci_method: CIMethod) -> None:
    done = speed_valid(ds, done)
    n = done.sum("realization")
    u = ds["critical_speed"].astype(float)
    unstable = u.notnull() & done
    desc = "critical flow speed u_cr (dimensionless)"
    _describe(out, "critical_speed", u.where(unstable), "1", desc, qs, confidence, ci_method,
              note=" over realizations unstable below u_max")
    censored = xr.where(done, u.fillna(np.inf), np.nan)
    q = _along(_quantiles, censored, "quantile", qs.size, q=qs).assign_coords(quantile=qs)
    out["critical_speed_quantile"] = _attrs(
        q, "1", "quantiles of u_cr, stable realizations counted as +inf (inf: > u_max)")
    out["critical_speed_n_valid"] = _attrs(n, "1", "completed realizations whose critical "
                                           "speed search succeeded (used for u_cr statistics)")
    k = unstable.sum("realization")
    p, ci = _proportion(k, n, confidence)
    out["unstable_probability"] = _attrs(p, "1", "probability of instability below u_max")
    out["unstable_probability_ci"] = _attrs(ci, "1", f"{confidence:.0%} Wilson interval")
    if "ordered_critical_speed" in ds:
        u_ord = ds["ordered_critical_speed"].astype(float).fillna(np.inf)
        kb = ((u < u_ord) & unstable).sum("realization")
        p, ci = _proportion(kb, n, confidence)
        out["below_ordered_probability"] = _attrs(
            p, "1", "probability that u_cr is below the ordered train's critical speed")
        out["below_ordered_probability_ci"] = _attrs(ci, "1", f"{confidence:.0%} Wilson interval")
        out["ordered_critical_speed"] = _attrs(ds["ordered_critical_speed"].astype(float), "1",
                                               "critical speed of the ordered train")
    if "instability_kind" in ds and "instability_mode" in ds:
        kind = ds["instability_kind"]
        mode = ds["instability_mode"]
        top = int(max(int(mode.max()), 0))  # the one eager step: the onset-mode coordinate
        counts = xr.concat([
            xr.concat([((kind == kc) & (mode == m) & done).sum("realization")
                       for m in range(top + 1)], dim="onset_mode")
            for kc in range(len(KIND_NAMES))], dim="instability_kind")
        counts = counts.assign_coords(instability_kind=list(KIND_NAMES),
                                      onset_mode=np.arange(top + 1))
        out["instability_count"] = _attrs(counts, "1", "realizations per instability kind and "
                                          "onset mode (mode 0: none, stable up to u_max)")
        out["instability_fraction"] = _attrs((counts / n.where(n > 0)).astype(float), "1",
                                             "fraction of completed realizations per kind "
                                             "and onset mode")


# ----------------------------------------------------------------------------- convergence
def statistic_kind(statistic: str) -> str:
    """'proportion' (Wilson interval) or 'mean' (Student t) for a convergence statistic."""
    if statistic not in CONVERGENCE_STATISTICS:
        raise StatisticError(f"statistic: unknown {statistic!r}; choose one of "
                             f"{sorted(CONVERGENCE_STATISTICS)}")
    return "proportion" if statistic.endswith("_probability") else "mean"


def _estimate(kind: str, n_done: FloatArray, m: FloatArray, s1: FloatArray, s2: FloatArray,
              confidence: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Estimate and CI from the counts and sums: n_done completed realizations, m of them with
    a value, s1 / s2 the sum of the values / of their squares (proportions: s1 = successes)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "proportion":
            est = s1 / n_done
            lo, hi = wilson_interval(s1, n_done, confidence)
        else:
            est = np.where(m > 0, s1 / m, np.nan)
            var = np.where(m > 1, (s2 - m * est * est) / (m - 1), np.nan)
            t = _st.t.ppf(0.5 + confidence / 2, np.maximum(m - 1, 1))
            hw = t * np.sqrt(np.clip(var, 0, None) / m)
            lo, hi = est - hw, est + hw
    return np.asarray(est), np.asarray(lo), np.asarray(hi)


def _running(x: FloatArray, done: FloatArray, kind: str, confidence: float) -> FloatArray:
    """Running estimate and CI over completed realizations in realization order.

    x (..., R): value per realization (NaN: excluded from the mean); done (..., R) bool.
    Returns (..., R, 3): estimate, lower, upper at n = 1..R completed realizations.
    """
    order = np.argsort(~done.astype(bool), axis=-1, kind="stable")
    xs = np.take_along_axis(x, order, axis=-1)
    ds_ = np.take_along_axis(done.astype(bool), order, axis=-1)
    n_done = np.cumsum(ds_, axis=-1).astype(float)
    valid = ~np.isnan(xs) & ds_
    xv = np.where(valid, xs, 0.0)
    m = np.cumsum(valid, axis=-1).astype(float)
    est, lo, hi = _estimate(kind, n_done, m, np.cumsum(xv, axis=-1),
                            np.cumsum(xv * xv, axis=-1), confidence)
    res = np.stack([est, lo, hi], axis=-1)
    return np.where(ds_[..., None], res, np.nan)


class RunningEstimate:
    """:func:`convergence` for one sample, fed in realization order, one segment at a time.

    ``extend(x, done)`` appends realizations (``x``: per-realization value, an indicator 0/1
    for probabilities, NaN for no value such as a stable train's u_cr; ``done``: completed);
    ``value()`` gives (estimate, lower, upper, n completed) over everything appended so far:
    the same sums in the same order as :func:`convergence`, so the same bits as its value at
    that ``n``. The stopping rule of a study (:mod:`pipeline.study.stopping`) uses it.
    """

    def __init__(self, statistic: str, confidence: float = CONFIDENCE):
        self.kind = statistic_kind(statistic)
        self.confidence = confidence
        self.n_done = 0
        self.m = 0
        self.s1 = 0.0
        self.s2 = 0.0

    def extend(self, x: ArrayLike, done: ArrayLike) -> None:
        xa = np.asarray(x, dtype=float).ravel()
        da = np.asarray(done, dtype=bool).ravel()
        valid = da & ~np.isnan(xa)
        xv = np.where(valid, xa, 0.0)
        self.n_done += int(np.count_nonzero(da))
        self.m += int(np.count_nonzero(valid))
        # np.cumsum adds left to right, as convergence's cumulative sums do
        self.s1 = float(np.cumsum(np.concatenate([[self.s1], xv]))[-1])
        self.s2 = float(np.cumsum(np.concatenate([[self.s2], xv * xv]))[-1])

    def value(self) -> tuple[float, float, float, int]:
        if self.n_done == 0:
            return math.nan, math.nan, math.nan, 0
        n, m, s1, s2 = (np.asarray(v, dtype=float) for v in
                        (self.n_done, self.m, self.s1, self.s2))
        est, lo, hi = _estimate(self.kind, n, m, s1, s2, self.confidence)
        return float(est), float(lo), float(hi), self.n_done


def convergence(ds: xr.Dataset, statistic: str, *, confidence: float = CONFIDENCE
                ) -> xr.Dataset:
    """Running Monte Carlo estimate of ``statistic`` with its confidence interval against the
    number of completed realizations ``n`` (1..R, in realization order; NaN past the last one).

    ``statistic``: one of :data:`CONVERGENCE_STATISTICS`. Returns ``estimate`` (sweep...,
    [mode], n) and ``ci`` (..., n, bound); means use the Student-t interval, probabilities the
    Wilson interval. Computed eagerly (a running estimate is sequential in n).
    """
    kind = statistic_kind(statistic)
    done = completed(ds)
    if statistic.endswith("_mean") and statistic != "critical_speed_mean":
        x = measure(ds, statistic[: -len("_mean")]).astype(float)
    elif statistic == "strong_probability":
        x = (ds["localization_class"] == STRONG).astype(float)
    elif statistic == "critical_speed_mean":
        x = ds["critical_speed"].astype(float)
    elif statistic == "unstable_probability":
        x = ds["critical_speed"].notnull().astype(float)
    else:
        u = ds["critical_speed"].astype(float)
        u_ord = ds["ordered_critical_speed"].astype(float).fillna(np.inf)
        x = (u.notnull() & (u < u_ord)).astype(float)
    x, done = xr.broadcast(x, done)
    r = ds.sizes["realization"]
    res = xr.apply_ufunc(
        _running, x.compute(), done.compute(), kwargs={"kind": kind, "confidence": confidence},
        input_core_dims=[["realization"], ["realization"]], output_core_dims=[["n", "part"]],
    ).assign_coords(n=np.arange(1, r + 1))
    units, desc = CONVERGENCE_STATISTICS[statistic]
    est = res.isel(part=0, drop=True)
    ci = _bound(res.isel(part=1, drop=True), res.isel(part=2, drop=True))
    out = xr.Dataset({"estimate": _attrs(est, units, desc),
                      "ci": _attrs(ci, units, f"{confidence:.0%} confidence interval ("
                                   f"{'Wilson' if kind == 'proportion' else 'Student t'})")})
    out["n"].attrs = {"units": "1", "description": "number of completed realizations"}
    out.attrs = {"statistic": statistic, "confidence": confidence}
    return out
