"""The search's options (budgets and acceptance) and its per-realization result."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipeline.codes import InstabilityKind, SearchFlag


@dataclass(frozen=True)
class SearchOptions:
    """Budgets and acceptance of the critical-speed search (defaults: the shipped search).

    ``max_solves``: eigen-solves per realization (the u = 0 and divergence solves count 2)
    before it gives up (``SearchFlag.BRACKET``); ``max_mode_fixes``: solves spent on making the
    critical branch's continuation unambiguous before the mode is flagged
    (``SearchFlag.AMBIGUOUS``); ``resid_max``: the eigen-residual of the critical pair above
    which the result is flagged (``SearchFlag.RESIDUAL``).
    """

    max_solves: int = 120
    # 64, not 8: of the 272 realizations of a 120,000-realization LTB study that 8 fixes
    # left ambiguous (solver_flag 64), 64 fixes settled all 272 (512 settle the same
    # modes), and 61 of them on another mode than the one 8 fixes reported; the dense
    # tracking agreed with the settled mode on each one checked (benchmarks/
    # audit_mode_flags.py). Only realizations in doubt spend the extra solves.
    max_mode_fixes: int = 64
    resid_max: float = 1e-9

    def __post_init__(self) -> None:
        if self.max_solves < 1 or self.max_mode_fixes < 0 or not self.resid_max > 0:
            raise ValueError(f"SearchOptions: budgets must be >= 1 / >= 0 and resid_max > 0, "
                             f"got {self!r}")


DEFAULT_OPTIONS = SearchOptions()


#: search flag bits that mean the search failed: its result is ``InstabilityKind.FAILED``
FAILED_BITS = SearchFlag.BRACKET | SearchFlag.DEGENERATE


@dataclass(frozen=True)
class SearchResult:
    """Lowest onset of one realization.

    ``u`` (nan if none up to u_max), ``kind``, ``mode`` (1-based, rank by frequency at u = 0,
    continued along u; 0 if none), ``frequency`` (Im lambda at onset, 0 for divergence),
    ``n_solves`` (eigen-solves of this realization) and ``flag`` (0 if every check passed).
    A failed search (a bit of :data:`FAILED_BITS` in ``flag``) has kind
    ``InstabilityKind.FAILED``, u and frequency nan and mode 0 (:meth:`found`): it is never
    read as "stable up to u_max".
    """

    u: float
    kind: InstabilityKind
    mode: int
    frequency: float
    n_solves: int
    flag: SearchFlag

    @classmethod
    def found(cls, u: float, kind: InstabilityKind, mode: int, frequency: float,
              n_solves: int, flag: SearchFlag) -> SearchResult:
        """The result of a search: as given, or the failed result if ``flag`` says it failed.

        Parameters
        ----------
        u, kind, mode, frequency, n_solves, flag
            As the fields.

        Returns
        -------
        SearchResult
            The result.
        """
        if flag & FAILED_BITS:
            return cls(math.nan, InstabilityKind.FAILED, 0, math.nan, n_solves, flag)
        return cls(u, kind, mode, frequency, n_solves, flag)


__all__ = ["DEFAULT_OPTIONS", "FAILED_BITS", "SearchOptions", "SearchResult"]
