"""The results store: one xarray Dataset in Zarr v3, a template first, then region writes.

Layout: the root group is the Dataset (``xarray.open_zarr(path)``); the subgroup ``_ledger``
holds the completion ledger, ``block_writes`` (point, block) and ``point_writes`` (point):
how many times each block (each grid point's reference task) was written, set after its
data. The template (:mod:`pipeline.study.template`) is written first; data arrive by region
writes of whole chunks (:class:`StoreWriter`). Only the client process writes. This module
reads an existing store's state and writes into it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr

import pipeline
from pipeline.study.kernel import SEARCH_NAME
from pipeline.study.resolve import ResolvedStudy, StudyPoint
from pipeline.study.schema import SCHEMA_VERSION, VarSpec
from pipeline.study.template import LEDGER, variable_specs


class StoreError(ValueError):
    """The store cannot be used for this run (other study, other block size, not a store)."""


def _array(group: zarr.Group, name: str) -> zarr.Array:
    node = group[name]
    if not isinstance(node, zarr.Array):
        raise KeyError(f"{name} is not an array")
    return node


def _group(group: zarr.Group, name: str) -> zarr.Group:
    node = group[name]
    if not isinstance(node, zarr.Group):
        raise KeyError(f"{name} is not a group")
    return node


# ------------------------------------------------------------------ existing stores
@dataclass
class StoreState:
    """What an existing store says about itself."""

    path: Path
    attrs: dict[str, Any]
    block_writes: np.ndarray  # (point, block) int
    point_writes: np.ndarray  # (point,) int
    block_size: int

    @property
    def blocks_done(self) -> int:
        return int(np.count_nonzero(self.block_writes))

    @property
    def points_done(self) -> int:
        return int(np.count_nonzero(self.point_writes))


def is_store(path: Path) -> bool:
    return (Path(path) / "zarr.json").is_file()


def read_state(path: Path) -> StoreState:
    """Attrs and ledger of a store; StoreError if it is not a pipeline study store."""
    path = Path(path)
    if not is_store(path):
        raise StoreError(f"{path}: not a Zarr store written by 'pipeline run' (no zarr.json)")
    try:
        root = zarr.open_group(path, mode="r", use_consolidated=False)
        attrs = dict(root.attrs)
        ledger = _group(root, LEDGER)
        bw = np.asarray(_array(ledger, "block_writes")[...])
        pw = np.asarray(_array(ledger, "point_writes")[...])
        block_size = int(ledger.attrs["block_size"])  # type: ignore[arg-type]
    except (KeyError, ValueError, OSError) as exc:
        raise StoreError(f"{path}: not a complete pipeline study store ({exc})") from None
    if "schema_version" not in attrs or "study_hash" not in attrs:
        raise StoreError(f"{path}: not a pipeline study store (no schema_version/study_hash)")
    return StoreState(path, attrs, bw, pw, block_size)


def check_resumable(state: StoreState, rs: ResolvedStudy, measures: bool) -> None:
    """Refuse, with a clear message, to resume ``state`` with a different run.

    Parameters
    ----------
    state : StoreState
        The existing store.
    rs : ResolvedStudy
        The study of this run.
    measures : bool
        Whether this run computes the localization measures.

    Raises
    ------
    StoreError
        Other schema version, study, pipeline version, block size, critical-speed search or
        measures setting.
    """
    a, p = state.attrs, state.path
    if a.get("schema_version") != SCHEMA_VERSION:
        newer = isinstance(a.get("schema_version"), int) and a["schema_version"] > SCHEMA_VERSION
        hint = ("written by a newer pipeline: upgrade pipeline to resume it, or use "
                "--overwrite to recompute" if newer else "use --overwrite to recompute")
        raise StoreError(f"{p}: store schema_version {a.get('schema_version')} differs from "
                         f"this pipeline's {SCHEMA_VERSION}; {hint}")
    if a.get("study_hash") != rs.study_hash:
        raise StoreError(
            f"{p}: holds a different study ('{a.get('study_name')}', hash "
            f"{str(a.get('study_hash'))[:12]}) than '{rs.name}' (hash {rs.study_hash[:12]}); "
            "use --overwrite to replace it, or --store for a new store")
    if a.get("pipeline_version") != pipeline.__version__:
        raise StoreError(f"{p}: written by pipeline {a.get('pipeline_version')}, this is "
                         f"{pipeline.__version__}; results would mix versions, use --overwrite")
    if state.block_size != rs.block_size:
        raise StoreError(
            f"{p}: was written with block_size {state.block_size}, this run uses "
            f"{rs.block_size}; resume with --block-size {state.block_size} (or run.block_size "
            f"= {state.block_size}), or use --overwrite")
    if rs.study.analyses.critical_speed is not None and a.get(
            "critical_speed_search", SEARCH_NAME) != SEARCH_NAME:
        raise StoreError(f"{p}: its critical speeds come from {a.get('critical_speed_search')}, "
                         f"this pipeline now uses {SEARCH_NAME}; results would mix "
                         "algorithms, use --overwrite")
    if bool(a.get("localization_measures")) != bool(measures):
        have = "with" if a.get("localization_measures") else "without"
        raise StoreError(f"{p}: was started {have} localization measures, this run "
                         f"{'computes' if measures else 'does not compute'} them; use "
                         "--overwrite")


# ------------------------------------------------------------------ writes
def _selection(rs: ResolvedStudy, point: StudyPoint, spec: VarSpec,
               realizations: slice | None) -> tuple[slice, ...]:
    sel = [slice(i, i + 1) for i in point.position]
    for d in spec.dims:
        sel.append(realizations if d == "realization" and realizations is not None
                   else slice(None))
    return tuple(sel)


class StoreWriter:
    """The single writer of a run: region writes of whole chunks, then the ledger.

    Writes go straight to the template's Zarr arrays (the variables' dtypes need no CF
    encoding: floats keep NaN as their fill value, integers have none), which costs a few
    milliseconds per block where ``Dataset.to_zarr(region=...)`` costs a few hundred.
    """

    def __init__(self, path: Path, rs: ResolvedStudy, measures: bool):
        self.path = Path(path)
        self.rs = rs
        self.specs = variable_specs(rs, measures)
        root = self._root = zarr.open_group(self.path, mode="r+", use_consolidated=False)
        # every chunk of a written block is stored, all-NaN/all-zero ones too: a done block
        # with a missing chunk has then lost data (pipeline verify reports it)
        self._arrays = {name: _array(root, name).with_config({"write_empty_chunks": True})
                        for name in self.specs}
        ledger = _group(root, LEDGER)
        self._block_writes = _array(ledger, "block_writes")
        timing = {"_started_unix": "block_started_unix",
                  "_finished_unix": "block_finished_unix", "_cpu_seconds": "block_cpu_seconds"}
        self._timing = {key: _array(ledger, name) for key, name in timing.items()
                        if name in ledger}
        self._point_writes = _array(ledger, "point_writes")
        self.block_counts = np.asarray(self._block_writes[...])
        self.point_counts = np.asarray(self._point_writes[...])

    def _write(self, point: StudyPoint, arrays: dict[str, np.ndarray], group: str,
               realizations: slice | None) -> None:
        lead = (1,) * len(self.rs.sweep_dims)
        for name, spec in self.specs.items():
            if spec.group != group:
                continue
            if name not in arrays:
                raise KeyError(f"task result lacks {name!r}")
            arr = np.asarray(arrays[name]).astype(spec.dtype, copy=False)
            self._arrays[name][_selection(self.rs, point, spec, realizations)] = arr.reshape(
                lead + arr.shape)

    def write_block(self, point: StudyPoint, block: int, arrays: dict[str, np.ndarray]) -> None:
        start, stop = self.rs.block_range(block)
        assert start % self.rs.block_size == 0  # whole chunks only
        self._write(point, arrays, "block", slice(start, stop))
        count = int(self.block_counts[point.index, block]) + 1
        for key, arr in self._timing.items():
            if key in arrays:
                arr[point.index, block] = float(np.asarray(arrays[key]))
        self._block_writes[point.index, block] = count  # ledger entry last: the data are in
        self.block_counts[point.index, block] = count

    def write_point(self, point: StudyPoint, arrays: dict[str, np.ndarray]) -> None:
        self._write(point, arrays, "point", None)
        count = int(self.point_counts[point.index]) + 1
        self._point_writes[point.index] = count
        self.point_counts[point.index] = count

    # -------------------------------------------------------------- the stopping rule
    def stopped_at(self) -> np.ndarray:
        """(point,) realizations each grid point uses: its stopping decision, else all."""
        return realizations_used(self._root, len(self.rs.points), self.rs.realizations)

    def read_stop(self) -> list[Any]:
        """Per grid point: its recorded stopping :class:`~pipeline.study.stopping.Decision`,
        or None (no decision yet, or no stopping rule)."""
        from pipeline.study.stopping import Decision

        P = len(self.rs.points)
        if "stopping_realizations" not in self._arrays:
            return [None] * P
        get = {k: np.asarray(self._arrays[k][...]).reshape(-1) for k in
               ("stopping_realizations", "stopping_estimate", "stopping_halfwidth",
                "stopping_target_met")}
        out: list[Any] = []
        for p in self.rs.points:
            i = p.index  # flat C-order index of the sweep grid, as reshape(-1) orders it
            n = int(get["stopping_realizations"][i])
            out.append(None if n <= 0 else Decision(
                n, float(get["stopping_estimate"][i]), float(get["stopping_halfwidth"][i]),
                bool(get["stopping_target_met"][i])))
        return out

    def read_block_variables(self, point: StudyPoint, names: list[str]
                             ) -> dict[str, np.ndarray]:
        """The point's stored values of block variables, realization first."""
        out = {}
        for name in names:
            spec = self.specs[name]
            lead = len(self.rs.sweep_dims)
            arr = np.asarray(self._arrays[name][_selection(self.rs, point, spec, None)])
            out[name] = arr.reshape(arr.shape[lead:])
        return out

    def read_point_variables(self, point: StudyPoint, names: list[str]
                             ) -> dict[str, np.ndarray]:
        """The point's stored values of point variables (those this store has)."""
        lead = len(self.rs.sweep_dims)
        out = {}
        for name in names:
            if name in self.specs:
                arr = np.asarray(self._arrays[name][_selection(self.rs, point,
                                                               self.specs[name], None)])
                out[name] = arr.reshape(arr.shape[lead:])
        return out

    def write_stop(self, point: StudyPoint, n: int, estimate: float, halfwidth: float,
                   met: bool) -> None:
        """Record a grid point's stopping decision, then blank everything past it."""
        self._write(point, {"stopping_realizations": np.asarray(n),
                            "stopping_estimate": np.asarray(estimate),
                            "stopping_halfwidth": np.asarray(halfwidth),
                            "stopping_target_met": np.asarray(int(met))}, "stop", None)
        self.trim(point, n)

    def trim(self, point: StudyPoint, n: int) -> None:
        """Realizations >= n of the point: fill values in written blocks, ledger entries 0
        for the blocks that start at or after n (idempotent: a resumed run repeats it)."""
        for block in range(self.rs.n_blocks):
            start, stop = self.rs.block_range(block)
            if stop <= n or self.block_counts[point.index, block] == 0:
                continue
            lo = max(start, n)
            lead = len(self.rs.sweep_dims)
            for name, spec in self.specs.items():
                if spec.group != "block":
                    continue
                arr = self._arrays[name]  # dims: sweep..., realization, ...
                shape = (1,) * lead + (stop - lo,) + tuple(arr.shape[lead + 1:])
                arr[_selection(self.rs, point, spec, slice(lo, stop))] = spec.blank(shape)
            if start >= n:
                self._block_writes[point.index, block] = 0
                self.block_counts[point.index, block] = 0


