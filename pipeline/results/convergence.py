"""Monte Carlo convergence of a store: running estimates with intervals against n."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.codes import LocalizationClass
from pipeline.results.dataset import completed, measure
from pipeline.results.summary import _attrs, _bound
from pipeline.stats import CONFIDENCE, CONVERGENCE_STATISTICS, running, statistic_kind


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
        x = (ds["localization_class"] == LocalizationClass.STRONG).astype(float)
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
        running, x.compute(), done.compute(), kwargs={"kind": kind, "confidence": confidence},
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


__all__ = ["convergence"]
