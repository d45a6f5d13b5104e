"""Transfer matrices at u = 0: of a given finite train (its cells in order, and the
free-free frequency function built from them), and of the mono-coupled reference chain.

The train cell itself (car j followed by coupler j: the car matrix C, the coupler compliance G
and T = G C, with the derivation) belongs to the train models:
:mod:`pipeline.model.train_cell`; its functions are re-exported here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray
from pipeline.model.parameters import TrainParameters
from pipeline.model.train_cell import (
    SYMPLECTIC_FORM,
    car_masses,
    car_matrix,
    cell_matrix,
    coupler_matrix,
)


def train_transfer_matrices(params: TrainParameters, omega: ArrayLike) -> FloatArray:
    """Cell matrices T_1 .. T_{N-1} of a given train (cell j = car j + coupler j).

    ``omega`` (...) -> (..., N - 1, 4, 4). The last car has no coupler behind it: see
    :func:`free_free_determinant`.
    """
    w = np.asarray(omega, dtype=float)[..., None]
    m_y, m_a = car_masses(params)
    return cell_matrix(
        w, half_length=params.half_length[:-1], mass_y=m_y[:-1], mass_alpha=m_a[:-1],
        k_f=params.k_f[:-1], k_b=params.k_b[:-1], k_eta=params.k_eta, k_alpha=params.k_alpha,
        beta=params.beta, rigid_joints=params.rigid_joints,
    )


def free_free_determinant(params: TrainParameters, omega: ArrayLike) -> FloatArray:
    """Frequency function of the finite free-free train from its transfer matrices.

    With S = Q = 0 in front of car 1 the state there spans X_0 = [[I], [0]] (4 x 2); the forces
    behind car N vanish for a mode, so the natural frequencies are the roots of
    det (C_N T_{N-1} ... T_1 X_0)[2:, :]. The 2-column subspace is re-orthonormalised (QR)
    after every cell and only the sign of the discarded det R is kept, so the value is O(1)
    and its sign changes exactly at the roots (no overflow or loss of the subdominant
    direction). ``omega`` (...) -> (...).
    """
    w = np.asarray(omega, dtype=float)
    T = train_transfer_matrices(params, w)
    m_y, m_a = car_masses(params)
    last = car_matrix(w, half_length=params.half_length[-1], mass_y=m_y[-1],
                      mass_alpha=m_a[-1], k_f=params.k_f[-1], k_b=params.k_b[-1],
                      beta=params.beta)
    X = np.zeros(w.shape + (4, 2))
    X[..., 0, 0] = X[..., 1, 1] = 1.0
    sign = np.ones(w.shape)
    for j in range(T.shape[-3]):
        X, R = np.linalg.qr(T[..., j, :, :] @ X)
        sign *= np.sign(R[..., 0, 0] * R[..., 1, 1])
    return np.asarray(sign * np.linalg.det((last @ X)[..., 2:, :]))


def mono_coupled_transfer(omega2: ArrayLike, coupling: ArrayLike, delta: ArrayLike
                          ) -> FloatArray:
    """2x2 transfer matrices of the mono-coupled chain.

    Masses m on ground springs k (1 + delta_j), neighbours coupled by k_c; ``omega2`` =
    Omega^2 = omega^2 m / k, ``coupling`` R = k_c / k. With state (x_j, x_{j-1}),
    x_{j+1} = ((1 + delta_j + 2R - Omega^2) / R) x_j - x_{j-1}; det T = 1. Inputs broadcast;
    returns (..., 2, 2).
    """
    R = np.asarray(coupling, dtype=float)
    t = (1.0 + np.asarray(delta, dtype=float) + 2 * R - np.asarray(omega2, dtype=float)) / R
    T = np.empty(t.shape + (2, 2))
    T[..., 0, 0] = t
    T[..., 0, 1] = -1.0
    T[..., 1, 0] = 1.0
    T[..., 1, 1] = 0.0
    return T


def mono_coupled_theta_to_omega2(theta: ArrayLike, coupling: ArrayLike) -> FloatArray:
    """Omega^2 = 1 + 2R - 2R cos(theta) of the ordered mono-coupled chain's pass band."""
    R = np.asarray(coupling, dtype=float)
    return np.asarray(1.0 + 2 * R - 2 * R * np.cos(np.asarray(theta, dtype=float)))


__all__ = ["SYMPLECTIC_FORM", "car_masses", "car_matrix", "cell_matrix", "coupler_matrix",
           "free_free_determinant", "mono_coupled_theta_to_omega2", "mono_coupled_transfer",
           "train_transfer_matrices"]
