"""Weak and strong localization side by side: the localization classes of every mode at the
values of a sweep dim, with one mode shape per value that shows its ensemble's usual class."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.codes import LocalizationClass
from pipeline.results.dataset import completed, point_n_cars
from pipeline.results.derived import DataUnavailable
from pipeline.results.points import Point, PointValue, at_point, default_point, point_dims
from pipeline.results.store import store_model

#: Class order of the figure's stacks (bottom to top).
CLASS_ORDER = (LocalizationClass.STRONG, LocalizationClass.WEAK, LocalizationClass.EXTENDED)


def _label(dim: str, value: PointValue) -> str:
    text = f"{value:g}" if isinstance(value, int | float | np.number) else str(value)
    return f"{dim} = {text}"


def localization_sides(ds: xr.Dataset, summary: xr.Dataset,
                       point: Point | None = None, *,
                       max_sides: int = 4) -> xr.Dataset:
    """The localization classes at each value of the first sweep dim (the other dims at
    ``point``), side by side, and per value one mode shape of the mode whose P(strong) varies
    across them the most clearly (the lowest mode within 0.1 of the highest P(weak) at one
    value plus P(strong) at another):
    the first completed realization in which that mode has the class it most often has there.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (``mode_shape``, ``localization_class``, ``localization_factor``,
        ``participation_ratio``).
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of ``ds``, computed.
    point : mapping or None
        The point of the other sweep dims (None: :func:`~pipeline.results.default_point`).
    max_sides : int
        At most this many values (the first ones).

    Returns
    -------
    xarray.Dataset
        ``probability`` (side, mode, localization_class) and ``probability_ci`` (..., bound);
        ``shape`` (side, car, end), ``ordered_shape`` (side, car, end); ``shape_gamma_n``,
        ``shape_pr``, ``shape_class``, ``shape_realization``, ``shape_n_cars`` (side: the
        side's own N; in a ``model.n_cars`` sweep the shapes are padded with NaN past it).
        Coordinate ``side`` holds labels ("k_eta = 0.3"), ``side_value`` the dim's values.
        attrs ``dim``, ``shape_mode``, ``n_cars`` (the car dim), ``site``, ``rest`` (the other
        dims, in words).

    Raises
    ------
    DataUnavailable
        Without a sweep, without the variables, or without a completed realization at a value.
    """
    dims = point_dims(ds)
    if not dims:
        raise DataUnavailable("the study has one grid point (no sweep to compare)")
    for name in ("mode_shape", "localization_class", "localization_factor",
                 "participation_ratio"):
        if name not in ds:
            raise DataUnavailable(f"the store has no {name}")
    if "class_probability" not in summary:
        raise DataUnavailable("the summary has no class_probability")
    dim = dims[0]
    pt = default_point(ds) if point is None else dict(point)
    rest = {k: v for k, v in pt.items() if k != dim}
    d, s = at_point(ds, rest), at_point(summary, rest)
    values = list(d[dim].values[:max_sides]) if dim in d.coords else list(range(
        min(d.sizes[dim], max_sides)))
    if len(values) < 2:
        raise DataUnavailable(f"{dim} has one value")
    labels = [c.label for c in CLASS_ORDER]
    prob = s["class_probability"].sel({dim: values, "localization_class": labels})
    ci = s["class_probability_ci"].sel({dim: values, "localization_class": labels})
    # the mode that tells both stories best: weak at one value and strong at another
    strong = np.nan_to_num(prob.sel(localization_class=LocalizationClass.STRONG.label).values)
    weak = np.nan_to_num(prob.sel(localization_class=LocalizationClass.WEAK.label).values)
    both = weak[:, None, :] + strong[None, :, :]  # (value of weak, value of strong, mode)
    both[np.arange(len(values)), np.arange(len(values))] = -1.0  # two different values
    modes = prob["mode"].values
    score = both.max(axis=(0, 1))
    # the lowest mode within 0.1 of the best: low modes have shapes that read at a glance
    shape_mode = int(modes[int(np.flatnonzero(score >= score.max() - 0.1)[0])])
    n_cars = int(d.sizes["car"])  # a model.n_cars sweep: the longest train's
    shapes, ordered, g_n, prs, cls_, reals, own = [], [], [], [], [], [], []
    for v in values:
        dv_all = d.sel({dim: v})
        done = completed(dv_all).values
        dv = dv_all.sel(mode=shape_mode)
        cls = dv["localization_class"].values
        ok = done & (cls >= 0)
        if not ok.any():
            raise DataUnavailable(f"no completed realization at {_label(dim, v)}")
        usual = int(np.bincount(cls[ok].astype(int)).argmax())
        r = int(np.flatnonzero(ok & (cls == usual))[0])
        shapes.append(np.asarray(dv["mode_shape"].isel(realization=r).values))
        ordered.append(np.asarray(dv["ordered_mode_shape"].values) if "ordered_mode_shape" in dv
                       else np.full((n_cars, 2), np.nan))
        cars = point_n_cars(dv_all)  # the side's own N
        own.append(cars)
        g_n.append(float(dv["localization_factor"].values[r]) * cars)
        prs.append(float(dv["participation_ratio"].values[r]))
        cls_.append(LocalizationClass(usual).label)
        reals.append(int(dv["realization"].values[r]))
    side = [_label(dim, v) for v in values]
    out = xr.Dataset(
        {"probability": (("side", "mode", "localization_class"),
                         prob.transpose(dim, "mode", "localization_class").values),
         "probability_ci": (("side", "mode", "localization_class", "bound"),
                            ci.transpose(dim, "mode", "localization_class", "bound").values),
         "shape": (("side", "car", "end"), np.stack(shapes)),
         "ordered_shape": (("side", "car", "end"), np.stack(ordered)),
         "shape_gamma_n": ("side", g_n), "shape_pr": ("side", prs),
         "shape_class": ("side", cls_), "shape_realization": ("side", reals),
         "shape_n_cars": ("side", own)},
        coords={"side": side, "side_value": ("side", values), "mode": modes,
                "localization_class": labels, "bound": ["lower", "upper"]},
        attrs={"dim": dim, "shape_mode": shape_mode, "n_cars": n_cars,
               "site": store_model(ds).site_noun,
               "rest": ", ".join(_label(k, v) for k, v in rest.items())})
    return out


__all__ = ["CLASS_ORDER", "localization_sides"]
