"""Integrity of a store without recomputing it: every chunk it should hold, checked.

Every array of a schema-2 store carries the ``crc32c`` codec: each chunk file ends with the
CRC-32C of the bytes before it, so one flipped byte, a truncated file or a file replaced by
another is found by reading the raw bytes (no decompression). :func:`scan` checks the chunks
the ledger says exist (every chunk of every done block and done grid point, the stopping
decisions, the coordinates, the ledger's own entries) and the root attributes against the
SHA-256 hashes the ledger recorded when the store was created. ``pipeline info``, ``report``,
``verify`` and a resuming ``run`` all use it: a damaged block is never counted as done (a run
recomputes it, ``report`` refuses the store, ``verify`` names it). A schema-1 store has no
checksums: only missing chunks are found there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import google_crc32c
import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from pipeline.study.store.layout import ATTRS_HASH, LEDGER, attrs_hashes
from pipeline.study.store.schema import VARIABLES

_MAX_LISTED = 50


@dataclass(frozen=True)
class Chunk:
    """One missing or damaged chunk: its array, key, what is wrong, and what it belongs to
    (``part``: block | point | stop | coordinate | ledger)."""

    variable: str
    key: str
    why: str
    part: str
    point: int | None = None
    block: int | None = None

    def __str__(self) -> str:
        where = {"block": f" (point {self.point}, block {self.block})",
                 "point": f" (point {self.point}, reference task)",
                 "stop": f" (point {self.point}, stopping decision)",
                 "ledger": f" (ledger entry of point {self.point}"
                           + (f", block {self.block})" if self.block is not None else ")"),
                 }.get(self.part, "")
        return f"{self.variable}: chunk {self.key}{where} {self.why}"


@dataclass
class Damage:
    """What :func:`scan` found; empty (``ok``) for a sound store."""

    checksums: bool = True  # the store's chunks carry checksums (schema >= 2)
    chunks_checked: int = 0
    blocks: set[tuple[int, int]] = field(default_factory=set)  # (point, block) marked done
    points: set[int] = field(default_factory=set)  # reference tasks marked done
    stops: set[int] = field(default_factory=set)  # stopping decisions unreadable
    other: list[str] = field(default_factory=list)  # coordinates
    attrs_edited: list[str] = field(default_factory=list)
    missing_variables: list[str] = field(default_factory=list)
    problems: list[Chunk] = field(default_factory=list)  # at most 50 kept
    omitted: int = 0

    @property
    def ok(self) -> bool:
        return not (self.blocks or self.points or self.stops or self.other or self.attrs_edited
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
            The findings joined by "; " (edited attributes, missing variables, damaged blocks,
            reference tasks, stopping decisions, coordinates); empty for a sound store.
        """
        parts = []
        if self.attrs_edited:
            parts.append(f"root attributes {', '.join(self.attrs_edited)} differ from the "
                         "hashes recorded when the store was created (edited since)")
        if self.missing_variables:
            parts.append(f"variable(s) {', '.join(self.missing_variables)} missing (deleted "
                         "from the store)")
        if self.blocks:
            n = len(self.blocks)
            parts.append(f"{n} block{'s' if n != 1 else ''} marked done with missing or "
                         "damaged chunks")
        if self.points:
            n = len(self.points)
            parts.append(f"{n} grid point reference task{'s' if n != 1 else ''} with missing "
                         "or damaged chunks")
        if self.stops:
            parts.append("damaged stopping decision(s)")
        if self.other:
            parts.append("; ".join(self.other[:3]))
        return "; ".join(parts)

    @property
    def recomputable(self) -> bool:
        """Only chunks of blocks, reference tasks or stopping decisions: a run fixes it."""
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
    return f"{arr.path}/{arr.metadata.encode_chunk_key(coords)}"


