"""The transfer matrix of a train cell (car j followed by coupler j) at u = 0: the train
models' :class:`~pipeline.model.base.TransferCell` (the infinite chain of
:func:`pipeline.localization.infinite_chain_gamma`).

State at a coupler, taken on the front end of the car behind it::

    x = (w, theta, S, Q)

w the lateral displacement of that car end (y - l alpha), theta the yaw (alpha) of that car,
S = k_eta (w_front,j+1 - w_back,j) the coupler's shear force and Q = k_alpha (alpha_{j+1} -
alpha_j) its moment. Cell j maps the state at coupler j - 1 (front of car j) to the state at
coupler j (front of car j + 1)::

    x_j = T_j x_{j-1},   T_j = G_j(coupler j) @ C_j(car j)

From docs/model.md's assembly at u = 0, car j's equations at frequency omega are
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

LEB rigid joints (docs/model.md: y_{j+1} - l_{j+1} alpha_{j+1} = y_j + l_j alpha_j) are the limit
k_eta -> infinity: the shear force becomes the constraint's multiplier, still carried in the
state, and 1/k_eta = 0 in G. Free-free ends: S = Q = 0 at the front of car 1 and behind car N.

T preserves the form Jf = [[0, I], [-I, 0]] (T^T Jf T = Jf: the system is conservative and
reciprocal), so its eigenvalues and Lyapunov exponents come in reciprocal / +- pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray
from pipeline.model.base import TransferCell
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

    Parameters
    ----------
    omega : ArrayLike
        Angular frequencies (dimensionless).
    half_length : ArrayLike
        Car half-lengths l (in units of a).
    mass_y : ArrayLike
        Lateral masses with added mass (in units of m0 a).
    mass_alpha : ArrayLike
        Yaw masses with added mass (in units of m0 a^3).
    k_f, k_b : ArrayLike
        Front and back support stiffnesses (in units of k0).
    beta : float
        Support position as a fraction of the half-length (supports at -/+ beta l).

    Returns
    -------
    FloatArray
        C, shape (broadcast shape of the inputs) + (4, 4), acting on the state (w, theta, S, Q).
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
    """Coupler compliance matrix G, (..., 4, 4); ``rigid_joints``: shear compliance 0 (LEB).

    Parameters
    ----------
    k_eta : ArrayLike
        Coupler shear stiffnesses (in units of k0); ignored with ``rigid_joints``.
    k_alpha : ArrayLike
        Coupler rotational stiffnesses (in units of a^2 k0).
    rigid_joints : bool, default False
        Rigid joints (the LEB train's exact constraint): no shear compliance.

    Returns
    -------
    FloatArray
        G, shape (broadcast shape of ``k_eta``, ``k_alpha``) + (4, 4): the identity with 1/k_eta
        at [0, 2] (0 with rigid joints) and 1/k_alpha at [1, 3].

    Raises
    ------
    ValueError
        If any k_alpha <= 0, or any k_eta <= 0 without ``rigid_joints``: a broken coupler splits
        the chain and has no transfer matrix.
    """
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
    """Cell transfer matrix T = G(coupler) @ C(car), (..., 4, 4); all arrays broadcast.

    Parameters
    ----------
    omega : ArrayLike
        Angular frequencies (dimensionless).
    half_length, mass_y, mass_alpha, k_f, k_b, beta
        The car's quantities, as in `car_matrix`.
    k_eta, k_alpha : ArrayLike
        The coupler's stiffnesses behind the car, as in `coupler_matrix`.
    rigid_joints : bool, default False
        No shear compliance in the coupler (LEB).

    Returns
    -------
    FloatArray
        T, shape (broadcast shape of the inputs) + (4, 4), mapping the state at one coupler to the
        state at the next.

    Raises
    ------
    ValueError
        From `coupler_matrix`, for a coupler stiffness <= 0.
    """
    C = car_matrix(omega, half_length=half_length, mass_y=mass_y, mass_alpha=mass_alpha,
                   k_f=k_f, k_b=k_b, beta=beta)
    G = coupler_matrix(k_eta, k_alpha, rigid_joints=rigid_joints)
    return np.asarray(G @ C)


def car_masses(params: TrainParameters) -> tuple[FloatArray, FloatArray]:
    """Per-car lateral and yaw masses with the fluid's added mass (M_y, M_alpha), (N,) each.

    Parameters
    ----------
    params : TrainParameters
        The train.

    Returns
    -------
    M_y : FloatArray
        m_j + 2 chi mu l_j, shape (N,), in units of m0 a.
    M_alpha : FloatArray
        J_j + (2/3) chi mu l_j^3, shape (N,), in units of m0 a^3.
    """
    l = params.half_length
    m_y = params.mass + 2 * params.chi * params.mu * l
    m_a = params.inertia + (2.0 / 3.0) * params.chi * params.mu * l**3
    return np.asarray(m_y), np.asarray(m_a)


#: Keys of a train's nominal cell (``rigid_joints`` optional, default false).
CELL_KEYS = ("half_length", "mass", "inertia", "added_mass_y", "added_mass_alpha", "k_f", "k_b",
             "k_eta", "k_alpha", "beta")


class TrainCell(TransferCell[TrainParameters]):
    """The train's cell: car j and the coupler behind it, 4 x 4.

    Disorder names (``properties``): ``mass`` (m and with it J; the fluid's added mass is not
    perturbed), ``inertia`` (J alone, on top of ``mass``), ``k_fb`` (k_f and k_b of the car, one
    shared draw: the paper's choice), ``k_f``, ``k_b`` each on its own, ``k_alpha``, ``k_eta``
    (the coupler behind the car). A study entry disordering k_f and k_b together is ``k_fb``.
    """

    dim = 4
    properties = ("mass", "inertia", "k_fb", "k_f", "k_b", "k_alpha", "k_eta")
    uniform_fields = ("half_length", "mass", "k_f", "k_b", "k_eta", "k_alpha")

    def nominal(self, params: TrainParameters) -> dict[str, float]:
        """The cell of a uniform train (car 1 and coupler 1), checking all cells are equal.

        Parameters
        ----------
        params : TrainParameters
            An ordered uniform train.

        Returns
        -------
        dict
            :data:`CELL_KEYS` and ``rigid_joints`` (1.0 or 0.0).
        """
        p: TrainParameters = params
        for name in p.CAR_FIELDS + p.COUPLER_FIELDS:
            v = np.asarray(getattr(p, name))
            if not np.allclose(v, v[0], rtol=1e-12, atol=0.0):
                raise ValueError(
                    f"{name}: the infinite chain repeats one nominal cell; pass an ordered "
                    f"(uniform) train, got values from {v.min():g} to {v.max():g}"
                )
        m_y, m_a = car_masses(p)
        return {
            "half_length": float(p.half_length[0]),
            "mass": float(p.mass[0]),
            "inertia": float(p.inertia[0]),
            "added_mass_y": float(m_y[0] - p.mass[0]),
            "added_mass_alpha": float(m_a[0] - p.inertia[0]),
            "k_f": float(p.k_f[0]),
            "k_b": float(p.k_b[0]),
            "k_eta": float(p.k_eta[0]),
            "k_alpha": float(p.k_alpha[0]),
            "beta": float(p.beta),
            "rigid_joints": float(bool(p.rigid_joints)),
        }

    def from_mapping(self, cell: Mapping[str, float]) -> dict[str, float]:
        """A nominal cell mapping (:data:`CELL_KEYS`, optionally ``rigid_joints``), checked.

        Parameters
        ----------
        cell : Mapping[str, float]
            Must hold every key of :data:`CELL_KEYS` (dimensionless values, added masses apart);
            ``rigid_joints`` defaults to False; other keys are ignored.

        Returns
        -------
        dict[str, float]
            The values as floats, ``rigid_joints`` as 1.0 or 0.0.

        Raises
        ------
        ValueError
            Naming the missing keys.
        """
        missing = [k for k in CELL_KEYS if k not in cell]
        if missing:
            raise ValueError(
                f"nominal cell: missing keys {missing}; a mapping needs {list(CELL_KEYS)} "
                "(and optionally rigid_joints), as returned by nominal_cell"
            )
        out = {k: float(cell[k]) for k in CELL_KEYS}
        out["rigid_joints"] = float(bool(cell.get("rigid_joints", False)))
        return out

    def matrices(self, nominal: Mapping[str, float], omega: FloatArray,
                 factors: Mapping[str, FloatArray]) -> FloatArray:
        """Cell matrices T = G @ C of perturbed cells, (..., 4, 4).

        ``mass`` scales m and J (not the added masses), ``inertia`` J on top; ``k_fb`` scales k_f
        and k_b together, on top of their own factors.

        Parameters
        ----------
        nominal : Mapping[str, float]
            The nominal cell (:meth:`nominal` or :meth:`from_mapping`).
        omega : FloatArray
            Angular frequencies (dimensionless), broadcasting against the factors.
        factors : Mapping[str, FloatArray]
            Every name of ``properties`` -> factor 1 + delta.

        Returns
        -------
        FloatArray
            Shape (broadcast shape) + (4, 4).

        Raises
        ------
        ValueError
            If a perturbed coupler stiffness is <= 0 (:func:`coupler_matrix`).
        """
        c = nominal
        mass_f = factors["mass"]
        kfb = factors["k_fb"]
        return cell_matrix(
            omega,
            half_length=c["half_length"],
            mass_y=c["mass"] * mass_f + c["added_mass_y"],
            mass_alpha=c["inertia"] * mass_f * factors["inertia"] + c["added_mass_alpha"],
            k_f=c["k_f"] * kfb * factors["k_f"],
            k_b=c["k_b"] * kfb * factors["k_b"],
            k_eta=c["k_eta"] * factors["k_eta"],
            k_alpha=c["k_alpha"] * factors["k_alpha"],
            beta=c["beta"],
            rigid_joints=bool(c["rigid_joints"]),
        )

    def study_properties(self, properties: Sequence[str]) -> tuple[str, ...]:
        """k_f and k_b disordered by one entry (one shared draw) are the cell's ``k_fb``.

        Parameters
        ----------
        properties : Sequence[str]
            The study entry's properties.

        Returns
        -------
        tuple[str, ...]
            ``("k_fb",)`` for exactly {k_f, k_b}, else the properties unchanged.
        """
        props = tuple(properties)
        return ("k_fb",) if set(props) == {"k_f", "k_b"} else props


TRAIN_CELL = TrainCell()

__all__ = ["CELL_KEYS", "SYMPLECTIC_FORM", "TRAIN_CELL", "TrainCell", "car_masses", "car_matrix",
           "cell_matrix", "coupler_matrix"]
