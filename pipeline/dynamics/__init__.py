"""Dynamics of a model: the two solver front doors and what they stand on.

- :func:`modal_analysis` (:mod:`.modal`): the modes at u = 0, by the dense or the banded
  method;
- :func:`critical_speed` (:mod:`.critical`): the lowest onset of flutter or divergence, by
  the dense search, the windowed search of long trains, grid tracking or a plain scan;
- :func:`stability_events` and :func:`eigenvalue_loci` (:mod:`.stability`): every onset and
  coalescence of one train, and its tracked eigenvalues along u.

Each takes one train, a batch, several trains, or a :class:`System` (the trains with their
matrices, assembled once: the study kernel builds one per block).
"""

from __future__ import annotations

from pipeline.dynamics.critical import METHODS as CRITICAL_METHODS
from pipeline.dynamics.critical import CriticalSpeed, CriticalSpeedMethod, critical_speed
from pipeline.dynamics.modal import METHODS as MODAL_METHODS
from pipeline.dynamics.modal import ModalMethod, ModalResult, modal_analysis
from pipeline.dynamics.stability import (
    StabilityEvent,
    branch_values,
    eigenvalue_loci,
    stability_events,
)
from pipeline.dynamics.system import System, Trains

__all__ = ["CRITICAL_METHODS", "MODAL_METHODS", "CriticalSpeed", "CriticalSpeedMethod",
           "ModalMethod", "ModalResult", "StabilityEvent", "System", "Trains", "branch_values",
           "critical_speed", "eigenvalue_loci", "modal_analysis", "stability_events"]
