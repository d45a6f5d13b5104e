"""The results store: one xarray Dataset in Zarr v3, a template first, then region writes.

Layout: the root group is the Dataset (``xarray.open_zarr(path)``); the subgroup ``_ledger``
holds the completion ledger, ``block_writes`` (point, block) and ``point_writes`` (point):
how many times each block (each grid point's reference task) was written, set after its
data. The template (every variable's metadata, the coordinates, the ordered-train-free
attrs) is built in a sibling temporary directory and renamed into place, so a store at the
path is always complete and valid. Data arrive by region writes of whole chunks:
``realization`` is chunked by the block size, sweep dims by 1, so no two blocks share a
chunk. Only the client process writes.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dask.array as da
import numpy as np
import xarray as xr
import zarr

import pipeline
from pipeline.model.parameters import DESCRIPTIONS
from pipeline.study.config import COUPLER_PROPERTIES
from pipeline.study.kernel import branch_labels, search_name
from pipeline.study.resolve import ResolvedStudy, StudyPoint, canonical_json, sweep_paths
from pipeline.study.schema import (
    COORD_ATTRS,
    END_LABELS,
    SCHEMA_VERSION,
    VARIABLES,
    VarSpec,
    factor_name,
    factor_spec,
)

LEDGER = "_ledger"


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


# ------------------------------------------------------------------ template
def variable_specs(rs: ResolvedStudy, measures: bool) -> dict[str, VarSpec]:
    """The variables this study's store holds."""
    an = rs.study.analyses
    have = {
        "always": True,
        "modal": an.modal is not None,
        "measures": an.modal is not None and measures,
        "critical_speed": an.critical_speed is not None,
        "loci": an.loci is not None,
        "disorder": True,
        "stopping": rs.study.stopping is not None,
    }
    specs: dict[str, VarSpec] = {}
    for f in rs.factor_fields:
        element = "coupler" if f in COUPLER_PROPERTIES else "car"
        specs[factor_name(f)] = factor_spec(f, element, DESCRIPTIONS[f])
    for name, spec in VARIABLES.items():
        if not have[spec.needs]:
            continue
        if "loci_realization" in spec.dims and rs.n_loci == 0:
            continue
        specs[name] = spec
    return specs


def _sizes(rs: ResolvedStudy) -> dict[str, int]:
    an = rs.study.analyses
    sizes = {name: len(v) for name, v in zip(rs.sweep_dims, rs.sweep_values, strict=True)}
    sizes.update(realization=rs.realizations, car=rs.n_cars, coupler=rs.n_cars - 1, end=2,
                 branch=2 * rs.n_dof, loci_realization=rs.n_loci)
    if an.modal is not None:
        sizes["mode"] = an.modal.n_modes
    if an.loci is not None:
        sizes["u"] = an.loci.n_u
    return sizes


def _coords(rs: ResolvedStudy) -> dict[str, Any]:
    an = rs.study.analyses
    coords: dict[str, Any] = {}
    paths = sweep_paths(rs.study)
    for axis, name, values, ps in zip(rs.study.sweep, rs.sweep_dims, rs.sweep_values, paths,
                                      strict=True):
        attrs = {"long_name": axis.description or f"sweep over {', '.join(ps)}",
                 "study_path": list(ps)}
        if len(ps) == 1:
            arr = np.array(values, dtype=object if isinstance(values[0], str) else None)
            coords[name] = xr.Variable((name,), arr, attrs)
        else:
            coords[name] = xr.Variable((name,), np.arange(len(values)), attrs)
            for j, p in enumerate(ps):
                col = [v[j] for v in values]
                arr = np.array(col, dtype=object if isinstance(col[0], str) else None)
                coords[f"{name}_{j}"] = xr.Variable((name,), arr, {"study_path": p})
    coords["realization"] = np.arange(rs.realizations)
    coords["car"] = np.arange(1, rs.n_cars + 1)
    coords["coupler"] = np.arange(1, rs.n_cars)
    coords["end"] = np.array(END_LABELS, dtype=object)
    if an.modal is not None:
        coords["mode"] = np.arange(1, an.modal.n_modes + 1)
    if an.loci is not None:
        coords["u"] = np.linspace(0.0, an.loci.u_max, an.loci.n_u)
        bm, bs = branch_labels(rs.n_dof)
        coords["branch"] = np.arange(2 * rs.n_dof)
        coords["branch_mode"] = ("branch", bm)
        coords["branch_sign"] = ("branch", bs)
        if rs.n_loci:
            coords["loci_realization"] = np.arange(rs.n_loci)
    return coords


