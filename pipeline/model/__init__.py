"""The train model: parameters, disorder and the assembled matrices (MODEL.md)."""

from __future__ import annotations

from pipeline.model.matrices import (
    MatrixParts,
    TrainBatch,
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

__all__ = [
    "DESCRIPTIONS",
    "PAPER_SCALES",
    "MatrixParts",
    "ParameterError",
    "Scales",
    "TrainBatch",
    "TrainParameters",
    "assemble",
    "nominal_inertia",
    "rigid_joint_basis",
    "solver_parts",
    "system_matrices",
    "system_matrices_batch",
]
