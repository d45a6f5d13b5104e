"""What the solver flags of a store's realizations mean for its statistics.

Which bits exist is :class:`pipeline.codes.SolverFlag`; which variables a bit sets to NaN is
:data:`pipeline.study.store.schema.INVALIDATED`; which variables a statistic reads is its
declaration in :data:`pipeline.stats.STATISTICS`. A statistic leaves a realization out exactly
when one of its bits invalidates a variable the statistic reads, or the variable that decides
whether a realization is complete (``frequency``: then it is left out of every statistic).
The other bits only say why, or warn, and exclude nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from pipeline.codes import SolverFlag
from pipeline.stats import STATISTICS
from pipeline.study.store.schema import INVALIDATED

#: What each bit says, in a few words (the store's ``solver_flag`` comment says it in full).
BIT_TEXT: dict[SolverFlag, str] = {
    SolverFlag.MODAL_INVALID: "modal values invalid",
    SolverFlag.STABILITY_INVALID: "critical-speed values invalid",
    SolverFlag.MODAL_RESIDUAL: "a mode failed the eigen-residual check",
    SolverFlag.ILL_CONDITIONED: "ill-conditioned eigenproblem",
    SolverFlag.ONSET_INCONSISTENT: "onset disagrees with the spectrum",
    SolverFlag.SEARCH_FAILED: "critical-speed search failed",
    SolverFlag.MODE_AMBIGUOUS: "the mode that loses stability first is uncertain "
                               "(u_cr and its frequency are kept)",
}
#: The tables that are not statistics of :data:`STATISTICS` but read invalidated variables.
TABLES: dict[str, tuple[str, ...]] = {
    "the first-instability table (kind and mode)": ("instability_kind", "instability_mode"),
}


@dataclass(frozen=True)
class FlagCount:
    """One solver_flag bit found in a store.

    Parameters
    ----------
    bit : SolverFlag
        The bit.
    count : int
        Written realizations that carry it.
    text : str
        What it says (:data:`BIT_TEXT`).
    excludes : tuple of str
        The statistics (names of :data:`pipeline.stats.STATISTICS`, or "all") and tables
        that leave its realizations out; empty when the bit excludes nothing.
    """

    bit: SolverFlag
    count: int
    text: str
    excludes: tuple[str, ...]

    @property
    def name(self) -> str:
        """The bit's name in the store's ``flag_meanings`` (e.g. ``mode_ambiguous``)."""
        return str(self.bit.name).lower()


def exclusions(bit: SolverFlag) -> tuple[str, ...]:
    """The statistics and tables that leave out realizations carrying ``bit``.

    Parameters
    ----------
    bit : SolverFlag
        A solver_flag bit.

    Returns
    -------
    tuple of str
        ("all",) when the bit invalidates ``frequency`` (the realization is not complete),
        else the statistics that read a variable it invalidates, then the tables of
        :data:`TABLES`; empty for a bit that invalidates nothing.
    """
    gone = set(INVALIDATED.get(bit, ()))
    if "frequency" in gone:
        return ("all",)
    stats = [s.name for s in STATISTICS.values() if gone & set(s.reads)]
    tables = [t for t, reads in TABLES.items() if gone & set(reads)]
    return (*stats, *tables)


def flag_counts(ds: xr.Dataset) -> list[FlagCount]:
    """The solver_flag bits the written realizations carry, with what each excludes.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (``realization_done`` from its ledger when opened with
        :func:`~pipeline.results.open_store`; every realization otherwise).

    Returns
    -------
    list of FlagCount
        One per bit set in at least one written realization, in bit order.
    """
    if "solver_flag" not in ds:
        return []
    flag = np.asarray(ds["solver_flag"].values).astype(np.int64)
    if "realization_done" in ds:
        flag = np.where(np.asarray(ds["realization_done"].values, dtype=bool), flag, 0)
    out = []
    for bit in SolverFlag:
        n = int(np.count_nonzero(flag & int(bit)))
        if n:
            out.append(FlagCount(bit, n, BIT_TEXT.get(bit, str(bit.name).lower()),
                                 exclusions(bit)))
    return out


__all__ = ["BIT_TEXT", "TABLES", "FlagCount", "exclusions", "flag_counts"]
