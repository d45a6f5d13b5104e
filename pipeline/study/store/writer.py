"""Writes into a store: region writes of whole chunks, then the ledger entry.

:class:`StoreWriter` is the only writer of a run (the client process), for every sampling
algorithm: each unit's arrays go to their region (:meth:`StoreWriter.write`: a block of
realizations, a grid point's reference values, a subset level, the final estimate), then the
unit's ledger count is raised, so a kill between the two leaves a unit the ledger does not
count and a rerun writes it again. For the stopping rule it also records a grid point's
decision, trims the blocks past it, blanks rows with the schema's fill values, and, once every
grid point has stopped, cuts the ``realization`` dimension to the largest number used
(:meth:`StoreWriter.cut`).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint
from pipeline.study.faults import checkpoint
from pipeline.study.store.integrity import Damage, read_entries
from pipeline.study.store.layout import LEDGER, TIMING, Layout, consolidate, crc_name, unit_chunk
from pipeline.study.store.reader import array_of, group_of, realizations_used
from pipeline.study.store.schema import VarSpec

__all__ = ["Decision", "StoreWriter", "blank_rows"]

#: a task's timing keys -> the ledger's block timing arrays
_TIMING_KEYS = dict(zip(("_started_unix", "_finished_unix", "_cpu_seconds"), TIMING,
                        strict=True))


@dataclass(frozen=True)
class Decision:
    """How a grid point's stopping rule ended: ``n`` realizations used, the estimate and
    half-width there, and whether the target was met."""

    n: int
    estimate: float
    halfwidth: float
    met: bool


# ------------------------------------------------------------------ writes
def _selection(rs: ResolvedStudy, point: StudyPoint, spec: VarSpec,
               realizations: slice | None) -> tuple[slice, ...]:
    sel = [slice(i, i + 1) for i in point.position]
    for d in spec.dims:
        sel.append(realizations if d == "realization" and realizations is not None
                   else slice(None))
    return tuple(sel)


def _clip(rows: slice, n_rows: int) -> slice:
    """``rows`` (realizations [start, stop)) within a store cut to ``n_rows``."""
    return slice(min(rows.start, n_rows), min(rows.stop, n_rows))


class StoreWriter:
    """The single writer of a run: region writes of whole chunks, then the ledger.

    Writes go straight to the template's Zarr arrays (the variables' dtypes need no CF
    encoding: floats keep NaN as their fill value, integers have none), which costs a few
    milliseconds per block where ``Dataset.to_zarr(region=...)`` costs a few hundred.
    ``counts[group]`` holds the ledger's counts of each group (damaged units read as 0, not
    done: they are written again).
    """

    def __init__(self, path: Path, rs: ResolvedStudy, layout: Layout,
                 damage: Damage | None = None):
        self.path = Path(path)
        self.rs = rs
        self.layout = layout
        self.specs = layout.specs
        root = self._root = zarr.open_group(self.path, mode="r+", use_consolidated=False)
        # every chunk of a written unit is stored, all-NaN/all-zero ones too: a done unit
        # with a missing chunk has then lost data (pipeline verify reports it)
        self._arrays = {name: array_of(root, name).with_config({"write_empty_chunks": True})
                        for name in self.specs}
        ledger = group_of(root, LEDGER)
        self._ledger = {g: array_of(ledger, u.name) for g, u in layout.units.items()}
        self._timing = {key: array_of(ledger, name) for key, name in _TIMING_KEYS.items()
                        if name in ledger}
        # the chunk checksums of each unit, recorded with its ledger entry (schema >= 4)
        self._crc_names = {g: n for g, n in layout.crc_arrays().items()
                           if crc_name(g) in ledger}
        self._crc = {g: array_of(ledger, crc_name(g)) for g in self._crc_names}
        self.counts = {g: read_entries(a, 0)[0] for g, a in self._ledger.items()}
        self.damage = damage or Damage()
        self._on_disk = {g: c.copy() for g, c in self.counts.items()}  # before damage
        for group, units in self.damage.units.items():  # damaged: not done, written again
            for unit in units:
                if group in self.counts:
                    self.counts[group][unit] = 0
        self._realization = array_of(root, "realization") if "realization" in root else None

    @property
    def block_counts(self) -> np.ndarray:
        """(point, block) ledger counts of the blocks (a plain study's)."""
        return self.counts["block"]

    @property
    def point_counts(self) -> np.ndarray:
        """(point,) ledger counts of the grid points' reference tasks."""
        return self.counts["point"]

    def done(self, group: str) -> np.ndarray:
        """Bool array over the group's units: written (ledger count > 0, not damaged).

        Parameters
        ----------
        group : str
            A group with ledger entries.

        Returns
        -------
        numpy.ndarray
        """
        return np.asarray(self.counts[group] > 0)

    def values(self, name: str) -> np.ndarray:
        """The stored values of a (small) variable, whole.

        Parameters
        ----------
        name : str
            A data variable of the store.

        Returns
        -------
        numpy.ndarray
        """
        return np.asarray(self._arrays[name][...])

    def blank(self, name: str) -> np.ndarray:
        """A whole variable of fill values (its shape, without the sweep dims)."""
        spec = self.specs[name]
        return spec.blank(tuple(self.layout.sizes[d] for d in spec.dims))

    def _seal(self, group: str, unit: tuple[int, ...]) -> None:
        """Record the CRC-32C of each chunk of the unit (the last 4 bytes of its file), so
        that a chunk replaced later by another one (from another store, say), sound in
        itself, is still found."""
        names = self._crc_names.get(group)
        if not names:
            return
        lead = len(self.rs.sweep_dims)
        pos = self.rs.points[unit[0]].position if group in ("block", "point") else ()
        crcs = []
        for name in names:
            arr = self._arrays[name]
            dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
            key = arr.metadata.encode_chunk_key(unit_chunk(group, dims, lead, pos, unit))
            with open(self.path / arr.path / key, "rb") as fh:
                fh.seek(-4, 2)
                crcs.append(int.from_bytes(fh.read(4), "little"))
        where: tuple[int | slice, ...] = (*unit, slice(None))
        self._crc[group][where] = np.asarray(crcs, dtype=np.int64)

    def _enter(self, group: str, unit: tuple[int, ...]) -> None:
        """Raise the ledger count of one unit (after its data are in and sealed)."""
        self._seal(group, unit)
        count = int(self.counts[group][unit]) + 1
        self._ledger[group][unit if unit else ...] = count
        self.counts[group][unit if unit else ...] = count

    def write(self, group: str, unit: tuple[int, ...], arrays: dict[str, np.ndarray]) -> None:
        """Write a ``level`` or ``final`` unit (a rare-event study's), then its ledger entry.

        Parameters
        ----------
        group : str
            "level" (unit (k,)) or "final" (unit ()).
        unit : tuple of int
            The unit's index.
        arrays : dict[str, numpy.ndarray]
            Every variable of the group (a level's values without the level axis), and
            optionally variables of other groups written along (the final values rewrite the
            levels' ``level_*`` statistics, arrays over the levels written so far).

        Raises
        ------
        KeyError
            If a variable of the group is missing from ``arrays``.
        """
        for name, spec in self.specs.items():
            if name not in arrays:
                if spec.group == group:
                    raise KeyError(f"result lacks {name!r}")
                continue
            arr = self._arrays[name]
            value = np.asarray(arrays[name]).astype(spec.dtype, copy=False)
            if spec.group == group and group == "level":
                arr[unit[0]] = value
            elif spec.group == "level":  # the levels' statistics, rewritten with the final
                arr[:value.shape[0]] = value
            else:
                arr[...] = value
        if group == "final":  # the levels' statistics were rewritten: their chunks changed
            for k in np.flatnonzero(self.counts.get("level", np.zeros(0)) > 0):
                self._seal("level", (int(k),))
        self._enter(group, unit)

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
            rows = realizations
            if rows is not None and "realization" in spec.dims and rows.stop > self.n_rows:
                rows = _clip(rows, self.n_rows)  # a cut store: the rows past it are blank
                arr = arr[:rows.stop - rows.start]
            self._arrays[name][_selection(self.rs, point, spec, rows)] = arr.reshape(
                lead + arr.shape)

    def write_block(self, point: StudyPoint, block: int, arrays: dict[str, np.ndarray]) -> None:
        """Write one block's results, then its ledger entry (so a crash never marks it done).

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        block : int
            The block index.
        arrays : dict[str, numpy.ndarray]
            The kernel's result arrays, realization first (timing entries optional).

        Raises
        ------
        KeyError
            If a block variable of the store is missing from ``arrays``.
        """
        start, stop = self.rs.block_range(block)
        assert start % self.rs.block_size == 0  # whole chunks only
        self._write(point, arrays, "block", slice(start, stop))
        for key, arr in self._timing.items():
            if key in arrays:
                arr[point.index, block] = float(np.asarray(arrays[key]))
        self._enter("block", (point.index, block))  # ledger entry last: the data are in

    def write_point(self, point: StudyPoint, arrays: dict[str, np.ndarray]) -> None:
        """Write a grid point's reference (ordered-train) results, then its ledger entry.

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        arrays : dict[str, numpy.ndarray]
            The point task's result arrays.

        Raises
        ------
        KeyError
            If a point variable of the store is missing from ``arrays``.
        """
        self._write(point, arrays, "point", None)
        self._enter("point", (point.index,))

    @property
    def n_rows(self) -> int:
        """Length of the store's ``realization`` dimension: the study's ``realizations``,
        or less once :meth:`cut`."""
        return 0 if self._realization is None else int(self._realization.shape[0])

    # -------------------------------------------------------------- the stopping rule
    def stopped_at(self) -> np.ndarray:
        """(point,) realizations each grid point uses: its stopping decision, else all.

        Returns
        -------
        numpy.ndarray
            int64, shape (point,) (:func:`realizations_used`).
        """
        return realizations_used(self._root, len(self.rs.points), self.rs.realizations)

    def read_stop(self) -> list[Decision | None]:
        """Per grid point: its recorded stopping
        :class:`~pipeline.study.sampling.stopping.Decision`,
        or None (no decision yet, or no stopping rule).

        Returns
        -------
        list[Decision or None]
            One ``Decision`` or None per grid point, in flat (C) order; None also for a point whose
            decision chunk is damaged (it is decided again from the blocks).
        """
        P = len(self.rs.points)
        if "stopping_realizations" not in self._arrays:
            return [None] * P
        get = {k: read_entries(self._arrays[k], 0)[0].reshape(-1) for k in
               ("stopping_realizations", "stopping_estimate", "stopping_halfwidth",
                "stopping_target_met")}
        out: list[Decision | None] = []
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
        """The point's stored values of block variables, realization first.

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        names : list[str]
            Block variables of the store.

        Returns
        -------
        dict[str, numpy.ndarray]
            name -> (realizations, ...) values; only blocks marked done are read, the rest hold the
            variable's fill value (NaN for floats).
        """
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
                rows = part.reshape(part.shape[lead:])
                values[start:start + len(rows)] = rows  # a cut store: fewer rows
            out[name] = values
        return out

    def read_point_variables(self, point: StudyPoint, names: list[str]
                             ) -> dict[str, np.ndarray]:
        """The point's stored values of point variables (those this store has).

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        names : list[str]
            Point variables; names the store does not hold are skipped.

        Returns
        -------
        dict[str, numpy.ndarray]
            name -> the point's values (sweep dims dropped).
        """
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
        """Record a grid point's stopping decision, then blank everything past it.

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        n : int
            Realizations the point uses.
        estimate, halfwidth : float
            The statistic's estimate and CI half-width at ``n``.
        met : bool
            Whether the target was met.
        """
        self._write(point, {"stopping_realizations": np.asarray(n),
                            "stopping_estimate": np.asarray(estimate),
                            "stopping_halfwidth": np.asarray(halfwidth),
                            "stopping_target_met": np.asarray(int(met))}, "stop", None)
        self.trim(point, n)

    def trim(self, point: StudyPoint, n: int) -> None:
        """Realizations >= n of the point: fill values in written blocks, ledger entries 0
        for the blocks that start at or after n (idempotent: a resumed run repeats it).

        Parameters
        ----------
        point : StudyPoint
            The grid point.
        n : int
            Realizations the point keeps, [0, n).
        """
        for block in range(self.rs.n_blocks):
            start, stop = self.rs.block_range(block)
            done = self.block_counts[point.index, block] > 0
            if stop <= n or not (done or self._on_disk["block"][point.index, block] > 0):
                continue
            if not done and start < n:
                continue  # damaged across the stop: recomputed (and blanked) by the run

            rows = _clip(slice(max(start, n), stop), self.n_rows)
            lead = len(self.rs.sweep_dims)
            for name, spec in self.specs.items():
                if spec.group != "block" or rows.stop <= rows.start:
                    continue
                arr = self._arrays[name]  # dims: sweep..., realization, ...
                shape = (1,) * lead + (rows.stop - rows.start,) + tuple(arr.shape[lead + 1:])
                arr[_selection(self.rs, point, spec, rows)] = spec.blank(shape)
            if start >= n:
                self._ledger["block"][point.index, block] = 0
                self.block_counts[point.index, block] = 0
                self._on_disk["block"][point.index, block] = 0
            elif done:  # blanked past n: its chunks changed
                self._seal("block", (point.index, block))


    # -------------------------------------------------------------- the cut
    def cut(self, n: int) -> bool:
        """Cut the ``realization`` dimension of the store to its first ``n`` rows.

        Called once every grid point's stopping rule has decided, with ``n`` the largest
        number of realizations a point uses: the rows past it are blank in every point, so
        nothing is lost. Each array with a ``realization`` dimension (the block variables and
        the coordinate) is resized, the chunk files wholly past ``n`` are deleted and the
        consolidated metadata rewritten. Idempotent: a run killed during the cut leaves
        arrays of two lengths, and the next run (which finds nothing to compute) cuts again.

        Parameters
        ----------
        n : int
            Realizations kept, [0, n); at most the study's ``realizations``.

        Returns
        -------
        bool
            Whether anything was cut (False when the store already has ``n`` rows).
        """
        arrays = [(name, arr) for name, arr in self._arrays.items()
                  if "realization" in self.specs[name].dims]
        assert self._realization is not None
        arrays.append(("realization", self._realization))
        lead = len(self.rs.sweep_dims)
        changed = False
        for name, arr in arrays:
            axis = lead + self.specs[name].dims.index("realization") if name in self.specs \
                else 0
            if arr.shape[axis] <= n:
                continue
            old_chunks = arr.cdata_shape[axis]
            shape = list(arr.shape)
            shape[axis] = n
            arr.resize(tuple(shape))
            keep = arr.cdata_shape[axis] if n > 0 else 0
            self._delete_chunks(arr, axis, keep, old_chunks)
            changed = True
            checkpoint("cut:array")
        if changed or self._consolidated_rows() != n:
            consolidate(self.path)
        return changed

    def _consolidated_rows(self) -> int | None:
        """The ``realization`` length the consolidated metadata records (None: unreadable)."""
        try:
            meta = json.loads((self.path / "zarr.json").read_text())["consolidated_metadata"]
            return int(meta["metadata"]["realization"]["shape"][0])
        except (OSError, ValueError, KeyError, TypeError, IndexError):
            return None

    def _delete_chunks(self, arr: zarr.Array, axis: int, keep: int, old: int) -> None:
        """Remove the chunk files of ``arr`` at chunk index >= keep along ``axis``."""
        grid = [range(k) for k in arr.cdata_shape]
        grid[axis] = range(keep, old)
        for coords in itertools.product(*grid):
            f = self.path / arr.path / arr.metadata.encode_chunk_key(tuple(coords))
            f.unlink(missing_ok=True)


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
