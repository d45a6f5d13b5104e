"""The paper's two trains as models: LTB (lumped Timoshenko beam) and LEB (lumped
Euler-Bernoulli beam), the assembly of M q'' + C(u) q' + K(u) q = 0 (docs/model.md), batched
over realizations, the LEB rigid-joint basis and the car-end displacements of a mode.

DOF order (y_1, alpha_1, ..., y_N, alpha_N). The flow enters only as ``C(u) = C0 + u C1`` and
``K(u) = K0 + u^2 K2``, so the parts are assembled once and a u-scan costs two axpys per speed.

::

     flow ->  [ car 1 ]~~[ car 2 ]~~ ... ~~[ car N ]      ~~ coupler: shear k_eta, rotation k_alpha
               ^     ^   supports k_f (front, at -beta l) and k_b (back, at +beta l)

Both trains share one parameter dataclass (:class:`~pipeline.model.parameters.TrainParameters`)
and one assembly; they differ in their presets (:data:`~pipeline.model.parameters.VARIANTS`:
rotary inertia, coupler shear stiffness, rigid joints by default).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray
from pipeline.model.base import MatrixParts, Model, SiteMap, TrainBatch
from pipeline.model.parameters import DESCRIPTIONS, VARIANTS, TrainParameters
from pipeline.model.penalty import PenaltyForm
from pipeline.model.train_cell import TRAIN_CELL


def _add_spring(X: FloatArray, coef: FloatArray, dofs: list[int | np.ndarray],
                b: list[float | FloatArray]) -> None:
    """X[..., dofs, dofs] += coef * b b^T for each element (vectorised over elements).

    ``dofs``: per local entry, an index array over elements; ``b``: matching coefficient arrays
    (B, n_elements) or scalars; ``coef``: (B, n_elements).
    """
    for ia, ba in zip(dofs, b, strict=True):
        for ib, bb in zip(dofs, b, strict=True):
            X[:, ia, ib] += coef * ba * bb


def assemble_train(batch: TrainBatch[TrainParameters], *, include_shear: bool | None = None
                   ) -> MatrixParts:
    """Assemble the full 2N-DOF parts of docs/model.md for every member of ``batch``.

    ``include_shear`` (default: not ``rigid_joints``) adds the couplers' shear spring and damper;
    the exact LEB form leaves them out because the constraint makes them vanish identically
    (a penalty of 1e9 times rounding error would otherwise pollute the reduced matrices).

    Parameters
    ----------
    batch : TrainBatch
        The trains.
    include_shear : bool or None
        See above.

    Returns
    -------
    MatrixParts
        (B, 2N, 2N) each.
    """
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
        b_shear: list[float | FloatArray] = [-1.0, -l[:, :-1], 1.0, -l[:, 1:]]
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


def rigid_joint_basis(half_length: FloatArray) -> FloatArray:
    """Null-space basis T of the rigid-joint constraints y_{j+1} - l_{j+1} a_{j+1} = y_j + l_j a_j.

    q = T w with w = (w_1, ..., w_{N+1}) the joint (car-end) displacements: car j spans joints
    j and j + 1, so y_j = (w_j + w_{j+1}) / 2 and alpha_j = (w_{j+1} - w_j) / (2 l_j).
    ``half_length`` (N,) or (B, N) gives T of shape (2N, N+1) or (B, 2N, N+1).

    Parameters
    ----------
    half_length : FloatArray
        Car half-lengths l_j (dimensionless, in units of a), shape (N,) or (B, N).

    Returns
    -------
    FloatArray
        T, shape (2N, N+1) or (B, 2N, N+1): rows in the DOF order (y_1, alpha_1, ..., y_N,
        alpha_N), columns the joints.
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


