"""``run_study``: a plain study through :mod:`pipeline.study.running.engine`, a rare-event study
(``[rare_event]``) through :mod:`pipeline.study.running.rare_engine`."""

from __future__ import annotations

from pathlib import Path
from typing import IO

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.running.engine import RunSummary
from pipeline.study.running.engine import run_study as run_plain
from pipeline.study.running.rare_engine import RareSummary, run_rare


def run_study(rs: ResolvedStudy, store: str | Path | None = None, *, workers: int | None = None,
              scheduler: str | None = None, overwrite: bool = False, progress: bool = True,
              stream: IO[str] | None = None) -> RunSummary | RareSummary:
    """Run (or resume) a resolved study into a Zarr store and return the run's summary.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    store, workers, scheduler, overwrite, progress, stream
        As for :func:`pipeline.study.running.engine.run_study`.

    Returns
    -------
    RunSummary or RareSummary
        The latter for a study with ``[rare_event]``.
    """
    run = run_rare if rs.study.rare_event is not None else run_plain
    return run(rs, store, workers=workers, scheduler=scheduler, overwrite=overwrite,
               progress=progress, stream=stream)


__all__ = ["run_study"]
