"""Integrity of a store without recomputing it: every chunk it should hold, checked.

Every array of a store of schema 2 or later carries the ``crc32c`` codec: each chunk file ends
with the CRC-32C of the bytes before it, so one flipped byte, a truncated file or a file
replaced by another is found by reading the raw bytes (no decompression). :func:`scan` checks
the chunks the ledger says exist (every chunk of every unit it counts: done blocks, grid
points' reference values, subset levels, the final estimate; the stopping decisions, the
coordinates, the ledger's own entries) and the root attributes against the SHA-256 hashes the
ledger recorded when the store was created, for every store kind alike. ``pipeline info``,
``report``, ``verify`` and a resuming ``run`` all use it: a damaged unit is never counted as
done (a run writes it again, ``report`` refuses the store, ``verify`` names it). A schema-1
store has no checksums: only missing chunks are found there.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import google_crc32c
import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from pipeline.codes import JSON
from pipeline.study.store.layout import (
    ATTRS_HASH,
    LEDGER,
    TIMING,
    ArrayMeta,
    Layout,
    array_metas,
    attrs_hashes,
    crc_name,
    unit_chunk,
)
from pipeline.study.store.schema import VARIABLES, read_names_attr

_MAX_LISTED = 50
#: why a chunk sound in itself is still wrong
REPLACED = ("is not the chunk this store wrote (its CRC-32C differs from the one the ledger "
            "recorded: replaced, by a chunk of another store or run, or edited?)")


#: how the report names the units of each group
_UNIT_WORDS = {"block": ("block", "blocks marked done"),
               "point": ("grid point reference task", "grid point reference tasks"),
               "level": ("subset level", "subset levels marked done"),
               "final": ("final estimate", "final estimates")}


@dataclass(frozen=True)
class Chunk:
    """One missing or damaged chunk: its array, key, what is wrong, and what it belongs to
    (``part``: a group (block | point | level | final | stop), coordinate or ledger; ``unit``:
    the unit's index in its group's ledger)."""

    variable: str
    key: str
    why: str
    part: str
    unit: tuple[int, ...] = ()
    group: str = ""  # the unit's group (for a ledger entry: the group it counts)

    @property
    def point(self) -> int | None:
        """The grid point (block, point and stop units, and their ledger entries)."""
        return self.unit[0] if self.group in ("block", "point", "stop") else None

    @property
    def block(self) -> int | None:
        """The block (block units and their ledger entries)."""
        return self.unit[1] if self.group == "block" else None

    def __str__(self) -> str:
        if self.part == "block":
            where = f" (point {self.unit[0]}, block {self.unit[1]})"
        elif self.part == "point":
            where = f" (point {self.unit[0]}, reference task)"
        elif self.part == "stop":
            where = f" (point {self.unit[0]}, stopping decision)"
        elif self.part == "level":
            where = f" (level {self.unit[0]})"
        elif self.part == "final":
            where = " (the final estimate)"
        elif self.part == "ledger":
            where = f" (ledger entry {self.unit})"
        else:
            where = ""
        return f"{self.variable}: chunk {self.key}{where} {self.why}"


@dataclass
class Damage:
    """What :func:`scan` found; empty (``ok``) for a sound store. ``units``: group -> the
    units its ledger counts whose chunks are missing or damaged (not done: written again)."""

    checksums: bool = True  # the store's chunks carry checksums (schema >= 2)
    chunks_checked: int = 0
    units: dict[str, set[tuple[int, ...]]] = field(default_factory=dict)
    stops: set[int] = field(default_factory=set)  # stopping decisions unreadable
    other: list[str] = field(default_factory=list)  # coordinates
    attrs_edited: list[str] = field(default_factory=list)
    missing_variables: list[str] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)  # arrays unlike the study's layout
    #: (group, unit) -> its chunks that are sound in themselves but are not the ones written
    #: (their CRC differs from the ledger's record): counted in ``units`` (written again), not
    #: in ``problems`` (verify recomputes the unit and names the values that differ)
    replaced: dict[tuple[str, tuple[int, ...]], list[Chunk]] = field(default_factory=dict)
    broken: set[tuple[str, tuple[int, ...]]] = field(default_factory=set)  # other damage
    problems: list[Chunk] = field(default_factory=list)  # at most 50 kept
    omitted: int = 0

    @property
    def blocks(self) -> set[tuple[int, int]]:
        """(point, block) of the damaged blocks."""
        return {(u[0], u[1]) for u in self.units.get("block", set())}

    @property
    def points(self) -> set[int]:
        """Grid points whose reference values are damaged."""
        return {u[0] for u in self.units.get("point", set())}

    def mark(self, group: str, unit: tuple[int, ...]) -> None:
        """Count one unit of a group as damaged (not done)."""
        self.units.setdefault(group, set()).add(unit)

    @property
    def ok(self) -> bool:
        return not (any(self.units.values()) or self.stops or self.other or self.attrs_edited
                    or self.missing_variables or self.metadata)

    def add(self, chunk: Chunk) -> None:
        """Keep one damaged chunk (the first 50 are listed, the rest only counted).

        Parameters
        ----------
        chunk : Chunk
            The missing or damaged chunk.
        """
        if len(self.problems) < _MAX_LISTED:
            self.problems.append(chunk)
        else:
            self.omitted += 1

    def summary(self) -> str:
        """One line: what is damaged and what to do.

        Returns
        -------
        str
            The findings joined by "; " (edited attributes, missing variables, damaged units
            of each group, stopping decisions, coordinates); empty for a sound store.
        """
        parts = []
        if self.metadata:
            more = len(self.metadata) - 3
            parts.append("array metadata unlike the stored study's layout (edited since it "
                         "was created): " + "; ".join(self.metadata[:3])
                         + (f"; and {more} more" if more > 0 else ""))
        if self.attrs_edited:
            parts.append(f"root attributes {', '.join(self.attrs_edited)} differ from the "
                         "hashes recorded when the store was created (edited since)")
        if self.missing_variables:
            parts.append(f"variable(s) {', '.join(self.missing_variables)} missing (deleted "
                         "from the store)")
        for group, (one, many) in _UNIT_WORDS.items():
            n = len(self.units.get(group, ()))
            if n:
                noun = one + (" marked done" if group == "block" else "") if n == 1 else many
                parts.append(f"{n} {noun} with missing or damaged chunks")
        if self.stops:
            parts.append("damaged stopping decision(s)")
        if self.other:
            parts.append("; ".join(self.other[:3]))
        return "; ".join(parts)

    def replaced_only(self, group: str) -> set[tuple[int, ...]]:
        """Units of the group whose only damage is replaced chunks (readable: verify
        recomputes them to name the values)."""
        return {u for g, u in self.replaced if g == group and (g, u) not in self.broken}

    @property
    def recomputable(self) -> bool:
        """Only chunks of units or stopping decisions: a run fixes it."""
        return not (self.attrs_edited or self.missing_variables or self.other or self.metadata)


def _canonical(value: object) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)


def _same_fill(a: object, b: object) -> bool:
    if isinstance(a, float | np.floating) and isinstance(b, float | np.floating):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return bool(a == b)


def _meta_problem(arr: zarr.Array, meta: ArrayMeta, rows: int | None, strict: bool = True
                  ) -> str | None:
    """What differs between an array's metadata and what the layout creates (None: alike).
    ``rows``: the realization length a stopping-rule study may have cut the array to (any
    length up to the study's; None: exactly the study's)."""
    dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
    if dims != tuple(meta.dims or ()):
        return f"dims {dims} are not the study's {meta.dims}"
    want = list(meta.shape)
    if rows is not None and dims and "realization" in dims:
        axis = dims.index("realization")
        if arr.shape[axis] <= want[axis]:
            want[axis] = arr.shape[axis]
    if tuple(arr.shape) != tuple(want):
        return f"shape {tuple(arr.shape)} is not the study's {tuple(want)}"
    if tuple(arr.chunks) != tuple(meta.chunks):
        return f"chunk shape {tuple(arr.chunks)} is not the study's {tuple(meta.chunks)}"
    if meta.dtype is str:
        if np.dtype(arr.dtype).kind not in "OTU":
            return f"dtype {arr.dtype} is not a string"
    elif np.dtype(arr.dtype) != meta.dtype:
        return f"dtype {arr.dtype} is not the study's {meta.dtype}"
    if not strict:  # an older schema: its attributes and codecs were those of its day
        return None
    if not _same_fill(arr.fill_value, meta.fill):
        return f"fill value {arr.fill_value!r} is not the study's {meta.fill!r}"
    if _canonical(dict(arr.attrs)) != _canonical(meta.attrs):
        names = sorted(k for k in set(arr.attrs) | set(meta.attrs)
                       if _canonical(arr.attrs.get(k)) != _canonical(meta.attrs.get(k)))
        return f"attribute(s) {', '.join(names)} differ from the study's"
    if not has_checksum(arr):
        return "has no crc32c codec"
    return None


def check_metadata(store: Path, root: zarr.Group, layout: Layout, rows_cut: bool,
                   d: Damage, strict: bool = True) -> set[str]:
    """Every array's metadata (shape, chunks, dtype, fill value, attributes, dims, codecs)
    against the layout of the stored study, and the consolidated copy against each array's
    own; findings go to ``d.metadata``.

    Parameters
    ----------
    store : pathlib.Path
        The store.
    root : zarr.Group
        Its root, open for reading.
    layout : Layout
        The layout of the study in its root attributes.
    rows_cut : bool
        A stopping-rule study: arrays along ``realization`` may have been cut.
    d : Damage
        Where the findings go.
    strict : bool, default True
        A store of this pipeline's schema: attributes, fill values, codecs and the
        consolidated copy are checked too (an older schema's: shapes, chunks, dtypes, dims).

    Returns
    -------
    set of str
        The array paths whose metadata is wrong (their chunks are not read: an absurd shape
        costs nothing).
    """
    bad: set[str] = set()
    consolidated = None
    if strict:
        try:
            consolidated = json.loads((store / "zarr.json").read_text())[
                "consolidated_metadata"]["metadata"]
        except (OSError, ValueError, KeyError, TypeError):
            d.metadata.append("zarr.json: the consolidated metadata is missing or unreadable")
    node_ = root.get(LEDGER)
    ledger = node_ if isinstance(node_, zarr.Group) else None
    for path, meta in array_metas(layout).items():
        group, name = (ledger, path[len(LEDGER) + 1:]) if path.startswith(LEDGER + "/") \
            else (root, path)
        if group is None or name not in group:
            if path.startswith(LEDGER + "/") and ledger is not None and (
                    path.endswith("_crc") or name in TIMING):
                continue  # stores of schema <= 3 have no chunk checksums in their ledger
            if path in layout.coords or path.startswith(LEDGER + "/"):
                d.metadata.append(f"{path}: missing")
                bad.add(path)
            continue
        node = group[name]
        if not isinstance(node, zarr.Array):
            d.metadata.append(f"{path}: not an array")
            bad.add(path)
            continue
        why = _meta_problem(node, meta, 1 if rows_cut else None, strict)
        if why is None and consolidated is not None and strict:
            try:
                own = json.loads((store / path / "zarr.json").read_text())
            except (OSError, ValueError):
                own = None
            copy = consolidated.get(path)
            if own is not None and copy is not None and _canonical(
                    _without_cut(own, rows_cut)) != _canonical(_without_cut(copy, rows_cut)):
                why = "the consolidated metadata (what xr.open_zarr reads) differs from the " \
                      "array's own"
        if why:
            d.metadata.append(f"{path}: {why}")
            bad.add(path)
    return bad


def _without_cut(meta: dict[str, object], rows_cut: bool) -> dict[str, object]:
    """Array metadata without the shape a stopping rule's cut may leave stale for a moment."""
    if not rows_cut or "realization" not in (meta.get("dimension_names") or ()):  # type: ignore[operator]
        return meta
    return {k: v for k, v in meta.items() if k != "shape"}


def chunk_ok(path: Path, checksum: bool) -> str | None:
    """None if the chunk file is sound, else why not ("missing", "truncated", ...).

    Parameters
    ----------
    path : pathlib.Path
        The chunk file.
    checksum : bool
        Whether its array carries the crc32c codec.

    Returns
    -------
    str or None
        The problem, or None.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return "is missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if not checksum:
        return None
    if len(data) < 5:
        return "is truncated"
    if google_crc32c.value(data[:-4]) != int.from_bytes(data[-4:], "little"):
        return "fails its checksum (damaged or truncated)"
    return None


def has_checksum(arr: zarr.Array) -> bool:
    """Whether the array's chunks end with a CRC-32C (the crc32c codec).

    Parameters
    ----------
    arr : zarr.Array
        An array of the store.

    Returns
    -------
    bool
        True if its codec pipeline contains a ``Crc32cCodec``.
    """
    return any(isinstance(c, Crc32cCodec) for c in arr.metadata.codecs)  # type: ignore[union-attr]


def _key(arr: zarr.Array, coords: tuple[int, ...]) -> str:
    """The chunk's key relative to the store (``<array path>/c/<i>/<j>``, ``.../c`` for 0-d)."""
    return f"{arr.path}/{arr.metadata.encode_chunk_key(coords)}"


def read_entries(arr: zarr.Array, default: float) -> tuple[np.ndarray, list[str]]:
    """A small array (ledger, stopping decisions) with every unreadable chunk read as
    ``default``.

    Parameters
    ----------
    arr : zarr.Array
        An array of the ledger (chunks of one element).
    default : float
        The value of an unreadable entry.

    Returns
    -------
    tuple
        The values, and the keys of the unreadable chunks.
    """
    try:
        return np.asarray(arr[...]), []
    except Exception:  # a damaged chunk: read entry by entry
        pass
    out = np.full(arr.shape, default, dtype=arr.dtype)
    bad = []
    for idx in np.ndindex(*arr.shape):
        try:
            out[idx] = arr[idx]
        except Exception:
            bad.append(_key(arr, idx))
    return out, bad


def _group_of(name: str) -> str | None:
    if name.startswith("factor_"):
        return "block"
    spec = VARIABLES.get(name)
    return None if spec is None else spec.group


#: threads that read and checksum a store's chunks ahead of :func:`scan`'s checks
SCAN_THREADS = 4


def _checked_ahead(store: Path, wanted: list[tuple[zarr.Array, tuple[int, ...]]]
                   ) -> dict[str, str | None]:
    """chunk key -> :func:`chunk_ok` of each wanted chunk, computed by :data:`SCAN_THREADS`
    threads."""
    from concurrent.futures import ThreadPoolExecutor

    keys = {_key(arr, coords): has_checksum(arr) for arr, coords in wanted}
    if len(keys) < 2:
        return {}
    with ThreadPoolExecutor(max_workers=SCAN_THREADS, thread_name_prefix="scan") as pool:
        results = pool.map(lambda kv: chunk_ok(store / kv[0], kv[1]), keys.items())
        return dict(zip(keys, results, strict=True))


def scan(store: Path, root: zarr.Group, attrs: Mapping[str, JSON],
         writes: dict[str, np.ndarray], expected: list[str] | None = None,
         ledger_damage: list[tuple[str, str, tuple[int, ...]]] | None = None,
         layout: Layout | None = None, rows_cut: bool = False, strict: bool = True) -> Damage:
    """Check every chunk the store should hold, and the root attributes' hashes.

    Parameters
    ----------
    store : pathlib.Path
        The store.
    root : zarr.Group
        Its root group, open for reading.
    attrs : dict
        Its root attributes.
    writes : dict
        The ledger: group -> its ``<group>_writes`` counts (damaged entries already read as 0).
    expected : list of str, optional
        The data variables the store must hold (missing ones are reported).
    ledger_damage : list, optional
        (group, chunk key, unit) of the ledger's unreadable entries (:func:`read_entries`):
        their units count as damaged, not done.
    layout : Layout, optional
        The layout of the stored study: every array's metadata is checked against it
        (:func:`check_metadata`) and arrays that fail are not read further.
    rows_cut : bool, default False
        The study has a stopping rule (its ``realization`` length may have been cut).
    strict : bool, default True
        The store is of this pipeline's schema (`check_metadata`; the chunk checksums the
        ledger recorded are checked only then).

    Returns
    -------
    Damage
        What is missing or damaged.
    """
    d = Damage()
    bad_meta = (check_metadata(store, root, layout, rows_cut, d, strict) if layout is not None
                else set())
    dims_attr = attrs.get("sweep_dims")
    grid_arrays = {*(f"{LEDGER}/{g}_writes" for g in writes),
                   *(read_names_attr(dims_attr) if isinstance(dims_attr, str | list) else ())}
    if bad_meta & grid_arrays:
        return d  # the ledger or the sweep grid is not to be trusted: nothing more to read
    sweep = read_names_attr(dims_attr) if isinstance(dims_attr, str | list) else ()
    arrays = {name: node for name, node in root.arrays() if name not in bad_meta}
    grid = tuple(int(arrays[s].shape[0]) if s in arrays else 1 for s in sweep)
    n_points = int(writes["point"].shape[0]) if "point" in writes else 1
    positions = [tuple(int(i) for i in np.unravel_index(p, grid)) if sweep else ()
                 for p in range(n_points)]
    ledger_attrs: dict[str, JSON] = {}
    if LEDGER in root:
        ledger_attrs = dict(root[LEDGER].attrs)
    recorded = ledger_attrs.get(ATTRS_HASH)
    if isinstance(recorded, dict):
        now = attrs_hashes(attrs)
        d.attrs_edited = sorted(k for k in set(recorded) | set(now)
                                if recorded.get(k) != now.get(k))
    for counted, key, unit in ledger_damage or []:
        d.mark(counted, unit)
        d.broken.add((counted, unit))
        d.add(Chunk(key.rsplit("/c", 1)[0], key, "is damaged", "ledger", unit, counted))
    timing = []
    if LEDGER in root:
        timing = [node for name, node in root[LEDGER].arrays()  # type: ignore[union-attr]
                  if name in TIMING]
    done = {g: [tuple(int(i) for i in u) for u in np.argwhere(np.asarray(w) > 0)]
            for g, w in writes.items()}
    for name in expected or []:
        if name not in arrays:  # deleted: none of its chunks is there
            d.missing_variables.append(name)
            lost = _group_of(name)
            for unit in done.get(lost or "", []):
                d.mark(str(lost), unit)
                d.broken.add((str(lost), unit))
    d.checksums = bool(arrays) and all(has_checksum(a) for a in arrays.values())

    # every chunk file to check, read and checksummed by a few threads ahead of the checks
    # below (file reads and CRC-32C release the GIL: a large store's pass is I/O-bound)
    wanted: list[tuple[zarr.Array, tuple[int, ...]]] = [
        (arr, unit) for arr in timing for unit in done.get("block", [])]
    for name, arr in arrays.items():
        dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
        group = _group_of(name)
        if group == "stop":
            wanted += [(arr, unit_chunk(group, dims, len(sweep), positions[p], (p,)))
                       for p in range(n_points)]
        elif group is not None:
            wanted += [(arr, unit_chunk(group, dims, len(sweep), positions[u[0]] if group in (
                "block", "point") else (), u)) for u in done.get(group, [])]
    known = _checked_ahead(store, wanted)

    def check(arr: zarr.Array, coords: tuple[int, ...]) -> str | None:
        d.chunks_checked += 1
        key = _key(arr, coords)
        if key in known:
            return known.pop(key)
        return chunk_ok(store / key, has_checksum(arr))

    # the CRC-32C of each unit's chunks, as the writer recorded them (schema >= 4)
    recorded_crc: dict[str, tuple[dict[str, int], np.ndarray]] = {}
    if LEDGER in root and layout is not None and strict:
        for g, names in layout.crc_arrays().items():
            node = root[LEDGER].get(crc_name(g))  # type: ignore[union-attr]
            path = f"{LEDGER}/{crc_name(g)}"
            if not isinstance(node, zarr.Array) or path in bad_meta:
                continue
            try:
                values = np.asarray(node[...])
            except Exception:  # a damaged chunk: unit by unit (one chunk each)
                values = np.full(node.shape, -1, dtype=np.int64)
                for unit in done.get(g, []):
                    try:
                        values[unit] = node[unit]
                    except Exception:  # its checksums are lost: the unit is written again
                        key = _key(node, (*unit, 0))
                        d.mark(g, unit)
                        d.broken.add((g, unit))
                        d.add(Chunk(path, key, "is damaged", "ledger", unit, g))
            recorded_crc[g] = ({n: i for i, n in enumerate(names)}, values)

    def crc_differs(arr: zarr.Array, coords: tuple[int, ...], group: str,
                    unit: tuple[int, ...]) -> bool:
        if group not in recorded_crc or arr.path not in recorded_crc[group][0]:
            return False
        index, values = recorded_crc[group]
        want = int(values[(*unit, index[arr.path])])
        if want < 0:
            return False
        with open(store / _key(arr, coords), "rb") as fh:
            fh.seek(-4, 2)
            return int.from_bytes(fh.read(4), "little") != want

    for arr in timing:
        for unit in done.get("block", []):
            why = check(arr, unit)
            if why and why != "is missing":  # timings are optional (a fill value is fine)
                d.mark("block", unit)
                d.broken.add(("block", unit))
                d.add(Chunk(arr.path, _key(arr, unit), why, "ledger", unit, "block"))
    for name, arr in arrays.items():
        dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
        group = _group_of(name)
        if group == "stop":
            for p in range(n_points):
                coords = unit_chunk(group, dims, len(sweep), positions[p], (p,))
                why = check(arr, coords)
                if why and why != "is missing":  # absent: not decided yet
                    d.stops.add(p)
                    d.add(Chunk(name, _key(arr, coords), why, "stop", (p,), "stop"))
        elif group is not None:
            for unit in done.get(group, []):
                pos = positions[unit[0]] if group in ("block", "point") else ()
                coords = unit_chunk(group, dims, len(sweep), pos, unit)
                why = check(arr, coords)
                if why is None and crc_differs(arr, coords, group, unit):
                    d.mark(group, unit)
                    d.replaced.setdefault((group, unit), []).append(Chunk(
                        name, _key(arr, coords), REPLACED, group, unit, group))
                elif why:
                    d.mark(group, unit)
                    d.broken.add((group, unit))
                    d.add(Chunk(name, _key(arr, coords), why, group, unit, group))
        else:  # a coordinate: written whole when the store was created
            for c in np.ndindex(*arr.cdata_shape):
                coords = tuple(int(i) for i in c)
                why = check(arr, coords)
                if why == "is missing" and not has_checksum(arr):
                    continue  # schema 1 (xarray) skipped all-zero chunks: a fill value
                if why:
                    chunk = Chunk(name, _key(arr, coords), why, "coordinate")
                    d.other.append(f"coordinate {chunk}")
                    d.add(chunk)
    return d


__all__ = ["REPLACED", "Chunk", "Damage", "check_metadata", "chunk_ok", "has_checksum",
           "read_entries", "scan"]
