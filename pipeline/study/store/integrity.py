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

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import google_crc32c
import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from pipeline.codes import JSON
from pipeline.study.store.layout import ATTRS_HASH, LEDGER, TIMING, attrs_hashes
from pipeline.study.store.schema import VARIABLES, read_names_attr

_MAX_LISTED = 50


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
                    or self.missing_variables)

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

    @property
    def recomputable(self) -> bool:
        """Only chunks of units or stopping decisions: a run fixes it."""
        return not (self.attrs_edited or self.missing_variables or self.other)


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


def _unit_chunk(group: str, dims: tuple[str, ...], lead: int, position: tuple[int, ...],
                unit: tuple[int, ...]) -> tuple[int, ...]:
    """The chunk of an array (dims, ``lead`` sweep dims first) that holds one unit."""
    rest = dims[lead:]
    if group == "block":
        return position + tuple(unit[1] if d == "realization" else 0 for d in rest)
    if group == "level":
        return tuple(unit[0] if d == "level" else 0 for d in dims)
    if group == "final":
        return (0,) * len(dims)
    return position + (0,) * len(rest)  # point, stop


def scan(store: Path, root: zarr.Group, attrs: Mapping[str, JSON],
         writes: dict[str, np.ndarray], expected: list[str] | None = None,
         ledger_damage: list[tuple[str, str, tuple[int, ...]]] | None = None) -> Damage:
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

    Returns
    -------
    Damage
        What is missing or damaged.
    """
    d = Damage()
    dims_attr = attrs.get("sweep_dims")
    sweep = read_names_attr(dims_attr) if isinstance(dims_attr, str | list) else ()
    arrays = {name: node for name, node in root.arrays()}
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
    d.checksums = bool(arrays) and all(has_checksum(a) for a in arrays.values())

    def check(arr: zarr.Array, coords: tuple[int, ...]) -> str | None:
        d.chunks_checked += 1
        return chunk_ok(store / _key(arr, coords), has_checksum(arr))

    for arr in timing:
        for unit in done.get("block", []):
            why = check(arr, unit)
            if why and why != "is missing":  # timings are optional (a fill value is fine)
                d.mark("block", unit)
                d.add(Chunk(arr.path, _key(arr, unit), why, "ledger", unit, "block"))
    for name, arr in arrays.items():
        dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
        group = _group_of(name)
        if group == "stop":
            for p in range(n_points):
                coords = _unit_chunk(group, dims, len(sweep), positions[p], (p,))
                why = check(arr, coords)
                if why and why != "is missing":  # absent: not decided yet
                    d.stops.add(p)
                    d.add(Chunk(name, _key(arr, coords), why, "stop", (p,), "stop"))
        elif group is not None:
            for unit in done.get(group, []):
                pos = positions[unit[0]] if group in ("block", "point") else ()
                coords = _unit_chunk(group, dims, len(sweep), pos, unit)
                why = check(arr, coords)
                if why:
                    d.mark(group, unit)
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


__all__ = ["Chunk", "Damage", "chunk_ok", "has_checksum", "read_entries", "scan"]
