"""The results store: one xarray Dataset in Zarr v3, a template first, then region writes.

Layout: the root group is the Dataset (``xarray.open_zarr(path)``); the subgroup ``_ledger``
holds the completion ledger, ``block_writes`` (point, block) and ``point_writes`` (point):
how many times each block (each grid point's reference task) was written, set after its
data. The template (:mod:`pipeline.study.store.layout`) is written first; data arrive by region
writes of whole chunks (:mod:`pipeline.study.store.writer`). Only the client process writes. This
module reads an existing store's state.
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

from pipeline._version import __version__
from pipeline.codes import SolverFlag
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import StoreError
from pipeline.study.running.kernel import search_mismatch
from pipeline.study.store.integrity import Damage, read_entries, scan
from pipeline.study.store.layout import LEDGER
from pipeline.study.store.replace import pending_swap
from pipeline.study.store.schema import SCHEMA_VERSION

#: Oldest store schema still read (info, report, verify); resuming needs SCHEMA_VERSION.
OLDEST_READABLE_SCHEMA = 1

__all__ = [
    "OLDEST_READABLE_SCHEMA",
    "StoreError",
    "StoreState",
    "array_of",
    "check_integrity",
    "check_readable_schema",
    "check_resumable",
    "created_variables",
    "group_of",
    "is_store",
    "missing_store_error",
    "open_root",
    "read_state",
    "realizations_used",
    "store_info",
    "usable_state",
]


def array_of(group: zarr.Group, name: str) -> zarr.Array:
    """The array ``name`` of ``group``; KeyError if there is none or it is a group."""
    node = group[name]
    if not isinstance(node, zarr.Array):
        raise KeyError(f"{name} is not an array")
    return node


def group_of(group: zarr.Group, name: str) -> zarr.Group:
    """The subgroup ``name`` of ``group``; KeyError if there is none or it is an array."""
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
    """Whether ``path`` is a Zarr (v3) store directory: it holds a ``zarr.json``.

    Parameters
    ----------
    path : pathlib.Path
        The candidate store directory.

    Returns
    -------
    bool
        True if ``path/zarr.json`` is a file (not a check that it is a pipeline store).
    """
    return (Path(path) / "zarr.json").is_file()


def missing_store_error(path: Path) -> StoreError:
    """The error for a path that holds no store (with the fix for an interrupted overwrite).

    Parameters
    ----------
    path : pathlib.Path
        The path given as the store, which holds none.

    Returns
    -------
    StoreError
        The error to raise (not raised here): naming a pending ``--overwrite`` swap beside the
        path, a dangling symbolic link, or a path that does not exist.
    """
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
    """The root group and attrs of a Zarr store; StoreError if it is none or unreadable.

    Parameters
    ----------
    path : pathlib.Path
        The store directory.

    Returns
    -------
    root : zarr.Group
        The root group, opened read-only without consolidated metadata.
    attrs : dict[str, Any]
        A copy of its attributes.

    Raises
    ------
    StoreError
        If the path does not exist, is a file, has no ``zarr.json`` or its ``zarr.json`` cannot
        be read.
    """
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
    """Attrs and ledger of a store; StoreError if it is not a pipeline study store.

    Parameters
    ----------
    path : pathlib.Path
        The store directory.

    Returns
    -------
    StoreState
        Its path, root attributes, ledger (``block_writes`` (point, block), ``point_writes``
        (point,)), ``block_size`` and the unreadable ledger entries (read as 0, not done).

    Raises
    ------
    StoreError
        As in `open_root`; also if the root has no ``schema_version`` / ``study_hash`` or the
        ledger group is missing or damaged.
    """
    path = Path(path)
    root, attrs = open_root(path)
    if "schema_version" not in attrs or "study_hash" not in attrs:
        raise StoreError(f"{path}: not a pipeline study store (no schema_version/study_hash)")
    try:
        ledger = group_of(root, LEDGER)
        block_size = int(ledger.attrs["block_size"])  # type: ignore[arg-type]
        bw_arr, pw_arr = array_of(ledger, "block_writes"), array_of(ledger, "point_writes")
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
    """:func:`pipeline.study.store.integrity.scan` of a store whose state was read.

    Parameters
    ----------
    state : StoreState
        The store's state (`read_state`).
    expected : list[str] or None, default None
        The data variables the store must hold (missing ones are reported).

    Returns
    -------
    Damage
        What is missing or damaged; ``ok`` for a sound store.
    """
    root = zarr.open_group(state.path, mode="r", use_consolidated=False)
    return scan(state.path, root, state.attrs, state.block_writes, state.point_writes,
                expected, state.ledger_damage)


def check_readable_schema(state: StoreState) -> None:
    """StoreError unless this pipeline can read the store's schema (info, report, verify).

    Parameters
    ----------
    state : StoreState
        The store's state (`read_state`).

    Raises
    ------
    StoreError
        If its ``schema_version`` is not an int in [OLDEST_READABLE_SCHEMA, SCHEMA_VERSION] (the
        message says whether a newer pipeline wrote it).
    """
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
    if a.get("pipeline_version") != __version__:
        raise StoreError(f"{p}: written by pipeline {a.get('pipeline_version')}, this is "
                         f"{__version__}; results would mix versions, use --overwrite")
    if state.block_size != rs.block_size:
        raise StoreError(
            f"{p}: was written with block_size {state.block_size}, this run uses "
            f"{rs.block_size}; resume with --block-size {state.block_size} (or run.block_size "
            f"= {state.block_size}), or use --overwrite")
    why = search_mismatch(a.get("critical_speed_search"), rs.n_cars)
    if rs.study.analyses.critical_speed is not None and why:
        raise StoreError(f"{p}: {why}")
    if bool(a.get("localization_measures")) != bool(measures):
        have = "with" if a.get("localization_measures") else "without"
        raise StoreError(f"{p}: was started {have} localization measures, this run "
                         f"{'computes' if measures else 'does not compute'} them; use "
                         "--overwrite")


# ------------------------------------------------------------------ info
def created_variables(path: Path) -> list[str]:
    """The arrays the store was created with (its consolidated metadata), ledger aside.

    Parameters
    ----------
    path : pathlib.Path
        The store directory.

    Returns
    -------
    list[str]
        The root-level array names, sorted (arrays in subgroups such as the ledger excluded);
        empty if the consolidated metadata cannot be read.
    """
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
        the :class:`~pipeline.study.store.integrity.Damage` found.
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


def _failed_realizations(root: zarr.Group, block_writes: np.ndarray, used: np.ndarray,
                         block_size: int) -> int | None:
    """Written realizations without a valid critical speed (solver_flag bit 2; stored as
    instability_kind 3 = failed); None without a critical speed or when unreadable."""
    if "solver_flag" not in root or "critical_speed" not in root:
        return None
    try:
        flag = np.asarray(array_of(root, "solver_flag")[...]).astype(np.int64)
    except Exception:  # a damaged chunk: the damage line says so
        return None
    P, nb = block_writes.shape
    flag = flag.reshape(P, -1)
    r = np.arange(flag.shape[1])
    written = (block_writes[:, np.minimum(r // block_size, nb - 1)] > 0) & (
        r[None, :] < used[:, None])
    return int(np.count_nonzero(written & ((flag & int(SolverFlag.STABILITY_INVALID)) != 0)))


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
        ``realizations_failed``: written realizations without a valid critical speed
        (instability_kind 3 = failed, not stable; None without a critical-speed analysis).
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
        get = {k: read_entries(array_of(root, k), 0)[0].reshape(-1) for k in (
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
        "realizations_failed": _failed_realizations(root, state.block_writes, used, bs),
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


def realizations_used(root: zarr.Group, n_points: int, realizations: int) -> np.ndarray:
    """(point,) realizations each grid point of the store uses: its recorded stopping
    decision (``stopping_realizations`` > 0), else all ``realizations``.

    Parameters
    ----------
    root : zarr.Group
        The store's root group.
    n_points : int
        The number of grid points.
    realizations : int
        The study's ``realizations`` (the cap).

    Returns
    -------
    numpy.ndarray
        int64, shape (point,); a point without a recorded decision (0, or no
        ``stopping_realizations`` array at all) uses all ``realizations``.
    """
    if "stopping_realizations" not in root:
        return np.full(n_points, realizations, dtype=np.int64)
    arr = array_of(root, "stopping_realizations")
    n = read_entries(arr, 0)[0].reshape(-1)
    return np.where(n > 0, n, realizations).astype(np.int64)
