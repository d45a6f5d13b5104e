"""Assembly of M q'' + C(u) q' + K(u) q = 0 (MODEL.md), batched over realizations.

DOF order (y_1, alpha_1, ..., y_N, alpha_N). The flow enters only as ``C(u) = C0 + u C1`` and
``K(u) = K0 + u^2 K2``, so the parts are assembled once and a u-scan costs two axpys per speed.

::

     flow ->  [ car 1 ]~~[ car 2 ]~~ ... ~~[ car N ]      ~~ coupler: shear k_eta, rotation k_alpha
               ^     ^   supports k_f (front, at -beta l) and k_b (back, at +beta l)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.model.parameters import FloatArray, TrainParameters


@dataclass(frozen=True)
class TrainBatch:
    """B realizations of one train: per-car fields (B, N), per-coupler fields (B, N - 1).

    Scalars, the model and ``rigid_joints`` come from ``base`` and are shared by all members.
    """

    base: TrainParameters
    arrays: dict[str, FloatArray]

    @classmethod
    def from_parameters(cls, params: TrainParameters) -> TrainBatch:
        fields = TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS
        return cls(params, {k: np.asarray(getattr(params, k))[None, :] for k in fields})

    @classmethod
    def stack(cls, members: list[TrainParameters]) -> TrainBatch:
        fields = TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS
        return cls(members[0], {k: np.stack([getattr(p, k) for p in members]) for k in fields})

    @property
    def size(self) -> int:
        return int(self.arrays["mass"].shape[0])

    @property
    def n_cars(self) -> int:
        return self.base.n_cars

    def member(self, i: int) -> TrainParameters:
        return dataclasses.replace(self.base, **{k: v[i] for k, v in self.arrays.items()})

    def __getattr__(self, name: str) -> Any:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)


@dataclass(frozen=True)
class MatrixParts:
    """``M``, ``C(u) = C0 + u C1``, ``K(u) = K0 + u^2 K2``; each (B, n, n)."""

    M: FloatArray
    C0: FloatArray
    C1: FloatArray
    K0: FloatArray
    K2: FloatArray

    def at(self, u: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(M, C, K) at speed(s) u; u scalar or broadcastable against the batch axis."""
        u = np.asarray(u, dtype=float)
        uu = u.reshape(u.shape + (1, 1)) if u.ndim else u
        C = self.C0 + uu * self.C1
        K = self.K0 + uu**2 * self.K2
        M = np.broadcast_to(self.M, C.shape)
        return M, C, K

    def project(self, T: FloatArray) -> MatrixParts:
        """Reduced parts T^T X T (T: (n, r) or (B, n, r))."""
        Tt = np.swapaxes(T, -1, -2)
        return MatrixParts(*(Tt @ X @ T for X in (self.M, self.C0, self.C1, self.K0, self.K2)))

    @property
    def n(self) -> int:
        return int(self.M.shape[-1])


def _add_spring(X: FloatArray, coef: FloatArray, dofs: list[int | np.ndarray],
                b: list[Any]) -> None:
    """X[..., dofs, dofs] += coef * b b^T for each element (vectorised over elements).

    ``dofs``: per local entry, an index array over elements; ``b``: matching coefficient arrays
    (B, n_elements) or scalars; ``coef``: (B, n_elements).
    """
    for ia, ba in zip(dofs, b, strict=True):
        for ib, bb in zip(dofs, b, strict=True):
            X[:, ia, ib] += coef * ba * bb


