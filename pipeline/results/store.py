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
from pipeline.study import StoreError, read_state


@dataclass(frozen=True)
class Ledger:
    """The store's completion ledger: ``block_writes`` (point, block), the block size."""

    block_writes: np.ndarray
    block_size: int


def read_ledger(path: Path) -> Ledger | None:
    """The engine's ledger (``pipeline.study.read_state``), or None for a store without one."""
    try:
        state = read_state(path)
    except StoreError:
        return None
    return Ledger(np.asarray(state.block_writes), int(state.block_size))


def realization_mask(ds: xr.Dataset, ledger: Ledger) -> xr.DataArray:
    """(sweep..., realization) True where the ledger marks the realization's block written."""
    sweep = sweep_dims(ds)
    shape = tuple(ds.sizes[d] for d in sweep)
    n_real = ds.sizes["realization"]
    block = np.arange(n_real) // ledger.block_size
    written = ledger.block_writes > 0  # (point, block), points in C order of the sweep grid
    mask = written[:, block].reshape(shape + (n_real,))
    return xr.DataArray(mask, dims=(*sweep, "realization"))


def open_store(path: str | Path) -> tuple[xr.Dataset, Ledger | None]:
    """The store as a lazy Dataset, with ``realization_done`` from the ledger when it has one."""
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise FileNotFoundError(f"{path}: not a Zarr v3 store (no zarr.json)")
    ds = xr.open_zarr(path, consolidated=False)
    ledger = read_ledger(path)
    if ledger is not None:
        ds = ds.assign(realization_done=realization_mask(ds, ledger))
    return ds, ledger


def point_index(ds: xr.Dataset, point: Mapping[str, Any]) -> int:
    """Flat (C-order) index of a sweep point given as {dim: coordinate value}."""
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


def ordered_parameters(ds: xr.Dataset, point: Mapping[str, Any]) -> Any:
    """The ordered model (train) of a sweep point, from the root attr ``ordered_trains``."""
    trains = ds.attrs.get("ordered_trains")
    if isinstance(trains, str):
        trains = json.loads(trains)
    if not isinstance(trains, list) or not trains:
        raise KeyError("ordered_trains: the store's root attrs do not hold the ordered trains")
    return parameters_from_dict(trains[point_index(ds, point)])


def realization_parameters(ds: xr.Dataset, point: Mapping[str, Any], realization: int
                           ) -> Any:
    """One disordered model (train): the ordered one times the stored ``factor_<property>``
    draws (the store's disorder model, root attr ``disorder_model``)."""
    base: Parameters = ordered_parameters(ds, point)
    sel = {d: v for d, v in point.items() if d in ds.dims}
    changes = {}
    for name in ds.data_vars:
        key = str(name)
        if not key.startswith("factor_"):
            continue
        field = key[len("factor_"):]
        factor = np.asarray(ds[key].sel(sel).isel(realization=realization).values, dtype=float)
        changes[field] = np.asarray(getattr(base, field)) * factor
    return base.replace(**changes)


__all__ = ["Ledger", "open_store", "ordered_parameters", "point_index", "read_ledger",
           "realization_mask", "realization_parameters", "store_model"]
