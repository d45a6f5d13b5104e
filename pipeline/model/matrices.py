"""The matrices of any model, as the solvers and the kernel take them: the parts of
M q'' + C(u) q' + K(u) q = 0 as polynomials in u, assembled by the model the parameters belong
to (:func:`pipeline.model.model_of`).

``C(u) = C0 + u C1`` and ``K(u) = K0 + u^2 K2``: the parts are assembled once and a u-scan costs
two axpys per speed. The train's assembly is in :mod:`pipeline.model.trains`.
"""

from __future__ import annotations

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model.base import MatrixParts, Parameters, TrainBatch
from pipeline.model.penalty import PenaltyForm
from pipeline.model.registry import model_of
from pipeline.model.trains import rigid_joint_basis


def _batch(batch: TrainBatch[Parameters] | Parameters) -> TrainBatch[Parameters]:
    return batch if isinstance(batch, TrainBatch) else TrainBatch.from_parameters(batch)


def assemble(batch: TrainBatch[Parameters] | Parameters) -> MatrixParts:
    """The full-DOF parts of every member of ``batch``, as the solvers' form uses them.

    Parameters
    ----------
    batch : TrainBatch or Parameters
        Realizations of one model, or one parameter set (a batch of one).

    Returns
    -------
    MatrixParts
        (B, n, n) each (for a rigid-joint train without the shear terms the joints remove).
    """
    b = _batch(batch)
    return model_of(b.base).assemble(b)


def system_matrices(params: Parameters, u: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Dense (M, C, K) in the full DOFs at flow speed ``u``, every term of the model.

    For a train (2N DOFs, docs/model.md) the couplers' shear spring is always included (for
    LEB: the paper's penalty form); the exact rigid-joint form is :func:`rigid_joint_basis`
    applied by the solvers.

    Parameters
    ----------
    params : Parameters
        One parameter set.
    u : float
        Flow speed.

    Returns
    -------
    tuple of numpy.ndarray
        M, C(u), K(u).
    """
    b = TrainBatch.from_parameters(params)
    M, C, K = model_of(params).full_parts(b).at(u)
    return M[0].copy(), C[0], K[0]


def system_matrices_batch(batch: TrainBatch[Parameters], u: float
                          ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Batched form of :func:`system_matrices`: arrays (B, n, n).

    Parameters
    ----------
    batch : TrainBatch
        The realizations.
    u : float
        Flow speed.

    Returns
    -------
    tuple of numpy.ndarray
        M, C(u), K(u).
    """
    M, C, K = model_of(batch.base).full_parts(batch).at(u)
    return np.array(M), C, K


def solver_parts(batch: TrainBatch[Parameters] | Parameters
                 ) -> tuple[MatrixParts, FloatArray | None]:
    """Parts the solvers use: reduced by the model's constraint basis when it has one.

    Parameters
    ----------
    batch : TrainBatch or Parameters
        Realizations of one model, or one parameter set.

    Returns
    -------
    tuple
        (parts, T), T None for the unconstrained form; q = T w maps reduced vectors back.
    """
    b = _batch(batch)
    return model_of(b.base).solver_parts(b)


def penalty_form(batch: TrainBatch[Parameters] | Parameters) -> PenaltyForm | None:
    """The model's penalty-imposed constraint kept apart from its soft parts, if it has one.

    Parameters
    ----------
    batch : TrainBatch or Parameters
        Realizations of one model, or one parameter set.

    Returns
    -------
    PenaltyForm or None
        :meth:`pipeline.model.base.Model.penalty_form` (None without a penalty, e.g. a train
        with rigid joints).
    """
    b = _batch(batch)
    return model_of(b.base).penalty_form(b)


__all__ = ["MatrixParts", "PenaltyForm", "TrainBatch", "assemble", "penalty_form",
           "rigid_joint_basis", "solver_parts", "system_matrices", "system_matrices_batch"]
