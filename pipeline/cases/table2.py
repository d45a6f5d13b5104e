"""Table 2 of the seed paper (mode localization at u = 0) from ensemble statistics.

Each of the ten cells (LTB / LEB x m local, m distributed, k_f,k_b local, k_f,k_b distributed,
k_alpha,k_eta distributed) is a study file shipped with the package
(``pipeline/cases/table2_studies/``, ``studies/table2/`` in a checkout) run by the study engine
(:func:`pipeline.study.run_study`, modes at u = 0 only). Per realization the cell counts a
success when one of its lowest three modes is strongly localized (``localization_class`` = 2,
:func:`pipeline.localization.localization_class`: gamma N >= 8 or PR <= 0.15); P(strong) is the
share of completed realizations with a success, with its Wilson score interval
(:func:`pipeline.stats.wilson_interval`), and the cell reads "ML" when P(strong) >= 0.5 (the
rule of :mod:`pipeline.localization`). Local cells are deterministic: one realization is the
whole ensemble (no interval is printed).

``pipeline table2 [--realizations N] [--workers N] [--store-dir DIR]`` runs the ten studies
(resuming stores already complete for the same study) and prints the table.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TypedDict

import numpy as np

from pipeline import results, stats
from pipeline.codes import LocalizationClass

#: Columns of the paper's Table 2: (key of the study file, heading).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("m_local", "m local"),
    ("m_distributed", "m distr."),
    ("kfkb_local", "k_f,k_b local"),
    ("kfkb_distributed", "k_f,k_b distr."),
    ("kalpha_keta_distributed", "k_a,k_eta distr."),
)
MODELS: tuple[str, ...] = ("LTB", "LEB")

#: The paper's verdicts (docs/model.md, "What the tests check").
PAPER: dict[tuple[str, str], str] = {
    ("LTB", "m_local"): "ML", ("LTB", "m_distributed"): "ML", ("LTB", "kfkb_local"): "ML",
    ("LTB", "kfkb_distributed"): "ML", ("LTB", "kalpha_keta_distributed"): "no",
    ("LEB", "m_local"): "ML", ("LEB", "m_distributed"): "no", ("LEB", "kfkb_local"): "ML",
    ("LEB", "kfkb_distributed"): "no", ("LEB", "kalpha_keta_distributed"): "no",
}

#: Modes that enter the rule: the lowest three.
N_LOWEST = 3
#: P(strong) at or above which a cell is "ML".
ML_THRESHOLD = 0.5
STRONG = LocalizationClass.STRONG

STUDY_DIR = Path(__file__).resolve().parent / "table2_studies"


@dataclass(frozen=True)
class Cell:
    model: str
    column: str
    study_name: str
    n: int  # completed realizations
    k: int  # of which one of the lowest three modes is strong
    ci: tuple[float, float]
    deterministic: bool
    max_gamma_n_median: float  # median over realizations of the largest gamma N (modes 1-3)

    @property
    def p_strong(self) -> float:
        return self.k / self.n if self.n else float("nan")

    @property
    def verdict(self) -> str:
        return "ML" if self.p_strong >= ML_THRESHOLD else "no"

    @property
    def paper(self) -> str:
        return PAPER[(self.model, self.column)]

    def text(self) -> str:
        """The cell as printed in the table.

        Returns
        -------
        str
            ``"ML k/n (local, exact)"`` for a deterministic cell, else
            ``"ML k/n=p [lo,hi]"`` (verdict ``ML`` or ``no``; 95 % Wilson interval).
        """
        if self.deterministic:
            return f"{self.verdict} {self.k}/{self.n} (local, exact)"
        return (f"{self.verdict} {self.k}/{self.n}={self.p_strong:.3f} "
                f"[{self.ci[0]:.3f},{self.ci[1]:.3f}]")


def study_path(model: str, column: str, study_dir: Path | None = None) -> Path:
    """The shipped study file of one cell of Table 2: ``<model>_<column>.toml``.

    Parameters
    ----------
    model : str
        ``"LTB"`` or ``"LEB"`` (lower-cased in the file name).
    column : str
        A key of ``COLUMNS`` (e.g. ``"m_local"``).
    study_dir : pathlib.Path or None, default None
        Directory of the study files; None means the package's ``table2_studies``.

    Returns
    -------
    pathlib.Path
        The path (not checked to exist).
    """
    return (study_dir or STUDY_DIR) / f"{model.lower()}_{column}.toml"


def cell_from_store(store: str | Path, model: str, column: str) -> Cell:
    """P(strong in one of the lowest three modes) of a completed (or partial) store.

    Parameters
    ----------
    store : str or Path
        The cell's store (:func:`pipeline.results.open_store`).
    model, column : str
        The cell: one of :data:`MODELS` and a key of :data:`COLUMNS`.

    Returns
    -------
    Cell
        Completed realizations, successes, the Wilson interval and the median largest gamma N.
    """
    ds, _ = results.open_store(store)
    try:
        done = np.asarray(results.completed(ds).values, dtype=bool)
        cls = np.asarray(ds["localization_class"].values)[..., :N_LOWEST]
        gn = np.asarray(results.measure(ds, "gamma_n").values, dtype=float)[..., :N_LOWEST]
        name = str(ds.attrs.get("study_name", ""))
    finally:
        ds.close()
    strong = np.any(cls == STRONG, axis=-1)[done]
    n, k = int(done.sum()), int(strong.sum())
    lo, hi = stats.wilson_interval(k, n)
    det = ds.sizes["realization"] == 1
    med = float(np.nanmedian(np.nanmax(gn[done], axis=-1))) if n else float("nan")
    return Cell(model, column, name, n, k, (float(lo), float(hi)), det, med)


class _RunOptions(TypedDict):
    """The keywords of ``run_study`` every cell's study is run with."""

    workers: int
    scheduler: str | None
    progress: bool


