"""The critical-speed search: the lowest onset of flutter or divergence with few eigen-solves
per realization, batched over realizations.

Per realization the search keeps a sorted list of solved speeds. At each it holds, for every
mode ("slot": the mode's eigenvalue with Im >= 0, numbered by rank of frequency at u = 0),
lambda and d lambda/du (:mod:`pipeline.dynamics.eigensolve`).

- Safety (:mod:`.assess`, :mod:`.hermite`). Between two neighbouring speeds every complex
  branch's Re lambda is the cubic Hermite polynomial of the end values and slopes. Its error is
  estimated from the jump of the cubic's third derivative to the next interval (an estimate of
  d4/du4). An interval is safe when no branch's cubic plus its error comes within rounding of
  0; otherwise it is split where the danger is.
- Refinement (:mod:`.assess`). A sign change is refined by splitting at the Hermite root (a
  Newton step that uses both ends) until the root is within ``DELTA_CONV`` of a solved speed.
- Steps (:mod:`.step`) grow by error control and aim at the first crossing predicted by the
  Hermite polynomial through the last three speeds; the first step is u_max / 7.
- Divergence (:mod:`.start`), a real eigenvalue through 0, is exactly the roots of
  det K(u) = 0: u^2 = -1 / nu for the real negative eigenvalues nu of K0^-1 K2, one small
  solve; the scan stops there.
- Modes (:mod:`.matching`, :mod:`.paths`). Branches are continued from one speed to the next
  by assignment on the trapezoid residual |lambda_j - lambda_i - h (lambda'_i + lambda'_j) / 2|
  (less the previous interval's third-derivative term). Where the critical branch's
  assignment is ambiguous, or another branch's path passes within the error of its own (a
  crossing and a veering look alike at that step), the interval is split, so its mode number is
  that of a fine tracking.

All realizations advance in lock-step (:mod:`.driver`): each search is a generator that yields
the next speed it needs or a request (a match, an assessment, a step, a path check); the
driver solves all speeds of one round in one batch and answers the requests of one kind on
stacked arrays. Each step has one, batched, implementation; a single request is a batch of one,
and a request's numbers do not depend on the others in its batch (the stacked numpy calls --
elementwise operations, ``matmul`` and ``linalg.solve`` on stacks, exact reductions -- act on
each slice as on the slice alone; ``tests/test_fast_search.py`` checks it).
"""

from __future__ import annotations

from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics.search.api import as_arrays, check_u_max, search_parts
from pipeline.dynamics.search.options import DEFAULT_OPTIONS, SearchOptions, SearchResult
from pipeline.dynamics.search.start import divergence_speeds

__all__ = ["DEFAULT_OPTIONS", "InstabilityKind", "SearchFlag", "SearchOptions", "SearchResult",
           "as_arrays", "check_u_max", "divergence_speeds", "search_parts"]
