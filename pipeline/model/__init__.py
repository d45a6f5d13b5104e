"""The models: the model interface, the registry of model plug-ins (the paper's LTB and LEB
trains), their parameters, disorder fields and assembled matrices (docs/model.md)."""

from __future__ import annotations

from pipeline.model.base import (
    NO_CELL,
    MatrixParts,
    Model,
    Parameters,
    SiteMap,
    TrainBatch,
    TransferCell,
)
from pipeline.model.matrices import (
    assemble,
    rigid_joint_basis,
    solver_parts,
    system_matrices,
    system_matrices_batch,
)
from pipeline.model.parameters import (
    DESCRIPTIONS,
    PAPER_SCALES,
    ParameterError,
    Scales,
    TrainParameters,
    nominal_inertia,
)
from pipeline.model.registry import (
    DEFAULT_PRESET,
    MODELS,
    get_model,
    model_of,
    parameters_from_dict,
    preset_names,
)

__all__ = [
    "DEFAULT_PRESET",
    "DESCRIPTIONS",
    "MODELS",
    "NO_CELL",
    "PAPER_SCALES",
    "MatrixParts",
    "Model",
    "ParameterError",
    "Parameters",
    "Scales",
    "SiteMap",
    "TrainBatch",
    "TrainParameters",
    "TransferCell",
    "assemble",
    "get_model",
    "model_of",
    "nominal_inertia",
    "parameters_from_dict",
    "preset_names",
    "rigid_joint_basis",
    "solver_parts",
    "system_matrices",
    "system_matrices_batch",
]
