"""The one reader of results stores: the Dataset with its ledger, completion, sweep points,
ensemble summaries, convergence, and the derived datasets the report's figures draw."""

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
from pipeline.results.derived import (
    CHAIN_TYPES,
    DEFAULT_CONVERGENCE,
    DataUnavailable,
    chain_and_train,
    chain_disorder,
    chain_gamma,
    convergence_panels,
    flow_mode_shapes,
    flow_speed,
)
from pipeline.results.length import length_sweep
from pipeline.results.points import at_point, completed_realizations, default_point, point_dims
from pipeline.results.store import (
    Ledger,
    open_store,
    ordered_parameters,
    point_index,
    read_ledger,
    realization_mask,
    realization_parameters,
    store_model,
)
from pipeline.results.summary import DEFAULT_BINS, MEASURES, QUANTILES, length_coord, summarize

__all__ = [
    "CHAIN_TYPES",
    "DEFAULT_BINS",
    "DEFAULT_CONVERGENCE",
    "MEASURES",
    "QUANTILES",
    "DataUnavailable",
    "Ledger",
    "at_point",
    "chain_and_train",
    "chain_disorder",
    "chain_gamma",
    "completed",
    "completed_realizations",
    "completion",
    "convergence",
    "convergence_panels",
    "default_point",
    "length_coord",
    "length_sweep",
    "flow_mode_shapes",
    "flow_speed",
    "kmh_per_u",
    "measure",
    "open_store",
    "ordered_parameters",
    "point_dims",
    "point_index",
    "read_ledger",
    "realization_mask",
    "realization_parameters",
    "speed_valid",
    "store_model",
    "store_scales",
    "study_attrs",
    "summarize",
    "sweep_dims",
    "used_realizations",
]
