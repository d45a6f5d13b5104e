"""Modes at u = 0 from the symmetric-definite problem K phi = omega^2 M phi, batched."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model.matrices import MatrixParts, TrainBatch, solver_parts
from pipeline.model.parameters import TrainParameters


@dataclass(frozen=True)
class ModalResult:
    """Undamped modes at u = 0, lowest first.

    ``omega`` (..., n_modes): dimensionless circular frequencies. ``shapes`` (..., 2N, n_modes):
    mass-normalised (phi^T M phi = 1 with the full mass matrix), in DOF order
    (y_1, alpha_1, ...). ``end_displacements`` (..., n_modes, N, 2): front and back car-end
    displacements y_j - l_j alpha_j and y_j + l_j alpha_j (the paper's Figs 6-13).
    Leading axis (B,) present for a batch, absent for a single ``TrainParameters``.
    """

    omega: FloatArray
    shapes: FloatArray
    end_displacements: FloatArray


def car_end_displacements(shapes: FloatArray, half_length: FloatArray) -> FloatArray:
    """Front and back car-end displacements y_j -/+ l_j alpha_j of mode shapes.

    Parameters
    ----------
    shapes
        (..., 2N, n_modes) mode shapes in DOF order (y_1, alpha_1, ...).
    half_length
        (..., N) half-lengths l_j.

    Returns
    -------
    ndarray
        (..., n_modes, N, 2) the end displacements.
    """
    y = np.swapaxes(shapes[..., 0::2, :], -1, -2)
    a = np.swapaxes(shapes[..., 1::2, :], -1, -2)
    l = np.asarray(half_length)[..., None, :]
    return np.stack([y - l * a, y + l * a], axis=-1)


def _normalise_sign(shapes: FloatArray) -> FloatArray:
    """Make the largest lateral component of each mode positive (deterministic plots/MAC sign)."""
    y = shapes[..., 0::2, :]
    idx = np.argmax(np.abs(y), axis=-2)
    pick = np.take_along_axis(y, idx[..., None, :], axis=-2)
    sign = np.where(pick < 0, -1.0, 1.0)
    return shapes * sign


def symmetric_modes(M: FloatArray, K: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Batched K v = w^2 M v for SPD M.

    Parameters
    ----------
    M, K
        (..., n, n) symmetric matrices, M positive definite.

    Returns
    -------
    (ndarray, ndarray)
        omega^2 (..., n) ascending and the M-normalised vectors (..., n, n) as columns.
    """
    L = np.linalg.cholesky(M)
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    Linv = np.linalg.solve(L, eye)
    A = Linv @ K @ np.swapaxes(Linv, -1, -2)
    A = 0.5 * (A + np.swapaxes(A, -1, -2))
    w2, psi = np.linalg.eigh(A)
    return w2, np.swapaxes(Linv, -1, -2) @ psi


def modal_from_parts(parts: MatrixParts, T: FloatArray | None, half_length: FloatArray,
                     n_modes: int | None = None) -> ModalResult:
    """Modes of pre-assembled (possibly reduced) parts.

    Parameters
    ----------
    parts
        Matrix parts (B, n, n) (dampers and flow terms ignored).
    T
        Constraint map (n_dof, n) or (B, n_dof, n) from the reduced to the full DOFs, or None.
    half_length
        (B, N) car half-lengths.
    n_modes
        Number of lowest modes kept (default all).

    Returns
    -------
    ModalResult
        With the leading batch axis.
    """
    w2, vec = symmetric_modes(parts.M, parts.K0)
    if T is not None:
        vec = T @ vec
    k = w2.shape[-1] if n_modes is None else min(int(n_modes), w2.shape[-1])
    w2, vec = w2[..., :k], vec[..., :k]
    omega = np.sqrt(np.clip(w2, 0.0, None))
    vec = _normalise_sign(vec)
    return ModalResult(omega, vec, car_end_displacements(vec, half_length))


def modal_analysis(params: TrainParameters | TrainBatch, n_modes: int | None = None
                   ) -> ModalResult:
    """Frequencies and mass-normalised mode shapes at u = 0 (dampers ignored).

    With ``rigid_joints`` the constrained problem T^T K T w = omega^2 T^T M T w is solved and
    shapes mapped back to the 2N DOFs by q = T w.

    Parameters
    ----------
    params
        One train or a batch of realizations.
    n_modes
        Number of lowest modes kept (default all).

    Returns
    -------
    ModalResult
        Without the batch axis for a single train.
    """
    single = isinstance(params, TrainParameters)
    batch = TrainBatch.from_parameters(params) if isinstance(params, TrainParameters) else params
    parts, T = solver_parts(batch)
    res = modal_from_parts(parts, T, batch.arrays["half_length"], n_modes)
    if single:
        return ModalResult(res.omega[0], res.shapes[0], res.end_displacements[0])
    return res


__all__ = ["ModalResult", "car_end_displacements", "modal_analysis", "modal_from_parts",
           "symmetric_modes"]
