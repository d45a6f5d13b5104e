"""Opening a results store: the lazy Dataset with its ledger, its model and the ordered and
disordered models (trains) it describes."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from pipeline.model import DEFAULT_PRESET, MODELS, Model, Parameters, parameters_from_dict
from pipeline.results.dataset import study_attrs, sweep_dims
from pipeline.results.points import Point, PointValue
from pipeline.study import StoreError, read_state
from pipeline.study.definition.disorder import disordered_member
from pipeline.study.store.reader import open_dataset, usable_state
from pipeline.study.store.schema import RARE_STORE_KIND


@dataclass(frozen=True)
class Ledger:
    """The store's completion ledger: ``block_writes`` (point, block), the block size."""

    block_writes: np.ndarray
    block_size: int


def read_ledger(path: Path) -> Ledger | None:
    """The engine's ledger (``pipeline.study.read_state``), or None for a store without one.

    Parameters
    ----------
    path : pathlib.Path
        The store directory.

    Returns
    -------
    Ledger or None
        ``block_writes`` (point, block) and ``block_size``; None if the path is not a readable
        pipeline store (any StoreError is swallowed).
    """
    try:
        state = read_state(path)
    except StoreError:
        return None
    return Ledger(np.asarray(state.block_writes), int(state.block_size))


def realization_mask(ds: xr.Dataset, ledger: Ledger) -> xr.DataArray:
    """(sweep..., realization) True where the ledger marks the realization's block written.

    Parameters
    ----------
    ds : xarray.Dataset
        The store opened as a Dataset.
    ledger : Ledger
        Its ledger (`read_ledger`).

    Returns
    -------
    xarray.DataArray
        bool, dims (sweep..., realization).
    """
    sweep = sweep_dims(ds)
    shape = tuple(ds.sizes[d] for d in sweep)
    n_real = ds.sizes["realization"]
    block = np.arange(n_real) // ledger.block_size
    written = ledger.block_writes > 0  # (point, block), points in C order of the sweep grid
    mask = written[:, block].reshape(shape + (n_real,))
    return xr.DataArray(mask, dims=(*sweep, "realization"))


def open_store(path: str | Path) -> tuple[xr.Dataset, Ledger]:
    """The store as a lazy Dataset, with ``realization_done`` from its ledger.

    The store is checked first (:func:`pipeline.study.store.reader.usable_state`: every chunk the
    ledger says exists, the root attributes against their hashes), so no statistic is ever
    computed from a missing or damaged chunk.

    Parameters
    ----------
    path : str or pathlib.Path
        The store.

    Returns
    -------
    tuple
        The Dataset and the :class:`Ledger`.

    Raises
    ------
    StoreError
        Not a pipeline store, a schema this pipeline cannot read, edited attributes, or
        missing or damaged chunks (one line saying what and how to fix it).
    """
    state, damage = usable_state(path)
    if not damage.ok:
        fix = ("run the study again to recompute them" if damage.recomputable
               else "recompute the store with 'pipeline run --overwrite'")
        raise StoreError(f"{state.path}: {damage.summary()}; {fix} ('pipeline verify' lists "
                         "every damaged chunk)")
    ds = open_dataset(path)
    ledger = Ledger(np.asarray(state.block_writes), int(state.block_size))
    if not state.rare:
        ds = ds.assign(realization_done=realization_mask(ds, ledger))
    return ds, ledger


def store_kind(ds: xr.Dataset) -> str:
    """"rare_event" for a rare-event store, "study" for a plain one (the report's kinds).

    Parameters
    ----------
    ds : xarray.Dataset
        A store opened by :func:`open_store`.

    Returns
    -------
    str
    """
    return "rare_event" if ds.attrs.get("store_kind") == RARE_STORE_KIND else "study"


