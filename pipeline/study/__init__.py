"""Monte Carlo studies: the study file (:mod:`.definition`), the sampling algorithms
(:mod:`.sampling`), the engine and its workers (:mod:`.running`), the one store kind
(:mod:`.store`) and ``pipeline verify`` (:mod:`.verify`)."""

from __future__ import annotations

from pipeline.study.definition.config import Study, parse_study, read_study_file
from pipeline.study.definition.disorder import draw_factors, member_parameters, realization_rng
from pipeline.study.definition.resolve import ResolvedStudy, StudyPoint, load_study, resolve_study
from pipeline.study.errors import RunError, StoreError, StudyError
from pipeline.study.running.engine import default_store, run_study
from pipeline.study.running.kernel import BlockTask, PointTask, compute_block, compute_point
from pipeline.study.sampling import SAMPLERS
from pipeline.study.sampling.active import ActiveSummary
from pipeline.study.sampling.plain import RunSummary
from pipeline.study.sampling.subset import RareSummary
from pipeline.study.store.reader import read_state, store_info
from pipeline.study.store.schema import SCHEMA_VERSION, VARIABLES
from pipeline.study.verify.verify import VerifyReport, verify_store

__all__ = [
    "SAMPLERS",
    "SCHEMA_VERSION",
    "VARIABLES",
    "BlockTask",
    "PointTask",
    "ActiveSummary",
    "RareSummary",
    "ResolvedStudy",
    "RunError",
    "RunSummary",
    "StoreError",
    "Study",
    "StudyError",
    "StudyPoint",
    "VerifyReport",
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
    "verify_store",
]
