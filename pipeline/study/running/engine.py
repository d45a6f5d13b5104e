"""Orchestration: validate, prepare the store, fan blocks out to Dask, write as they return.

The client process is the only writer. Tasks (one per grid point for the ordered train and the
loci, one per block of realizations) are submitted with at most ``2 x workers`` in flight, so
memory does not grow with the number of realizations; each result is written (region write of
whole chunks) and then entered in the ledger, and a rerun computes only the blocks the ledger
lacks. ``workers=0`` runs the same tasks in this process without Dask (for debugging).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from tqdm import tqdm

from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint
from pipeline.study.errors import RunError, StoreError
from pipeline.study.running.faults import checkpoint
from pipeline.study.running.kernel import BlockTask, PointTask
from pipeline.study.running.scheduler import check_workers, dask_client, results_dask, results_local
from pipeline.study.sampling.stopping import (
    Decision,
    PointMonitor,
    describe,
    needed_point_variables,
    needed_variables,
)
from pipeline.study.store.lock import lock_holder, resolve_store, store_lock
from pipeline.study.store.prepare import check_writable, prepare_store
from pipeline.study.store.replace import disk_full, recover
from pipeline.study.store.writer import StoreWriter, blank_rows

#: Runs compute the localization measures with the modes (root attr ``localization_measures``;
#: the tasks' ``measures`` option). A store started otherwise is not resumed.
LOCALIZATION_MEASURES = True


@dataclass(frozen=True)
class RunSummary:
    name: str
    store: Path
    points: int
    realizations_total: int
    realizations_done: int
    blocks_computed: int
    blocks_skipped: int
    realizations_computed: int
    seconds: float
    workers: int
    stopping: tuple[str, ...] = ()  # per grid point: how its stopping rule ended (if any)
    blocks_past_stop: int = 0  # blocks a stopping rule left out (not computed, not counted)

    @property
    def complete(self) -> bool:
        return self.realizations_done == self.realizations_total

    def line(self) -> str:
        """The one-line report ``pipeline run`` prints at the end.

        Returns
        -------
        str
            Name, realizations done / total, grid points, complete or INCOMPLETE, the store; what
            this run computed (blocks, realizations, seconds, rate, workers) or that nothing was
            left to compute; and how the stopping rule ended, if there is one.
        """
        rate = self.realizations_computed / self.seconds if self.seconds > 0 else 0.0
        state = "complete" if self.complete else "INCOMPLETE"
        head = (f"{self.name}: {self.realizations_done}/{self.realizations_total} realizations "
                f"({plural(self.points, 'grid point')}) {state} in {self.store}; ")
        past = (f", {self.blocks_past_stop} past the stop" if self.blocks_past_stop else "")
        if not self.blocks_computed and not self.workers:
            return head + (f"nothing to compute ({plural(self.blocks_skipped, 'block')} "
                           f"already done{past})" + self._stop_text())
        who = plural(self.workers, "worker") if self.workers else "in process"
        return head + (f"this run: {plural(self.blocks_computed, 'block')}, "
                       f"{plural(self.realizations_computed, 'realization')} in "
                       f"{self.seconds:.1f} s ({rate:.1f} realizations/s, {who}), "
                       f"{plural(self.blocks_skipped, 'block')} already done{past}"
                       ) + self._stop_text()

    def _stop_text(self) -> str:
        if not self.stopping:
            return ""
        if len(self.stopping) == 1:
            return f"; {self.stopping[0]}"
        early = sum(s.startswith("stopped at") for s in self.stopping)
        return (f"; stopping rule: {early} of {len(self.stopping)} grid points stopped early "
                "(pipeline info shows each)")


def plural(n: int, noun: str) -> str:
    """``"1 block"``, ``"2 blocks"``.

    Parameters
    ----------
    n : int
        The count.
    noun : str
        The singular noun; the plural adds "s".

    Returns
    -------
    str
        ``"<n> <noun>"`` or ``"<n> <noun>s"``.
    """
    return f"{n} {noun}{'' if n == 1 else 's'}"


def default_store(rs: ResolvedStudy) -> Path:
    """The store path used when none is given: ``results/<study name>.zarr``.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.

    Returns
    -------
    pathlib.Path
        A path relative to the current directory.
    """
    return Path("results") / f"{rs.name}.zarr"


def _tasks(rs: ResolvedStudy, writer: StoreWriter, measures: bool, used: np.ndarray
           ) -> list[BlockTask | PointTask]:
    fields = rs.factor_fields
    out: list[BlockTask | PointTask] = []
    for p in rs.points:
        if writer.point_counts[p.index] == 0:
            out.append(PointTask(p, rs.seed, fields, rs.n_loci, measures))
    for p in rs.points:
        for b in range(rs.n_blocks):
            if writer.block_counts[p.index, b] == 0 and rs.block_range(b)[0] < used[p.index]:
                start, stop = rs.block_range(b)
                out.append(BlockTask(p, rs.seed, b, start, stop, fields, measures))
    return out


def run_study(rs: ResolvedStudy, store: str | Path | None = None, *, workers: int | None = None,
              scheduler: str | None = None, overwrite: bool = False, progress: bool = True,
              stream: IO[str] | None = None) -> RunSummary:
    """Run (or resume) a resolved study into a Zarr store and return the run's summary.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    store : str or pathlib.Path, optional
        The store (default ``results/<name>.zarr``).
    workers : int, optional
        LocalCluster size (default: one single-threaded worker per core; 0: no Dask, in this
        process).
    scheduler : str, optional
        Address of an existing dask.distributed scheduler (``workers`` is then ignored).
    overwrite : bool
        Replace an existing store of any study.
    progress : bool
        Show a progress bar.
    stream : file, optional
        Where the progress bar goes (default stderr).

    Returns
    -------
    RunSummary
        What the run computed and what the store holds now.
    """
    t0 = time.perf_counter()
    path = resolve_store(store if store is not None else default_store(rs))  # every spelling
    given = Path(store) if store is not None else default_store(rs)  # of one store: one lock
    measures = LOCALIZATION_MEASURES
    if not scheduler:
        check_workers(workers)
    check_writable(path)  # before the lock file is made next to the store
    made = _make_parents(path)
    try:
        with store_lock(path):
            recover(path)  # an interrupted overwrite or creation: finish it, clean up
            return _run_locked(rs, path, given, t0, workers=workers, scheduler=scheduler,
                               overwrite=overwrite, progress=progress, stream=stream,
                               measures=measures)
    except StoreError:
        for d in reversed(made):  # refused before anything was written: leave no trace
            try:
                d.rmdir()
            except OSError:
                break
        raise


def _make_parents(path: Path) -> list[Path]:
    """Create the store's missing parent directories; return them, outermost first."""
    missing = [p for p in reversed(path.parents) if not p.exists()]
    for p in missing:
        try:
            p.mkdir()
        except FileExistsError:
            pass
        except OSError as exc:
            raise StoreError(f"{path}: cannot create the directory {p} ({exc.strerror})"
                             ) from None
    return missing


