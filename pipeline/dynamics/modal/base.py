"""What every modal method returns and implements: :class:`ModalResult` and
:class:`ModalMethod` (the table of methods is in :mod:`pipeline.dynamics.modal`)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from pipeline.codes import FloatArray
from pipeline.dynamics.system import System


@dataclass(frozen=True)
class ModalResult:
    """Undamped modes at u = 0, lowest first.

    ``omega`` (..., n_modes): dimensionless circular frequencies. ``shapes`` (..., n, n_modes):
    mass-normalised (phi^T M phi = 1 with the full mass matrix), in the model's full DOF order
    (a train: (y_1, alpha_1, ...), n = 2N). ``end_displacements`` (..., n_modes, N, 2): the
    model's site displacements (a train: the front and back car-end displacements
    y_j - l_j alpha_j and y_j + l_j alpha_j, the paper's Figs 6-13). ``reduced`` (..., r,
    n_modes): the same shapes in the solver's DOFs (a rigid-joint train: its N + 1 joint
    displacements; without a constraint the shapes themselves). ``method``: the method that
    solved them ("dense" or "banded"). Leading axis (B,) present for a batch, absent for a
    single parameter set.
    """

    omega: FloatArray
    shapes: FloatArray
    end_displacements: FloatArray
    reduced: FloatArray | None = field(default=None, repr=False)
    method: str = ""

    def member(self, i: int) -> ModalResult:
        """Member ``i`` of a batch result, without the batch axis.

        Parameters
        ----------
        i : int
            The member.

        Returns
        -------
        ModalResult
        """
        return replace(self, omega=self.omega[i], shapes=self.shapes[i],
                       end_displacements=self.end_displacements[i],
                       reduced=None if self.reduced is None else self.reduced[i])


def sign_of(shapes: FloatArray, rows: slice) -> FloatArray:
    """The sign (..., 1, n_modes) that makes the largest component among ``rows`` (a train:
    the lateral y_j) of each mode positive (deterministic plots and MAC signs).

    Parameters
    ----------
    shapes : numpy.ndarray
        (..., n, n_modes) mode shapes.
    rows : slice
        The rows that decide the sign.

    Returns
    -------
    numpy.ndarray
        +1 or -1 per mode, broadcastable against ``shapes``.
    """
    y = shapes[..., rows, :]
    idx = np.argmax(np.abs(y), axis=-2)
    pick = np.take_along_axis(y, idx[..., None, :], axis=-2)
    return np.where(pick < 0, -1.0, 1.0)


class ModalMethod(ABC):
    """A way to the lowest modes at u = 0 of a :class:`~pipeline.dynamics.system.System`.

    A subclass names itself (``name``, its key in :data:`pipeline.dynamics.modal.METHODS`),
    says whether ``"auto"`` should pick it for a system (:meth:`suits`) and solves
    (:meth:`solve`, results with the batch axis; the front door drops it for one train).
    """

    name: ClassVar[str]

    @classmethod
    def suits(cls, system: System, n_modes: int | None) -> bool:
        """Whether ``"auto"`` picks this method for the system (default: never).

        Parameters
        ----------
        system : System
            The trains.
        n_modes : int or None
            The modes asked for (None: all).

        Returns
        -------
        bool
        """
        return False

    @abstractmethod
    def solve(self, system: System, n_modes: int | None) -> ModalResult:
        """The lowest ``n_modes`` modes of every member.

        Parameters
        ----------
        system : System
            The trains.
        n_modes : int or None
            How many (None: all of the solver's DOFs).

        Returns
        -------
        ModalResult
            With the batch axis.
        """


__all__ = ["ModalMethod", "ModalResult", "sign_of"]
