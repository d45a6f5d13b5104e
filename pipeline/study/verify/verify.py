"""``pipeline verify``: prove that a store holds what its study computes, for every store kind.

Three kinds of checks, all read-only (a rare-event store's: the end of this docstring):

- **Integrity.** Every chunk the ledger says exists is on disk and passes its CRC-32C
  checksum (:mod:`pipeline.study.store.integrity`: every block the ledger marks done, every done
  grid point's reference chunks, the coordinates, the ledger entries), and the root attributes
  match the hashes recorded when the store was created. This finds any flipped byte, truncated
  or lost chunk wherever it is, without sampling. (A schema-1 store has no checksums: there
  only lost chunks are found, and a note says so.)
- **Values.** No value is NaN where the schema gives
  NaN no meaning: modal values are NaN only when ``solver_flag`` bit 1 is set, critical-speed
  values only when the train is stable up to u_max or bit 2 is set, disorder factors never.
- **Recomputation.** ``sample`` realizations, drawn at random among the done ones, are
  recomputed by the batched kernel (the sampled realizations of a block as one batch, a whole
  block when all of it is sampled, on the same workers as ``pipeline run``: ``workers``,
  ``scheduler``) from the study stored in the root attrs (resolved again, its hash
  checked against the stored one) and compared with the store **bit for bit**, every
  per-realization variable including the ``factor_*`` draws. The recomputation redraws the
  factors from the realization's seed key and the comparison includes them, so the values are
  recomputed from exactly the stored draws (a tampered draw is reported as such). With the
  same code and the same numerical libraries the results are bitwise reproducible: a
  realization's numbers do not depend on its block, worker or thread count (single-threaded
  BLAS in every task). A realization that differs in a partial batch is recomputed once more
  with its whole block, to tell a batch-dependent rounding (reported as a note) from a wrong
  value.

A sensitivity store (``[analyses.sensitivity]``) also has its Sobol indices recomputed from
its stored outputs (and the seed's bootstrap stream) and compared bit for bit, once every block
and the indices are written; its realizations are recomputed from their rows of the design,
as the run computed them (:func:`~pipeline.study.definition.disorder.draw_factors`).

A rare-event store gets the same integrity check (every chunk of its done levels, its final
estimate and reference values, its coordinates and ledger), then: (1) the stored levels replay
through the sampler (every chain state is the candidate its (seed, level, chain, step) stream
proposes, or the previous state; thresholds, acceptance and counts agree); (2) the final values
(estimate, interval, CoVs, the disorder pattern given the event, the modes; with an importance
stage, its samples redrawn from the levels and its estimate from their stored critical speeds)
are recomputed and equal the stored ones bit for bit; (3) ``sample`` random samples of the
levels (and of the stage) are recomputed through the kernel, on the same workers, and their
critical speed, instability mode and solver flag equal the stored ones bit for bit.

:func:`verify_store` returns a :class:`VerifyReport`; ``report.ok`` is False (the CLI exits
with status 1) on any problem, each of which names the variable, grid point and realization
(or level and sample).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from pipeline._version import __version__
from pipeline.codes import InstabilityKind
from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import SubsetError, SubsetOptions
from pipeline.streams import choice
from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint
from pipeline.study.running.kernel import BlockTask, PointTask, compute_block
from pipeline.study.running.scheduler import check_scheduler, check_workers, executor
from pipeline.study.sampling.base import Task
from pipeline.study.sampling.sensitivity import output_variables, sensitivity_values
from pipeline.study.sampling.subset import (
    ImportanceStage,
    final_and_stage,
    importance_stage,
    read_levels,
    stage_result,
    subset_options,
)
from pipeline.study.store.integrity import Chunk, Damage
from pipeline.study.store.layout import Layout
from pipeline.study.store.reader import (
    StoreError,
    StoreState,
    StoreView,
    check_integrity,
    check_readable_schema,
    open_dataset,
    read_state,
    resolve_stored,
)
from pipeline.study.store.schema import SCHEMA_VERSION, Nan, VarSpec
from pipeline.study.verify.differences import as_stored, bits_equal, first_difference

if TYPE_CHECKING:
    from distributed.security import Security

DEFAULT_SAMPLE = 5
#: with ``workers=None``, samples up to this many realizations are recomputed in this process
#: (starting a local cluster costs about as much as computing them)
IN_PROCESS_MAX = 200
_MAX_LISTED = 50  # problems kept in full; the rest are counted


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the store."""

    kind: str  # study | attrs | metadata | missing_variable | missing_chunk | damaged_chunk |
    #            unexpected_nan | flag | mismatch | past_stop (values past the rule's stop)
    message: str
    variable: str | None = None
    point: int | None = None
    realization: int | None = None

    def __str__(self) -> str:
        return self.message