def _run_locked(rs: ResolvedStudy, path: Path, given: Path, t0: float, *, workers: int | None,
                scheduler: str | None, overwrite: bool, progress: bool,
                stream: IO[str] | None, measures: bool) -> RunSummary:
    writer = prepare_store(rs, path, overwrite=overwrite, measures=measures)
    monitors = _monitors(rs, writer)
    tasks = _tasks(rs, writer, measures, writer.stopped_at())
    done = _realizations_done(rs, writer)
    skipped = int(np.count_nonzero(writer.block_counts > 0))  # done before this run
    computed_blocks = computed_real = 0
    n_workers = 0
    # with a stopping rule the bar runs to the next checkpoints, not to the maximum
    total = (sum(m.horizon for m in monitors.values()) if monitors
             else int(writer.stopped_at().sum()))
    bar = tqdm(total=max(total, done), initial=done, unit="realization",
               desc=rs.name, disable=not progress, file=stream or sys.stderr,
               dynamic_ncols=True, smoothing=0.05)
    _stopping_postfix(bar, monitors)

    def skip(task: BlockTask | PointTask) -> bool:
        mon = monitors.get(task.point.index)
        return isinstance(task, BlockTask) and mon is not None and task.start >= mon.stop

    consumer = _Consumer(writer, bar, monitors)
    try:
        if tasks:
            if workers == 0 and not scheduler:
                consumer.consume(results_local(tasks, skip))
            else:
                with dask_client(workers, scheduler) as (client, n_workers):
                    consumer.consume(results_dask(rs, tasks, client, 2 * n_workers, skip))
        computed_blocks, computed_real = consumer.blocks, consumer.realizations
    except OSError as exc:  # disk full, store removed under us: the ledger stays consistent
        full = " (the disk is full)" if disk_full(exc) else ""
        raise RunError(f"{path}: {exc.strerror or exc} while writing the store{full}; "
                       "completed blocks are kept, fix it and run again to resume") from None
    finally:
        bar.close()
    used = writer.stopped_at()
    if monitors and all(m.decision is not None for m in monitors.values()):
        writer.cut(int(used.max()))  # every point stopped: the rows past the last are blank
    starts = np.array([rs.block_range(b)[0] for b in range(rs.n_blocks)])
    past = int(np.count_nonzero(starts[None, :] >= used[:, None]))
    return RunSummary(
        name=rs.name, store=given, points=len(rs.points), realizations_total=int(used.sum()),
        realizations_done=_realizations_done(rs, writer), blocks_computed=computed_blocks,
        blocks_skipped=skipped, blocks_past_stop=past, realizations_computed=computed_real,
        seconds=time.perf_counter() - t0, workers=n_workers,
        stopping=tuple(describe(m.rule, m.decision) for m in monitors.values()
                       if m.decision is not None),
    )


