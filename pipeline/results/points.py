"""Sweep points of a store or of its summary: the point per-point views show, selection at a
point, and the completed realizations there."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeAlias

import numpy as np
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
    """Sweep dims of a store (:func:`~pipeline.results.sweep_dims`) or of a summary (its
    ``sweep_dims`` attr, a list; a store keeps that attr as text and is read by its variables).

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
           "point_dims"]