@dataclass
class Recompute:
    """One task of the recomputation and what to do with its result: ``compare(arrays)``
    returns the problems found and the notes."""

    task: Task
    compare: Callable[[dict[str, np.ndarray]], tuple[list[Problem], list[str]]]


@dataclass
class VerifyReport:
    """Outcome of :func:`verify_store`; ``ok`` is True when no problem was found."""

    store: Path
    study_name: str = ""
    blocks_done: int = 0
    blocks_total: int = 0
    chunks_checked: int = 0
    checksums: bool = True
    #: (point, realization); a rare-event store's: (level, sample), level -1 for a sample of
    #: the importance stage
    sampled: list[tuple[int, int]] = field(default_factory=list)
    workers: int = 0  # 0: recomputed in this process
    seconds: float = 0.0  # of the recomputation
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems_omitted: int = 0
    missing: set[tuple[str, int, int]] = field(default_factory=set, repr=False)
    rare: bool = False  # a rare-event store (levels instead of blocks)
    levels: int = 0  # (rare) levels done in the ledger, their chunks sound
    replayed: int = 0  # (rare) levels replayed through the sampler
    final: bool = False  # (rare) the final values recomputed
    final_written: bool = False  # (rare) the ledger marks the final values written

    @property
    def ok(self) -> bool:
        return not self.problems and not self.problems_omitted

    def add(self, problem: Problem) -> None:
        """Record one problem (the first 50 are listed, the rest only counted).

        Parameters
        ----------
        problem : Problem
            What is wrong.
        """
        if len(self.problems) < _MAX_LISTED:
            self.problems.append(problem)
        else:
            self.problems_omitted += 1

    def __str__(self) -> str:
        head = "OK" if self.ok else "FAILED"
        shown = self.sampled if len(self.sampled) <= 20 else []
        sampled = ", ".join(f"{r}" if p == 0 else f"{p}:{r}" for p, r in shown)
        n = len(self.sampled)
        who = (f"{self.workers} worker{'s' if self.workers != 1 else ''}" if self.workers
               else "in process")
        rate = (f"; {n / self.seconds:.1f} realizations/s, {who}" if n and self.seconds > 0
                else "")
        checked = (f"{self.chunks_checked} chunks checked"
                   + (" (checksums)" if self.checksums else " (no checksums in this store)"))
        if self.rare:
            final = ("recomputed bit for bit" if self.final
                     else "not recomputed" if self.final_written else "not written")
            what = ", ".join(f"level {k} sample {i}" if k >= 0 else f"importance sample {i}"
                             for k, i in self.sampled[:10])
            lines = [
                f"verify {self.store}: {head}",
                f"  study       {self.study_name} (rare-event store)",
                f"  ledger      {self.levels} levels done, {checked}",
                f"  levels      {self.replayed} replayed through the sampler",
                f"  final       {final}",
                f"  recomputed  {n} sample{'s' if n != 1 else ''} bit for bit"
                + (f" ({what})" if what else "") + rate.replace("realizations/s",
                                                                "samples/s"),
            ]
        else:
            lines = [
                f"verify {self.store}: {head}",
                f"  study       {self.study_name}",
                f"  ledger      {self.blocks_done}/{self.blocks_total} blocks done, {checked}",
                f"  recomputed  {n} realization{'s' if n != 1 else ''} bit for bit"
                + (f" ({sampled})" if sampled else "") + rate,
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


def _block_sel(rs: ResolvedStudy, point: StudyPoint, spec: VarSpec, start: int, stop: int
               ) -> tuple[int | slice, ...]:
    lead = tuple(point.position)
    if spec.group == "point":
        return lead
    return lead + (slice(start, stop),)


# ------------------------------------------------------------------ checks
def _check_block_values(report: VerifyReport, rs: ResolvedStudy, point: StudyPoint, block: int,
                        specs: dict[str, VarSpec], values: dict[str, np.ndarray]) -> None:
    """NaN only where the schema gives it a meaning (``VarSpec.nan``, ``.invalidated_by``),
    for the done block ``block``."""
    start, _ = rs.block_range(block)
    flag = values.get("solver_flag")
    kind = values.get("instability_kind")
    where = _where(rs, point)

    def add(kind_: str, name: str, b: int | np.integer, text: str) -> None:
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
        if spec.nan is Nan.NO_FLUTTER and kind is not None:
            other = kind != InstabilityKind.FLUTTER
            allowed |= other
            for b in np.flatnonzero(other & ~all_nan):
                add("unexpected_value", name, b, "has no flutter onset but holds a value")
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


def _report_damage(report: VerifyReport, rs: ResolvedStudy, damage: Damage) -> None:
    """One problem per missing or damaged chunk, per edited root attribute and per array
    whose metadata is not the stored study's."""
    for entry in damage.metadata:
        name = entry.split(":", 1)[0]
        report.add(Problem("metadata", f"{entry} (edited since the store was created); "
                           "recompute the store with --overwrite", name))
    for name in damage.attrs_edited:
        report.add(Problem("attrs", f"{name}: the root attribute differs from the hash "
                           "recorded when the store was created (edited since); restore it or "
                           "recompute the store with --overwrite", name))
    for chunk in damage.problems:
        report.add(_chunk_problem(rs, chunk))
    report.problems_omitted += damage.omitted
    if rs.study.rare_event is not None:  # no block values to recompute: named as they are
        for chunks in damage.replaced.values():
            for chunk in chunks:
                report.add(_chunk_problem(rs, chunk))


def _chunk_problem(rs: ResolvedStudy, c: Chunk) -> Problem:
    kind = "missing_chunk" if c.why == "is missing" else "damaged_chunk"
    point = rs.points[c.point] if c.point is not None and c.point < len(rs.points) else None
    where = _where(rs, point) if point is not None else ""
    tail = "although the ledger marks it done"
    if c.part == "block" and c.block is not None:
        start, stop = rs.block_range(c.block)
        text = (f"{c.variable}: {where}chunk {c.key} (block {c.block}, realizations "
                f"{start}-{stop - 1}) {c.why} although the ledger marks the block done")
        return Problem(kind, text, c.variable, c.point, start)
    if c.part == "point":
        text = (f"{c.variable}: {where}chunk {c.key} of the ordered-train reference {c.why} "
                f"{tail}")
    elif c.part == "stop":
        text = f"{c.variable}: {where}chunk {c.key} of the stopping decision {c.why}"
    elif c.part == "ledger":
        text = f"{c.variable}: {where}ledger chunk {c.key} {c.why}"
    elif c.part == "level":
        text = (f"{c.variable}: chunk {c.key} of subset level {c.unit[0]} {c.why} although the "
                "ledger marks the level done")
    elif c.part == "final":
        text = f"{c.variable}: chunk {c.key} of the final estimate {c.why} {tail}"
    else:
        text = f"{c.variable}: coordinate chunk {c.key} {c.why}"
    return Problem(kind, text, c.variable, c.point)


def _check_values(report: VerifyReport, rs: ResolvedStudy, root: StoreView,
                  specs: dict[str, VarSpec], blocks: list[tuple[StudyPoint, int]],
                  used: np.ndarray) -> None:
    """The value checks of every done, undamaged block (NaN only where it means something,
    nothing past a stopping rule's stop)."""
    present = [name for name in specs if name in root]
    for name in specs:
        if name not in present:
            report.add(Problem("missing_variable", f"{name}: variable missing from the store",
                               name))
    for point, block in blocks:
        where = _where(rs, point)
        start, stop = rs.block_range(block)
        values = {name: root.read(name, _block_sel(rs, point, specs[name], start, stop))
                  for name in present if specs[name].group == "block"}
        if rs.varying_length:  # a model.n_cars sweep: the padding is checked apart
            values = _crop_padding(report, rs, point, specs, values, where)
        keep = used[point.index] - start
        if keep <= 0:
            report.add(Problem("past_stop", f"{where}block {block} (realizations {start}-"
                               f"{stop - 1}) is marked done although the stopping rule "
                               f"stopped this point at {used[point.index]}", None,
                               point.index, start))
            continue
        if keep < stop - start:
            for name, v in values.items():
                if specs[name].is_blank(v[keep:]):
                    continue  # blank, as the trim leaves it
                report.add(Problem("past_stop", f"{name}: {where}holds values past "
                                   f"realization {used[point.index]}, where the stopping "
                                   "rule stopped this point", name, point.index,
                                   used[point.index]))
            values = {k: v[:keep] for k, v in values.items()}
        _check_block_values(report, rs, point, block, specs, values)


def _crop_padding(report: VerifyReport, rs: ResolvedStudy, point: StudyPoint,
                  specs: dict[str, VarSpec], values: dict[str, np.ndarray], where: str
                  ) -> dict[str, np.ndarray]:
    """The values within the point's own train; a padded position that is not the fill value
    is a problem."""
    own = rs.padded_sizes(point)
    out = {}
    for name, v in values.items():
        spec = specs[name]
        cropped = spec.crop(v, own)
        if cropped.shape != v.shape:
            rest = v.copy()
            rest[tuple(slice(0, n) for n in cropped.shape)] = spec.fill
            if not spec.is_blank(rest):
                report.add(Problem("unexpected_value", f"{name}: {where}holds values past the "
                                   f"point's {point.base.n_sites} cars (padding)", name,
                                   point.index))
        out[name] = cropped
    return out


def _sample_tasks(rs: ResolvedStudy, picks: list[tuple[StudyPoint, int]], used: np.ndarray,
                  measures: bool) -> list[BlockTask | PointTask]:
    """One task per block with sampled realizations: those realizations as one batch, or the
    whole block (exactly as the run computed it) when all its used realizations are picked."""
    by_block: dict[tuple[int, int], list[int]] = {}
    points = {p.index: p for p in rs.points}
    for point, r in picks:
        by_block.setdefault((point.index, r // rs.block_size), []).append(r)
    tasks: list[BlockTask | PointTask] = []
    for (p, b), rows in sorted(by_block.items()):
        start, stop = rs.block_range(b)
        valid = min(stop, int(used[p])) - start
        only = None if len(rows) >= valid else tuple(sorted(rows))
        tasks.append(BlockTask(points[p], rs.seed, b, start, stop, rs.factor_fields, measures,
                               only))
    return tasks


def _compare(report: VerifyReport, rs: ResolvedStudy, root: StoreView,
             specs: dict[str, VarSpec], measures: bool, task: BlockTask,
             fresh: dict[str, np.ndarray], used: np.ndarray) -> None:
    """Compare a recomputed batch with the store, bit for bit, variable by variable."""
    point, block = task.point, task.block
    start, stop = task.start, task.stop
    rows = list(task.only) if task.only is not None else list(
        range(start, min(stop, int(used[point.index]))))
    idx = np.asarray(rows) - start
    where = _where(rs, point)
    whole: dict[str, np.ndarray] | None = None
    # a model.n_cars sweep: the recomputed point's own train, padded as the writer does
    padded = rs.padded_sizes() if rs.varying_length else None
    for name, spec in specs.items():
        if spec.group != "block" or name not in root:
            continue
        if name not in fresh:
            report.add(Problem("mismatch", f"{name}: {where}realization {rows[0]}: the "
                               "kernel no longer computes this variable", name, point.index,
                               rows[0]))
            continue
        stored = root.read(name, _block_sel(rs, point, spec, start, stop))[idx]
        value = as_stored(spec, fresh[name], padded)
        if task.only is None:
            value = value[idx]
        s_bytes = np.ascontiguousarray(stored).view(np.uint8).reshape(len(rows), -1)
        v_bytes = np.ascontiguousarray(value).view(np.uint8).reshape(len(rows), -1)
        for i in np.flatnonzero(np.any(s_bytes != v_bytes, axis=1)).tolist():
            r = rows[i]
            if task.only is not None:  # a partial batch: batch-dependent rounding?
                if whole is None:
                    whole = compute_block(BlockTask(point, rs.seed, block, start, stop,
                                                    rs.factor_fields, measures))
                again = as_stored(spec, whole[name], padded)[r - start]
                if bits_equal(stored[i], again):
                    report.notes.append(f"{name}: {where}realization {r} matches bit for bit "
                                        "only when recomputed with its whole block")
                    continue
            diff = first_difference(spec, stored[i], value[i])
            report.add(Problem("mismatch", f"{name}: {where}realization {r}: stored value "
                               f"differs from the recomputed one{diff}", name, point.index, r))


def verify_store(store_path: str | Path, sample: int | None = None, seed: int | None = None,
                 *, workers: int | None = None, scheduler: str | None = None,
                 security: Security | None = None) -> VerifyReport:
    """Check every chunk of a store and recompute ``sample`` random realizations (or samples
    of a rare-event store; default 5).

    Parameters
    ----------
    store_path : str or pathlib.Path
        The store.
    sample : int, optional
        Realizations recomputed bit for bit (default :data:`DEFAULT_SAMPLE`; all of the done
        ones for a full check).
    seed : int, optional
        Fixes the random choice of realizations (default: a fresh choice each call).
    workers : int, optional
        Local Dask workers for the recomputation, as for ``run_study`` (0: in this process;
        default: in this process up to :data:`IN_PROCESS_MAX` realizations, else one per
        core).
    scheduler : str, optional
        Address of a dask.distributed scheduler to recompute on instead.
    security : distributed.security.Security, optional
        TLS settings of the client for a ``tls://`` scheduler, as for ``run_study``.

    Returns
    -------
    VerifyReport
        ``ok`` False on any problem, each named by variable, grid point and realization.

    Raises
    ------
    StoreError
        When the path is not a pipeline store of a schema version this pipeline reads.
    UsageError
        ``workers`` above the cores available.
    """
    path = Path(store_path)
    state = read_state(path)
    check_readable_schema(state)
    if scheduler:
        check_scheduler(scheduler, security)
    else:
        check_workers(workers)
    attrs = state.attrs
    report = VerifyReport(path, study_name=str(attrs.get("study_name", "")), rare=state.rare)
    rs = resolve_stored(attrs, state.block_size)
    if rs.study_hash != attrs.get("study_hash"):
        report.add(Problem("study", "study_hash: the study in the root attrs resolves to hash "
                           f"{rs.study_hash[:12]}, the store says "
                           f"{str(attrs.get('study_hash'))[:12]} (attrs edited, or the model "
                           "presets changed since the store was written)"))
        if state.rare:
            return report
    if attrs.get("schema_version") != SCHEMA_VERSION:
        report.notes.append(f"schema {attrs.get('schema_version')} store: its chunks carry no "
                            "checksums, so a damaged chunk is found only when a realization "
                            "in it is recomputed; recompute it with this pipeline "
                            "(--overwrite) to get them")
    if attrs.get("pipeline_version") != __version__:
        report.notes.append(f"store written by pipeline {attrs.get('pipeline_version')}, this "
                            f"is {__version__}: bitwise equality is only expected "
                            "for the same code")
    measures = bool(attrs.get("localization_measures"))
    layout = Layout.of(rs, measures)
    damage = check_integrity(state, list(layout.specs), layout)
    report.chunks_checked, report.checksums = damage.chunks_checked, damage.checksums
    _report_damage(report, rs, damage)
    if damage.metadata:  # shapes or dtypes not to be trusted: read no values
        return report
    k = DEFAULT_SAMPLE if sample is None else int(sample)
    if k < 0:
        raise ValueError(f"sample: must be >= 0, got {k}")
    rng = choice(seed)
    if state.rare:
        checks = rare_checks(report, rs, path, damage, k, rng)
    else:
        checks = _plain_checks(report, rs, state, layout, damage, measures, k, rng)
    if not checks:
        if not state.rare:
            _replacements(report, rs, damage)
        return report
    import time

    t0 = time.perf_counter()
    local = (workers == 0 or (workers is None and len(report.sampled) <= IN_PROCESS_MAX)) \
        and not scheduler
    by_task = {id(c.task): c for c in checks}
    with executor(rs, 0 if local else workers, None if local else scheduler,
                  prefix="verify", security=security) as ex:
        report.workers = ex.workers
        todo = [c.task for c in checks]
        while todo or ex.pending:
            while todo and ex.pending < ex.limit:
                ex.submit(todo.pop(0))
            task, fresh = ex.next_result()
            problems, notes = by_task[id(task)].compare(fresh)
            for problem in problems:
                report.add(problem)
            report.notes.extend(notes)
    report.seconds = time.perf_counter() - t0
    if not state.rare:
        _replacements(report, rs, damage)
    return report


def _named_in(report: VerifyReport, rs: ResolvedStudy, point: int, block: int) -> bool:
    """Whether a problem already names a realization of the block."""
    start, stop = rs.block_range(block)
    return any(p.point == point and p.realization is not None and start <= p.realization < stop
               for p in report.problems)


def _replacements(report: VerifyReport, rs: ResolvedStudy, damage: Damage) -> None:
    """The replaced chunks of a plain store (:attr:`Damage.replaced`) that the recomputation
    did not explain: those of a unit also damaged otherwise or of a reference task, and those
    of a block none of whose values was named as differing."""
    only = damage.replaced_only("block")
    for (group, unit), chunks in damage.replaced.items():
        if group == "block" and unit in only and _named_in(report, rs, *unit):
            continue
        for chunk in chunks:
            report.add(_chunk_problem(rs, chunk))


def _plain_checks(report: VerifyReport, rs: ResolvedStudy, state: StoreState, layout: Layout,
                  damage: Damage, measures: bool, k: int, rng: np.random.Generator
                  ) -> list[Recompute]:
    """The value checks of a plain store and its recomputation tasks (the module
    docstring)."""
    path = state.path
    specs = layout.specs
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
    root = StoreView(path)
    used = root.realizations_used(len(rs.points), rs.realizations)
    # a block whose chunks were replaced (sound in themselves) is read and recomputed whole:
    # the values that differ are named (else its replaced chunks are, after the recomputation)
    replaced = damage.replaced_only("block")
    sound = [(p, b) for p in rs.points for b in range(rs.n_blocks)
             if bw[p.index, b] > 0 and ((p.index, b) not in damage.blocks
                                        or (p.index, b) in replaced)]
    _check_values(report, rs, root, specs, sound, used)
    counts = [max(0, min(rs.block_range(b)[1], int(used[p.index])) - rs.block_range(b)[0])
              for p, b in sound]
    total = int(sum(counts))
    flat: list[int] = (np.sort(rng.choice(total, size=min(k, total), replace=False)).tolist()
                       if total else [])
    offsets = np.cumsum([0] + counts)
    for j, (p, b) in enumerate(sound):  # replaced and not yet explained: recomputed whole
        if (p.index, b) in replaced and not _named_in(report, rs, p.index, b):
            flat.extend(range(int(offsets[j]), int(offsets[j + 1])))
    flat = sorted(set(flat))
    picks: list[tuple[StudyPoint, int]] = []
    for i in flat:
        j = int(np.searchsorted(offsets, i, side="right")) - 1
        point, block = sound[j]
        picks.append((point, rs.block_range(block)[0] + i - int(offsets[j])))
    report.sampled = [(p.index, r) for p, r in picks]
    if "final" in layout.units:
        _check_sensitivity(report, rs, root, state, damage)
    out = []
    for task in _sample_tasks(rs, picks, used, measures):
        assert isinstance(task, BlockTask)

        def compare(fresh: dict[str, np.ndarray], task: BlockTask = task
                    ) -> tuple[list[Problem], list[str]]:
            sub = VerifyReport(path)
            _compare(sub, rs, root, specs, measures, task, fresh, used)
            return sub.problems, sub.notes

        out.append(Recompute(task, compare))
    return out


def _check_sensitivity(report: VerifyReport, rs: ResolvedStudy, root: StoreView,
                       state: StoreState, damage: Damage) -> None:
    """A sensitivity store's indices, recomputed from its stored outputs, bit for bit."""
    report.final_written = bool(np.asarray(state.writes["final"]) > 0)
    if not report.final_written:
        if report.blocks_done == report.blocks_total:
            report.notes.append("every block is done but the Sobol indices are not written "
                                "(run the study to write them)")
        return
    if ("final", ()) in damage.broken or any(g == "block" for g, _ in damage.broken) or \
            report.blocks_done < report.blocks_total:
        return  # unreadable: named by the integrity check, written again by a run
    read = {v: root.read(v) for v in output_variables(rs)}
    want = sensitivity_values(rs, read)
    bad = 0
    for name, value in want.items():
        stored = root.read(name)
        fresh = np.asarray(value).astype(stored.dtype)
        if not bits_equal(stored, fresh):
            report.add(Problem("mismatch", f"{name}: the stored Sobol indices differ from those "
                               "recomputed from the stored outputs", name))
            bad += 1
    report.final = not bad
    if not bad:
        report.notes.append("Sobol indices recomputed from the stored outputs bit for bit")


# ------------------------------------------------------------------ rare-event stores
#: kernel result -> the stored variable of a level's samples, and of the importance stage's
_SAMPLE_VARIABLES = {"critical_speed": "sample_critical_speed",
                     "instability_mode": "sample_instability_mode",
                     "solver_flag": "sample_solver_flag"}
_STAGE_VARIABLES = {"critical_speed": "importance_critical_speed",
                    "instability_mode": "importance_instability_mode",
                    "solver_flag": "importance_solver_flag"}


def rare_checks(report: VerifyReport, rs: ResolvedStudy, path: Path, damage: Damage, k: int,
                rng: np.random.Generator) -> list[Recompute]:
    """A rare-event store's replay and final values (the module docstring), and its
    recomputation tasks: ``k`` random samples of the levels and ``k`` of the stage.

    Parameters
    ----------
    report : VerifyReport
        Where the findings go.
    rs : ResolvedStudy
        The stored study.
    path : pathlib.Path
        The store.
    damage : Damage
        Its integrity (levels with damaged chunks are not replayed).
    k : int
        Samples to recompute.
    rng : numpy.random.Generator
        Chooses them.

    Returns
    -------
    list of Recompute
    """
    state = read_state(path)
    written = state.writes["level"] > 0
    n = 0
    while n < written.size and written[n] and (n,) not in damage.units.get("level", set()):
        n += 1
    report.levels = n
    report.final_written = bool(np.asarray(state.writes["final"]) > 0)
    if not damage.ok:
        report.notes.append("the replay of the levels and the recomputation need the store's "
                            "chunks sound: not done (the problems above name the damage)")
        return []
    with open_dataset(path) as ds:
        stored = ds.load()

    def read(name: str) -> np.ndarray:
        return np.asarray(stored[name].values)

    levels = read_levels(read, n)
    options = subset_options(rs)
    try:
        sampler = SubsetSampler.from_arrays(options, levels)
    except SubsetError as exc:
        report.add(Problem("mismatch", f"levels do not replay: {exc}"))
        return []
    report.replayed = n
    if report.final_written and n:
        report.final = True
        stage = None
        if "importance_used" in stored:
            stage = _replayed_stage(rs, options, levels, stored, report)
        want = final_and_stage(rs, sampler, levels, stage)
        for name, v in want.items():
            got = stored[name].values
            if name.startswith("level_"):
                got = got[:n]
            if not np.array_equal(np.asarray(v, dtype=got.dtype), got, equal_nan=True):
                report.add(Problem("mismatch", f"{name}: stored {got!r} != recomputed {v!r}",
                                   name))
    n_s = levels["y"].shape[1] if n else 0
    picks = sorted({(int(rng.integers(n)), int(rng.integers(n_s))) for _ in range(k)}
                   ) if n and k else []
    if "importance_z" in stored and k and report.final_written:
        n_is = stored.importance_z.shape[0]
        picks += [(-1, i) for i in sorted({int(rng.integers(n_is)) for _ in range(k)})]
    report.sampled = picks
    out = []
    for j, (lev, i) in enumerate(picks):
        z = (levels["z"][lev][i:i + 1] if lev >= 0 else
             stored.importance_z.values[i:i + 1])
        names = _SAMPLE_VARIABLES if lev >= 0 else _STAGE_VARIABLES
        where = f"[level {lev}, sample {i}]" if lev >= 0 else f"[{i}]"

        def compare(fresh: dict[str, np.ndarray], lev: int = lev, i: int = i,
                    names: dict[str, str] = names, where: str = where
                    ) -> tuple[list[Problem], list[str]]:
            problems = []
            for name, store_name in names.items():
                a = np.asarray(fresh[name][0])
                b = np.asarray(stored[store_name].values[lev, i] if lev >= 0
                               else stored[store_name].values[i])
                if not np.array_equal(a.astype(b.dtype), b, equal_nan=True):
                    problems.append(Problem("mismatch", f"{store_name}{where}: stored {b} != "
                                            f"recomputed {a}", store_name))
            return problems, []

        task = BlockTask(rs.points[0], rs.seed, j, 0, 1, rs.factor_fields, False, normal=z)
        out.append(Recompute(task, compare))
    return out


def _replayed_stage(rs: ResolvedStudy, options: SubsetOptions, levels: dict[str, np.ndarray],
                    stored: xr.Dataset, report: VerifyReport) -> ImportanceStage:
    """The importance stage from the levels (its samples redrawn, which costs no model
    evaluation) and its stored critical speeds."""
    plan = importance_stage(rs, options, levels)
    if plan is not None and not np.array_equal(plan.z, stored.importance_z.values):
        report.add(Problem("mismatch", "importance_z: the stage's samples do not replay from "
                           "the levels", "importance_z"))
    u = stored.importance_critical_speed.values
    aux = np.stack([stored.importance_instability_mode.values,
                    stored.importance_solver_flag.values], axis=-1).astype(float)
    return stage_result(rs, options, plan, np.where(np.isnan(u), np.inf, u), aux)


__all__ = ["DEFAULT_SAMPLE", "IN_PROCESS_MAX", "Problem", "VerifyReport", "rare_checks",
           "verify_store"]
