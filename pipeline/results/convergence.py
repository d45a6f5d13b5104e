"""Monte Carlo convergence of a store: running estimates with intervals against n."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.results.dataset import completed
from pipeline.results.summary import _attrs, _bound, n_cars
from pipeline.stats import CONFIDENCE, running
from pipeline.stats import statistic as declaration


def convergence(ds: xr.Dataset, statistic: str, *, confidence: float = CONFIDENCE
                ) -> xr.Dataset:
    """Running Monte Carlo estimate of a statistic with its confidence interval against the
    number of completed realizations ``n`` (1..R, in realization order; NaN past the last one).

    Means use the Student-t interval, probabilities the Wilson interval. Computed eagerly (a
    running estimate is sequential in n).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.
    statistic : str
        One of :data:`pipeline.stats.STATISTICS`; its per-realization value is computed by its
        declaration.
    confidence : float
        Confidence level of the intervals.

    Returns
    -------
    xarray.Dataset
        ``estimate`` (sweep..., [mode], n) and ``ci`` (..., n, bound); attrs ``statistic`` and
        ``confidence``.

    Raises
    ------
    pipeline.stats.StatisticError
        For an unknown statistic or one whose variables the store lacks.
    """
    stat = declaration(statistic)
    done = completed(ds)
    x, done = xr.broadcast(stat.compute(ds, n_cars(ds)), done)
    r = ds.sizes["realization"]
    res = xr.apply_ufunc(
        running, x.compute(), done.compute(),
        kwargs={"kind": stat.kind, "confidence": confidence},
        input_core_dims=[["realization"], ["realization"]], output_core_dims=[["n", "part"]],
    ).assign_coords(n=np.arange(1, r + 1))
    est = res.isel(part=0, drop=True)
    ci = _bound(res.isel(part=1, drop=True), res.isel(part=2, drop=True))
    out = xr.Dataset({"estimate": _attrs(est, stat.units, f"running {stat.description}"),
                      "ci": _attrs(ci, stat.units, f"{confidence:.0%} confidence interval ("
                                   f"{stat.interval})")})
    out["n"].attrs = {"units": "1", "description": "number of completed realizations"}
    out.attrs = {"statistic": stat.name, "confidence": confidence}
    return out


__all__ = ["convergence"]
