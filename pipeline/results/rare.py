"""The data the report draws from a rare-event (subset simulation) store."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.results.derived import DataUnavailable, need

__all__ = ["rare_event_data"]


# ----------------------------------------------------------------------------- rare events
def rare_event_data(ds: xr.Dataset) -> xr.Dataset:
    """What the report's rare-event figure draws, from a rare-event store.

    Per completed level: threshold, conditional and cumulative probability (P_k = p_0 ...
    p_k), evaluations; the final estimate with its interval and CoV, the model evaluations
    and the plain Monte Carlo evaluations for the same CoV; per standard-normal variable the
    disorder factor given the event (mean, standard error) and unconditional; per mode the
    fraction of failing samples that flutter first in it.

    Parameters
    ----------
    ds : xarray.Dataset
        A rare-event store (``store_kind = "rare_event"``).

    Returns
    -------
    xarray.Dataset
        Dims ``level`` (completed levels only), ``variable``, ``mode``, ``bound``.
    """
    if ds.attrs.get("store_kind") != "rare_event":
        raise DataUnavailable("not a rare-event store")
    need(ds, "level_threshold", "level_evaluations", "event_probability")
    n = int((ds["level_evaluations"] > 0).sum())
    if n == 0:
        raise DataUnavailable("no level completed yet")
    lv = ds[["level_threshold", "level_probability", "level_evaluations"]].isel(
        level=slice(0, n)).load()
    cum = np.cumprod(lv["level_probability"].values)
    out = xr.Dataset(
        {"level_threshold": lv["level_threshold"], "level_probability": lv["level_probability"],
         "cumulative_probability": ("level", cum, {"units": "1", "long_name": "P_k = p_0 "
                                                   "... p_k (the last: the estimate)"}),
         "level_evaluations": lv["level_evaluations"]},
        attrs={"threshold": float(ds.attrs["threshold"]),
               "study_name": str(ds.attrs.get("study_name", "")),
               "confidence": float(ds.attrs.get("confidence", 0.95))})
    for name in ("event_probability", "event_probability_ci", "event_cov",
                 "event_cov_interval", "model_evaluations", "plain_mc_evaluations",
                 "event_converged", "event_bound", "event_disorder_mean", "event_disorder_se",
                 "disorder_mean", "event_mode_fraction", "ordered_critical_speed",
                 "importance_used"):
        if name in ds:
            out[name] = ds[name].load()
    return out