def _local_scheduler(workers: int) -> AbstractContextManager[str | None]:
    """One LocalCluster for all ten studies (its address), so workers start once."""
    if workers <= 0:
        return nullcontext(None)
    from pipeline.study.running.scheduler import dask_client

    class _Address:
        def __init__(self) -> None:
            self._cm = dask_client(workers, None)

        def __enter__(self) -> str:
            client, _ = self._cm.__enter__()
            return str(client.scheduler.address)

        def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                     tb: TracebackType | None) -> None:
            self._cm.__exit__(exc_type, exc, tb)

    return _Address()


def run_table2(realizations: int | None = None, *, workers: int = 0,
               store_dir: str | Path = Path("results") / "table2",
               study_dir: str | Path | None = None, progress: bool = False) -> list[Cell]:
    """Run the ten studies through the engine and return their cells (LTB row first).

    ``realizations`` overrides the distributed cells' count (default: the study files', 5000);
    local cells always run their single deterministic realization. ``workers`` = 0 runs in
    this process (u = 0 modal studies run at > 1000 realizations/s there); N > 0 starts one
    LocalCluster of N single-threaded workers for all studies. A store already holding the
    same study is resumed; one holding another study (e.g. another realization count) is
    replaced.

    Parameters
    ----------
    realizations : int or None, default None
        Realizations per distributed cell; None keeps the study files'.
    workers : int, default 0
        0: in this process; N > 0: a local cluster of N single-threaded workers.
    store_dir : str or pathlib.Path, default "results/table2"
        Directory of the ten stores (``<study name>.zarr``).
    study_dir : str, pathlib.Path or None, default None
        Directory of the study files; None means the shipped ones.
    progress : bool, default False
        Show the engine's progress bars.

    Returns
    -------
    list[Cell]
        The ten cells, LTB row first, columns in the order of ``COLUMNS``.

    Raises
    ------
    StudyError
        If a study file is missing or invalid.
    RunError
        If a block fails.
    """
    from pipeline.study import StoreError, read_study_file, resolve_study, run_study

    out_dir = Path(store_dir)
    sdir = Path(study_dir) if study_dir is not None else None
    cells: list[Cell] = []
    with _local_scheduler(workers) as address:
        for model in MODELS:
            for column, _ in COLUMNS:
                data = read_study_file(study_path(model, column, sdir))
                if realizations is not None and int(data["realizations"]) > 1:
                    data["realizations"] = int(realizations)
                rs = resolve_study(data)
                store = out_dir / f"{rs.name}.zarr"
                kw: _RunOptions = {"workers": 0 if address is None else workers,
                                   "scheduler": address, "progress": progress}
                try:
                    run_study(rs, store, **kw)
                except StoreError:
                    run_study(rs, store, overwrite=True, **kw)
                cells.append(cell_from_store(store, model, column))
    return cells


def format_table2(cells: Sequence[Cell]) -> str:
    """The paper's Table 2 layout, each cell 'ML'/'no' with P(strong) and its 95% Wilson CI,
    followed by the paper's verdicts and the realization counts.

    Parameters
    ----------
    cells : Sequence[Cell]
        Cells (e.g. from `run_table2`); missing ones are shown as "-".

    Returns
    -------
    str
        Multi-line text: the legend, the measured rows, the paper's rows, the realization counts
        and the number of cells agreeing with the paper.
    """
    by = {(c.model, c.column): c for c in cells}
    width = 32
    head = "imperfection | " + " | ".join(f"{h:<{width}}" for _, h in COLUMNS)
    lines = [
        "Table 2 (u = 0): ML = one of the lowest 3 modes strongly localized (gamma N >= 8 or "
        "PR <= 0.15) in >= 50 % of realizations; k/n = P(strong) [95 % Wilson CI]",
        head, "-" * len(head)]
    for model in MODELS:
        row = [by[(model, col)].text() if (model, col) in by else "-" for col, _ in COLUMNS]
        lines.append(f"{model:<12} | " + " | ".join(f"{t:<{width}}" for t in row))
    lines.append("-" * len(head))
    for model in MODELS:
        row = [PAPER[(model, col)] for col, _ in COLUMNS]
        lines.append(f"{model + ' paper':<12} | " + " | ".join(f"{t:<{width}}" for t in row))
    ns = sorted({c.n for c in cells if not c.deterministic})
    agree = sum(c.verdict == c.paper for c in cells)
    lines.append(f"realizations per distributed cell: {', '.join(map(str, ns))}; "
                 f"agreement with the paper: {agree}/{len(cells)} cells")
    return "\n".join(lines)


__all__ = ["COLUMNS", "MODELS", "PAPER", "Cell", "cell_from_store", "format_table2",
           "run_table2", "study_path"]
