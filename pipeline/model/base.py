"""The model interface: what a model plug-in declares, and the batch and matrix containers every
model shares.

A model (:class:`Model`) is one file in :mod:`pipeline.model` and one line of
:data:`pipeline.model.MODELS`, the registry that maps the study's ``[model] preset`` to it. It
declares

- its parameter dataclass (:class:`Parameters`): per-site fields (one value per car or mass,
  ``SITE_FIELDS``), per-coupler fields (``COUPLER_FIELDS``), scalars (``SCALAR_FIELDS``), its
  own validation, ``replace``, ``as_dict``/``from_dict`` and a ``model`` field naming its preset;
- how a study builds it: :meth:`Model.build` from the preset (and SI values ``si_keys``), the
  disorder properties (``site_properties``, ``coupler_properties``), the factors a property's
  factor also scales (``linked_factors``: mass disorder scales the yaw inertia of a car), the
  options of ``[model]`` it takes (``options``), the fields it does not use for a given
  parameter set (:meth:`Model.unused_fields`);
- its matrices as polynomials in the flow speed u, ``M``, ``C0 + u C1``, ``K0 + u^2 K2``
  (:meth:`Model.assemble`, in the full DOFs), and the basis of a constraint the solvers impose
  (:meth:`Model.basis`, e.g. the LEB train's rigid joints), hence the degrees of freedom the
  solvers see (:meth:`Model.n_dof`); optionally a constraint it imposes by a stiff penalty,
  kept apart from the soft terms (:meth:`Model.penalty_form`, the LEB train's shear coupler);
- whether it has flow (``has_flow``): a model without flow has no critical speed and no loci;
- how a mode shape maps to site displacements (:meth:`Model.site_map`): (..., n_modes, N, 2),
  two values per site (a car's front and back end), the store's ``mode_shape`` layout;
- optionally the transfer-matrix cell of its infinite chain (``cell``, a
  :class:`TransferCell`; :data:`NO_CELL` when it has none).

Everything outside the model files asks the model (``pipeline.model.model_of(params)`` or
``MODELS[preset]``) instead of testing preset names.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Never, Protocol, Self, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import JSON, FloatArray
from pipeline.model.cells import NO_CELL, NoCell, SiteMap, TransferCell
from pipeline.model.parameters import ParameterError

if TYPE_CHECKING:
    from pipeline.model.penalty import PenaltyForm

_EMPTY: Mapping[str, Never] = MappingProxyType({})


def _same(a: JSON, b: JSON) -> bool:
    """Shared values equal (NaN equal to NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


class Parameters(Protocol):
    """What the parameter dataclass of every model offers.

    ``model`` names the preset the parameters belong to (the registry key); the field lists say
    which fields hold one value per site (length N), per coupler (N - 1) or one scalar.
    """

    SITE_FIELDS: ClassVar[tuple[str, ...]]
    COUPLER_FIELDS: ClassVar[tuple[str, ...]]
    SCALAR_FIELDS: ClassVar[tuple[str, ...]]

    @property
    def model(self) -> str: ...

    @property
    def n_sites(self) -> int: ...

    def replace(self, **changes: Any) -> Self: ...

    def as_dict(self) -> dict[str, JSON]: ...


P = TypeVar("P", bound=Parameters)
#: the parameters of a batch (covariant: a batch of trains is a batch of parameter sets)
P_co = TypeVar("P_co", bound=Parameters, covariant=True)


@dataclass(frozen=True)
class TrainBatch(Generic[P_co]):
    """B realizations of one model: per-site fields (B, N), per-coupler fields (B, N - 1).

    Scalars and options (the model, ``rigid_joints``, ...) come from ``base`` and are shared
    by all members.
    """

    base: P_co
    arrays: dict[str, FloatArray]

    @classmethod
    def from_parameters(cls: type[TrainBatch[P]], params: P) -> TrainBatch[P]:
        """A batch of one.

        Parameters
        ----------
        params : Parameters
            The model's parameters.

        Returns
        -------
        TrainBatch
            Every per-site and per-coupler field with a leading axis of length 1.
        """
        fields = params.SITE_FIELDS + params.COUPLER_FIELDS
        return cls(params, {k: np.asarray(getattr(params, k))[None, :] for k in fields})

    @classmethod
    def stack(cls: type[TrainBatch[P]], members: Sequence[P]) -> TrainBatch[P]:
        """The batch of ``members``, which must share their scalars and options.

        Parameters
        ----------
        members : sequence of Parameters
            Parameters of one model with the same number of sites and the same scalars
            (eps, beta, ...), options (model, rigid joints) and SI scales.

        Returns
        -------
        TrainBatch
            Per-site and per-coupler fields stacked along a leading axis; the scalars and
            options those of every member (the batch keeps one copy).

        Raises
        ------
        ParameterError
            When ``members`` is empty, or a member's shared fields differ from the first's
            (the batch would silently give every member the first one's).
        """
        if not members:
            raise ParameterError("TrainBatch.stack: no members")
        first = members[0]
        fields = first.SITE_FIELDS + first.COUPLER_FIELDS
        shared = {k: v for k, v in first.as_dict().items() if k not in fields}
        for i, p in enumerate(members[1:], start=1):
            other = p.as_dict()
            bad = sorted(k for k, v in shared.items() if not _same(v, other.get(k)))
            bad += sorted(k for k in other if k not in shared and k not in fields)
            if bad:
                raise ParameterError(
                    f"TrainBatch.stack: member {i} differs from member 0 in the shared "
                    f"field(s) {', '.join(bad)} (" + "; ".join(
                        f"{k}: {shared.get(k)!r} vs {other.get(k)!r}" for k in bad[:3])
                    + "); a batch holds one value of each: stack trains that share them")
        return cls(first, {k: np.stack([getattr(p, k) for p in members]) for k in fields})

    @property
    def size(self) -> int:
        return int(next(iter(self.arrays.values())).shape[0])

    @property
    def n_sites(self) -> int:
        return self.base.n_sites

    @property
    def n_cars(self) -> int:
        return self.base.n_sites

    def member(self, i: int) -> P_co:
        """Member ``i`` as validated parameters.

        Parameters
        ----------
        i : int
            The member's index along the batch axis, 0 .. B - 1.

        Returns
        -------
        Parameters
            ``base`` with member ``i``'s per-site and per-coupler fields (re-validated).
        """
        out: P_co = self.base.replace(**{k: v[i] for k, v in self.arrays.items()})
        return out

    def __getattr__(self, name: str) -> FloatArray:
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

    def at(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(M, C, K) at speed(s) u; u scalar or broadcastable against the batch axis.

        Parameters
        ----------
        u : array_like
            Dimensionless speed: a scalar, or speeds broadcasting against the batch axis.

        Returns
        -------
        M, C, K : FloatArray
            The matrices, of the broadcast shape (..., n, n); M is a broadcast view.
        """
        ua = np.asarray(u, dtype=float)
        uu = ua.reshape(ua.shape + (1, 1)) if ua.ndim else ua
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


class Model(ABC, Generic[P]):
    """A model plug-in (see the module docstring for what it declares).

    Attributes
    ----------
    name : str
        The preset name (``[model] preset``, the parameters' ``model`` field).
    description : str
        One line for messages and attrs.
    parameters : type
        The parameter dataclass.
    has_flow : bool
        The matrices depend on the flow speed u (critical speed and loci make sense).
    noun, site_noun : str
        What the model and one of its sites are called in messages ("train", "car").
    shape_text : str
        How a mode shape's site displacements are drawn (figure captions).
    site_properties, coupler_properties : tuple of str
        Fields a study may disorder, per site and per coupler.
    linked_factors : mapping
        property -> fields whose factor is multiplied by the property's factor.
    si_keys : tuple of str
        Keys of ``[model.si]`` (none: the model takes no SI values).
    options : tuple of str
        Options of ``[model]`` besides preset, n_cars, si and dimensionless it takes.
    descriptions : mapping
        field -> description (units and scaling), for store attrs.
    store_attrs : mapping
        Store variable or coordinate name -> the ``long_name`` this model gives it instead of
        the schema's (the train's wording).
    paper_values : mapping
        field -> the value of the paper's reference model that case studies compare against
        (inf: the field is replaced by a constraint, e.g. rigid joints).
    cell : TransferCell
        The infinite chain's cell, or :data:`NO_CELL`.
    banded : bool
        The model has the O(N) banded assembly of :mod:`pipeline.model.banded` (the trains),
        which the long-train solvers use.
    """

    name: str
    description: str
    parameters: type[P]
    has_flow: bool = False
    noun: str = "model"
    site_noun: str = "site"
    shape_text: str = ("each site a level segment at its displacement (a site's two values are "
                       "equal)")
    site_properties: tuple[str, ...] = ()
    coupler_properties: tuple[str, ...] = ()
    linked_factors: Mapping[str, tuple[str, ...]] = _EMPTY
    si_keys: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    descriptions: Mapping[str, str] = _EMPTY
    store_attrs: Mapping[str, str] = _EMPTY
    paper_values: Mapping[str, float] = _EMPTY
    cell: TransferCell[P] = NO_CELL
    banded: bool = False

    # ------------------------------------------------------------------ fields
    @property
    def site_fields(self) -> tuple[str, ...]:
        """Fields with one value per site."""
        return self.parameters.SITE_FIELDS

    @property
    def coupler_fields(self) -> tuple[str, ...]:
        """Fields with one value per coupler."""
        return self.parameters.COUPLER_FIELDS

    @property
    def scalar_fields(self) -> tuple[str, ...]:
        """Scalar fields."""
        return self.parameters.SCALAR_FIELDS

    @property
    def fields(self) -> tuple[str, ...]:
        """Every dimensionless field: the keys of ``[model.dimensionless]``."""
        return self.site_fields + self.coupler_fields + self.scalar_fields

    # ------------------------------------------------------------------ building
    @abstractmethod
    def build(self, n_sites: int, *, si: Mapping[str, Any] | None = None,
              rigid_joints: bool | None = None) -> P:
        """The ordered model of a study: its preset, or rebuilt from SI values.

        Parameters
        ----------
        n_sites : int
            Number of sites (the study's ``n_cars``).
        si : mapping or None
            Values of :attr:`si_keys` (SI units); None or empty: the preset.
        rigid_joints : bool or None
            The ``rigid_joints`` option (None: the model's default).

        Returns
        -------
        Parameters
            Validated parameters (``ParameterError`` names the field otherwise).
        """

    def unused_fields(self, params: P) -> Mapping[str, str]:
        """Fields these parameters do not use: field -> why (for disorder messages).

        Parameters
        ----------
        params : Parameters
            The ordered model.

        Returns
        -------
        mapping
            Empty when every field is used.
        """
        return _EMPTY

    # ------------------------------------------------------------------ matrices
    @abstractmethod
    def assemble(self, batch: TrainBatch[P]) -> MatrixParts:
        """The matrix parts in the full DOFs, as the solvers' form uses them.

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        MatrixParts
            (B, n, n) each; terms that a constraint makes vanish may be left out.
        """

    def full_parts(self, batch: TrainBatch[P]) -> MatrixParts:
        """Every term in the full DOFs, constraints not imposed (default: :meth:`assemble`).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        MatrixParts
            (B, n, n) each.
        """
        return self.assemble(batch)

    def basis(self, batch: TrainBatch[P]) -> FloatArray | None:
        """Basis T of the constraint the solvers impose, q = T w (None: no constraint).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        numpy.ndarray or None
            (B, n, r), or None.
        """
        return None

    def penalty_form(self, batch: TrainBatch[P]) -> PenaltyForm | None:
        """The parts with a penalty-imposed constraint kept apart (None: the model has none).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        PenaltyForm or None
            Its soft parts, penalty and (z, g) coordinates (:mod:`pipeline.model.penalty`);
            ``full()`` of it equals :meth:`assemble` up to rounding.
        """
        return None

    def solver_parts(self, batch: TrainBatch[P]) -> tuple[MatrixParts, FloatArray | None]:
        """The parts the solvers use and the constraint basis (None without one).

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        tuple
            (parts, T): :meth:`assemble` projected on T = :meth:`basis` when there is one.
        """
        parts = self.assemble(batch)
        T = self.basis(batch)
        return (parts, None) if T is None else (parts.project(T), T)

    @abstractmethod
    def n_dof(self, params: P) -> int:
        """Degrees of freedom the solvers see (after the constraint).

        Parameters
        ----------
        params : P
            The model's parameters.

        Returns
        -------
        int
            The number of DOFs (the train: N + 1 with rigid joints, else 2N).
        """

    @abstractmethod
    def site_map(self, batch: TrainBatch[P]) -> SiteMap:
        """How the batch's mode shapes map to site displacements.

        Parameters
        ----------
        batch : TrainBatch
            The realizations.

        Returns
        -------
        SiteMap
            Maps (..., n_full, n_modes) shapes to (..., n_modes, N, 2) displacements.
        """

    def u_to_kmh(self, params: P, u: ArrayLike) -> FloatArray:
        """Dimensionless flow speed to km/h (NaN for a model without an SI speed scale).

        Parameters
        ----------
        params : Parameters
            The ordered model (its scales).
        u : array_like
            Dimensionless speeds.

        Returns
        -------
        numpy.ndarray
            km/h, the shape of ``u``.
        """
        return np.full(np.shape(u), np.nan)


__all__ = ["NO_CELL", "MatrixParts", "Model", "NoCell", "P", "Parameters", "SiteMap",
           "TrainBatch", "TransferCell"]
