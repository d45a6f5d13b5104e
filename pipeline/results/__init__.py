"""The one reader of results stores: the Dataset with its ledger, completion, sweep points,
ensemble summaries, convergence, and the derived datasets the report's figures draw."""

from __future__ import annotations

from pipeline.results.classes import CLASS_ORDER, localization_sides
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
from pipeline.results.flags import FlagCount, exclusions, flag_counts
from pipeline.results.length import length_sweep
from pipeline.results.points import (
    at_point,
    completed_realizations,
    default_point,
    over_points,
    point_dims,
    sweep_points,
)
from pipeline.results.rare import rare_event_data
from pipeline.results.sensitivity import mode_ties, sensitivity_data, sensitivity_table
from pipeline.results.speeds import critical_speed_histogram
from pipeline.results.store import (
    Ledger,
    load_realization,
    open_store,
    ordered_parameters,
    point_index,
    read_ledger,
    realization_mask,
    realization_parameters,
    store_kind,
    store_model,
)
from pipeline.results.summary import DEFAULT_BINS, MEASURES, QUANTILES, length_coord, summarize
from pipeline.results.words import disorder_words, sweep_axis_words, sweep_label

__all__ = [
    "mode_ties",
    "sensitivity_data",
    "sensitivity_table",
    "CHAIN_TYPES",
    "CLASS_ORDER",
    "DEFAULT_BINS",
    "DEFAULT_CONVERGENCE",
    "MEASURES",
    "QUANTILES",
    "DataUnavailable",
    "FlagCount",
    "rare_event_data",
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
    "critical_speed_histogram",
    "default_point",
    "disorder_words",
    "exclusions",
    "flag_counts",
    "flow_mode_shapes",
    "flow_speed",
    "kmh_per_u",
    "length_coord",
    "length_sweep",
    "load_realization",
    "localization_sides",
    "measure",
    "open_store",
    "ordered_parameters",
    "over_points",
    "point_dims",
    "point_index",
    "read_ledger",
    "realization_mask",
    "realization_parameters",
    "speed_valid",
    "store_kind",
    "store_model",
    "store_scales",
    "study_attrs",
    "summarize",
    "sweep_axis_words",
    "sweep_dims",
    "sweep_label",
    "sweep_points",
    "used_realizations",
]