def root_attrs(rs: ResolvedStudy, measures: bool) -> dict[str, Any]:
    st = rs.study
    return {
        "title": f"pipeline study {st.name}",
        "Conventions": "CF-1.10",
        "schema_version": SCHEMA_VERSION,
        "pipeline_version": pipeline.__version__,
        "study_name": st.name,
        "study_description": st.description,
        "study": canonical_json(st.model_dump(mode="python", exclude={"run"})),
        "study_hash": rs.study_hash,
        "seed": int(st.seed),
        "seed_scheme": "numpy SeedSequence(seed, spawn_key=(point, realization)); point = flat "
                       "index of the sweep grid point (C order), 0 without a sweep",
        "n_realizations": int(st.realizations),
        "block_size": int(rs.block_size),
        "sweep_dims": list(rs.sweep_dims),
        "n_points": len(rs.points),
        "localization_measures": bool(measures),
        "critical_speed_search": search_name(),
        "ordered_trains": canonical_json([p.base.as_dict() for p in rs.points]),
        "disorder_model": "p_j = p_ordered_j * factor_j; factor_<p> stores the factor "
                          "(mass disorder multiplies the inertia factor too)",
    }


def build_template(rs: ResolvedStudy, measures: bool) -> xr.Dataset:
    """The Dataset of the store with lazy (never computed) data: metadata only."""
    sizes = _sizes(rs)
    sweep = rs.sweep_dims
    data_vars = {}
    for name, spec in variable_specs(rs, measures).items():
        dims = sweep + spec.dims
        shape = tuple(sizes[d] for d in dims)
        chunks = tuple(1 if d in sweep else rs.block_size if d == "realization" else sizes[d]
                       for d in dims)
        dtype = np.dtype(spec.dtype)
        fill = np.nan if dtype.kind == "f" else 0
        arr = da.full(shape, fill, dtype=dtype, chunks=chunks)
        attrs = {"units": spec.units, "long_name": spec.description, **spec.attrs}
        data_vars[name] = xr.Variable(dims, arr, attrs)
    ds = xr.Dataset(data_vars, coords=_coords(rs), attrs=root_attrs(rs, measures))
    for name, attrs in COORD_ATTRS.items():
        if name in ds.coords:
            ds[name].attrs.update(attrs)
    return ds


def create_store(path: Path, rs: ResolvedStudy, measures: bool, *, overwrite: bool) -> None:
    """Write the template and an empty ledger next to ``path``, then move it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    for stale in path.parent.glob(f".{path.name}.tmp-*"):  # a killed creation (run holds the lock)
        shutil.rmtree(stale, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    template = build_template(rs, measures)
    template.to_zarr(tmp, mode="w-", compute=False, consolidated=False, zarr_format=3)
    root = zarr.open_group(tmp, mode="r+")
    ledger = root.create_group(LEDGER, attributes={
        "block_size": int(rs.block_size), "n_blocks": rs.n_blocks,
        "created_unix": time.time(),
        "description": "block_writes[point, block]: times the block's data were written "
                       "(set after the data); point_writes[point]: the same for the "
                       "grid point's reference task (ordered train, loci)"})
    P = len(rs.points)
    ledger.create_array("block_writes", shape=(P, rs.n_blocks), chunks=(1, 1), dtype="int32",
                        fill_value=0)
    for name in ("block_started_unix", "block_finished_unix", "block_cpu_seconds"):
        # timing of the task that computed the block (worker clock, wall and CPU seconds)
        ledger.create_array(name, shape=(P, rs.n_blocks), chunks=(1, 1), dtype="float64",
                            fill_value=np.nan)
    ledger.create_array("point_writes", shape=(P,), chunks=(1,), dtype="int32", fill_value=0)
    with warnings.catch_warnings():  # zarr: consolidated metadata is not in the v3 spec yet
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(tmp)
    if overwrite and path.exists():
        shutil.rmtree(path)
    os.rename(tmp, path)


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
    """Refuse, with a clear message, to resume ``state`` with a different run."""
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
            "critical_speed_search", search_name()) != search_name():
        raise StoreError(f"{p}: its critical speeds come from {a.get('critical_speed_search')}, "
                         f"this pipeline now uses {search_name()}; results would mix "
                         "algorithms, use --overwrite")
    if bool(a.get("localization_measures")) != bool(measures):
        have = "with" if a.get("localization_measures") else "without"
        raise StoreError(f"{p}: was started {have} localization measures "
                         "(pipeline.localization availability changed); use --overwrite")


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
                arr[_selection(self.rs, point, spec, slice(lo, stop))] = blank_like(arr.dtype,
                                                                                    shape)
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


def blank_like(dtype: np.dtype[Any], shape: tuple[int, ...]) -> np.ndarray:
    """The template's fill values: NaN for floats, 0 otherwise."""
    return np.full(shape, np.nan if dtype.kind == "f" else 0, dtype=dtype)


def blank_rows(specs: dict[str, VarSpec], arrays: dict[str, np.ndarray], k: int
               ) -> dict[str, np.ndarray]:
    """A block result with its realizations from row k on set to the fill values."""
    out = dict(arrays)
    for name, spec in specs.items():
        if spec.group == "block" and name in arrays and spec.dims[:1] == ("realization",):
            a = np.array(arrays[name], copy=True)
            a[k:] = np.nan if a.dtype.kind == "f" else 0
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
