"""Reading a store's Dataset: sweep dims, completion, the stored study, SI scales, measures.

Works on the Dataset the engine writes (``xarray.open_zarr`` of a store, dask-backed or not),
on in-memory Datasets of the same layout, and on partly complete stores: a realization counts
once it is complete (all its ``frequency`` values are set and, when the Dataset carries a
``realization_done`` mask from the store's ledger, the ledger says so). Sweep dims (every dim
of ``critical_speed`` before ``realization``) stay dims of every output.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from typing import TypedDict

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from pipeline.codes import JSON
from pipeline.model import Scales, TrainParameters
from pipeline.stats import StatisticError
from pipeline.stats import speed_valid as stats_speed_valid
from pipeline.study.store.schema import read_names_attr


def sweep_dims(ds: xr.Dataset) -> tuple[str, ...]:
    """Sweep dims of the store: the dims of ``critical_speed`` in front of ``realization``.

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    tuple[str, ...]
        The sweep dimension names (empty without a sweep), from the first of ``critical_speed``,
        ``frequency``, ``solver_flag`` present.

    Raises
    ------
    StatisticError
        If the dataset has none of these variables.
    """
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

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    xarray.DataArray
        bool, dims (sweep..., realization), named ``completed``; under a stopping rule also False
        beyond the realizations a point uses (:func:`used_realizations`).

    Raises
    ------
    StatisticError
        If the dataset has neither ``frequency``, ``n_solves`` nor a ``factor_<property>``
        variable.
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
    ``stopping_realizations``, the full count while undecided); None without a rule.

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    xarray.DataArray or None
        Integer counts, dims (sweep...); None if the store has no ``stopping_realizations``.
    """
    if "stopping_realizations" not in ds:
        return None
    n = ds["stopping_realizations"]
    return xr.where(n > 0, n, max_realizations(ds))


def max_realizations(ds: xr.Dataset) -> int:
    """The study's ``realizations`` (the cap of a stopping rule): the root attribute
    ``n_realizations``, else the length of the ``realization`` dimension. Once every grid
    point of a stopping rule has stopped, the store's dimension is cut to the largest number
    used, so it can be shorter than the cap.

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    int
        Realizations per grid point the study asked for.
    """
    return int(ds.attrs.get("n_realizations", ds.sizes["realization"]))


def speed_valid(ds: xr.Dataset, done: xr.DataArray) -> xr.DataArray:
    """Completed realizations with a valid critical speed, as every critical-speed statistic
    counts them (:func:`pipeline.stats.speed_valid`).

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.
    done : xarray.DataArray
        bool (sweep..., realization), e.g. :func:`completed`.

    Returns
    -------
    xarray.DataArray
        ``done`` and ``solver_flag & SolverFlag.STABILITY_INVALID`` (the value 2) is 0: the
        realization's critical-speed values are not NaN for a failed search or a rejected
        result (instability_kind 3, 'failed'); ``done`` itself without ``solver_flag``.
    """
    out: xr.DataArray = stats_speed_valid(ds, done)
    return out


class Completion(TypedDict):
    """How complete a plain study's store is (:func:`completion`): realization counts, and
    block and stopping-rule counts (None without a ledger or a stopping rule)."""

    realizations_done: int
    realizations_planned: int
    realizations_flagged: int
    realizations_failed: int
    blocks_done: int | None
    blocks_planned: int | None
    stopping_points: int | None
    stopping_stopped_early: int | None
    stopping_target_met: int | None


def completion(ds: xr.Dataset, block_writes: ArrayLike | None = None) -> Completion:
    """Realizations done / planned, blocks done / planned from the store's ledger
    ``block_writes`` (point, block) when given (None otherwise), and how many written
    realizations carry a solver flag and how many have no valid critical speed
    (``realizations_failed``: solver_flag bit 2, stored as instability_kind 3 = failed).
    ``planned`` is the product of the realization and sweep sizes (under a stopping rule:
    the realizations each grid point uses, see
    :func:`used_realizations`); ``done`` counts the ledger's ``realization_done`` mask when the
    Dataset has one (written realizations, flagged or not), else :func:`completed`.
    ``stopping_points`` / ``stopping_stopped_early`` / ``stopping_target_met``: grid points
    with a stopping rule, those stopped before the maximum, those whose target was met (None
    without a rule).

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.
    block_writes : ArrayLike or None, default None
        The ledger's ``block_writes`` (point, block); nonzero = written.

    Returns
    -------
    Completion
        Keys ``realizations_done``, ``realizations_planned``, ``realizations_flagged``,
        ``realizations_failed`` (ints), ``blocks_done``, ``blocks_planned`` (None without
        ``block_writes``), ``stopping_points``, ``stopping_stopped_early``,
        ``stopping_target_met`` (None without a stopping rule).

    Raises
    ------
    StatisticError
        From :func:`completed` / :func:`sweep_dims` for a dataset without per-realization
        variables.
    """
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
        stop = {"points": int(n.size), "stopped_early": int(((n > 0) & (n < max_realizations(
            ds))).sum()), "target_met": int((ds["stopping_target_met"] > 0).sum())}
    failed = 0
    if "solver_flag" in ds and "critical_speed" in ds:
        failed = int((((ds["solver_flag"].astype(int) & 2) != 0) & written).sum())
    bw = None if block_writes is None else np.asarray(block_writes)
    return {
        "realizations_done": int(written.sum()),
        "realizations_planned": planned,
        "realizations_flagged": flagged,
        "realizations_failed": failed,
        "blocks_done": None if bw is None else int(np.count_nonzero(bw)),
        "blocks_planned": None if bw is None else int(bw.size),
        "stopping_points": stop["points"],
        "stopping_stopped_early": stop["stopped_early"],
        "stopping_target_met": stop["target_met"],
    }


