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

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray, InstabilityKind, LocalizationClass
from pipeline.localization import MEASURES as LOCALIZATION_MEASURES
from pipeline.results.dataset import (
    completed,
    kmh_per_u,
    length_coord,
    n_cars,
    speed_valid,
    sweep_dims,
)
from pipeline.stats import (
    CONFIDENCE,
    STATISTICS,
    Statistic,
    StatisticError,
    binom_ci,
    bootstrap_ci,
    histogram,
    quantiles,
    t_halfwidth,
)
from pipeline.study.store.schema import names_attr

CIMethod = Literal["t", "bootstrap"]

QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)

#: realization chunks of a dask-backed input are merged to about this many bytes of
#: ``frequency`` each before the statistics (:func:`_coarse`)
SUMMARY_CHUNK_BYTES = 64 << 20

#: The per-mode means summarised (``<quantity>_mean``, ``_std``, ...), from
#: :data:`pipeline.stats.STATISTICS`.
_PER_MODE_MEANS: tuple[Statistic, ...] = tuple(
    s for s in STATISTICS.values() if s.kind == "mean" and s.per_mode)

#: Per-mode quantities summarised: quantity -> (units, description), a view of the statistics.
MEASURES: dict[str, tuple[str, str]] = {s.quantity: (s.units, s.summary) for s in _PER_MODE_MEANS}

#: Fixed histogram bin edges (the same for every store and sweep point, so densities compare),
#: from the localization measures' declared ``bins``.
DEFAULT_BINS: dict[str, FloatArray] = {
    m.name: np.linspace(*m.bins) for m in LOCALIZATION_MEASURES.values() if m.bins is not None}


def _has(ds: xr.Dataset, stat: Statistic) -> bool:
    return all(v in ds for v in stat.reads)


def _t_halfwidth(std: xr.DataArray, n: xr.DataArray, confidence: float) -> xr.DataArray:
    return xr.apply_ufunc(t_halfwidth, std, n, kwargs={"confidence": confidence},
                          dask="parallelized", output_dtypes=[float])


def _along(func: Callable[..., FloatArray], x: xr.DataArray, new_dim: str, size: int,
           vectorize: bool = False, **kw: float | FloatArray) -> xr.DataArray:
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
    lo, hi = xr.apply_ufunc(binom_ci, k, n, kwargs={"confidence": confidence},
                            vectorize=True, dask="parallelized", output_dtypes=[float, float],
                            output_core_dims=[[], []])
    return p, _bound(lo, hi)


def _attrs(da: xr.DataArray, units: str, description: str) -> xr.DataArray:
    da.attrs = {"units": units, "description": description}
    return da


