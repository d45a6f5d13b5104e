"""Dimensionless train parameters (docs/model.md) with validation, the paper preset and SI
scaling: the parameter dataclass of the LTB and LEB models (:mod:`pipeline.model.trains`).

Scaling (docs/model.md): lengths by the car radius ``a``; time by ``sqrt(m0 a / k0)``; flow speed
``u = U sqrt(m0 / (k0 a))``; masses by ``m0 a``; inertias by ``m0 a^3``; translational springs by
``k0``; rotational springs by ``a^2 k0``; translational dampers by ``sqrt(k0 m0 a)``; rotational
dampers by ``a^2 sqrt(k0 m0 a)``. ``m0`` is the car mass per unit length, ``k0`` the nominal
support stiffness.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import JSON, FloatArray
from pipeline.model.scales import PAPER_SCALES, Scales

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "DESCRIPTIONS",
    "PAPER_SCALES",
    "VARIANTS",
    "fields_equal",
    "ParameterError",
    "Scales",
    "TrainModelName",
    "TrainParameters",
    "TrainVariant",
    "nominal_inertia",
]

TrainModelName = Literal["LTB", "LEB"]


@dataclass(frozen=True)
class TrainVariant:
    """What tells the paper's two trains apart: the defaults of their presets.

    ``rotary_inertia``: the structural yaw inertia J of a car (a solid cylinder; the LEB train
    has none); ``k_eta_si``: the default coupler shear stiffness in N/m (the LEB's is the
    paper's 1e15 N/m penalty); ``rigid_joints``: the preset imposes the rigid joints exactly.
    """

    rotary_inertia: bool
    k_eta_si: float
    rigid_joints: bool


#: The two trains of the paper (Table 1): their preset defaults.
VARIANTS: dict[str, TrainVariant] = {
    "LTB": TrainVariant(rotary_inertia=True, k_eta_si=9800.0, rigid_joints=False),
    "LEB": TrainVariant(rotary_inertia=False, k_eta_si=1.0e15, rigid_joints=True),
}


def _variant(model: str) -> TrainVariant:
    if model not in VARIANTS:
        raise ParameterError(f"model: must be {' or '.join(map(repr, VARIANTS))}, got {model!r}")
    return VARIANTS[model]


class ParameterError(ValueError):
    """A train parameter is missing, has the wrong shape, or lies outside its allowed range."""


# (name, where, lower bound, lower inclusive, upper bound, description)
_CAR_FIELDS = ("half_length", "mass", "inertia", "k_f", "k_b", "c_f", "c_b")
_COUPLER_FIELDS = ("k_eta", "k_alpha", "c_eta", "c_alpha")
_SCALAR_FIELDS = (
    "beta", "chi", "mu", "C_N", "C_T", "C_b", "drag_damping", "f_n", "f_t", "eps", "r_h",
)
#: The SI keys of :meth:`TrainParameters.from_si` a study's ``[model.si]`` may give (all its
#: keyword arguments but n_cars, model and rigid_joints, which the study sets elsewhere).
_SI_FIELDS = (
    "car_length", "car_radius", "tunnel_radius", "car_density", "fluid_density", "car_mass",
    "car_inertia", "k_f", "k_b", "c_f", "c_b", "k_eta", "k_alpha", "c_eta", "c_alpha", "k_ref",
    "beta", "C_N", "C_T", "C_b", "C_D", "f_n", "f_t", "eps",
)

_RANGES: dict[str, tuple[float, bool, float, bool]] = {
    # name: (low, low_inclusive, high, high_inclusive)
    "half_length": (0.0, False, math.inf, False),
    "mass": (0.0, False, math.inf, False),
    "inertia": (0.0, True, math.inf, False),
    "k_f": (0.0, True, math.inf, False),
    "k_b": (0.0, True, math.inf, False),
    "c_f": (0.0, True, math.inf, False),
    "c_b": (0.0, True, math.inf, False),
    "k_eta": (0.0, True, math.inf, False),
    "k_alpha": (0.0, True, math.inf, False),
    "c_eta": (0.0, True, math.inf, False),
    "c_alpha": (0.0, True, math.inf, False),
    "beta": (0.0, True, 1.0, True),
    "chi": (1.0, True, math.inf, False),
    "mu": (0.0, True, math.inf, False),
    "C_N": (0.0, True, math.inf, False),
    "C_T": (0.0, True, math.inf, False),
    "C_b": (0.0, True, math.inf, False),
    "drag_damping": (0.0, True, math.inf, False),
    "f_n": (0.0, True, 1.0, True),
    "f_t": (0.0, True, 1.0, True),
    "eps": (0.0, True, 1.0, True),
    "r_h": (0.0, False, math.inf, False),
}

DESCRIPTIONS: dict[str, str] = {
    "half_length": "car half-length l_j / a (dimensionless)",
    "mass": "structural car mass m_j / (m0 a) (dimensionless; 2 l_j for the nominal car)",
    "inertia": "structural yaw inertia J_j / (m0 a^3) (dimensionless; 0 for LEB)",
    "k_f": "front support stiffness k_f,j / k0 (dimensionless)",
    "k_b": "back support stiffness k_b,j / k0 (dimensionless)",
    "c_f": "front support damping c_f,j / sqrt(k0 m0 a) (dimensionless)",
    "c_b": "back support damping c_b,j / sqrt(k0 m0 a) (dimensionless)",
    "k_eta": "coupler shear stiffness k_eta,c / k0 (dimensionless)",
    "k_alpha": "coupler rotational stiffness k_alpha,c / (a^2 k0) (dimensionless)",
    "c_eta": "coupler shear damping / sqrt(k0 m0 a) (dimensionless)",
    "c_alpha": "coupler rotational damping / (a^2 sqrt(k0 m0 a)) (dimensionless)",
    "beta": "support position as a fraction of the half-length (supports at +-beta l)",
    "chi": "confinement factor (R^2 + a^2) / (R^2 - a^2)",
    "mu": "fluid to car density ratio rho_f / rho_car",
    "C_N": "normal friction coefficient",
    "C_T": "tangential friction coefficient",
    "C_b": "base drag coefficient of the tail",
    "drag_damping": "dimensionless viscous drag damping c = C_D sqrt(m0 / (k0 a))",
    "f_n": "nose shape factor (1: fully streamlined)",
    "f_t": "tail shape factor (1: fully streamlined)",
    "eps": "pressure-gradient area ratio epsilon (1: no net lateral pressure-gradient force)",
    "r_h": "hydraulic ratio (R - a) / a",
}


def _range_text(name: str) -> str:
    lo, lo_inc, hi, hi_inc = _RANGES[name]
    left = "[" if lo_inc else "("
    right = "]" if hi_inc else ")"
    return f"{left}{lo:g}, {hi:g}{right}"


def _check_values(name: str, values: FloatArray) -> None:
    lo, lo_inc, hi, hi_inc = _RANGES[name]
    if values.size:  # the common case in two reductions: finite and within the range
        least, most = float(values.min()), float(values.max())  # NaN if any is NaN
        if (math.isfinite(least) and math.isfinite(most)
                and (least >= lo if lo_inc else least > lo)
                and (most <= hi if hi_inc else most < hi)):
            return
    if not np.all(np.isfinite(values)):
        raise ParameterError(
            f"{name}: must be finite (no NaN or inf); allowed range {_range_text(name)}"
        )
    bad_lo = values < lo if lo_inc else values <= lo
    bad_hi = values > hi if hi_inc else values >= hi
    bad = bad_lo | bad_hi
    if np.any(bad):
        idx = np.flatnonzero(np.atleast_1d(bad))
        shown = np.atleast_1d(values)[idx[:3]]
        where = "" if values.ndim == 0 else f" at index {idx[:3].tolist()}"
        raise ParameterError(
            f"{name}: value {shown.tolist()}{where} outside the allowed range {_range_text(name)}"
        )


def _as_array(name: str, value: ArrayLike, n: int, what: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: must be numeric, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name}: expected length {n} (one per {what}), got shape {arr.shape}")
    _check_values(name, arr)
    arr.setflags(write=False)
    return arr


def fields_equal(a: DataclassInstance, b: DataclassInstance) -> bool:
    """Equality of two parameter dataclasses of one type: every compared field, arrays element
    by element (the ``__eq__`` of the models' parameter classes).

    Parameters
    ----------
    a, b : dataclass instance
        Two parameter dataclasses of the same type (e.g. two :class:`TrainParameters`).

    Returns
    -------
    bool
        True when every field with ``compare=True`` holds equal values (same shape and elements).
    """
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name))
               for f in dataclasses.fields(a) if f.compare)


def nominal_inertia(half_length: ArrayLike, mass: ArrayLike) -> FloatArray:
    """Yaw inertia of a solid cylinder of radius 1, length 2l and mass m: m (1/4 + l^2/3).

    Parameters
    ----------
    half_length : ArrayLike
        Half-lengths l (dimensionless, in units of a).
    mass : ArrayLike
        Structural masses m (in units of m0 a); broadcasts with ``half_length``.

    Returns
    -------
    FloatArray
        The yaw inertias J (in units of m0 a^3), of the broadcast shape.
    """
    l = np.asarray(half_length, dtype=float)
    return np.asarray(mass, dtype=float) * (0.25 + l**2 / 3.0)


@dataclass(frozen=True, eq=False)
class TrainParameters:
    """A train of N cars in dimensionless form (see docs/model.md).

    Per-car arrays have length ``n_cars``; per-coupler arrays length ``n_cars - 1``
    (coupler c joins car c and car c + 1, car 1 leads). ``rigid_joints`` imposes the LEB
    rigid-joint constraint exactly (null-space reduction) and then ignores ``k_eta``/``c_eta``;
    with ``rigid_joints=False`` the couplers' shear spring is used as given (LTB, or LEB with
    the paper's penalty stiffness).
    """

    half_length: FloatArray
    mass: FloatArray
    inertia: FloatArray
    k_f: FloatArray
    k_b: FloatArray
    c_f: FloatArray
    c_b: FloatArray
    k_eta: FloatArray
    k_alpha: FloatArray
    c_eta: FloatArray
    c_alpha: FloatArray
    beta: float
    chi: float
    mu: float
    C_N: float
    C_T: float
    C_b: float
    drag_damping: float
    f_n: float
    f_t: float
    eps: float
    r_h: float
    model: TrainModelName = "LTB"
    rigid_joints: bool = False
    scales: Scales = field(default=PAPER_SCALES, compare=False)

    CAR_FIELDS: ClassVar[tuple[str, ...]] = _CAR_FIELDS
    SITE_FIELDS: ClassVar[tuple[str, ...]] = _CAR_FIELDS  # the model interface's name
    COUPLER_FIELDS: ClassVar[tuple[str, ...]] = _COUPLER_FIELDS
    SCALAR_FIELDS: ClassVar[tuple[str, ...]] = _SCALAR_FIELDS
    SI_FIELDS: ClassVar[tuple[str, ...]] = _SI_FIELDS

    def __post_init__(self) -> None:
        hl = np.atleast_1d(np.asarray(self.half_length, dtype=float))
        n = hl.size
        if hl.ndim != 1 or n < 2:
            raise ParameterError(
                f"half_length: a train needs n_cars >= 2 cars (one value per car), got {n}"
            )
        for name in _CAR_FIELDS:
            object.__setattr__(self, name, _as_array(name, getattr(self, name), n, "car"))
        for name in _COUPLER_FIELDS:
            object.__setattr__(self, name, _as_array(name, getattr(self, name), n - 1, "coupler"))
        for name in _SCALAR_FIELDS:
            value = getattr(self, name)
            try:
                fval = float(value)
            except (TypeError, ValueError) as exc:
                raise ParameterError(f"{name}: must be a number, got {value!r}") from exc
            _check_values(name, np.asarray(fval))
            object.__setattr__(self, name, fval)
        _variant(self.model)
        if not isinstance(self.rigid_joints, bool | np.bool_):
            raise ParameterError(f"rigid_joints: must be true or false, got {self.rigid_joints!r}")
        object.__setattr__(self, "rigid_joints", bool(self.rigid_joints))
        rot_mass = self.inertia + (2.0 / 3.0) * self.chi * self.mu * self.half_length**3
        if np.any(rot_mass <= 0):
            raise ParameterError(
                "inertia: yaw mass J_j + (2/3) chi mu l_j^3 must be > 0 on every car; "
                "inertia = 0 (LEB) needs mu > 0"
            )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrainParameters):
            return NotImplemented
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    # ---------------------------------------------------------------- derived
    @property
    def n_cars(self) -> int:
        """N, the number of cars."""
        return int(self.half_length.size)

    @property
    def n_sites(self) -> int:
        """Cars: the sites of the model interface."""
        return self.n_cars

    @property
    def n_dof(self) -> int:
        """Full degrees of freedom, 2N (the solvers see N + 1 with rigid joints)."""
        return 2 * self.n_cars

    def replace(self, **changes: Any) -> TrainParameters:
        """``dataclasses.replace`` (re-validates).

        Parameters
        ----------
        **changes : Any
            Field name -> new value (per-car / per-coupler fields as a scalar or one value per car
            or coupler).

        Returns
        -------
        TrainParameters
            A new, validated train; ``self`` is unchanged.

        Raises
        ------
        ParameterError
            If a new value has the wrong length or lies outside its field's range.
        TypeError
            For a name that is not a field.
        """
        return dataclasses.replace(self, **changes)

    def u_to_ms(self, u: ArrayLike) -> FloatArray:
        return self.scales.u_to_ms(u)

    def u_to_kmh(self, u: ArrayLike) -> FloatArray:
        return self.scales.u_to_kmh(u)

    def as_dict(self) -> dict[str, JSON]:
        """Plain JSON-able dict of all fields (scales included)."""
        out: dict[str, JSON] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                out[f.name] = v.tolist()
            elif isinstance(v, Scales):
                out[f.name] = dataclasses.asdict(v)
            else:
                out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainParameters:
        data = dict(data)
        if isinstance(data.get("scales"), dict):
            data["scales"] = Scales(**data["scales"])
        return cls(**data)

    # ---------------------------------------------------------------- presets
    @classmethod
    def paper(
        cls,
        model: TrainModelName = "LTB",
        n_cars: int = 16,
        *,
        rigid_joints: bool | None = None,
    ) -> TrainParameters:
        """Table 1 of the paper, dimensionless, with eps = 1 (see docs/model.md).

        LEB: structural inertia 0 and the paper's shear penalty k_eta = 1e15 N/m; by default the
        exact rigid-joint constraint is used instead of the penalty (``rigid_joints=True``),
        because the penalty's ~1e10 stiffness ratio costs about ten digits in the state-space
        eigenvalues (see docs/model.md, "The LEB train: two forms of the rigid joint").
        """
        variant = _variant(model)
        if int(n_cars) < 2:
            raise ParameterError(f"n_cars: must be >= 2, got {n_cars}")
        return cls.from_si(
            n_cars=int(n_cars),
            model=model,
            rigid_joints=variant.rigid_joints if rigid_joints is None else rigid_joints,
        )

    @classmethod
    def from_si(
        cls,
        *,
        n_cars: int,
        model: TrainModelName = "LTB",
        car_length: ArrayLike = 25.0,
        car_radius: float = 1.77,
        tunnel_radius: float = 2.24 * 1.77,
        car_density: float = 151.6,
        fluid_density: float = 1.23,
        car_mass: ArrayLike | None = None,
        car_inertia: ArrayLike | None = None,
        k_f: ArrayLike = 353_000.0,
        k_b: ArrayLike = 353_000.0,
        c_f: ArrayLike = 0.0,
        c_b: ArrayLike = 0.0,
        k_eta: ArrayLike | None = None,
        k_alpha: ArrayLike = 3.0e7,
        c_eta: ArrayLike = 0.0,
        c_alpha: ArrayLike = 0.0,
        k_ref: float | None = None,
        beta: float = 0.72,
        C_N: float = 0.00644,
        C_T: float = 0.01288,
        C_b: float = 0.157,
        C_D: float = 0.0,
        f_n: float = 1.0,
        f_t: float = 0.8,
        eps: float = 1.0,
        rigid_joints: bool | None = None,
    ) -> TrainParameters:
        """Build from SI values (m, kg, N/m, N m/rad, N s/m, N m s/rad; densities kg/m^3).

        Defaults are Table 1 of the paper. ``k_eta`` defaults to 9800 N/m for LTB and the
        paper's penalty 1e15 N/m for LEB; ``car_mass`` to rho_car pi a^2 times the car length;
        ``car_inertia`` to the solid cylinder (0 for LEB); ``k_ref`` (k0) to the mean of k_f;
        ``rigid_joints`` to the preset's, as :meth:`paper` (exact rigid joints for LEB, the
        shear spring for LTB).
        """
        if rigid_joints is None:
            rigid_joints = _variant(model).rigid_joints
        n = int(n_cars)
        if n < 2:
            raise ParameterError(f"n_cars: must be >= 2, got {n}")
        a = float(car_radius)
        if not (a > 0 and math.isfinite(a)):
            raise ParameterError(f"car_radius: must be > 0 m, got {car_radius!r}")
        if not float(tunnel_radius) > a:
            raise ParameterError(
                f"tunnel_radius: must exceed car_radius = {a} m, got {tunnel_radius!r}"
            )
        if not float(car_density) > 0:
            raise ParameterError(f"car_density: must be > 0 kg/m^3, got {car_density!r}")
        m0 = float(car_density) * math.pi * a**2
        kf = np.broadcast_to(np.asarray(k_f, dtype=float), (n,))
        k0 = float(k_ref) if k_ref is not None else float(np.mean(kf))
        if not (k0 > 0 and math.isfinite(k0)):
            raise ParameterError(f"k_ref: the reference stiffness k0 must be > 0 N/m, got {k0}")
        length = np.broadcast_to(np.asarray(car_length, dtype=float), (n,))
        mass_si = m0 * length if car_mass is None else np.broadcast_to(
            np.asarray(car_mass, dtype=float), (n,))
        half = length / (2 * a)
        mass = mass_si / (m0 * a)
        variant = _variant(model)
        if car_inertia is not None:
            inertia = np.broadcast_to(np.asarray(car_inertia, dtype=float) / (m0 * a**3), (n,))
        elif variant.rotary_inertia:
            inertia = nominal_inertia(half, mass)
        else:
            inertia = np.zeros(n)
        if k_eta is None:
            k_eta = variant.k_eta_si
        damp = math.sqrt(k0 * m0 * a)
        R = float(tunnel_radius)
        return cls(
            half_length=half,
            mass=mass,
            inertia=inertia,
            k_f=kf / k0,
            k_b=np.broadcast_to(np.asarray(k_b, dtype=float), (n,)) / k0,
            c_f=np.broadcast_to(np.asarray(c_f, dtype=float), (n,)) / damp,
            c_b=np.broadcast_to(np.asarray(c_b, dtype=float), (n,)) / damp,
            k_eta=np.broadcast_to(np.asarray(k_eta, dtype=float), (n - 1,)) / k0,
            k_alpha=np.broadcast_to(np.asarray(k_alpha, dtype=float), (n - 1,)) / (a**2 * k0),
            c_eta=np.broadcast_to(np.asarray(c_eta, dtype=float), (n - 1,)) / damp,
            c_alpha=np.broadcast_to(np.asarray(c_alpha, dtype=float), (n - 1,)) / (a**2 * damp),
            beta=beta,
            chi=(R**2 + a**2) / (R**2 - a**2),
            mu=float(fluid_density) / float(car_density),
            C_N=C_N,
            C_T=C_T,
            C_b=C_b,
            drag_damping=float(C_D) * math.sqrt(m0 / (k0 * a)),
            f_n=f_n,
            f_t=f_t,
            eps=eps,
            r_h=(R - a) / a,
            model=model,
            rigid_joints=rigid_joints,
            scales=Scales(car_radius=a, k_ref=k0, mass_per_length=m0),
        )
