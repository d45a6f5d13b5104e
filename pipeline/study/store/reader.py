"""Reading a store: its root attrs, its ledger and integrity, whether a run may resume it,
what ``pipeline info`` shows, and the Dataset the results layer reads.

The root group is the Dataset (``xarray.open_zarr(path)``, or ``xarray.open_datatree(path,
engine="zarr")`` with the ledger as its child); the subgroup ``_ledger`` holds one
``<group>_writes`` array per kind of unit (:mod:`pipeline.study.store.layout`): how many times
each unit was written, set after its data. Only the client process writes
(:mod:`pipeline.study.store.writer`); this module reads.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr

from pipeline._version import __version__
from pipeline.codes import JSON, SolverFlag
from pipeline.study.definition.config import StudyError, parse_study
from pipeline.study.definition.resolve import ResolvedStudy, resolve
from pipeline.study.errors import StoreError
from pipeline.study.store.integrity import Damage, read_entries, scan
from pipeline.study.store.layout import LEDGER, Layout, search_mismatch
from pipeline.study.store.replace import pending_swap
from pipeline.study.store.schema import RARE_STORE_KIND, SCHEMA_VERSION, read_names_attr

#: Oldest store schema still read (info, report, verify); resuming needs SCHEMA_VERSION.
OLDEST_READABLE_SCHEMA = 1

__all__ = [
    "OLDEST_READABLE_SCHEMA",
    "StoreError",
    "StoreState",
    "StoreView",
    "array_of",
    "check_integrity",
    "resolve_stored",
    "stored_layout",
    "check_readable_schema",
    "check_resumable",
    "created_variables",
    "group_of",
    "is_store",
    "missing_store_error",
    "open_dataset",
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

    ``writes``: group -> the ledger's counts of its units (``block_writes`` (point, block),
    ``point_writes`` (point,), ``level_writes`` (level,), ``final_writes`` ()).
    ``ledger_damage`` lists the ledger entries that could not be read (group, chunk key,
    unit): they are 0 in ``writes``, i.e. not done.
    """

    path: Path
    attrs: dict[str, JSON]
    writes: dict[str, np.ndarray]
    block_size: int
    ledger_damage: list[tuple[str, str, tuple[int, ...]]] = field(default_factory=list)

    @property
    def rare(self) -> bool:
        """A rare-event (subset simulation) store."""
        return self.attrs.get("store_kind") == RARE_STORE_KIND

    @property
    def block_writes(self) -> np.ndarray:
        """(point, block) counts of a plain store's blocks ((1, 0) for a rare-event store)."""
        return self.writes.get("block", np.zeros((1, 0), dtype=np.int32))

    @property
    def point_writes(self) -> np.ndarray:
        """(point,) counts of the grid points' reference tasks."""
        return self.writes["point"]

    @property
    def blocks_done(self) -> int:
        return int(np.count_nonzero(self.block_writes))

    @property
    def points_done(self) -> int:
        return int(np.count_nonzero(self.point_writes))

    def done(self, group: str) -> int:
        """Units of a group written (0 for a group the store does not have)."""
        return int(np.count_nonzero(self.writes[group])) if group in self.writes else 0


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