def point_index(ds: xr.Dataset, point: Point) -> int:
    """Flat (C-order) index of a sweep point given as {dim: coordinate value}.

    Parameters
    ----------
    ds : xarray.Dataset
        The store opened as a Dataset.
    point : Point
        Sweep dimension -> coordinate value; a sweep dimension not given takes its *last* index.

    Returns
    -------
    int
        The flat index; 0 for a store without a sweep.

    Raises
    ------
    ValueError
        If a given value is not a coordinate of its dimension.
    """
    sweep = sweep_dims(ds)
    if not sweep:
        return 0
    pos = []
    for d in sweep:
        values = list(ds[d].values) if d in ds.coords else list(range(ds.sizes[d]))
        pos.append(values.index(point[d]) if d in point else len(values) - 1)
    return int(np.ravel_multi_index(pos, tuple(ds.sizes[d] for d in sweep)))


def store_model(ds: xr.Dataset) -> Model[Any]:
    """The model of the store's study (:data:`pipeline.model.MODELS` of its ``[model] preset``).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (root attr ``study``).

    Returns
    -------
    Model
        The model; a store without a preset has :data:`pipeline.model.DEFAULT_PRESET`'s.
    """
    spec = study_attrs(ds).get("model")
    preset = str(spec.get("preset", DEFAULT_PRESET)) if isinstance(spec, Mapping) else (
        DEFAULT_PRESET)
    if preset not in MODELS:
        raise KeyError(f"model.preset: the store's model {preset!r} is not registered "
                       f"(pipeline.model.MODELS: {', '.join(MODELS)})")
    return MODELS[preset]


def ordered_parameters(ds: xr.Dataset, point: Point) -> Parameters:
    """The ordered model (train) of a sweep point, from the root attr ``ordered_trains``.

    Parameters
    ----------
    ds : xarray.Dataset
        The store opened as a Dataset.
    point : Point
        The sweep point, as in `point_index` ({} without a sweep).

    Returns
    -------
    Parameters
        The model's parameters (a ``TrainParameters`` for the trains).

    Raises
    ------
    KeyError
        If the root attrs hold no ``ordered_trains`` list.
    """
    trains = ds.attrs.get("ordered_trains")
    if isinstance(trains, str):
        trains = json.loads(trains)
    if not isinstance(trains, list) or not trains:
        raise KeyError("ordered_trains: the store's root attrs do not hold the ordered trains")
    return parameters_from_dict(trains[point_index(ds, point)])


def realization_parameters(ds: xr.Dataset, point: Point, realization: int) -> Parameters:
    """One disordered model (train): the ordered one times the stored ``factor_<property>``
    draws (the store's disorder model, root attr ``disorder_model``).

    Parameters
    ----------
    ds : xarray.Dataset
        The store opened as a Dataset.
    point : Point
        The sweep point, as in `point_index`.
    realization : int
        The realization's position along ``realization``.

    Returns
    -------
    Parameters
        The disordered parameters (validated by ``replace``).

    Raises
    ------
    KeyError
        If the root attrs hold no ordered trains.
    ParameterError
        If a factor is NaN (an unwritten realization) or makes a field leave its range.
    """
    base = ordered_parameters(ds, point)
    sel = {d: v for d, v in point.items() if d in ds.dims}
    factors = {}
    for name in ds.data_vars:
        key = str(name)
        if not key.startswith("factor_"):
            continue
        field = key[len("factor_"):]
        factor = np.asarray(ds[key].sel(sel).isel(realization=realization).values, dtype=float)
        factors[field] = factor[:np.size(getattr(base, field))]  # a length sweep pads the rest
    return disordered_member(base, factors)


