"""Monte Carlo studies: study files, disorder draws, the Dask engine and the Zarr store."""

from __future__ import annotations

from pipeline.study.definition.config import Study, StudyError, parse_study, read_study_file
from pipeline.study.definition.disorder import draw_factors, member_parameters, realization_rng
from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint, load_study, resolve_study
from pipeline.study.errors import RunError
from pipeline.study.running.engine import RunSummary, default_store
from pipeline.study.running.kernel import BlockTask, PointTask, compute_block, compute_point
from pipeline.study.running.run import run_study
from pipeline.study.store.reader import StoreError, read_state, store_info
from pipeline.study.store.schema import SCHEMA_VERSION, VARIABLES

__all__ = [
    "SCHEMA_VERSION",
    "VARIABLES",
    "BlockTask",
    "PointTask",
    "ResolvedStudy",
    "RunError",
    "RunSummary",
    "StoreError",
    "Study",
    "StudyError",
    "StudyPoint",
    "compute_block",
    "compute_point",
    "default_store",
    "draw_factors",
    "load_study",
    "member_parameters",
    "parse_study",
    "read_state",
    "read_study_file",
    "realization_rng",
    "resolve_study",
    "run_study",
    "store_info",
]