def open_root(path: Path) -> tuple[zarr.Group, dict[str, JSON]]:
    """The root group and attrs of a Zarr store; StoreError if it is none or unreadable.

    Parameters
    ----------
    path : pathlib.Path
        The store directory.

    Returns
    -------
    root : zarr.Group
        The root group, opened read-only without consolidated metadata.
    attrs : dict[str, JSON]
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
    version = attrs.get("schema_version")
    if (attrs.get("store_kind") == RARE_STORE_KIND and isinstance(version, int)
            and version < 3):
        raise StoreError(f"{path}: a rare-event store of schema {version} (written before every "
                         "store had a ledger and checksums); this pipeline reads schema 3 and "
                         "later: recompute it with 'pipeline run --overwrite'")
    try:
        ledger = group_of(root, LEDGER)
        block_size = int(ledger.attrs["block_size"])  # type: ignore[arg-type]
        arrays = {name[:-len("_writes")]: node for name, node in ledger.arrays()
                  if name.endswith("_writes")}
        if "point" not in arrays:
            raise KeyError("point_writes")
    except (KeyError, ValueError, TypeError, OSError) as exc:
        raise StoreError(f"{path}: its ledger ({LEDGER}) is missing or damaged ({exc}), so "
                         "nothing says which units are done; recompute it with --overwrite"
                         ) from None
    writes: dict[str, np.ndarray] = {}
    damage: list[tuple[str, str, tuple[int, ...]]] = []
    for group, arr in sorted(arrays.items()):
        writes[group], bad = read_entries(arr, 0)
        damage += [(group, k, _index(k)) for k in bad]
    return StoreState(path, attrs, writes, block_size, damage)


def _index(key: str) -> tuple[int, ...]:
    """The unit of a ledger chunk key (``.../c/1/2`` -> (1, 2), ``.../c`` -> ())."""
    tail = key.rsplit("/c", 1)[1]
    return tuple(int(x) for x in tail.split("/") if x)


def resolve_stored(attrs: Mapping[str, JSON], block_size: int) -> ResolvedStudy:
    """The study stored in the root attrs, resolved again (with the store's block size).

    Raises
    ------
    StoreError
        If the stored study is missing, not JSON or not valid.
    """
    try:
        data = json.loads(str(attrs["study"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"root attribute 'study' is missing or not JSON ({exc})") from None
    data.pop("run", None)
    try:
        rs = resolve(parse_study(data))
    except StudyError as exc:
        raise StoreError(f"the study stored in the root attrs is not valid: {exc}") from None
    return rs.with_block_size(block_size)


def check_integrity(state: StoreState, expected: list[str] | None = None,
                    layout: Layout | None = None) -> Damage:
    """:func:`pipeline.study.store.integrity.scan` of a store whose state was read.

    Parameters
    ----------
    state : StoreState
        The store's state (`read_state`).
    expected : list[str] or None, default None
        The data variables the store must hold (missing ones are reported).
    layout : Layout or None, default None
        The layout of the stored study: every array's metadata is checked against it.

    Returns
    -------
    Damage
        What is missing or damaged; ``ok`` for a sound store.
    """
    root = zarr.open_group(state.path, mode="r", use_consolidated=False)
    rows_cut = False
    if layout is not None:
        rows_cut = json.loads(str(state.attrs.get("study", "{}"))).get("stopping") is not None
    strict = state.attrs.get("schema_version") == SCHEMA_VERSION
    return scan(state.path, root, state.attrs, state.writes, expected, state.ledger_damage,
                layout, rows_cut, strict)


def stored_layout(state: StoreState) -> Layout:
    """The layout of the study in a store's root attributes (what its arrays must be).

    Parameters
    ----------
    state : StoreState
        The store's state (`read_state`).

    Returns
    -------
    Layout

    Raises
    ------
    StoreError
        If the stored study cannot be resolved.
    """
    rs = resolve_stored(state.attrs, state.block_size)
    return Layout.of(rs, bool(state.attrs.get("localization_measures")))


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
        Another store kind, schema version, study, pipeline version, block size (plain
        studies: a rare-event study's samples do not depend on it), critical-speed search or
        measures setting.
    """
    a, p = state.attrs, state.path
    rare = rs.study.rare_event is not None
    if state.rare != rare:
        have = "a rare-event study's store" if state.rare else "a plain study's store"
        want = "a rare-event" if rare else "a plain"
        raise StoreError(f"{p}: holds {have}, not {want} one; give another --store or "
                         "--overwrite")
    version = a.get("schema_version")
    if version != SCHEMA_VERSION:
        newer = isinstance(version, int) and version > SCHEMA_VERSION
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
    if not rare and state.block_size != rs.block_size:
        raise StoreError(
            f"{p}: was written with block_size {state.block_size}, this run uses "
            f"{rs.block_size}; resume with --block-size {state.block_size} (or run.block_size "
            f"= {state.block_size}), or use --overwrite")
    why = search_mismatch(a.get("critical_speed_search"), rs.n_cars)
    if rs.study.analyses.critical_speed is not None and why:
        raise StoreError(f"{p}: {why}")
    if not rare and bool(a.get("localization_measures")) != bool(measures):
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
    damage = check_integrity(state, created_variables(state.path), stored_layout(state))
    if damage.attrs_edited or damage.metadata or damage.other:
        raise StoreError(f"{state.path}: {damage.summary()}; restore them or recompute the "
                         "store with 'pipeline run --overwrite'")
    for group, units in damage.units.items():
        for unit in units:
            if group in state.writes:
                state.writes[group][unit if unit else ...] = 0
    return state, damage


def _study_json(state: StoreState) -> JSON:
    try:
        return json.loads(str(state.attrs["study"]))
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


#: The order ``info`` lists a store's dims in, after the sweep dims (the rest follow by
#: name): xarray's own order follows the order in which the store lists its arrays, the file
#: system's, which differs between two copies of one store.
DIM_ORDER = ("realization", "mode", "car", "end", "u", "branch", "loci_realization", "coupler")


def ordered_dims(sizes: dict[str, int], sweep: tuple[str, ...]) -> dict[str, int]:
    """A store's dims in a fixed order: the sweep dims (in the study's order), then
    :data:`DIM_ORDER`, then the others by name."""
    rank = {d: i for i, d in enumerate(DIM_ORDER)}
    keys = ([d for d in sweep if d in sizes]
            + sorted((d for d in sizes if d in rank and d not in sweep), key=rank.__getitem__)
            + sorted(d for d in sizes if d not in rank and d not in sweep))
    return {d: sizes[d] for d in keys}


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
    if state.rare:
        return _rare_info(state, damage, study)
    root = zarr.open_group(state.path, mode="r", use_consolidated=False)
    bs = state.block_size
    try:
        R = int(str(state.attrs["n_realizations"]))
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
    try:
        with open_dataset(state.path) as ds:
            dims = ordered_dims({str(k): int(v) for k, v in ds.sizes.items()},
                                read_names_attr(state.attrs.get("sweep_dims")))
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


def _common_info(state: StoreState, damage: Damage, study: JSON) -> dict[str, Any]:
    return {"path": str(state.path), "study_name": state.attrs.get("study_name"),
            "study_hash": state.attrs.get("study_hash"),
            "pipeline_version": state.attrs.get("pipeline_version"),
            "schema_version": state.attrs.get("schema_version"), "seed": state.attrs.get("seed"),
            "checksums": damage.checksums,
            "damage": None if damage.ok else damage.summary(),
            "recomputable": damage.recomputable, "study": study}


def _rare_info(state: StoreState, damage: Damage, study: JSON) -> dict[str, Any]:
    """:func:`store_info` of a rare-event store: the options, progress by level, the estimate."""
    a = state.attrs
    levels_written = state.writes["level"] > 0
    n = 0
    while n < levels_written.size and levels_written[n]:
        n += 1
    done = bool(np.asarray(state.writes["final"]) > 0) and damage.ok
    active = a.get("method") == "active_learning"
    with open_dataset(state.path) as ds:
        if active:  # a level is a learning round
            levels = [{"level": k, "probability": float(ds.round_probability[k]),
                       "cov_classification": float(ds.round_cov_classification[k]),
                       "evaluations": int(ds.sizes["sample"])} for k in range(n)]
        else:
            levels = [{"level": k, "threshold": float(ds.level_threshold[k]),
                       "probability": float(ds.level_probability[k]),
                       "acceptance": float(ds.level_acceptance[k]),
                       "evaluations": int(ds.level_evaluations[k])} for k in range(n)]
        out: dict[str, Any] = {
            **_common_info(state, damage, study), "store_kind": RARE_STORE_KIND,
            "threshold": a.get("threshold"), "p0": a.get("p0"),
            "samples_per_level": a.get("samples_per_level"), "max_levels": a.get("max_levels"),
            "levels_done": n, "levels": levels, "complete": done,
            "variables": sorted(str(v) for v in ds.data_vars),
            "dims": ordered_dims({str(k): int(v) for k, v in ds.sizes.items()}, ()),
        }
        if active:
            out.update({"method": "active_learning",
                        "max_evaluations": a.get("max_evaluations"),
                        "learning_batch": a.get("learning_batch")})
        if done:
            out.update({
                "event_probability": float(ds.event_probability),
                "event_probability_ci": [float(x) for x in ds.event_probability_ci.values],
                "event_cov": float(ds.event_cov),
                "event_cov_interval": float(ds.event_cov_interval),
                "converged": bool(int(ds.event_converged)),
                "event_bound": float(ds.event_bound) if "event_bound" in ds else
                float(ds.event_probability_ci[1]),
                "model_evaluations": int(ds.model_evaluations),
                "plain_mc_evaluations": float(ds.plain_mc_evaluations),
            })
            if active:
                out["event_cov_classification"] = float(ds.event_cov_classification)
                out["event_cov_sampling"] = float(ds.event_cov_sampling)
            if "importance_used" in ds:
                imp: dict[str, Any] = {k: float(ds[f"importance_{k}"]) for k in (
                    "probability", "cov", "surrogate_probability")}
                imp.update({k: int(ds[f"importance_{k}"]) for k in ("hits", "outside",
                                                                     "used")})
                imp["samples"] = int(ds.sizes["importance_sample"])
                out["importance"] = imp
                out["subset_probability"] = float(ds.subset_probability)
    return out


def open_dataset(path: str | Path) -> xr.Dataset:
    """The store as a lazy xarray Dataset (read from every array's own metadata, not the
    consolidated copy, so that nothing stale is read; the one place the package opens a store
    with xarray).

    Parameters
    ----------
    path : str or pathlib.Path
        The store.

    Returns
    -------
    xarray.Dataset

    Raises
    ------
    StoreError
        When xarray cannot open it.
    """
    try:
        return xr.open_zarr(path, consolidated=False)
    except Exception as exc:  # metadata the integrity checks do not read
        raise StoreError(f"{path}: cannot be opened as a Dataset ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else ''})") from None


class StoreView:
    """Read access to a store's arrays by name (for ``pipeline verify``: the arrays are read
    here, where the store is opened).

    Parameters
    ----------
    path : pathlib.Path
        The store.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._root = zarr.open_group(self.path, mode="r", use_consolidated=False)
        # opened once per name (an open reads the array's metadata: milliseconds each, and
        # verify reads every variable once per recomputed block)
        self._has: dict[str, bool] = {}
        self._arrays: dict[str, zarr.Array] = {}

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        if name not in self._has:
            self._has[name] = name in self._root
        return self._has[name]

    def read(self, name: str, selection: tuple[int | slice, ...] = ()) -> np.ndarray:
        """The values of ``name`` at ``selection`` (default: all of it).

        Parameters
        ----------
        name : str
            A data variable.
        selection : tuple
            Indices and slices along its dims (leading ones).

        Returns
        -------
        numpy.ndarray
        """
        arr = self._arrays.get(name)
        if arr is None:
            arr = self._arrays[name] = array_of(self._root, name)
        return np.asarray(arr[selection if selection else ...])

    def realizations_used(self, n_points: int, realizations: int) -> np.ndarray:
        """:func:`realizations_used` of this store."""
        return realizations_used(self._root, n_points, realizations)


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
