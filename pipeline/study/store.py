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
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr

import pipeline
from pipeline.study.errors import StoreError
from pipeline.study.integrity import Damage, read_entries, scan
from pipeline.study.kernel import SEARCH_NAME, search_name
from pipeline.study.replace import pending_swap
from pipeline.study.resolve import ResolvedStudy, StudyPoint
from pipeline.study.schema import SCHEMA_VERSION, VarSpec
from pipeline.study.template import LEDGER, variable_specs

#: Oldest store schema still read (info, report, verify); resuming needs SCHEMA_VERSION.
OLDEST_READABLE_SCHEMA = 1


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
    """What an existing store says about itself.

    ``ledger_damage`` lists the ledger entries that could not be read (chunk key, index):
    they are 0 in ``block_writes`` / ``point_writes``, i.e. not done.
    """

    path: Path
    attrs: dict[str, Any]
    block_writes: np.ndarray  # (point, block) int
    point_writes: np.ndarray  # (point,) int
    block_size: int
    ledger_damage: list[tuple[str, tuple[int, ...]]] = field(default_factory=list)

    @property
    def blocks_done(self) -> int:
        return int(np.count_nonzero(self.block_writes))

    @property
    def points_done(self) -> int:
        return int(np.count_nonzero(self.point_writes))


def is_store(path: Path) -> bool:
    return (Path(path) / "zarr.json").is_file()


def missing_store_error(path: Path) -> StoreError:
    """The error for a path that holds no store (with the fix for an interrupted overwrite)."""
    aside = pending_swap(Path(os.path.realpath(path)))
    if aside is not None:
        return StoreError(f"{path}: no store here, but an interrupted 'pipeline run "
                          f"--overwrite' left a complete one beside it ({aside.name}); run the "
                          "same command again to finish it")
    if Path(path).is_symlink():
        return StoreError(f"{path}: is a symbolic link to {os.readlink(path)}, which does not "
                          "exist")
    return StoreError(f"{path}: no such store (the path does not exist)")


def open_root(path: Path) -> tuple[zarr.Group, dict[str, Any]]:
    """The root group and attrs of a Zarr store; StoreError if it is none or unreadable."""
    path = Path(path)
    if not path.exists():
        raise missing_store_error(path)
    if not path.is_dir():
        raise StoreError(f"{path}: is a file, not a store directory")
    if not is_store(path):
        raise StoreError(f"{path}: not a Zarr store written by 'pipeline run' (no zarr.json)")
    try:
        root = zarr.open_group(path, mode="r", use_consolidated=False)
        attrs = dict(root.attrs)
    except Exception as exc:  # invalid JSON, a zarr.json of another format, an array
        text = str(exc).splitlines()[0] if str(exc) else ""
        raise StoreError(f"{path}: its zarr.json cannot be read ({type(exc).__name__}: "
                         f"{text}); the store is damaged, recompute it with --overwrite"
                         ) from None
    return root, attrs


def read_state(path: Path) -> StoreState:
    """Attrs and ledger of a store; StoreError if it is not a pipeline study store."""
    path = Path(path)
    root, attrs = open_root(path)
    if "schema_version" not in attrs or "study_hash" not in attrs:
        raise StoreError(f"{path}: not a pipeline study store (no schema_version/study_hash)")
    try:
        ledger = _group(root, LEDGER)
        block_size = int(ledger.attrs["block_size"])  # type: ignore[arg-type]
        bw_arr, pw_arr = _array(ledger, "block_writes"), _array(ledger, "point_writes")
    except (KeyError, ValueError, TypeError, OSError) as exc:
        raise StoreError(f"{path}: its ledger ({LEDGER}) is missing or damaged ({exc}), so "
                         "nothing says which blocks are done; recompute it with --overwrite"
                         ) from None
    bw, bad_b = read_entries(bw_arr, 0)
    pw, bad_p = read_entries(pw_arr, 0)
    damage = [(k, _index(k)) for k in bad_b + bad_p]
    return StoreState(path, attrs, bw, pw, block_size, damage)


def _index(key: str) -> tuple[int, ...]:
    return tuple(int(x) for x in key.split("/c/", 1)[1].split("/"))


def check_integrity(state: StoreState, expected: list[str] | None = None) -> Damage:
    """:func:`pipeline.study.integrity.scan` of a store whose state was read."""
    root = zarr.open_group(state.path, mode="r", use_consolidated=False)
    return scan(state.path, root, state.attrs, state.block_writes, state.point_writes,
                expected, state.ledger_damage)