def study_attrs(ds: xr.Dataset) -> dict[str, JSON]:
    """The resolved study stored in the root attrs (a JSON string or a mapping), or {}.

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    dict[str, JSON]
        The decoded study; ``{"text": raw}`` if the attribute is a string that is not JSON; {}
        if it is absent or neither a string nor a mapping.
    """
    raw = ds.attrs.get("study", {})
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return {"text": raw}
    return dict(raw) if isinstance(raw, Mapping) else {}


def _json_attr(ds: xr.Dataset, key: str) -> JSON:
    raw = ds.attrs.get(key)
    return _parse(raw) if isinstance(raw, str) else raw


def store_scales(ds: xr.Dataset) -> Scales:
    """SI scales of the store: a ``scales`` root attr, else those of the first ordered train
    (root attr ``ordered_trains``), else the paper's (``TrainParameters.paper().scales``).

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    Scales
        car_radius (m), k_ref (N/m), mass_per_length (kg/m); keys missing from the stored
        mapping take the ``Scales`` defaults.
    """
    raw = (ds.attrs.get("scales"), ds.attrs.get("ordered_trains"))
    if all(r is None or isinstance(r, str) for r in raw):
        return _scales_of(*raw)  # as stored: parsed once per store, not once per call
    return _scales(_json_attr(ds, "scales"), _json_attr(ds, "ordered_trains"))


@functools.lru_cache(maxsize=16)
def _scales_of(scales: str | None, trains: str | None) -> Scales:
    """:func:`_scales` of the two attrs as stored (JSON text; a sweep's ``ordered_trains``
    holds every point's train, and figures ask for the scales once per point)."""
    return _scales(_parse(scales), _parse(trains))


def _parse(raw: str | None) -> JSON:
    """JSON text parsed (None for None or text that is not JSON)."""
    try:
        return json.loads(raw) if raw is not None else None
    except json.JSONDecodeError:
        return None


def _scales(scales: JSON, trains: JSON) -> Scales:
    if scales is None and isinstance(trains, list) and trains and isinstance(trains[0], Mapping):
        scales = trains[0].get("scales")
    if isinstance(scales, Mapping):
        known = {k: _float(v) for k, v in scales.items()
                 if k in ("car_radius", "k_ref", "mass_per_length")}
        return Scales(**known)
    return TrainParameters.paper().scales


def _float(v: JSON) -> float:
    """``float(v)`` of a JSON value (null, lists and tables: float's TypeError)."""
    if not isinstance(v, str | int | float):
        raise TypeError(f"float() argument must be a string or a real number, not "
                        f"{type(v).__name__!r}")
    return float(v)


def kmh_per_u(ds: xr.Dataset) -> float:
    """km/h per unit of dimensionless u (:func:`store_scales`).

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.

    Returns
    -------
    float
        The factor converting dimensionless speeds u to km/h.
    """
    return float(store_scales(ds).u_to_kmh(1.0))


def measure(ds: xr.Dataset, name: str) -> xr.DataArray:
    """A per-mode measure from the store, ``gamma_n`` derived as gamma times the car count.

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened as a Dataset.
    name : str
        A variable of the store (e.g. ``participation_ratio``, ``localization_factor``, ``mac``)
        or ``"gamma_n"``.

    Returns
    -------
    xarray.DataArray
        The variable, dims as stored (sweep..., realization, mode); NaN where not computed.

    Raises
    ------
    StatisticError
        If ``name`` is neither ``gamma_n`` nor a variable of the dataset.
    """
    if name == "gamma_n":
        length = length_coord(ds)  # a model.n_cars sweep: each grid point's own N
        return ds["localization_factor"] * (ds[length] if length is not None
                                            else ds.sizes["car"])
    if name not in ds:
        names = sorted(map(str, ds.data_vars))
        raise StatisticError(f"{name}: not in the dataset (variables: {names})")
    return ds[name]


def n_cars(ds: xr.Dataset) -> int | xr.DataArray | None:
    """The store's number of cars (its ``car`` dim), None without one; for a ``model.n_cars``
    sweep (padded car dim) the sweep coordinate: each grid point's own N.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.

    Returns
    -------
    int, xarray.DataArray or None
        N, or N along the length sweep's dim.
    """
    length = length_coord(ds)
    if length is not None:
        return ds[length].astype(int)
    return int(ds.sizes["car"]) if "car" in ds.sizes else None


def point_n_cars(d: xr.Dataset) -> int:
    """The number of cars of one grid point's data (:func:`n_cars` at a point: in a
    ``model.n_cars`` sweep the point's own N, not the padded car dim).

    Parameters
    ----------
    d : xarray.Dataset
        A store's Dataset at one grid point (:func:`~pipeline.results.at_point`).

    Returns
    -------
    int
        N.
    """
    n = n_cars(d)
    if n is None:
        raise ValueError("point_n_cars: the dataset has no car dim")
    return int(n.values) if isinstance(n, xr.DataArray) else n


def length_coord(ds: xr.Dataset) -> str | None:
    """The sweep coordinate that sets ``model.n_cars`` (its ``study_path``), None without.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.

    Returns
    -------
    str or None
        The coordinate's name.
    """
    for name, coord in ds.coords.items():
        if read_names_attr(coord.attrs.get("study_path")) == ("model.n_cars",):
            return str(name)
    return None


__all__ = ["Completion", "completed", "completion", "kmh_per_u", "length_coord",
           "max_realizations", "measure", "n_cars", "point_n_cars", "speed_valid",
           "store_scales", "study_attrs", "sweep_dims", "used_realizations"]