def shear_penalty(batch: TrainBatch[TrainParameters]) -> PenaltyForm:
    """The couplers' shear spring and damper as a penalty on the rigid-joint constraint.

    G's row j is the shear b_j of coupler j (y_{j+1} - l_{j+1} a_{j+1} - y_j - l_j a_j), so
    the shear terms of :func:`assemble_train` are G^T diag(k_eta) G and G^T diag(c_eta) G; the
    soft parts are the assembly without them. T is :func:`rigid_joint_basis` (G T = 0) and
    column j of S moves cars j + 1, ..., N sideways by 1 (G S = I exactly: only joint j opens).

    Parameters
    ----------
    batch : TrainBatch
        The trains (any ``rigid_joints``: the form is the one of ``rigid_joints=False``).

    Returns
    -------
    PenaltyForm
        Soft parts (B, 2N, 2N), G (B, N - 1, 2N), k_eta and c_eta (B, N - 1), T (B, 2N, N + 1)
        and S (B, 2N, N - 1).
    """
    a = batch.arrays
    l = a["half_length"]
    B, N = l.shape
    c = np.arange(N - 1)
    G = np.zeros((B, N - 1, 2 * N))
    G[:, c, 2 * c] = -1.0
    G[:, c, 2 * c + 1] = -l[:, :-1]
    G[:, c, 2 * c + 2] = 1.0
    G[:, c, 2 * c + 3] = -l[:, 1:]
    S = np.zeros((B, 2 * N, N - 1))
    S[:, 0::2, :] = (np.arange(N)[:, None] > c[None, :]).astype(float)
    return PenaltyForm(assemble_train(batch, include_shear=False), G,
                       np.array(a["k_eta"], dtype=float), np.array(a["c_eta"], dtype=float),
                       rigid_joint_basis(l), S)


def car_end_displacements(shapes: FloatArray, half_length: FloatArray) -> FloatArray:
    """Front and back car-end displacements y_j -/+ l_j alpha_j of mode shapes.

    Parameters
    ----------
    shapes : numpy.ndarray
        (..., 2N, n_modes) mode shapes in DOF order (y_1, alpha_1, ...).
    half_length : numpy.ndarray
        (..., N) half-lengths l_j.

    Returns
    -------
    numpy.ndarray
        (..., n_modes, N, 2) the end displacements (the paper's Figs 6-13).
    """
    y = np.swapaxes(shapes[..., 0::2, :], -1, -2)
    a = np.swapaxes(shapes[..., 1::2, :], -1, -2)
    l = np.asarray(half_length)[..., None, :]
    return np.stack([y - l * a, y + l * a], axis=-1)


@dataclass(frozen=True)
class CarEnds(SiteMap):
    """A train's site map: the car-end displacements; the sign from the lateral DOFs y_j."""

    half_length: FloatArray
    sign_rows: ClassVar[slice] = slice(0, None, 2)

    def __call__(self, shapes: FloatArray) -> FloatArray:
        return car_end_displacements(shapes, self.half_length)


_RIGID_JOINTS_UNUSED = ("is not used with rigid joints (LEB default); set model.rigid_joints = "
                        "false to use the paper's shear penalty")