def assemble(batch: TrainBatch | TrainParameters, *, include_shear: bool | None = None
             ) -> MatrixParts:
    """Assemble the full 2N-DOF parts of MODEL.md for every member of ``batch``.

    ``include_shear`` (default: not ``rigid_joints``) adds the couplers' shear spring and damper;
    the exact LEB form leaves them out because the constraint makes them vanish identically
    (a penalty of 1e9 times rounding error would otherwise pollute the reduced matrices).
    """
    if isinstance(batch, TrainParameters):
        batch = TrainBatch.from_parameters(batch)
    p = batch.base
    if include_shear is None:
        include_shear = not p.rigid_joints
    a = batch.arrays
    B, N = a["mass"].shape
    n = 2 * N
    l = a["half_length"]
    chi, mu = p.chi, p.mu
    M = np.zeros((B, n, n))
    C0 = np.zeros((B, n, n))
    C1 = np.zeros((B, n, n))
    K0 = np.zeros((B, n, n))
    K2 = np.zeros((B, n, n))
    y = np.arange(0, n, 2)
    al = y + 1

    # mass (diagonal): structural + fluid added mass
    M[:, y, y] = a["mass"] + 2 * chi * mu * l
    M[:, al, al] = a["inertia"] + (2.0 / 3.0) * chi * mu * l**3

    # supports: b = e(y_j) -/+ beta l_j e(alpha_j)
    bl = p.beta * l
    for k, c, sign in (("k_f", "c_f", -1.0), ("k_b", "c_b", 1.0)):
        _add_spring(K0, a[k], [y, al], [1.0, sign * bl])
        _add_spring(C0, a[c], [y, al], [1.0, sign * bl])

    # couplers c = (j, j+1): shear b = y_{j+1} - l_{j+1} a_{j+1} - y_j - l_j a_j;
    # rotation b = a_{j+1} - a_j
    yj, aj, yk, ak = y[:-1], al[:-1], y[1:], al[1:]
    if include_shear:
        b_shear = [-1.0, -l[:, :-1], 1.0, -l[:, 1:]]
        _add_spring(K0, a["k_eta"], [yj, aj, yk, ak], b_shear)
        _add_spring(C0, a["c_eta"], [yj, aj, yk, ak], b_shear)
    _add_spring(K0, a["k_alpha"], [aj, ak], [-1.0, 1.0])
    _add_spring(C0, a["c_alpha"], [aj, ak], [-1.0, 1.0])

    # fluid, per car
    C1[:, y, al] += 2 * chi * mu * l
    C1[:, al, y] -= 2 * chi * mu * l
    visc_y = 2 * mu * l / np.pi
    visc_a = 2 * mu * l**3 / (3 * np.pi)
    C1[:, y, y] += visc_y * p.C_N
    C1[:, al, al] += visc_a * p.C_N
    C0[:, y, y] += visc_y * p.drag_damping
    C0[:, al, al] += visc_a * p.drag_damping
    K2[:, y, al] += (2 * mu * l / np.pi) * (p.C_N - p.C_T * (1 + (1 - p.eps) / p.r_h))
    K2[:, al, al] -= 2 * chi * mu * l

    # nose (car 1): b_n = e(y_1) - l_1 e(alpha_1)
    l1 = l[:, 0]
    cn = (1 - p.f_n) * chi * mu
    C1[:, 0, 0] += cn
    C1[:, 0, 1] -= cn * l1
    C1[:, 1, 0] -= cn * l1
    C1[:, 1, 1] += cn * l1**2
    K2[:, 0, 1] += cn
    K2[:, 1, 1] -= cn * l1

    # tail (car N): b_t = e(y_N) + l_N e(alpha_N)
    lN = l[:, -1]
    iy, ia = n - 2, n - 1
    ct = (1 - p.f_t) * chi * mu
    C1[:, iy, iy] += ct
    C1[:, iy, ia] += ct * lN
    C1[:, ia, iy] += ct * lN
    C1[:, ia, ia] += ct * lN**2
    kt = mu * ((1 - p.f_t) * chi - 2 * p.C_b / np.pi)
    K2[:, iy, ia] += kt
    K2[:, ia, ia] += kt * lN
    return MatrixParts(M, C0, C1, K0, K2)


def system_matrices(params: TrainParameters, u: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Dense (M, C, K) of size 2N at flow speed ``u``, exactly the assembly of MODEL.md.

    The couplers' shear spring is always included here (for LEB: the paper's penalty form);
    the exact rigid-joint form is :func:`rigid_joint_basis` applied by the solvers.
    """
    M, C, K = assemble(params, include_shear=True).at(u)
    return M[0].copy(), C[0], K[0]


def system_matrices_batch(batch: TrainBatch, u: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Batched form of :func:`system_matrices`: arrays (B, 2N, 2N)."""
    M, C, K = assemble(batch, include_shear=True).at(u)
    return np.array(M), C, K


def rigid_joint_basis(half_length: FloatArray) -> FloatArray:
    """Null-space basis T of the rigid-joint constraints y_{j+1} - l_{j+1} a_{j+1} = y_j + l_j a_j.

    q = T w with w = (w_1, ..., w_{N+1}) the joint (car-end) displacements: car j spans joints
    j and j + 1, so y_j = (w_j + w_{j+1}) / 2 and alpha_j = (w_{j+1} - w_j) / (2 l_j).
    ``half_length`` (N,) or (B, N) gives T of shape (2N, N+1) or (B, 2N, N+1).
    """
    l = np.asarray(half_length, dtype=float)
    lead = l.shape[:-1]
    N = l.shape[-1]
    T = np.zeros(lead + (2 * N, N + 1))
    j = np.arange(N)
    T[..., 2 * j, j] = 0.5
    T[..., 2 * j, j + 1] = 0.5
    T[..., 2 * j + 1, j] = -0.5 / l
    T[..., 2 * j + 1, j + 1] = 0.5 / l
    return T


def solver_parts(batch: TrainBatch | TrainParameters) -> tuple[MatrixParts, FloatArray | None]:
    """Parts the solvers use: reduced by the rigid-joint basis when ``rigid_joints`` is set.

    Returns (parts, T) with T None for the unconstrained form; q = T w maps reduced vectors back.
    """
    if isinstance(batch, TrainParameters):
        batch = TrainBatch.from_parameters(batch)
    parts = assemble(batch)
    if not batch.base.rigid_joints:
        return parts, None
    T = rigid_joint_basis(batch.arrays["half_length"])
    return parts.project(T), T