def realizations_used(root: zarr.Group, n_points: int, realizations: int) -> np.ndarray:
    """(point,) realizations each grid point of the store uses: its recorded stopping
    decision (``stopping_realizations`` > 0), else all ``realizations``."""
    if "stopping_realizations" not in root:
        return np.full(n_points, realizations, dtype=np.int64)
    n = np.asarray(_array(root, "stopping_realizations")[...]).reshape(-1)
    return np.where(n > 0, n, realizations).astype(np.int64)


def blank_rows(specs: dict[str, VarSpec], arrays: dict[str, np.ndarray], k: int
               ) -> dict[str, np.ndarray]:
    """A block result with its realizations from row k on set to the fill values.

    Parameters
    ----------
    specs : dict
        The store's variables.
    arrays : dict
        A block's results, realization first.
    k : int
        First row blanked.

    Returns
    -------
    dict
        A copy of ``arrays`` with the block variables' rows k: replaced.
    """
    out = dict(arrays)
    for name, spec in specs.items():
        if spec.group == "block" and name in arrays and spec.dims[:1] == ("realization",):
            a = np.array(arrays[name], copy=True)
            a[k:] = spec.fill
            out[name] = a
    return out


# ------------------------------------------------------------------ info
def store_info(path: Path) -> dict[str, Any]:
    """Summary of a store: study, dims, variables, completeness."""
    state = read_state(Path(path))
    ds = xr.open_zarr(path, consolidated=False)
    try:
        blocks_total = state.block_writes.size
        bs = state.block_size
        R = int(state.attrs["n_realizations"])
        P, nb = state.block_writes.shape
        used = realizations_used(zarr.open_group(path, mode="r", use_consolidated=False), P, R)
        stopping: list[dict[str, Any]] = []
        if "stopping_realizations" in ds:
            n = np.asarray(ds["stopping_realizations"].values).reshape(-1)
            est = np.asarray(ds["stopping_estimate"].values).reshape(-1)
            hw = np.asarray(ds["stopping_halfwidth"].values).reshape(-1)
            met = np.asarray(ds["stopping_target_met"].values).reshape(-1)
            stopping = [{"point": i, "realizations": int(n[i]) if n[i] > 0 else None,
                         "estimate": float(est[i]), "halfwidth": float(hw[i]),
                         "target_met": bool(met[i])} for i in range(P)]
        start = np.arange(nb)[None, :] * bs
        stop = np.minimum(np.minimum(start + bs, R), used[:, None])
        done = int(np.sum((state.block_writes > 0) * np.clip(stop - start, 0, None)))
        total = int(used.sum())
        return {
            "path": str(path),
            "study_name": state.attrs.get("study_name"),
            "study_hash": state.attrs.get("study_hash"),
            "pipeline_version": state.attrs.get("pipeline_version"),
            "schema_version": state.attrs.get("schema_version"),
            "seed": state.attrs.get("seed"),
            "block_size": bs,
            "dims": {str(k): int(v) for k, v in ds.sizes.items()},
            "variables": sorted(str(v) for v in ds.data_vars),
            "points": int(state.block_writes.shape[0]),
            "points_done": state.points_done,
            "blocks": blocks_total,
            "blocks_done": state.blocks_done,
            "realizations": total,
            "realizations_done": done,
            "rewritten_blocks": int(np.count_nonzero(state.block_writes > 1)),
            "complete": done == total and state.points_done == state.point_writes.size,
            "stopping": stopping,
            "study": json.loads(state.attrs["study"]),
        }
    finally:
        ds.close()


__all__ = ["StoreError", "StoreState", "StoreWriter", "blank_rows", "check_resumable",
           "is_store", "read_state", "realizations_used", "store_info"]
