"""Monte Carlo studies of mode localization and flutter in disordered trains in a tunnel.

The names users call are importable from here; each is loaded on first use, so
``import pipeline`` stays light (the study workers import the kernel only, not the report's
plotting stack)::

    from pipeline import TrainParameters, critical_speed
    cs = critical_speed(TrainParameters.paper("LTB"), 15.0)   # u = 9.0401, flutter, mode 1

Model: :class:`TrainParameters`, :func:`system_matrices`, the model registry ``MODELS``.
Dynamics: :func:`modal_analysis`, :func:`critical_speed`, :func:`stability_events`,
:func:`eigenvalue_loci`.
Localization: :func:`lyapunov_exponents`. Studies: :func:`load_study`, :func:`run_study`.
Results: :func:`summarize`, :func:`convergence`, :func:`load_realization` (a stored
realization's train). Report: :func:`build_report`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from pipeline._version import __version__

#: public name -> the module that defines it
_EXPORTS: dict[str, str] = {
    "TrainParameters": "pipeline.model",
    "system_matrices": "pipeline.model",
    "MODELS": "pipeline.model",
    "modal_analysis": "pipeline.dynamics",
    "critical_speed": "pipeline.dynamics",
    "stability_events": "pipeline.dynamics",
    "eigenvalue_loci": "pipeline.dynamics",
    "lyapunov_exponents": "pipeline.localization",
    "load_study": "pipeline.study",
    "run_study": "pipeline.study",
    "summarize": "pipeline.results",
    "load_realization": "pipeline.results",
    "convergence": "pipeline.results",
    "build_report": "pipeline.report",
}

__all__ = [
    "MODELS",
    "TrainParameters",
    "__version__",
    "build_report",
    "convergence",
    "critical_speed",
    "eigenvalue_loci",
    "load_study",
    "load_realization",
    "lyapunov_exponents",
    "modal_analysis",
    "run_study",
    "stability_events",
    "summarize",
    "system_matrices",
]

if TYPE_CHECKING:
    from pipeline.dynamics import (
        critical_speed,
        eigenvalue_loci,
        modal_analysis,
        stability_events,
    )
    from pipeline.localization import lyapunov_exponents
    from pipeline.model import MODELS, TrainParameters, system_matrices
    from pipeline.report import build_report
    from pipeline.results.convergence import convergence
    from pipeline.results.store import load_realization
    from pipeline.results.summary import summarize
    from pipeline.study import load_study, run_study


def __getattr__(name: str) -> object:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