def check_readable_schema(state: StoreState) -> None:
    """StoreError unless this pipeline can read the store's schema (info, report, verify)."""
    version = state.attrs.get("schema_version")
    if not isinstance(version, int) or not OLDEST_READABLE_SCHEMA <= version <= SCHEMA_VERSION:
        newer = isinstance(version, int) and version > SCHEMA_VERSION
        raise StoreError(f"{state.path}: store schema_version {version} differs from this "
                         f"pipeline's {SCHEMA_VERSION}; "
                         + ("written by a newer pipeline: upgrade pipeline to read it" if newer
                            else "not a layout this pipeline reads"))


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
    search = search_name(rs.n_cars)
    if rs.study.analyses.critical_speed is not None and a.get(
            "critical_speed_search", SEARCH_NAME) != search:
        raise StoreError(f"{p}: its critical speeds come from {a.get('critical_speed_search')}, "
                         f"this pipeline now uses {search}; results would mix "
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

    def __init__(self, path: Path, rs: ResolvedStudy, measures: bool,
                 damage: Damage | None = None):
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
        self.block_counts = read_entries(self._block_writes, 0)[0]
        self.point_counts = read_entries(self._point_writes, 0)[0]
        self.damage = damage or Damage()
        self._on_disk = self.block_counts.copy()  # before damage: what trim must blank
        for p, b in self.damage.blocks:  # missing or damaged chunks: not done, recomputed
            self.block_counts[p, b] = 0
        for p in self.damage.points:
            self.point_counts[p] = 0

    def _write(self, point: StudyPoint, arrays: dict[str, np.ndarray], group: str,
               realizations: slice | None) -> None:
        lead = (1,) * len(self.rs.sweep_dims)
        for name, spec in self.specs.items():
            if spec.group != group:
                continue
            if name not in arrays:
                raise KeyError(f"task result lacks {name!r}")
            arr = np.asarray(arrays[name]).astype(spec.dtype, copy=False)
            if self.rs.varying_length:  # a model.n_cars sweep: fill past this point's train
                arr = spec.pad(arr, self.rs.padded_sizes())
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
        get = {k: read_entries(self._arrays[k], 0)[0].reshape(-1) for k in
               ("stopping_realizations", "stopping_estimate", "stopping_halfwidth",
                "stopping_target_met")}
        out: list[Any] = []
        for p in self.rs.points:
            i = p.index  # flat C-order index of the sweep grid, as reshape(-1) orders it
            if i in self.damage.stops:  # unreadable: decided again from the blocks
                out.append(None)
                continue
            n = int(get["stopping_realizations"][i])
            out.append(None if n <= 0 else Decision(
                n, float(get["stopping_estimate"][i]), float(get["stopping_halfwidth"][i]),
                bool(get["stopping_target_met"][i])))
        return out

    def read_block_variables(self, point: StudyPoint, names: list[str]
                             ) -> dict[str, np.ndarray]:
        """The point's stored values of block variables, realization first."""
        out = {}
        lead = len(self.rs.sweep_dims)
        done = np.flatnonzero(self.block_counts[point.index] > 0)
        for name in names:
            spec = self.specs[name]
            arr = self._arrays[name]
            values = spec.blank((self.rs.realizations,) + tuple(arr.shape[lead + 1:]))
            for b in done.tolist():  # only done blocks: a damaged chunk is never read
                start, stop = self.rs.block_range(b)
                part = np.asarray(arr[_selection(self.rs, point, spec, slice(start, stop))])
                values[start:stop] = part.reshape(part.shape[lead:])
            out[name] = values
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
            done = self.block_counts[point.index, block] > 0
            if stop <= n or not (done or self._on_disk[point.index, block] > 0):
                continue
            if not done and start < n:
                continue  # damaged across the stop: recomputed (and blanked) by the run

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
                self._on_disk[point.index, block] = 0


def realizations_used(root: zarr.Group, n_points: int, realizations: int) -> np.ndarray:
    """(point,) realizations each grid point of the store uses: its recorded stopping
    decision (``stopping_realizations`` > 0), else all ``realizations``."""
    if "stopping_realizations" not in root:
        return np.full(n_points, realizations, dtype=np.int64)
    arr = _array(root, "stopping_realizations")
    n = read_entries(arr, 0)[0].reshape(-1)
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
def created_variables(path: Path) -> list[str]:
    """The arrays the store was created with (its consolidated metadata), ledger aside."""
    try:
        meta = json.loads((Path(path) / "zarr.json").read_text())["consolidated_metadata"]
        return sorted(k for k, v in meta["metadata"].items()
                      if "/" not in k and v.get("node_type") == "array")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return []


def usable_state(path: str | Path) -> tuple[StoreState, Damage]:
    """A store's state and integrity, for readers (info, report): refuses (StoreError) an
    unreadable schema and edited root attributes; damaged blocks are returned as not done.

    Parameters
    ----------
    path : str or pathlib.Path
        The store.

    Returns
    -------
    tuple
        The :class:`StoreState` (damaged blocks and points set to 0 in its ledger arrays) and
        the :class:`~pipeline.study.integrity.Damage` found.
    """
    state = read_state(Path(path))
    check_readable_schema(state)
    damage = check_integrity(state, created_variables(state.path))
    if damage.attrs_edited:
        raise StoreError(f"{state.path}: {damage.summary()}; restore them or recompute the "
                         "store with 'pipeline run --overwrite'")
    for p, b in damage.blocks:
        state.block_writes[p, b] = 0
    for p in damage.points:
        state.point_writes[p] = 0
    return state, damage


def _study_json(state: StoreState) -> Any:
    try:
        return json.loads(state.attrs["study"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"{state.path}: root attribute 'study' is missing or not JSON "
                         f"({exc}); recompute the store with --overwrite") from None


def store_info(path: Path) -> dict[str, Any]:
    """Summary of a store: study, dims, variables, completeness, damage.

    Parameters
    ----------
    path : pathlib.Path
        The store.

    Returns
    -------
    dict
        What ``pipeline info --json`` prints. ``complete`` is False while any block is missing,
        and whenever a chunk is missing or damaged (``damage`` says what).
    """
    state, damage = usable_state(path)
    study = _study_json(state)
    root = zarr.open_group(state.path, mode="r", use_consolidated=False)
    bs = state.block_size
    try:
        R = int(state.attrs["n_realizations"])
    except (KeyError, TypeError, ValueError):
        raise StoreError(f"{state.path}: root attribute n_realizations is missing or not a "
                         "number") from None
    P, nb = state.block_writes.shape
    used = realizations_used(root, P, R)
    for p in damage.stops:
        used[p] = R
    stopping: list[dict[str, Any]] = []
    if "stopping_realizations" in root:
        get = {k: read_entries(_array(root, k), 0)[0].reshape(-1) for k in (
            "stopping_realizations", "stopping_estimate", "stopping_halfwidth",
            "stopping_target_met")}
        n = get["stopping_realizations"]
        stopping = [{"point": i, "realizations": int(n[i]) if n[i] > 0 and i not in
                     damage.stops else None,
                     "estimate": float(get["stopping_estimate"][i]),
                     "halfwidth": float(get["stopping_halfwidth"][i]),
                     "target_met": bool(get["stopping_target_met"][i])} for i in range(P)]
    start = np.arange(nb)[None, :] * bs
    stop = np.minimum(np.minimum(start + bs, R), used[:, None])
    done = int(np.sum((state.block_writes > 0) * np.clip(stop - start, 0, None)))
    total = int(used.sum())
    arrays = sorted(root.arrays())
    listed = {c for _, a in arrays for c in str(a.attrs.get("coordinates", "")).split()}
    variables = [n for n, a in arrays if n not in listed
                 and n not in (a.metadata.dimension_names or ())]  # type: ignore[union-attr]
    dims: dict[str, int] = {}
    try:  # xarray's order of the dims
        with xr.open_zarr(state.path, consolidated=False) as ds:
            dims = {str(k): int(v) for k, v in ds.sizes.items()}
    except Exception:  # a damaged coordinate: the arrays' own order
        for _name, arr in sorted(arrays, key=lambda na: na[0] not in variables):
            names = arr.metadata.dimension_names or ()  # type: ignore[union-attr]
            for d, size in zip(names, arr.shape, strict=True):
                dims.setdefault(str(d), int(size))
    return {
        "path": str(path),
        "study_name": state.attrs.get("study_name"),
        "study_hash": state.attrs.get("study_hash"),
        "pipeline_version": state.attrs.get("pipeline_version"),
        "schema_version": state.attrs.get("schema_version"),
        "seed": state.attrs.get("seed"),
        "block_size": bs,
        "dims": dims,
        "variables": sorted(variables),
        "points": int(P),
        "points_done": state.points_done,
        "blocks": int(state.block_writes.size),
        "blocks_done": state.blocks_done,
        "realizations": total,
        "realizations_done": done,
        "rewritten_blocks": int(np.count_nonzero(state.block_writes > 1)),
        "complete": (done == total and state.points_done == state.point_writes.size
                     and damage.ok),
        "checksums": damage.checksums,
        "damage": None if damage.ok else damage.summary(),
        "damaged_blocks": len(damage.blocks),
        "recomputable": damage.recomputable,
        "stopping": stopping,
        "study": study,
    }


__all__ = ["OLDEST_READABLE_SCHEMA", "StoreError", "StoreState", "StoreWriter", "blank_rows",
           "check_integrity", "check_readable_schema", "check_resumable", "created_variables",
           "is_store", "missing_store_error", "open_root", "read_state", "realizations_used",
           "store_info", "usable_state"]
