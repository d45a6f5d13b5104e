"""``pipeline verify``: prove that a store holds what its study computes.

Two kinds of checks, both read-only:

- **Completeness.** Every block the ledger marks done has all its chunks on disk (the writer
  writes every chunk of a block, all-NaN ones included, so a missing chunk is a lost one),
  every done grid point has its reference chunks, and no value is NaN where the schema gives
  NaN no meaning: modal values are NaN only when ``solver_flag`` bit 1 is set, critical-speed
  values only when the train is stable up to u_max or bit 2 is set, disorder factors never.
- **Recomputation.** ``sample`` realizations, drawn at random among the done ones, are
  recomputed by the kernel from the study stored in the root attrs (resolved again, its hash
  checked against the stored one) and compared with the store **bit for bit**, every
  per-realization variable including the ``factor_*`` draws. The recomputation redraws the
  factors from the realization's seed key and the comparison includes them, so the values are
  recomputed from exactly the stored draws (a tampered draw is reported as such). With the
  same code and the same numerical libraries the results are bitwise reproducible: a
  realization's numbers do not depend on its block, worker or thread count (single-threaded
  BLAS in every task). A realization that differs alone is recomputed once more with its whole
  block, to tell a batch-dependent rounding (reported as a note) from a wrong value.

:func:`verify_store` returns a :class:`VerifyReport`; ``report.ok`` is False (the CLI exits
with status 1) on any problem, each of which names the variable, grid point and realization.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr

import pipeline
from pipeline.codes import InstabilityKind
from pipeline.study.config import StudyError, parse_study
from pipeline.study.kernel import BlockTask, compute_block
from pipeline.study.resolve import ResolvedStudy, StudyPoint, resolve
from pipeline.study.schema import END_LABELS, SCHEMA_VERSION, Nan, VarSpec
from pipeline.study.store import StoreError, read_state, realizations_used
from pipeline.study.template import variable_specs

DEFAULT_SAMPLE = 5
_MAX_LISTED = 50  # problems kept in full; the rest are counted


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the store."""

    kind: str  # study | missing_variable | missing_chunk | unexpected_nan | flag | mismatch |
    #            past_stop (values past the stopping rule's stop)
    message: str
    variable: str | None = None
    point: int | None = None
    realization: int | None = None

    def __str__(self) -> str:
        return self.message


@dataclass
class VerifyReport:
    """Outcome of :func:`verify_store`; ``ok`` is True when no problem was found."""

    store: Path
    study_name: str = ""
    blocks_done: int = 0
    blocks_total: int = 0
    chunks_checked: int = 0
    sampled: list[tuple[int, int]] = field(default_factory=list)  # (point, realization)
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems_omitted: int = 0
    missing: set[tuple[str, int, int]] = field(default_factory=set, repr=False)

    @property
    def ok(self) -> bool:
        return not self.problems and not self.problems_omitted

    def add(self, problem: Problem) -> None:
        if len(self.problems) < _MAX_LISTED:
            self.problems.append(problem)
        else:
            self.problems_omitted += 1

    def __str__(self) -> str:
        head = "OK" if self.ok else "FAILED"
        sampled = ", ".join(f"{r}" if p == 0 else f"{p}:{r}" for p, r in self.sampled)
        lines = [
            f"verify {self.store}: {head}",
            f"  study       {self.study_name}",
            f"  ledger      {self.blocks_done}/{self.blocks_total} blocks done, "
            f"{self.chunks_checked} chunks checked",
            f"  recomputed  {len(self.sampled)} realizations bit for bit"
            + (f" ({sampled})" if sampled else ""),
        ]
        lines += [f"  note        {n}" for n in self.notes]
        lines += [f"  PROBLEM     {p}" for p in self.problems]
        if self.problems_omitted:
            lines.append(f"  ... and {self.problems_omitted} more problems")
        return "\n".join(lines)


# ------------------------------------------------------------------ helpers
def _where(rs: ResolvedStudy, point: StudyPoint) -> str:
    if not rs.sweep_dims:
        return ""
    parts = [f"{d}={v[i]}" for d, v, i in zip(rs.sweep_dims, rs.sweep_values, point.position,
                                                strict=True)]
    return f"point {point.index} ({', '.join(parts)}) "


