"""Named points of a run where a test can kill or stop the process (fault injection).

``PIPELINE_FAULT="kill:<phase>[@n]"`` sends the process SIGKILL the n-th time (default the
first) it reaches ``<phase>``; ``stop:`` sends SIGSTOP instead (the test resumes it with
SIGCONT, e.g. after filling the disk). Unset, every :func:`checkpoint` is a no-op. The phases
are listed in :data:`PHASES`; the tests kill ``pipeline run --overwrite`` at each of them.
"""

from __future__ import annotations

import os
import signal

ENV = "PIPELINE_FAULT"
#: phase -> where it is reached
PHASES: dict[str, str] = {
    "create:begin": "the temporary directory of a new store exists, nothing in it yet",
    "create:array": "after each array's metadata (data variables, coordinates, ledger)",
    "create:coords": "after each chunk of coordinate values",
    "create:done": "the new store is complete in its temporary directory",
    "overwrite:built": "the new store is complete beside the old one (.<name>.new~)",
    "overwrite:aside": "the old store is renamed aside (.<name>.old~), the path is empty",
    "overwrite:swapped": "the new store is in place, the old one aside",
    "overwrite:delete": "after each entry of the old store deleted",
    "run:block": "after each block written and entered in the ledger",
    "cut:array": "every grid point stopped: after each array's realization dimension is cut",
    "rare:round": "a rare-event study: after each round of chain moves evaluated (mid-level)",
    "rare:level": "a rare-event study: after each completed level written",
    "rare:importance": "a rare-event study: after the importance stage evaluated (before "
                       "the final values)",
    "sensitivity:final": "a sensitivity study: after its Sobol indices are written",
}
_seen: dict[str, int] = {}


def checkpoint(phase: str) -> None:
    """Kill or stop the process here if ``PIPELINE_FAULT`` names this phase.

    Parameters
    ----------
    phase : str
        One of :data:`PHASES`.
    """
    spec = os.environ.get(ENV)
    if not spec:
        return
    action, _, rest = spec.partition(":")
    name, _, count = rest.partition("@")
    if name != phase:
        return
    _seen[phase] = _seen.get(phase, 0) + 1
    if _seen[phase] == int(count or 1):
        os.kill(os.getpid(), signal.SIGKILL if action == "kill" else signal.SIGSTOP)


__all__ = ["ENV", "PHASES", "checkpoint"]