def _monitors(rs: ResolvedStudy, writer: StoreWriter) -> dict[int, PointMonitor]:
    """One stopping-rule monitor per grid point, caught up with what the store holds.

    A stored decision is taken as it is (and its trim repeated: a run killed between the
    decision and the trim leaves data past the stop); otherwise the written blocks are fed
    in and the checkpoints they cover are evaluated now.
    """
    rule = rs.study.stopping
    if rule is None:
        return {}
    out: dict[int, PointMonitor] = {}
    stored = writer.read_stop()
    names = [n for n in needed_variables(rule) if n in writer.specs]
    for p in rs.points:
        mon = PointMonitor(rule, rs.realizations, rs.block_size, p.base.n_sites)
        out[p.index] = mon
        if stored[p.index] is not None:
            mon.decision = stored[p.index]
            writer.trim(p, mon.decision.n)
            continue
        blocks = np.flatnonzero(writer.block_counts[p.index] > 0)
        if blocks.size:
            values = writer.read_block_variables(p, names)
            for b in blocks.tolist():
                start, stop = rs.block_range(b)
                mon.add_block(start, stop, {k: v[start:stop] for k, v in values.items()})
        if writer.point_counts[p.index] > 0:
            mon.add_point(writer.read_point_variables(p, list(needed_point_variables(rule))))
        _decide(writer, p, mon)
    return out


def _decide(writer: StoreWriter, point: StudyPoint, mon: PointMonitor) -> Decision | None:
    """Evaluate the checkpoints now covered; record (and apply) a decision when one falls."""
    if mon.decision is not None:
        return None
    d = mon.advance()
    if d is not None:
        writer.write_stop(point, d.n, d.estimate, d.halfwidth, d.met)
    return d


class _Consumer:
    """Writes results as they arrive; feeds and applies the stopping rule of each point."""

    def __init__(self, writer: StoreWriter, bar: Any, monitors: dict[int, PointMonitor]):
        self.writer, self.bar, self.monitors = writer, bar, monitors
        self.blocks = self.realizations = 0

    def consume(self, results: Iterator[tuple[BlockTask | PointTask, dict[str, np.ndarray]]]
                ) -> None:
        w = self.writer
        for task, arrays in results:
            mon = self.monitors.get(task.point.index)
            if isinstance(task, PointTask):
                w.write_point(task.point, arrays)
                if mon is not None:
                    mon.add_point(arrays)
                    self._after(task.point, mon)
                continue
            if mon is not None and task.start >= mon.stop:
                continue  # in flight when the point stopped: past the stop, not written
            if mon is not None and task.stop > mon.stop:
                arrays = blank_rows(w.specs, arrays, mon.stop - task.start)
            w.write_block(task.point, task.block, arrays)
            checkpoint("run:block")
            n = min(task.stop, mon.stop if mon is not None else task.stop) - task.start
            self.blocks += 1
            self.realizations += n
            self.bar.update(n)
            if mon is not None and mon.decision is None:
                mon.add_block(task.start, task.stop, arrays)
                self._after(task.point, mon)

    def _after(self, point: StudyPoint, mon: PointMonitor) -> None:
        _decide(self.writer, point, mon)
        total = max(sum(m.horizon for m in self.monitors.values()), int(self.bar.n))
        if total != self.bar.total:
            self.bar.total = total
        _stopping_postfix(self.bar, self.monitors)
        self.bar.refresh()


def _stopping_postfix(bar: Any, monitors: dict[int, PointMonitor]) -> None:
    """The bar's note on the stopping rule: grid points stopped, and the widest current
    half-width of the others against its target (NaN before the first checkpoint)."""
    if not monitors:
        return
    open_ = [m for m in monitors.values() if m.decision is None]
    stopped = len(monitors) - len(open_)
    text = f"{stopped}/{len(monitors)} stopped"
    checked = [m for m in open_ if math.isfinite(m.halfwidth)]
    if checked:
        worst = max(checked, key=lambda m: m.halfwidth / m.goal if m.goal else math.inf)
        text += f", half-width {worst.halfwidth:.3g} (target {worst.goal:.3g})"
    elif open_:
        text += f", first check at {min(m.horizon for m in open_)}"
    bar.set_postfix_str(text, refresh=False)


def _realizations_done(rs: ResolvedStudy, writer: StoreWriter) -> int:
    """Realizations written, up to each grid point's stop."""
    used = writer.stopped_at()
    ranges = [rs.block_range(b) for b in range(rs.n_blocks)]
    start = np.array([r[0] for r in ranges])[None, :]
    stop = np.minimum(np.array([r[1] for r in ranges])[None, :], used[:, None])
    return int(np.sum((writer.block_counts > 0) * np.clip(stop - start, 0, None)))


__all__ = ["LOCALIZATION_MEASURES", "RunError", "RunSummary", "default_store", "lock_holder",
           "plural", "run_study", "store_lock"]