def _resolve_stored(attrs: dict[str, Any], block_size: int) -> ResolvedStudy:
    try:
        data = json.loads(attrs["study"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"root attribute 'study' is missing or not JSON ({exc})") from None
    data.pop("run", None)
    try:
        rs = resolve(parse_study(data))
    except StudyError as exc:
        raise StoreError(f"the study stored in the root attrs is not valid: {exc}") from None
    return rs.with_block_size(block_size)


def _block_sel(rs: ResolvedStudy, point: StudyPoint, spec: VarSpec, start: int, stop: int
               ) -> tuple[Any, ...]:
    lead = tuple(point.position)
    if spec.group == "point":
        return lead
    return lead + (slice(start, stop),)


def _chunk_coords(rs: ResolvedStudy, point: StudyPoint, spec: VarSpec, block: int
                  ) -> tuple[int, ...]:
    lead = tuple(point.position)
    rest = spec.dims[1:] if spec.group == "block" else spec.dims
    mid = (block,) if spec.group == "block" else ()
    return lead + mid + (0,) * len(rest)


def _chunk_present(root: Path, arr: zarr.Array, coords: tuple[int, ...]) -> tuple[bool, str]:
    key = arr.metadata.encode_chunk_key(coords)
    return (root / arr.path / key).is_file(), f"{arr.path}/{key}"


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _label(dims: tuple[str, ...], idx: tuple[int, ...]) -> str:
    parts = []
    for d, i in zip(dims, idx, strict=True):
        if d in ("mode", "car", "coupler"):
            parts.append(f"{d} {i + 1}")
        elif d == "end":
            parts.append(f"end {END_LABELS[i]}")
        else:
            parts.append(f"{d} index {i}")
    return ", ".join(parts)


def _difference(spec: VarSpec, stored: np.ndarray, fresh: np.ndarray) -> str:
    """' at mode 2: stored x, recomputed y' for the first differing element."""
    s, f = np.ascontiguousarray(np.atleast_1d(stored)), np.ascontiguousarray(np.atleast_1d(fresh))
    if s.shape != f.shape:
        return f": shape {s.shape} stored, {f.shape} recomputed"
    sb = s.view(np.uint8).reshape(s.shape + (-1,))
    fb = f.view(np.uint8).reshape(f.shape + (-1,))
    idx = tuple(int(i) for i in np.argwhere(np.any(sb != fb, axis=-1))[0])
    where = f" at {_label(spec.dims[1:], idx)}" if stored.ndim else ""
    return f"{where}: stored {s[idx].item()!r}, recomputed {f[idx].item()!r}"


# ------------------------------------------------------------------ checks
def _check_block_values(report: VerifyReport, rs: ResolvedStudy, point: StudyPoint, block: int,
                        specs: dict[str, VarSpec], values: dict[str, np.ndarray]) -> None:
    """NaN only where the schema gives it a meaning (``VarSpec.nan``, ``.invalidated_by``),
    for the done block ``block``."""
    start, _ = rs.block_range(block)
    flag = values.get("solver_flag")
    kind = values.get("instability_kind")
    where = _where(rs, point)

    def add(kind_: str, name: str, b: Any, text: str) -> None:
        r = start + int(b)
        report.add(Problem(kind_, f"{name}: {where}realization {r} {text}", name, point.index,
                           r))

    for name, arr in values.items():
        if arr.dtype.kind != "f":
            continue
        spec = specs[name]
        flat = arr.reshape(arr.shape[0], -1)
        if spec.nan is Nan.NEVER:
            for b in np.flatnonzero(~np.isfinite(flat).all(axis=1) | (flat < 0).any(axis=1)):
                add("unexpected_nan", name, b, "holds a disorder factor that is not a finite "
                    "number >= 0")
            continue
        some_nan = np.isnan(flat).any(axis=1)
        all_nan = np.isnan(flat).all(axis=1)
        must_nan = np.zeros(flat.shape[0], dtype=bool)
        if flag is not None and spec.invalidated_by is not None:
            must_nan = (flag & spec.invalidated_by) != 0
        allowed = must_nan.copy()
        if spec.nan is Nan.STABLE and kind is not None:
            stable = kind == InstabilityKind.NONE
            allowed |= stable
            for b in np.flatnonzero(stable & ~all_nan):
                add("unexpected_value", name, b, "is stable (instability_kind 0) but holds a "
                    "value")
        for b in np.flatnonzero(some_nan & ~allowed):
            add("unexpected_nan", name, b, "is NaN but solver_flag does not mark it invalid "
                "(a lost or corrupted value)")
        for b in np.flatnonzero(must_nan & ~all_nan):
            assert flag is not None
            add("flag", name, b, f"holds a value although solver_flag {int(flag[b])} marks "
                "it invalid")


def _check_ledger(report: VerifyReport, path: Path, rs: ResolvedStudy, root: zarr.Group,
                  specs: dict[str, VarSpec], block_writes: np.ndarray,
                  point_writes: np.ndarray, used: np.ndarray) -> None:
    arrays: dict[str, zarr.Array] = {}
    for name in specs:
        try:
            arr = root[name]
        except KeyError:
            report.add(Problem("missing_variable", f"{name}: variable missing from the store",
                               name))
            continue
        assert isinstance(arr, zarr.Array)
        arrays[name] = arr
    for point in rs.points:
        where = _where(rs, point)
        if point_writes[point.index] > 0:
            for name, spec in specs.items():
                if spec.group != "point" or name not in arrays:
                    continue
                present, key = _chunk_present(path, arrays[name],
                                              _chunk_coords(rs, point, spec, 0))
                report.chunks_checked += 1
                if not present:
                    report.add(Problem("missing_chunk", f"{name}: {where}chunk {key} of the "
                                       "ordered-train reference is missing although the ledger "
                                       "marks it done", name, point.index))
        for block in range(rs.n_blocks):
            if block_writes[point.index, block] <= 0:
                continue
            start, stop = rs.block_range(block)
            values: dict[str, np.ndarray] = {}
            for name, spec in specs.items():
                if spec.group != "block" or name not in arrays:
                    continue
                present, key = _chunk_present(path, arrays[name],
                                              _chunk_coords(rs, point, spec, block))
                report.chunks_checked += 1
                if not present:
                    report.missing.add((name, point.index, block))
                    report.add(Problem(
                        "missing_chunk", f"{name}: {where}chunk {key} (block {block}, "
                        f"realizations {start}-{stop - 1}) is missing although the ledger "
                        "marks the block done", name, point.index, start))
                    continue
                values[name] = np.asarray(arrays[name][_block_sel(rs, point, spec, start,
                                                                  stop)])
            keep = used[point.index] - start
            if keep <= 0:
                report.add(Problem("past_stop", f"{where}block {block} (realizations {start}-"
                                   f"{stop - 1}) is marked done although the stopping rule "
                                   f"stopped this point at {used[point.index]}", None,
                                   point.index, start))
                continue
            if keep < stop - start:
                for name, v in values.items():
                    tail = v[keep:]
                    if specs[name].is_blank(tail):
                        continue  # blank, as the trim leaves it
                    report.add(Problem("past_stop", f"{name}: {where}holds values past "
                                       f"realization {used[point.index]}, where the stopping "
                                       "rule stopped this point", name, point.index,
                                       used[point.index]))
                values = {k: v[:keep] for k, v in values.items()}
            _check_block_values(report, rs, point, block, specs, values)


def _recompute(report: VerifyReport, rs: ResolvedStudy, root: zarr.Group,
               specs: dict[str, VarSpec], measures: bool, point: StudyPoint,
               realization: int) -> None:
    block = realization // rs.block_size
    fields = rs.factor_fields
    fresh = compute_block(BlockTask(point, rs.seed, block, realization, realization + 1,
                                    fields, measures))
    whole: dict[str, np.ndarray] | None = None
    where = _where(rs, point)
    for name, spec in specs.items():
        if spec.group != "block" or name not in root or (name, point.index, block) in \
                report.missing:
            continue
        arr = root[name]
        assert isinstance(arr, zarr.Array)
        stored = np.asarray(arr[tuple(point.position) + (realization,)])
        if name not in fresh:
            report.add(Problem("mismatch", f"{name}: {where}realization {realization}: the "
                               "kernel no longer computes this variable", name, point.index,
                               realization))
            continue
        value = np.asarray(fresh[name])[0].astype(spec.dtype, copy=False)
        if _bits_equal(stored, value):
            continue
        if whole is None:  # batch-dependent rounding, or a wrong value?
            start, stop = rs.block_range(block)
            whole = compute_block(BlockTask(point, rs.seed, block, start, stop, fields,
                                            measures))
        again = np.asarray(whole[name])[realization - rs.block_range(block)[0]]
        if _bits_equal(stored, again.astype(spec.dtype, copy=False)):
            report.notes.append(f"{name}: {where}realization {realization} matches bit for bit "
                                "only when recomputed with its whole block")
            continue
        diff = _difference(spec, stored, value)
        report.add(Problem("mismatch", f"{name}: {where}realization {realization}: stored "
                           f"value differs from the recomputed one{diff}", name, point.index,
                           realization))


def verify_store(store_path: str | Path, sample: int | None = None, seed: int | None = None
                 ) -> VerifyReport:
    """Check a store's completeness and recompute ``sample`` random realizations (default 5).

    Parameters
    ----------
    store_path : str or pathlib.Path
        The store.
    sample : int, optional
        Realizations recomputed bit for bit (default :data:`DEFAULT_SAMPLE`).
    seed : int, optional
        Fixes the random choice of realizations (default: a fresh choice each call).

    Returns
    -------
    VerifyReport
        ``ok`` False on any problem, each named by variable, grid point and realization.

    Raises
    ------
    StoreError
        When the path is not a pipeline store of this schema version.
    """
    path = Path(store_path)
    state = read_state(path)
    attrs = state.attrs
    version = attrs.get("schema_version")
    if version != SCHEMA_VERSION:
        newer = isinstance(version, int) and version > SCHEMA_VERSION
        raise StoreError(f"{path}: store schema_version {version} differs from this pipeline's "
                         f"{SCHEMA_VERSION}; verify it with the "
                         f"{'newer ' if newer else ''}pipeline that wrote it")
    report = VerifyReport(path, study_name=str(attrs.get("study_name", "")))
    rs = _resolve_stored(attrs, state.block_size)
    if rs.study_hash != attrs.get("study_hash"):
        report.add(Problem("study", "study_hash: the study in the root attrs resolves to hash "
                           f"{rs.study_hash[:12]}, the store says "
                           f"{str(attrs.get('study_hash'))[:12]} (attrs edited, or the model "
                           "presets changed since the store was written)"))
    if attrs.get("pipeline_version") != pipeline.__version__:
        report.notes.append(f"store written by pipeline {attrs.get('pipeline_version')}, this "
                            f"is {pipeline.__version__}: bitwise equality is only expected "
                            "for the same code")
    measures = bool(attrs.get("localization_measures"))
    specs = variable_specs(rs, measures)
    expected = (len(rs.points), rs.n_blocks)
    bw, pw = state.block_writes, state.point_writes
    if bw.shape != expected or pw.shape != (len(rs.points),):
        raise StoreError(f"{path}: ledger shape {bw.shape} does not match the study's "
                         f"{expected} (point, block)")
    report.blocks_total = int(bw.size)
    report.blocks_done = int(np.count_nonzero(bw > 0))
    if report.blocks_done < report.blocks_total:
        report.notes.append(f"incomplete store: {report.blocks_total - report.blocks_done} "
                            "blocks not computed yet (not a problem; run the study to resume)")
    if np.any(bw > 1):
        report.notes.append(f"{int(np.count_nonzero(bw > 1))} blocks were written more than "
                            "once (a resumed run; harmless, results are deterministic)")
    root = zarr.open_group(path, mode="r", use_consolidated=False)
    used = realizations_used(root, len(rs.points), rs.realizations)
    _check_ledger(report, path, rs, root, specs, bw, pw, used)
    done = [(p, r) for p in rs.points for b in range(rs.n_blocks) if bw[p.index, b] > 0
            for r in range(*rs.block_range(b)) if r < used[p.index]]
    k = DEFAULT_SAMPLE if sample is None else int(sample)
    if k < 0:
        raise ValueError(f"sample: must be >= 0, got {k}")
    rng = np.random.default_rng(seed)
    picks = sorted(rng.choice(len(done), size=min(k, len(done)), replace=False).tolist())
    for i in picks:
        point, r = done[i]
        report.sampled.append((point.index, r))
        _recompute(report, rs, root, specs, measures, point, r)
    return report


__all__ = ["DEFAULT_SAMPLE", "Problem", "VerifyReport", "verify_store"]