def load_realization(store: str | Path | xr.Dataset, realization: int,
                     **point: PointValue) -> Parameters:
    """The exact train (parameter set) of one stored realization, for any model, sweep point
    or store kind: ``critical_speed(load_realization(...), u_max)`` gives its stored critical
    speed bit for bit.

    Parameters
    ----------
    store : str, pathlib.Path or xarray.Dataset
        The store (checked first, :func:`open_store`), or a Dataset it opened.
    realization : int
        The realization (its index along ``realization``); in a rare-event store the sample's
        index within its level (along ``sample``), or within the importance stage.
    **point
        A plain store's sweep point, every sweep dim by its coordinate value (e.g.
        ``n_cars=128``); a rare-event store's ``level=k`` (the k-th subset level's samples,
        0-based) or ``level="importance"`` (the importance stage's samples).

    Returns
    -------
    Parameters
        The disordered parameter set (a ``TrainParameters`` for the trains): the ordered
        model of the point (root attr ``ordered_trains``) with every disordered field times
        its stored factor (plain), or times ``1 + F^-1(Phi(z))`` of the sample's stored
        standard-normal coordinates (rare).

    Raises
    ------
    KeyError
        For a sweep dim or level not given, or one the store does not have.
    IndexError
        For a realization outside the store.
    ValueError
        For a realization not written yet (its factors are NaN).

    Examples
    --------
    The store of ``pipeline run studies/ltb_distributed_kf_kb.toml``; realization 17's train
    has the stored critical speed:

    >>> import xarray as xr
    >>> from pipeline import critical_speed, load_realization
    >>> store = "results/ltb_distributed_kf_kb.zarr"
    >>> train = load_realization(store, 17)
    >>> critical_speed(train, 15.0).u == float(xr.open_zarr(store).critical_speed[17])
    True
    """
    ds = store if isinstance(store, xr.Dataset) else open_store(store)[0]
    if store_kind(ds) == "rare_event":
        return _rare_realization(ds, realization, point)
    sweep = sweep_dims(ds)
    unknown = sorted(set(point) - set(sweep))
    missing = [d for d in sweep if d not in point]
    if unknown or missing:
        raise KeyError(f"point: the store's sweep dims are {list(sweep) or 'none'}; "
                       + (f"give {', '.join(missing)}" if missing else
                          f"{', '.join(unknown)} is not one of them"))
    n = ds.sizes["realization"]
    if not 0 <= int(realization) < n:
        raise IndexError(f"realization: {realization} outside [0, {n - 1}]")
    return realization_parameters(ds, point, int(realization))


def _rare_realization(ds: xr.Dataset, i: int, point: Point) -> Parameters:
    """A rare-event store's sample: the study's draw from its stored z (as the kernel)."""
    from pipeline.study.definition.config import parse_study
    from pipeline.study.definition.disorder import draw_factors
    from pipeline.study.definition.resolve import resolve

    if set(point) != {"level"}:
        raise KeyError("point: a rare-event store's samples are selected by level=k (0-based) "
                       "or level='importance'")
    level = point["level"]
    if level == "importance":
        if "importance_z" not in ds:
            raise KeyError("level: the store has no importance stage")
        z = np.asarray(ds["importance_z"].values)
    else:
        n_levels = (int(np.count_nonzero(np.isfinite(ds["sample_z"].values[:, 0, 0])))
                    if "level_evaluations" not in ds else
                    int((ds["level_evaluations"] > 0).sum()))
        if not isinstance(level, int | np.integer) or not 0 <= int(level) < n_levels:
            raise KeyError(f"level: {level!r} is not a completed level (0..{n_levels - 1}) or "
                           "'importance'")
        z = np.asarray(ds["sample_z"].values[int(level)])
    if not 0 <= int(i) < z.shape[0]:
        raise IndexError(f"realization: sample {i} outside [0, {z.shape[0] - 1}]")
    rs = resolve(parse_study(json.loads(str(ds.attrs["study"]))))
    p = rs.points[0]
    factors = draw_factors(p.study, p.base, rs.seed, p.index, [0], rs.factor_fields,
                           normal=z[int(i):int(i) + 1])
    return disordered_member(p.base, factors)


__all__ = ["Ledger", "load_realization", "open_store", "ordered_parameters", "point_index",
           "read_ledger", "realization_mask", "realization_parameters", "store_kind",
           "store_model"]
