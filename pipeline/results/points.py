"""Sweep points of a store or of its summary: the point per-point views show, selection at a
point, and the completed realizations there."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from typing import TypeAlias

import numpy as np
import pandas as pd
import xarray as xr

from pipeline.results.dataset import completed, sweep_dims
from pipeline.study.definition.config import SweepValue
from pipeline.study.store.schema import read_names_attr

#: The value of a sweep dim at a point: a study's sweep value, a store coordinate's (a numpy
#: scalar), or the index along a dim without a coordinate.
PointValue: TypeAlias = "SweepValue | np.generic"
#: A sweep point: sweep dim -> its value there ({} without a sweep).
Point: TypeAlias = "Mapping[str, PointValue]"


def point_dims(ds: xr.Dataset) -> tuple[str, ...]:
    """Sweep dims of a store or a summary: their ``sweep_dims`` attr (space-separated text, or
    a list in stores of schema <= 3), else the dims in front of the variables
    (:func:`~pipeline.results.sweep_dims`).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset or the output of :func:`~pipeline.results.summarize`.

    Returns
    -------
    tuple of str
        The sweep dims in store order (empty without a sweep).
    """
    dims = ds.attrs.get("sweep_dims")
    if isinstance(dims, str | list | tuple):  # a selection drops dims the attr still names
        return tuple(d for d in read_names_attr(dims) if d in ds.dims)
    return sweep_dims(ds)


def default_point(ds: xr.Dataset) -> dict[str, PointValue]:
    """The sweep point per-point figures and tables show: the last value of every sweep dim.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset or its summary.

    Returns
    -------
    dict[str, PointValue]
        {dim: coordinate value (or index for a dim without a coordinate)}; {} without a sweep.
    """
    return {d: ds[d].values[-1] if d in ds.coords else ds.sizes[d] - 1 for d in point_dims(ds)}


def sweep_points(ds: xr.Dataset) -> list[dict[str, PointValue]]:
    """Every sweep point of a store or its summary, in C order (the last sweep dim varies
    fastest, as the store's flat point index).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset or its summary.

    Returns
    -------
    list of dict[str, PointValue]
        One {dim: coordinate value (or index)} per grid point; [{}] without a sweep.
    """
    dims = point_dims(ds)
    axes = [list(ds[d].values) if d in ds.coords else list(range(ds.sizes[d])) for d in dims]
    return [dict(zip(dims, combo, strict=True)) for combo in itertools.product(*axes)]


def over_points(ds: xr.Dataset, make: Callable[[Point], xr.Dataset],
                points: Sequence[Point] | None = None,
                skip: tuple[type[Exception], ...] = (),
                attrs: tuple[str, ...] = ()) -> xr.Dataset:
    """A per-point result at every sweep point, stacked along a new ``point`` dim.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (its sweep dims and their coordinates).
    make : callable
        ``make(point)``: the Dataset of one point (e.g. ``lambda p: convergence_panels(ds,
        point=p)``); the sweep dims' scalar coordinates it keeps are dropped.
    points : sequence of Point or None
        The points (None: :func:`sweep_points`, every point in C order).
    skip : tuple of exception types
        Exceptions that leave a point out (listed in the attr ``points_left_out`` with their
        message) instead of ending the call.
    attrs : tuple of str
        Attrs of the points' results that differ from point to point, kept as variables
        ``attr_<name>`` along ``point`` (the others are kept where every point agrees).

    Returns
    -------
    xarray.Dataset
        The points' results joined along ``point`` (outer join of the other dims, padded with
        NaN; a dim without a coordinate gets one, 0, 1, ...; attrs that agree kept), with
        coordinates ``point`` (0, 1, ...), one per sweep dim along ``point`` and
        ``point_label`` ("dim = value, ..."); attrs ``sweep_dims`` and
        ``sweep_values`` (each dim's values over ``points``, also those left out).

    Raises
    ------
    Exception
        The last skipped exception when no point is left; any other exception of ``make``.
    """
    dims = point_dims(ds)
    pts: list[Point] = list(sweep_points(ds) if points is None else points)
    parts, kept, left = [], [], []
    last: Exception | None = None
    for pt in pts:
        try:
            part = make(pt)
        except skip as exc:
            left.append(f"{_label(pt)}: {exc}")
            last = exc
            continue
        part = part.drop_vars([d for d in dims if d in part.coords])
        for key in attrs:
            if key in part.attrs:
                part[f"attr_{key}"] = ((), part.attrs.pop(key))
        parts.append(part)
        kept.append(pt)
    if not parts:
        assert last is not None
        raise last
    parts = _aligned(parts)
    out = xr.concat(parts, dim="point", join="override", combine_attrs="drop_conflicts",
                    coords="minimal", compat="override")
    for name in list(out.coords):  # a coordinate along a joined dim: from any point that has it
        c = out[name]
        if name in out.indexes or "point" in c.dims or c.ndim != 1:
            continue
        values = list(c.values)
        for part in parts[1:]:
            for i, v in enumerate(part[name].values):
                if pd.isna(values[i]) and not pd.isna(v):
                    values[i] = v
        out = out.assign_coords({name: (c.dims, np.asarray(values, dtype=object)
                                        if c.dtype == object else np.asarray(values))})
    coords: dict[str, tuple[str, list[object]]] = {d: ("point", [p[d] for p in kept])
                                                    for d in dims}
    coords["point_label"] = ("point", [_label(p) for p in kept])
    out = out.assign_coords({"point": np.arange(len(kept)), **coords})
    out.attrs["sweep_dims"] = list(dims)
    out.attrs["sweep_values"] = [list(dict.fromkeys(_plain(p[d]) for p in pts)) for d in dims]
    if left:
        out.attrs["points_left_out"] = left
    return out


def _aligned(parts: list[xr.Dataset]) -> list[xr.Dataset]:
    """The parts reindexed to the union of each dim's index values, in first-seen order (a
    panel or mode only some points have, a longer train's cars)."""
    union: dict[str, list[object]] = {}
    parts = [p.assign_coords({d: np.arange(p.sizes[d]) for d in p.dims if d not in p.indexes})
             for p in parts]
    for part in parts:
        for dim in part.indexes:
            seen = union.setdefault(str(dim), [])
            seen.extend(v for v in part.indexes[dim] if v not in seen)
    out = []
    for part in parts:
        want = {d: v for d, v in union.items() if d in part.indexes
                and list(part.indexes[d]) != v}
        out.append(part.reindex(want) if want else part)
    return out


def _plain(v: object) -> object:
    return v.item() if isinstance(v, np.generic) else v


def _label(point: Point) -> str:
    return ", ".join(f"{k} = {v:g}" if isinstance(v, int | float | np.number) else f"{k} = {v}"
                     for k, v in point.items())


def at_point(ds: xr.Dataset, point: Point | None) -> xr.Dataset:
    """``ds`` at one sweep point.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset or its summary.
    point : mapping or None
        {dim: coordinate value} (dims without a coordinate: an index); None for
        :func:`default_point`, {} for no selection.

    Returns
    -------
    xarray.Dataset
        The selection (sweep dims of ``point`` dropped).
    """
    pt = default_point(ds) if point is None else dict(point)
    sel = {d: v for d, v in pt.items() if d in ds.coords}
    isel = {d: v for d, v in pt.items() if d not in ds.coords and d in ds.dims}
    out = ds.sel(sel) if sel else ds
    return out.isel(isel) if isel else out


def completed_realizations(ds: xr.Dataset) -> list[int]:
    """Positions along ``realization`` of the completed realizations of a store at one point.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset selected at one sweep point (:func:`at_point`).

    Returns
    -------
    list of int
        Ascending positions (:func:`~pipeline.results.completed`).
    """
    done = completed(ds).values
    return [int(i) for i in np.flatnonzero(done)]


__all__ = ["Point", "PointValue", "at_point", "completed_realizations", "default_point",
           "over_points", "point_dims", "sweep_points"]
