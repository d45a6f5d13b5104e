"""The data the report draws from a rare-event (subset simulation) store."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline.results.derived import DataUnavailable, need
from pipeline.study.store.reader import open_dataset

__all__ = ["RareAgreement", "rare_agreement", "rare_event_data"]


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


@dataclass(frozen=True)
class RareAgreement:
    """Two rare-event estimates of one question side by side: ``agree`` when each estimate
    lies inside the other's interval; ``overlap`` when the intervals overlap."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    methods: tuple[str, str]
    agree: bool
    overlap: bool

    def line(self) -> str:
        """One line: both estimates with their intervals and the verdict."""
        def one(m: str, v: tuple[float, float, float]) -> str:
            return f"{m} {v[0]:.4g} [{v[1]:.3g}, {v[2]:.3g}]"
        verdict = ("agree (each inside the other's interval)" if self.agree else
                   "overlap only" if self.overlap else "DISAGREE beyond both intervals")
        return f"{one(self.methods[0], self.a)} vs {one(self.methods[1], self.b)}: {verdict}"


def rare_agreement(a: str | Path | xr.Dataset, b: str | Path | xr.Dataset) -> RareAgreement:
    """Whether two rare-event stores of one question agree within their intervals.

    Parameters
    ----------
    a, b : str, pathlib.Path or xarray.Dataset
        Two complete rare-event stores (e.g. a subset and an active-learning one) of the same
        event (the same threshold).

    Returns
    -------
    RareAgreement

    Raises
    ------
    ValueError
        If the stores ask about different thresholds.
    """
    def read(x: str | Path | xr.Dataset) -> tuple[tuple[float, float, float], str, float]:
        ds = x if isinstance(x, xr.Dataset) else open_dataset(x)
        need(ds, "event_probability", "event_probability_ci")
        lo, hi = (float(v) for v in ds["event_probability_ci"].values)
        return ((float(ds["event_probability"]), lo, hi),
                str(ds.attrs.get("method", "subset")), float(ds.attrs["threshold"]))

    va, ma, ta = read(a)
    vb, mb, tb = read(b)
    if ta != tb:
        raise ValueError(f"the stores ask about different events: u_cr < {ta:g} and < {tb:g}")
    agree = va[1] <= vb[0] <= va[2] and vb[1] <= va[0] <= vb[2]
    overlap = va[1] <= vb[2] and vb[1] <= va[2]
    return RareAgreement(va, vb, (ma, mb), agree, overlap)
