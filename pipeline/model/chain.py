"""Pierre's mono-coupled chain as a model: N masses m_j on grounded springs k_j, neighbours
joined by coupling springs k_c,j; one DOF (the displacement x_j) per site, no flow.

    M = diag(m_j),   K0[j, j] = k_j + k_c,j-1 + k_c,j,   K0[j, j+1] = K0[j+1, j] = -k_c,j

(free ends: k_c,0 = k_c,N = 0); C0 = C1 = K2 = 0. The preset ``chain`` has unit masses and
unit ground springs, k = m = 1, and a coupling k_c = R (default 1; a study sets it with
``model.dimensionless.k_c``), so Omega^2 = omega^2 m / k = omega^2 and the ordered chain's pass
band is 1 <= omega^2 <= 1 + 4R, omega_n^2 = 1 + 2R (1 - cos(n pi / N)), n = 0 .. N - 1; inside
it 2 cos(theta) = (1 + 2R - omega^2) / R.

Disorder (through the study's machinery, one factor per site or coupler): ``mass`` and ``k``
per site, ``k_c`` per coupler. A study's keys count the chain's sites as cars: ``n_cars`` is N,
a local entry's ``car`` is the site; there are no SI values and no rigid joints.

Mode shapes are stored in the train's layout (realization, mode, car, end): both "ends" of a
site hold x_j, so the car amplitude of the localization measures, max(|front|, |back|), is
|x_j| and the report draws each site as a level segment.

Infinite chain: the 2 x 2 transfer matrix of a site and the coupler behind it, with the state
(x_j, S_{j-1}) (S_j = k_c,j (x_{j+1} - x_j), the coupler force): site j's equation
(k_j - omega^2 m_j) x_j = S_j - S_{j-1} and the coupler's compliance give

    T_j = [[1 + D_j / k_c,j, 1 / k_c,j], [D_j, 1]],   D_j = k_j - omega^2 m_j,   det T_j = 1,

whose trace is that of the mono-coupled transfer matrix (1 + delta_j + 2R - Omega^2) / R of
:func:`pipeline.localization.mono_coupled_transfer` for m = 1, k = 1 + delta_j, k_c = R; the
localization factor is its positive Lyapunov exponent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import JSON, FloatArray
from pipeline.model.base import MatrixParts, Model, SiteMap, TrainBatch, TransferCell
from pipeline.model.parameters import ParameterError, fields_equal

#: field -> (lowest allowed value, lowest included); no upper bound.
_RANGES: dict[str, tuple[float, bool]] = {"mass": (0.0, False), "k": (0.0, True),
                                          "k_c": (0.0, False)}

DESCRIPTIONS: dict[str, str] = {
    "mass": "site mass m_j / m (dimensionless; 1 for the preset)",
    "k": "grounded spring k_j / k (dimensionless; 1 for the preset)",
    "k_c": "coupling spring k_c,j / k between sites j and j + 1 (dimensionless; R for the "
           "preset)",
}


def _values(name: str, value: ArrayLike, n: int, what: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: must be numeric, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name}: expected length {n} (one per {what}), got shape "
                             f"{arr.shape}")
    lo, inclusive = _RANGES[name]
    allowed = f"{'[' if inclusive else '('}{lo:g}, inf)"
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name}: must be finite (no NaN or inf); allowed range {allowed}")
    bad = arr < lo if inclusive else arr <= lo
    if np.any(bad):
        idx = np.flatnonzero(bad)[:3]
        raise ParameterError(f"{name}: value {arr[idx].tolist()} at index {idx.tolist()} "
                             f"outside the allowed range {allowed}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ChainParameters:
    """A mono-coupled chain of N sites: ``mass`` and ``k`` per site (N), ``k_c`` per coupler
    (N - 1, coupler j joins sites j and j + 1); dimensionless (by m and k of the preset)."""

    mass: FloatArray
    k: FloatArray
    k_c: FloatArray
    model: Literal["chain"] = "chain"

    SITE_FIELDS: ClassVar[tuple[str, ...]] = ("mass", "k")
    COUPLER_FIELDS: ClassVar[tuple[str, ...]] = ("k_c",)
    SCALAR_FIELDS: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        n = np.atleast_1d(np.asarray(self.mass, dtype=float)).size
        if n < 2:
            raise ParameterError(f"mass: a chain needs n_cars >= 2 sites, got {n}")
        for name in self.SITE_FIELDS:
            object.__setattr__(self, name, _values(name, getattr(self, name), n, "site"))
        for name in self.COUPLER_FIELDS:
            object.__setattr__(self, name, _values(name, getattr(self, name), n - 1,
                                                   "coupler"))
        if self.model != "chain":
            raise ParameterError(f"model: must be 'chain', got {self.model!r}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ChainParameters):
            return NotImplemented
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_sites(self) -> int:
        return int(self.mass.size)

    @property
    def n_cars(self) -> int:
        """Sites, under the study's name for them."""
        return self.n_sites

    @property
    def n_dof(self) -> int:
        return self.n_sites

    def replace(self, **changes: Any) -> ChainParameters:
        """``dataclasses.replace`` (re-validates).

        Parameters
        ----------
        **changes : Any
            Field name -> new value (``mass``, ``k``: one per site; ``k_c``: one per coupler).

        Returns
        -------
        ChainParameters
            A new, validated chain.

        Raises
        ------
        ParameterError
            For a value of the wrong length or outside its range.
        """
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, JSON]:
        """Plain JSON-able dict of all fields.

        Returns
        -------
        dict[str, JSON]
            Field name -> value, arrays as lists; the input of `from_dict`.
        """
        return {f.name: (v.tolist() if isinstance(v := getattr(self, f.name), np.ndarray)
                         else v) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ChainParameters:
        """A chain from its :meth:`as_dict` form.

        Parameters
        ----------
        data : Mapping[str, Any]
            Field name -> value.

        Returns
        -------
        ChainParameters
            The validated chain.

        Raises
        ------
        ParameterError
            For a value of the wrong length or outside its range.
        """
        return cls(**dict(data))

    @classmethod
    def uniform(cls, n_sites: int, coupling: float = 1.0) -> ChainParameters:
        """The preset: unit masses on unit ground springs, coupling springs k_c = R.

        Parameters
        ----------
        n_sites : int
            N, at least 2.
        coupling : float, default 1.0
            R = k_c / k.

        Returns
        -------
        ChainParameters
            mass = k = 1 on every site, k_c = R on every coupler.

        Raises
        ------
        ParameterError
            For ``n_sites`` < 2.
        """
        if int(n_sites) < 2:
            raise ParameterError(f"n_cars: a chain needs >= 2 sites, got {n_sites}")
        n = int(n_sites)
        return cls(mass=np.ones(n), k=np.ones(n), k_c=np.full(n - 1, float(coupling)))


@dataclass(frozen=True)
class SiteValues(SiteMap):
    """One value per site: both "ends" of site j hold x_j."""

    sign_rows: ClassVar[slice] = slice(None)

    def __call__(self, shapes: FloatArray) -> FloatArray:
        x = np.swapaxes(shapes, -1, -2)
        return np.stack([x, x], axis=-1)


class ChainCell(TransferCell[ChainParameters]):
    """A site and the coupler behind it, 2 x 2 (module docstring); disorder names ``mass``,
    ``k`` (the site) and ``k_c`` (its coupler)."""

    dim = 2
    properties = ("mass", "k", "k_c")
    uniform_fields = ("mass", "k", "k_c")

    def nominal(self, params: ChainParameters) -> dict[str, float]:
        """The nominal cell of a uniform ordered chain.

        Parameters
        ----------
        params : ChainParameters
            The ordered chain.

        Returns
        -------
        dict[str, float]
            ``mass``, ``k``, ``k_c`` of the first site and coupler.

        Raises
        ------
        ValueError
            If ``mass``, ``k`` or ``k_c`` varies along the chain (relative tolerance 1e-12).
        """
        for name in self.uniform_fields:
            v = np.asarray(getattr(params, name))
            if not np.allclose(v, v[0], rtol=1e-12, atol=0.0):
                raise ValueError(f"{name}: the infinite chain repeats one nominal cell; pass "
                                 f"an ordered (uniform) chain, got {v.min():g} to {v.max():g}")
        return {name: float(np.asarray(getattr(params, name))[0]) for name in self.properties}

    def from_mapping(self, cell: Mapping[str, float]) -> dict[str, float]:
        """A nominal cell given as a mapping, checked.

        Parameters
        ----------
        cell : Mapping[str, float]
            Must hold ``mass``, ``k`` and ``k_c``; other keys are ignored.

        Returns
        -------
        dict[str, float]
            The three values as floats.

        Raises
        ------
        ValueError
            Naming the missing keys.
        """
        missing = [k for k in self.properties if k not in cell]
        if missing:
            raise ValueError(f"nominal cell: missing keys {missing}")
        return {k: float(cell[k]) for k in self.properties}

    def matrices(self, nominal: Mapping[str, float], omega: FloatArray,
                 factors: Mapping[str, FloatArray]) -> FloatArray:
        """Transfer matrices T = [[1 + D/k_c, 1/k_c], [D, 1]], D = k - omega^2 m.

        Parameters
        ----------
        nominal : Mapping[str, float]
            The nominal cell (``mass``, ``k``, ``k_c``).
        omega : FloatArray
            Angular frequencies (dimensionless), broadcasting against the factors.
        factors : Mapping[str, FloatArray]
            ``mass``, ``k`` and ``k_c`` -> factor 1 + delta.

        Returns
        -------
        FloatArray
            Shape (broadcast shape) + (2, 2), acting on (x_j, S_{j-1}).
        """
        d = nominal["k"] * factors["k"] - np.asarray(omega) ** 2 * nominal["mass"] * factors[
            "mass"]
        kc = nominal["k_c"] * factors["k_c"]
        d, kc = np.broadcast_arrays(d, kc)
        T = np.empty(d.shape + (2, 2))
        T[..., 0, 0] = 1.0 + d / kc
        T[..., 0, 1] = 1.0 / kc
        T[..., 1, 0] = d
        T[..., 1, 1] = 1.0
        return T


class ChainModel(Model[ChainParameters]):
    """Pierre's mono-coupled chain (module docstring)."""

    name = "chain"
    description = "Pierre's mono-coupled chain of masses on grounded springs"
    parameters = ChainParameters
    has_flow = False
    noun = "chain"
    site_noun = "site"
    shape_text = "each site a level segment at its displacement x_j (both ends hold x_j)"
    site_properties = ("mass", "k")
    coupler_properties = ("k_c",)
    descriptions: Mapping[str, str] = MappingProxyType(DESCRIPTIONS)
    store_attrs: Mapping[str, str] = MappingProxyType({
        "mode_shape": "site displacements x_j of the mass-normalised mode at u = 0, stored "
                      "under both ends (dimensionless)",
        "ordered_mode_shape": "ordered chain: site displacements x_j of the mode (both ends)",
        "end": "both ends of a site hold its displacement x_j (one value per site)",
    })
    cell = ChainCell()

    def build(self, n_sites: int, *, si: Mapping[str, Any] | None = None,
              rigid_joints: bool | None = None) -> ChainParameters:
        """The ordered chain of a study: the preset (``ChainParameters.uniform``).

        Parameters
        ----------
        n_sites : int
            N, at least 2.
        si : Mapping[str, Any] or None, default None
            Must be empty or None: the chain takes no SI values.
        rigid_joints : bool or None, default None
            Ignored (the chain has no joints).

        Returns
        -------
        ChainParameters
            The preset with R = 1; a study sets k_c with ``[model.dimensionless]``.

        Raises
        ------
        ParameterError
            For SI values or ``n_sites`` < 2.
        """
        if si:
            raise ParameterError(f"si: the chain takes no SI values, got {sorted(si)}")
        return ChainParameters.uniform(n_sites)

    def assemble(self, batch: TrainBatch[ChainParameters]) -> MatrixParts:
        """The matrix parts: M = diag(m), the tridiagonal K0, C0 = C1 = K2 = 0.

        Parameters
        ----------
        batch : TrainBatch
            The realizations (``mass``, ``k`` (B, N), ``k_c`` (B, N - 1)).

        Returns
        -------
        MatrixParts
            (B, N, N) each.
        """
        a = batch.arrays
        m, k, kc = a["mass"], a["k"], a["k_c"]
        B, N = m.shape
        j = np.arange(N)
        M = np.zeros((B, N, N))
        M[:, j, j] = m
        K0 = np.zeros((B, N, N))
        K0[:, j, j] = k
        K0[:, j[:-1], j[:-1]] += kc
        K0[:, j[1:], j[1:]] += kc
        K0[:, j[:-1], j[1:]] = -kc
        K0[:, j[1:], j[:-1]] = -kc
        zero = np.zeros((B, N, N))
        return MatrixParts(M, zero, zero.copy(), K0, zero.copy())

    def n_dof(self, params: ChainParameters) -> int:
        """Degrees of freedom: one displacement per site.

        Parameters
        ----------
        params : ChainParameters
            The chain.

        Returns
        -------
        int
            N.
        """
        return params.n_sites

    def site_map(self, batch: TrainBatch[ChainParameters]) -> SiteMap:
        """One value per site, stored under both ends.

        Parameters
        ----------
        batch : TrainBatch
            The realizations (unused).

        Returns
        -------
        SiteMap
            A `SiteValues`.
        """
        return SiteValues()


CHAIN = ChainModel()


def band_theta(omega2: ArrayLike, coupling: float) -> FloatArray:
    """Wave number theta (radians) of the ordered chain at Omega^2 inside its pass band:
    2 cos(theta) = (1 + 2R - Omega^2) / R (NaN outside the band).

    Parameters
    ----------
    omega2 : ArrayLike
        Squared (dimensionless) frequencies Omega^2, any shape.
    coupling : float
        The coupling ratio R = k_c / k (> 0).

    Returns
    -------
    FloatArray
        theta in [0, pi], the shape of ``omega2``; NaN where Omega^2 lies outside the pass band
        1 <= Omega^2 <= 1 + 4R.
    """
    c = (1.0 + 2.0 * coupling - np.asarray(omega2, dtype=float)) / (2.0 * coupling)
    with np.errstate(invalid="ignore"):
        return np.asarray(np.where(np.abs(c) <= 1.0, np.arccos(np.clip(c, -1, 1)), math.nan))


__all__ = ["CHAIN", "DESCRIPTIONS", "ChainCell", "ChainModel", "ChainParameters", "SiteValues",
           "band_theta"]