def read_entries(arr: zarr.Array, default: Any) -> tuple[np.ndarray, list[str]]:
    """A small array (ledger, stopping decisions) with every unreadable chunk read as
    ``default``.

    Parameters
    ----------
    arr : zarr.Array
        An array of the ledger (chunks of one element).
    default : scalar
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


def scan(store: Path, root: zarr.Group, attrs: dict[str, Any], block_writes: np.ndarray,
         point_writes: np.ndarray, expected: list[str] | None = None,
         ledger_damage: list[tuple[str, tuple[int, ...]]] | None = None) -> Damage:
    """Check every chunk the store should hold, and the root attributes' hashes.

    Parameters
    ----------
    store : pathlib.Path
        The store.
    root : zarr.Group
        Its root group, open for reading.
    attrs : dict
        Its root attributes.
    block_writes, point_writes : numpy.ndarray
        The ledger (damaged entries already read as 0).
    expected : list of str, optional
        The data variables the store must hold (missing ones are reported).
    ledger_damage : list, optional
        (chunk key, index) of the ledger's unreadable ``block_writes`` / ``point_writes``
        entries (:func:`read_entries`): their blocks count as damaged, not done.

    Returns
    -------
    Damage
        What is missing or damaged.
    """
    d = Damage()
    sweep = tuple(attrs.get("sweep_dims") or ())
    shape = tuple(block_writes.shape[:1])
    arrays = {name: node for name, node in root.arrays()}
    grid = tuple(int(arrays[s].shape[0]) if s in arrays else 1 for s in sweep)
    positions = [np.unravel_index(p, grid) if sweep else () for p in range(shape[0])]
    ledger_attrs: dict[str, Any] = {}
    if LEDGER in root:
        ledger = root[LEDGER]
        ledger_attrs = dict(ledger.attrs)
    recorded = ledger_attrs.get(ATTRS_HASH)
    if isinstance(recorded, dict):
        now = attrs_hashes(attrs)
        d.attrs_edited = sorted(k for k in set(recorded) | set(now)
                                if recorded.get(k) != now.get(k))
    for key, idx in ledger_damage or []:
        if len(idx) == 2:
            d.blocks.add((idx[0], idx[1]))
            d.add(Chunk(key.rsplit("/c/", 1)[0], key, "is damaged", "ledger", idx[0], idx[1]))
        else:
            d.points.add(idx[0])
            d.add(Chunk(key.rsplit("/c/", 1)[0], key, "is damaged", "ledger", idx[0]))
    timing = []
    if LEDGER in root:
        timing = [node for name, node in root[LEDGER].arrays()  # type: ignore[union-attr]
                  if name.startswith("block_") and name != "block_writes"]
    for name in expected or []:
        if name not in arrays:  # deleted: none of its chunks is there
            d.missing_variables.append(name)
            if _group_of(name) == "block":
                d.blocks.update((int(p), int(b)) for p, b in zip(*np.nonzero(block_writes > 0),
                                                                 strict=True))
            elif _group_of(name) == "point":
                d.points.update(int(p) for p in np.flatnonzero(point_writes > 0))
    d.checksums = bool(arrays) and all(has_checksum(a) for a in arrays.values())

    def check(arr: zarr.Array, coords: tuple[int, ...]) -> str | None:
        d.chunks_checked += 1
        return chunk_ok(store / _key(arr, coords), has_checksum(arr))

    done_blocks = [(int(p), int(b)) for p, b in zip(*np.nonzero(block_writes > 0), strict=True)]
    for arr in timing:
        for p, b in done_blocks:
            why = check(arr, (p, b))
            if why and why != "is missing":  # timings are optional (a fill value is fine)
                d.blocks.add((p, b))
                d.add(Chunk(arr.path, _key(arr, (p, b)), why, "ledger", p, b))
    for name, arr in arrays.items():
        dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
        group = _group_of(name)
        rest = (0,) * (len(dims) - len(sweep) - (1 if group == "block" else 0))
        if group == "block":
            for p, b in done_blocks:
                coords = tuple(int(i) for i in positions[p]) + (b,) + rest
                why = check(arr, coords)
                if why:
                    d.blocks.add((p, b))
                    d.add(Chunk(name, _key(arr, coords), why, "block", p, b))
        elif group == "point":
            for q in np.flatnonzero(point_writes > 0).tolist():
                coords = tuple(int(i) for i in positions[q]) + rest
                why = check(arr, coords)
                if why:
                    d.points.add(q)
                    d.add(Chunk(name, _key(arr, coords), why, "point", q))
        elif group == "stop":
            for p in range(shape[0]):
                coords = tuple(int(i) for i in positions[p])
                why = check(arr, coords)
                if why and why != "is missing":  # absent: not decided yet
                    d.stops.add(p)
                    d.add(Chunk(name, _key(arr, coords), why, "stop", p))
        else:  # a coordinate: written whole when the store was created
            for coords in np.ndindex(*arr.cdata_shape):
                why = check(arr, tuple(int(i) for i in coords))
                if why == "is missing" and not has_checksum(arr):
                    continue  # schema 1 (xarray) skipped all-zero chunks: a fill value
                if why:
                    chunk = Chunk(name, _key(arr, tuple(int(i) for i in coords)), why,
                                  "coordinate")
                    d.other.append(f"coordinate {chunk}")
                    d.add(chunk)
    return d


__all__ = ["Chunk", "Damage", "chunk_ok", "has_checksum", "read_entries", "scan"]
