"""The one reader of results stores: the Dataset with its ledger, completion, ensemble
summaries, convergence, and the derived datasets the report's figures draw."""

from __future__ import annotations

from pipeline.results.convergence import convergence
from pipeline.results.dataset import (
    completed,
    completion,
    kmh_per_u,
    measure,
    speed_valid,
    store_scales,
    study_attrs,
    sweep_dims,
    used_realizations,
)
from pipeline.results.store import (
    Ledger,
    open_store,
    ordered_parameters,
    point_index,
    read_ledger,
    realization_mask,
    realization_parameters,
)
from pipeline.results.summary import DEFAULT_BINS, MEASURES, QUANTILES, summarize

__all__ = [
    "DEFAULT_BINS",
    "MEASURES",
    "QUANTILES",
    "Ledger",
    "completed",
    "completion",
    "convergence",
    "kmh_per_u",
    "measure",
    "open_store",
    "ordered_parameters",
    "point_index",
    "read_ledger",
    "realization_mask",
    "realization_parameters",
    "speed_valid",
    "store_scales",
    "study_attrs",
    "summarize",
    "sweep_dims",
    "used_realizations",
]
