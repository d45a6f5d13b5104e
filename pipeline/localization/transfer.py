"""Transfer matrices of a train cell (car j followed by coupler j) at u = 0, and of the
mono-coupled reference chain.

State at a coupler, taken on the front end of the car behind it::

    x = (w, theta, S, Q)

w the lateral displacement of that car end (y - l alpha), theta the yaw (alpha) of that car,
S = k_eta (w_front,j+1 - w_back,j) the coupler's shear force and Q = k_alpha (alpha_{j+1} -
alpha_j) its moment. Cell j maps the state at coupler j - 1 (front of car j) to the state at
coupler j (front of car j + 1)::

    x_j = T_j x_{j-1},   T_j = G_j(coupler j) @ C_j(car j)

From MODEL.md's assembly at u = 0, car j's equations at frequency omega are
D q_j + (coupler forces) = 0 with the dynamic stiffness

    D = [[k_f + k_b - w^2 M_y,           (k_b - k_f) beta l       ],
         [(k_b - k_f) beta l,   (k_f + k_b) beta^2 l^2 - w^2 M_a]],

    M_y = m + 2 chi mu l,  M_a = J + (2/3) chi mu l^3,

and the coupler energies 1/2 k_eta s^2 + 1/2 k_alpha r^2 contribute +S_{j-1} - S_j to the y
equation and -l S_{j-1} + Q_{j-1} - l S_j - Q_j to the alpha equation. Solving these for the
forces behind car j with y = w + l theta, alpha = theta gives the car matrix

    C = [[1,                2l,              0,   0],
         [0,                1,               0,   0],
         [D_yy,             l D_yy + D_ya,   1,   0],
         [D_ay - l D_yy,    D_aa - l^2 D_yy, -2l, 1]]   (maps to the back end of car j)

and the coupler adds its compliance: w' = w_back + S / k_eta, theta' = theta + Q / k_alpha,

    G = [[1, 0, 1/k_eta, 0], [0, 1, 0, 1/k_alpha], [0, 0, 1, 0], [0, 0, 0, 1]].

LEB rigid joints (MODEL.md: y_{j+1} - l_{j+1} alpha_{j+1} = y_j + l_j alpha_j) are the limit
k_eta -> infinity: the shear force becomes the constraint's multiplier, still carried in the
state, and 1/k_eta = 0 in G. Free-free ends: S = Q = 0 at the front of car 1 and behind car N.

T preserves the form Jf = [[0, I], [-I, 0]] (T^T Jf T = Jf: the system is conservative and
reciprocal), so its eigenvalues and Lyapunov exponents come in reciprocal / +- pairs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray
from pipeline.model.parameters import TrainParameters

#: The symplectic form preserved by the 4x4 train transfer matrices.
SYMPLECTIC_FORM = np.array(
    [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]]
)


def car_matrix(
    omega: ArrayLike,
    *,
    half_length: ArrayLike,
    mass_y: ArrayLike,
    mass_alpha: ArrayLike,
    k_f: ArrayLike,
    k_b: ArrayLike,
    beta: float,
) -> FloatArray:
    """Car matrix C (front-end state -> back-end state of the same car), (..., 4, 4).

    ``mass_y`` = m + 2 chi mu l and ``mass_alpha`` = J + (2/3) chi mu l^3 are the car's lateral
    and yaw masses including the fluid's added mass; all inputs broadcast.
    """
    w2 = np.asarray(omega, dtype=float) ** 2
    l = np.asarray(half_length, dtype=float)
    kf = np.asarray(k_f, dtype=float)
    kb = np.asarray(k_b, dtype=float)
    bl = beta * l
    d_yy = kf + kb - w2 * np.asarray(mass_y, dtype=float)
    d_ya = (kb - kf) * bl
    d_aa = (kf + kb) * bl**2 - w2 * np.asarray(mass_alpha, dtype=float)
    shape = np.broadcast_shapes(d_yy.shape, d_ya.shape, d_aa.shape, l.shape)
    C = np.zeros(shape + (4, 4))
    eye = np.arange(4)
    C[..., eye, eye] = 1.0
    C[..., 0, 1] = 2 * l
    C[..., 2, 0] = d_yy
    C[..., 2, 1] = l * d_yy + d_ya
    C[..., 3, 0] = d_ya - l * d_yy
    C[..., 3, 1] = d_aa - l**2 * d_yy
    C[..., 3, 2] = -2 * l
    return C


def coupler_matrix(k_eta: ArrayLike, k_alpha: ArrayLike, *, rigid_joints: bool = False
                   ) -> FloatArray:
    """Coupler compliance matrix G, (..., 4, 4); ``rigid_joints``: shear compliance 0 (LEB)."""
    ke = np.asarray(k_eta, dtype=float)
    ka = np.asarray(k_alpha, dtype=float)
    if np.any(ka <= 0) or (not rigid_joints and np.any(ke <= 0)):
        raise ValueError(
            "coupler_matrix: k_alpha (and k_eta unless rigid_joints) must be > 0; a broken "
            "coupler splits the chain and has no transfer matrix"
        )
    shape = np.broadcast_shapes(ke.shape, ka.shape)
    G = np.zeros(shape + (4, 4))
    eye = np.arange(4)
    G[..., eye, eye] = 1.0
    G[..., 0, 2] = 0.0 if rigid_joints else 1.0 / ke
    G[..., 1, 3] = 1.0 / ka
    return G


def cell_matrix(
    omega: ArrayLike,
    *,
    half_length: ArrayLike,
    mass_y: ArrayLike,
    mass_alpha: ArrayLike,
    k_f: ArrayLike,
    k_b: ArrayLike,
    k_eta: ArrayLike,
    k_alpha: ArrayLike,
    beta: float,
    rigid_joints: bool = False,
) -> FloatArray:
    """Cell transfer matrix T = G(coupler) @ C(car), (..., 4, 4); all arrays broadcast."""
    C = car_matrix(omega, half_length=half_length, mass_y=mass_y, mass_alpha=mass_alpha,
                   k_f=k_f, k_b=k_b, beta=beta)
    G = coupler_matrix(k_eta, k_alpha, rigid_joints=rigid_joints)
    return np.asarray(G @ C)


def car_masses(params: TrainParameters) -> tuple[FloatArray, FloatArray]:
    """Per-car lateral and yaw masses with the fluid's added mass (M_y, M_alpha), (N,) each."""
    l = params.half_length
    m_y = params.mass + 2 * params.chi * params.mu * l
    m_a = params.inertia + (2.0 / 3.0) * params.chi * params.mu * l**3
    return np.asarray(m_y), np.asarray(m_a)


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
    """2x2 transfer matrices of the mono-coupled chain of LOCALIZATION.md.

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
