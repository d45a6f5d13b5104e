"""What a model tells the plots and the infinite chain: how its mode shapes map to site
displacements (:class:`SiteMap`) and the transfer matrix of its repeating cell
(:class:`TransferCell`; :data:`NO_CELL` for a model without one)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, ClassVar, Generic, TypeVar

from pipeline.codes import FloatArray

if TYPE_CHECKING:
    from pipeline.model.base import Parameters

__all__ = ["NO_CELL", "NoCell", "SiteMap", "TransferCell"]

#: the parameters a cell is taken of (contravariant: a cell that takes any parameters, like
#: :data:`NO_CELL`, serves every model)
P_contra = TypeVar("P_contra", bound="Parameters", contravariant=True)


class SiteMap(ABC):
    """Mode shapes in the model's full DOFs -> site displacements (..., n_modes, N, 2).

    The last axis holds two values per site (the front and back end of a car); a model with
    one value per site repeats it. ``sign_rows`` selects the DOFs whose largest component the
    modal solve makes positive (a deterministic sign for plots and MACs).
    """

    sign_rows: ClassVar[slice] = slice(None)

    @abstractmethod
    def __call__(self, shapes: FloatArray) -> FloatArray:
        """(..., n_full, n_modes) shapes -> (..., n_modes, N, 2) site displacements."""


class TransferCell(ABC, Generic[P_contra]):
    """The repeating cell of a model's infinite chain at u = 0: its transfer matrix.

    ``dim``: size of the (symplectic) transfer matrix, d; the localization factor is the
    smallest positive Lyapunov exponent, (lambda_{d/2} - lambda_{d/2+1}) / 2 of the descending
    spectrum. ``properties``: the per-cell disorder names :meth:`matrices` takes (the order fixes
    the random streams of :func:`pipeline.localization.infinite_chain_gamma`).
    ``uniform_fields``: parameter fields whose spread along an ordered model rules out one
    periodic cell. The type parameter is the model's parameter class (what :meth:`nominal`
    takes).
    """

    dim: int = 0
    properties: tuple[str, ...] = ()
    uniform_fields: tuple[str, ...] = ()

    @abstractmethod
    def nominal(self, params: P_contra) -> dict[str, float]:
        """The nominal cell of a uniform ordered model (ValueError if it is not uniform)."""

    @abstractmethod
    def from_mapping(self, cell: Mapping[str, float]) -> dict[str, float]:
        """A nominal cell given as a mapping, checked (ValueError naming missing keys)."""

    @abstractmethod
    def matrices(self, nominal: Mapping[str, float], omega: FloatArray,
                 factors: Mapping[str, FloatArray]) -> FloatArray:
        """Transfer matrices (..., d, d) of perturbed cells.

        ``omega`` broadcasts against the factors; ``factors`` has an array (1 + delta) for
        every name in ``properties``, all of one shape.
        """

    def study_properties(self, properties: Sequence[str]) -> tuple[str, ...]:
        """The cell's disorder names for one study disorder entry (properties sharing a draw).

        Parameters
        ----------
        properties : sequence of str
            The entry's properties.

        Returns
        -------
        tuple of str
            Names of :attr:`properties` the entry's draw perturbs.
        """
        return tuple(properties)


class NoCell(TransferCell["Parameters"]):
    """The null cell of a model without an infinite chain: every use says so."""

    def _refuse(self) -> ValueError:
        return ValueError("this model declares no transfer-matrix cell, so it has no "
                          "infinite chain")

    def nominal(self, params: Parameters) -> dict[str, float]:
        raise self._refuse()

    def from_mapping(self, cell: Mapping[str, float]) -> dict[str, float]:
        raise self._refuse()

    def matrices(self, nominal: Mapping[str, float], omega: FloatArray,
                 factors: Mapping[str, FloatArray]) -> FloatArray:
        raise self._refuse()


NO_CELL: TransferCell[Parameters] = NoCell()