class TrainModel(Model[TrainParameters]):
    """One of the paper's trains (:data:`~pipeline.model.parameters.VARIANTS` holds the presets'
    differences); every flow term of docs/model.md.

    Parameters
    ----------
    name : str
        "LTB" or "LEB".
    description : str
        One line.
    paper_values : mapping
        Values of the paper's train that case studies compare with (its coupler shear
        stiffness k_eta / k_f; inf for rigid joints).
    """

    parameters = TrainParameters
    has_flow = True
    banded = True
    noun = "train"
    site_noun = "car"
    shape_text = ("each car a segment between its front and back end displacements (as in the "
                  "paper's Figs 6–13)")
    site_properties = tuple(f for f in TrainParameters.CAR_FIELDS if f != "half_length")
    coupler_properties = TrainParameters.COUPLER_FIELDS
    linked_factors: Mapping[str, tuple[str, ...]] = MappingProxyType({"mass": ("inertia",)})
    si_keys = TrainParameters.SI_FIELDS
    options = ("rigid_joints",)
    descriptions: Mapping[str, str] = MappingProxyType(DESCRIPTIONS)
    cell = TRAIN_CELL

    def __init__(self, name: str, description: str, paper_values: Mapping[str, float]) -> None:
        self.name = name
        self.description = description
        self.paper_values = MappingProxyType(dict(paper_values))
        self.variant = VARIANTS[name]

    def __repr__(self) -> str:
        return f"TrainModel({self.name!r})"

    def build(self, n_sites: int, *, si: Mapping[str, Any] | None = None,
              rigid_joints: bool | None = None) -> TrainParameters:
        """Table 1's train (``TrainParameters.paper``), or ``TrainParameters.from_si(**si)``.

        Parameters
        ----------
        n_sites : int
            N, at least 2.
        si : Mapping[str, Any] or None, default None
            Keyword arguments of ``TrainParameters.from_si`` (keys in ``si_keys``); None or empty:
            the preset.
        rigid_joints : bool or None, default None
            None: the variant's default (False for LTB, True for LEB).

        Returns
        -------
        TrainParameters
            The validated train.

        Raises
        ------
        ParameterError
            For an invalid value.
        """
        rigid = self.variant.rigid_joints if rigid_joints is None else rigid_joints
        if si:
            return TrainParameters.from_si(n_cars=n_sites, model=self.name,  # type: ignore[arg-type]
                                           rigid_joints=rigid, **si)
        return TrainParameters.paper(self.name, n_sites,  # type: ignore[arg-type]
                                     rigid_joints=rigid)

    def unused_fields(self, params: TrainParameters) -> Mapping[str, str]:
        """With rigid joints the couplers' shear spring and damper drop out.

        Parameters
        ----------
        params : TrainParameters
            The ordered train.

        Returns
        -------
        Mapping[str, str]
            ``{"k_eta": why, "c_eta": why}`` with rigid joints, else {}.
        """
        if params.rigid_joints:
            return {"k_eta": _RIGID_JOINTS_UNUSED, "c_eta": _RIGID_JOINTS_UNUSED}
        return {}

    def assemble(self, batch: TrainBatch[TrainParameters]) -> MatrixParts:
        """The matrix parts in the full DOFs (:func:`assemble_train`).

        With rigid joints the couplers' shear terms are left out (the constraint removes them).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        MatrixParts
            (B, 2N, 2N) each.
        """
        return assemble_train(batch)

    def full_parts(self, batch: TrainBatch[TrainParameters]) -> MatrixParts:
        """With the couplers' shear spring always (for LEB: the paper's penalty form).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        MatrixParts
            (B, 2N, 2N) each.
        """
        return assemble_train(batch, include_shear=True)

    def basis(self, batch: TrainBatch[TrainParameters]) -> FloatArray | None:
        """The rigid-joint basis (:func:`rigid_joint_basis`) when ``rigid_joints`` is set.

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        FloatArray or None
            T (B, 2N, N + 1), or None without rigid joints.
        """
        if not batch.base.rigid_joints:
            return None
        return rigid_joint_basis(batch.arrays["half_length"])

    def penalty_form(self, batch: TrainBatch[TrainParameters]) -> PenaltyForm | None:
        """The shear coupler as a penalty on the rigid joint (:func:`shear_penalty`).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        PenaltyForm or None
            None with rigid joints (no penalty: the constraint is exact).
        """
        return None if batch.base.rigid_joints else shear_penalty(batch)

    def n_dof(self, params: TrainParameters) -> int:
        """Degrees of freedom the solvers see.

        Parameters
        ----------
        params : TrainParameters
            The train.

        Returns
        -------
        int
            N + 1 with rigid joints, else 2N.
        """
        return params.n_cars + 1 if params.rigid_joints else 2 * params.n_cars

    def site_map(self, batch: TrainBatch[TrainParameters]) -> SiteMap:
        """Car-end displacements y_j -/+ l_j alpha_j of the mode shapes.

        Parameters
        ----------
        batch : TrainBatch
            The realizations (their half-lengths).

        Returns
        -------
        SiteMap
            A `CarEnds`.
        """
        return CarEnds(batch.arrays["half_length"])

    def u_to_kmh(self, params: TrainParameters, u: ArrayLike) -> FloatArray:
        """Dimensionless flow speed to km/h with the train's ``scales``.

        Parameters
        ----------
        params : TrainParameters
            The ordered train.
        u : ArrayLike
            Dimensionless speeds.

        Returns
        -------
        FloatArray
            km/h, the shape of ``u``.
        """
        return np.asarray(params.u_to_kmh(u), dtype=float)


LTB = TrainModel("LTB", "lumped Timoshenko-beam train (Sakuma, Paidoussis & Price 2010)",
                 {"k_eta": 0.027762})
LEB = TrainModel("LEB", "lumped Euler-Bernoulli-beam train, rigid joints (Sakuma, Paidoussis & "
                 "Price 2010)", {"k_eta": float("inf")})

__all__ = ["LEB", "LTB", "CarEnds", "TrainModel", "assemble_train", "car_end_displacements",
           "rigid_joint_basis", "shear_penalty"]
