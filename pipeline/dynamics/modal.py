"""Modes at u = 0 from the symmetric-definite problem K phi = omega^2 M phi, batched."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model.base import MatrixParts, Parameters, SiteMap, TrainBatch
from pipeline.model.registry import model_of
from pipeline.model.trains import car_end_displacements


@dataclass(frozen=True)
class ModalResult:
    """Undamped modes at u = 0, lowest first.

    ``omega`` (..., n_modes): dimensionless circular frequencies. ``shapes`` (..., n, n_modes):
    mass-normalised (phi^T M phi = 1 with the full mass matrix), in the model's full DOF order
    (a train: (y_1, alpha_1, ...), n = 2N). ``end_displacements`` (..., n_modes, N, 2): the
    model's site displacements (a train: the front and back car-end displacements
    y_j - l_j alpha_j and y_j + l_j alpha_j, the paper's Figs 6-13).
    Leading axis (B,) present for a batch, absent for a single parameter set.
    """

    omega: FloatArray
    shapes: FloatArray
    end_displacements: FloatArray


def _normalise_sign(shapes: FloatArray, rows: slice) -> FloatArray:
    """Make the largest component among ``rows`` (a train: the lateral y_j) of each mode
    positive (deterministic plots/MAC sign)."""
    y = shapes[..., rows, :]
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


def modal_from_parts(parts: MatrixParts, T: FloatArray | None, sites: SiteMap,
                     n_modes: int | None = None) -> ModalResult:
    """Modes of pre-assembled (possibly reduced) parts.

    Parameters
    ----------
    parts : MatrixParts
        The solver's parts (B, n, n).
    T : numpy.ndarray or None
        The constraint basis mapping reduced vectors to the full DOFs (q = T w), or None.
    sites : SiteMap
        The model's site map of the batch (:meth:`pipeline.model.Model.site_map`).
    n_modes : int or None
        The lowest modes kept (None: all).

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
    vec = _normalise_sign(vec, sites.sign_rows)
    return ModalResult(omega, vec, sites(vec))


def modal_analysis(params: Parameters | TrainBatch[Any], n_modes: int | None = None
                   ) -> ModalResult:
    """Frequencies and mass-normalised mode shapes at u = 0 (dampers ignored).

    With a constraint (a train's ``rigid_joints``) the constrained problem
    T^T K T w = omega^2 T^T M T w is solved and shapes mapped back to the full DOFs by q = T w.

    Parameters
    ----------
    params : Parameters or TrainBatch
        One parameter set of any model, or a batch.
    n_modes : int or None
        The lowest modes kept (None: all).

    Returns
    -------
    ModalResult
        Without the leading axis for one parameter set.
    """
    single = not isinstance(params, TrainBatch)
    batch = TrainBatch.from_parameters(params) if not isinstance(params, TrainBatch) else params
    model = model_of(batch.base)
    parts, T = model.solver_parts(batch)
    res = modal_from_parts(parts, T, model.site_map(batch), n_modes)
    if single:
        return ModalResult(res.omega[0], res.shapes[0], res.end_displacements[0])
    return res


__all__ = ["ModalResult", "car_end_displacements", "modal_analysis", "modal_from_parts",
           "symmetric_modes"]