def summarize(ds: xr.Dataset | str | os.PathLike[str], *, confidence: float = CONFIDENCE,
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

    Parameters
    ----------
    ds : xarray.Dataset, str or os.PathLike
        The store opened as a Dataset (numpy- or dask-backed), or the store's path: then it
        is checked first (:func:`~pipeline.results.open_store`: every chunk against its
        checksum, every array against the stored study's layout) and refused when damaged.
    confidence : float, default CONFIDENCE (0.95)
        Two-sided level of every interval, in (0, 1).
    quantiles : Sequence[float], default QUANTILES (0.05, 0.25, 0.5, 0.75, 0.95)
        Probabilities of the ``<m>_quantile`` variables.
    bins : Mapping[str, ArrayLike] or None, default None
        Bin edges per quantity, overriding ``DEFAULT_BINS`` for the densities.
    ci_method : {"t", "bootstrap"}, default "t"
        Interval of the means: Student t, or BCa bootstrap.

    Returns
    -------
    xarray.Dataset
        The statistics above, dims (sweep..., [mode], ...) without ``realization``; incomplete
        realizations (:func:`completed`) are left out, NaN where nothing is left.

    Raises
    ------
    StatisticError
        For an unknown ``ci_method`` or ``confidence`` outside (0, 1).
    StoreError
        Given a path: not a pipeline store, or a damaged or edited one (one line saying what).
    """
    if isinstance(ds, str | os.PathLike):
        from pipeline.results.store import open_store

        ds = open_store(os.fspath(ds))[0]
    if ci_method not in ("t", "bootstrap"):
        raise StatisticError(f"ci_method: must be 't' or 'bootstrap', got {ci_method!r}")
    if not 0 < confidence < 1:
        raise StatisticError(f"confidence: must lie in (0, 1), got {confidence!r}")
    ds = _coarse(ds)
    qs = np.asarray(quantiles, dtype=float)
    edges_all = {**DEFAULT_BINS, **{k: np.asarray(v, float) for k, v in (bins or {}).items()}}
    done = completed(ds)
    n = done.sum("realization")
    out = xr.Dataset()
    out["n_completed"] = _attrs(n, "1", "completed realizations used in the statistics")

    cars = n_cars(ds)
    for stat in _PER_MODE_MEANS:
        if not _has(ds, stat):
            continue
        name, units, desc = stat.quantity, stat.units, stat.summary
        x = stat.compute(ds, cars).where(done)
        _describe(out, name, x, units, desc, qs, confidence, ci_method)
        if name in edges_all:
            edges = edges_all[name]
            centres = 0.5 * (edges[1:] + edges[:-1])
            dens = _along(histogram, x, f"{name}_bin", centres.size, edges=edges)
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
        ks = xr.concat([(cls == c).where(done, False).sum("realization")
                        for c in LocalizationClass], dim="localization_class").assign_coords(
            localization_class=[c.label for c in LocalizationClass])
        p, ci = _proportion(ks, nm.broadcast_like(ks), confidence)
        out["class_probability"] = _attrs(p, "1", "probability of each localization class")
        out["class_probability_ci"] = _attrs(ci, "1", f"{confidence:.0%} Wilson interval")
    for stat in STATISTICS.values():
        if stat.kind == "proportion" and stat.per_mode and _has(ds, stat):
            _probability(out, stat, stat.compute(ds, cars), done, confidence)

    if "critical_speed" in ds:
        _critical(out, ds, done, qs, confidence, ci_method, cars)

    out.attrs = {
        "confidence": confidence,
        "mean_ci_method": ("Student t (normal approximation)" if ci_method == "t"
                           else "scipy.stats.bootstrap, BCa, 2000 resamples"),
        "proportion_ci_method": "Wilson score (scipy.stats.binomtest.proportion_ci)",
        "sweep_dims": names_attr(sweep_dims(ds)),
        "kmh_per_u": kmh_per_u(ds),
        "source_schema_version": ds.attrs.get("schema_version", ""),
    }
    return out


def _coarse(ds: xr.Dataset) -> xr.Dataset:
    """A dask-backed store with its realization chunks merged to about
    :data:`SUMMARY_CHUNK_BYTES` of ``frequency`` each (never split): the statistics are a few
    passes over each variable, and a graph of many small chunks costs more in scheduling than
    in arithmetic (the million-realization store's 100 chunks: 13.5 s against 5.8 s merged
    to 4, measured 2026-12-25 on the 2-core machine). Sums then run in another order: means
    and deviations can move in the last bits (1e-14 relative there); counts, quantiles and
    densities do not."""
    f = ds.get("frequency")
    if f is None or f.chunks is None or "realization" not in f.dims:
        return ds
    n = ds.sizes["realization"]
    row = max(1, f.nbytes // max(n, 1))
    current = max(f.chunksizes["realization"])
    want = max(current, min(n, SUMMARY_CHUNK_BYTES // row))
    return ds if want == current else ds.chunk({"realization": want})


def _describe(out: xr.Dataset, name: str, x: xr.DataArray, units: str, desc: str,
              qs: FloatArray, confidence: float, ci_method: CIMethod) -> None:
    cnt = x.count("realization")
    # sum / count rather than nanmean: no all-NaN warnings for empty cells
    mean = x.sum("realization", skipna=True) / cnt.where(cnt > 0)
    dev2 = ((x - mean) ** 2).sum("realization", skipna=True)
    std = (dev2 / (cnt - 1).where(cnt >= 2)) ** 0.5
    out[f"{name}_mean"] = _attrs(mean, units, f"mean {desc}")
    out[f"{name}_std"] = _attrs(std, units, f"standard deviation (ddof=1) of the {desc}")
    if ci_method == "t":
        hw = _t_halfwidth(std, cnt, confidence)
        ci = _bound(mean - hw, mean + hw)
    else:
        ci = _along(bootstrap_ci, x, "bound", 2, vectorize=True, confidence=confidence)
        ci = ci.assign_coords(bound=["lower", "upper"])
    out[f"{name}_mean_ci"] = _attrs(ci, units, f"{confidence:.0%} confidence interval of the "
                                    f"mean ({'Student t' if ci_method == 't' else 'bootstrap'})")
    q = _along(quantiles, x, "quantile", qs.size, q=qs).assign_coords(quantile=qs)
    out[f"{name}_quantile"] = _attrs(q, units, f"quantiles of the {desc}")


def _probability(out: xr.Dataset, stat: Statistic, x: xr.DataArray, done: xr.DataArray,
                 confidence: float) -> None:
    """A proportion statistic and its Wilson interval over the ``done`` realizations."""
    k = x.where(done, 0.0).sum("realization")
    p, ci = _proportion(k, done.sum("realization"), confidence)
    out[stat.name] = _attrs(p, stat.units, stat.summary)
    out[f"{stat.name}_ci"] = _attrs(ci, stat.units,
                                    f"{confidence:.0%} Wilson interval{stat.ci_note}")


def _critical(out: xr.Dataset, ds: xr.Dataset, done: xr.DataArray, qs: FloatArray,
              confidence: float, ci_method: CIMethod, cars: int | xr.DataArray | None) -> None:
    """The train-level statistics (over the realizations whose critical-speed search
    succeeded), u_cr's censored quantiles, the ordered train's u_cr and the onset counts."""
    completed_ = done
    done = speed_valid(ds, done)
    n = done.sum("realization")
    speed = [s for s in STATISTICS.values()
             if not s.per_mode and s.needs == "critical_speed" and _has(ds, s)]
    for stat in speed:
        if stat.kind == "mean":
            _describe(out, stat.quantity, stat.compute(ds, cars).where(done), stat.units,
                      stat.summary, qs, confidence, ci_method)
    u = ds["critical_speed"].astype(float)
    censored = xr.where(done, u.fillna(np.inf), np.nan)
    q = _along(quantiles, censored, "quantile", qs.size, q=qs).assign_coords(quantile=qs)
    out["critical_speed_quantile"] = _attrs(
        q, "1", "quantiles of u_cr, stable realizations counted as +inf (inf: > u_max)")
    out["critical_speed_n_valid"] = _attrs(n, "1", "completed realizations whose critical "
                                           "speed search succeeded (used for u_cr statistics)")
    out["critical_speed_n_failed"] = _attrs(
        (completed_ & ~done).sum("realization"), "1", "completed realizations without a valid "
        "critical speed (search failed or rejected by the guards; in no u_cr statistic)")
    for stat in speed:
        if stat.kind == "proportion":
            _probability(out, stat, stat.compute(ds, cars), done, confidence)
    if "ordered_critical_speed" in ds:
        out["ordered_critical_speed"] = _attrs(ds["ordered_critical_speed"].astype(float), "1",
                                               "critical speed of the ordered train")
    if "instability_kind" in ds and "instability_mode" in ds:
        # every completed realization, an invalid one as failed (mode 0) even where a store
        # written before the 'failed' code holds 0 (stable) for it
        invalid = completed_ & ~done
        kind = xr.where(invalid, int(InstabilityKind.FAILED), ds["instability_kind"])
        mode = xr.where(invalid, 0, ds["instability_mode"])
        top = int(max(int(mode.max()), 0))  # the one eager step: the onset-mode coordinate
        counts = xr.concat([
            xr.concat([((kind == kc) & (mode == m) & completed_).sum("realization")
                       for m in range(top + 1)], dim="onset_mode")
            for kc in InstabilityKind], dim="instability_kind")
        counts = counts.assign_coords(instability_kind=[k.label for k in InstabilityKind],
                                      onset_mode=np.arange(top + 1))
        out["instability_count"] = _attrs(counts, "1", "completed realizations per instability "
                                          "kind and onset mode (mode 0: none, stable up to "
                                          "u_max, or failed)")
        n_all = completed_.sum("realization")
        out["instability_fraction"] = _attrs((counts / n_all.where(n_all > 0)).astype(float),
                                             "1", "fraction of completed realizations per "
                                             "kind and onset mode")


__all__ = ["DEFAULT_BINS", "MEASURES", "QUANTILES", "length_coord", "n_cars", "summarize"]
