"""The dense modal method: K phi = omega^2 M phi of the solver's parts by batched ``eigh``
(O(n^3) per member), with a constraint solved in its reduced coordinates and the shapes mapped
back to the full DOFs by q = T w."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from pipeline.codes import FloatArray
from pipeline.dynamics.modal.base import ModalMethod, ModalResult, sign_of
from pipeline.dynamics.system import System


def symmetric_modes(M: FloatArray, K: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Batched K v = w^2 M v for SPD M.

    Parameters
    ----------
    M, K
        (..., n, n) symmetric matrices, M positive definite.

    Returns
    -------
    (ndarray, ndarray)
        omega^2 (..., n) ascending and the M-normalised vectors (..., n, n) as columns.
    """
    L = np.linalg.cholesky(M)
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    Linv = np.linalg.solve(L, eye)
    A = Linv @ K @ np.swapaxes(Linv, -1, -2)
    A = 0.5 * (A + np.swapaxes(A, -1, -2))
    w2, psi = np.linalg.eigh(A)
    return w2, np.swapaxes(Linv, -1, -2) @ psi


class DenseModal(ModalMethod):
    """Batched ``eigh`` of the solver's dense parts (every model; the default up to
    :data:`pipeline.dynamics.modal.banded.DENSE_MAX_DOF` solver DOFs)."""

    name: ClassVar[str] = "dense"

    @classmethod
    def suits(cls, system: System, n_modes: int | None) -> bool:
        """Always: the fallback of ``"auto"``."""
        return True

    def solve(self, system: System, n_modes: int | None) -> ModalResult:
        """The lowest ``n_modes`` modes (all with None) of every member, batch axis first.

        Parameters
        ----------
        system : System
            The trains.
        n_modes : int or None
            How many.

        Returns
        -------
        ModalResult
        """
        parts, T = system.parts, system.T
        w2, reduced = symmetric_modes(parts.M, parts.K0)
        vec = reduced if T is None else T @ reduced
        k = w2.shape[-1] if n_modes is None else min(int(n_modes), w2.shape[-1])
        w2, vec, reduced = w2[..., :k], vec[..., :k], reduced[..., :k]
        omega = np.sqrt(np.clip(w2, 0.0, None))
        sites = system.sites
        if sites is None:  # matrix parts alone: no sites to map to
            sign = sign_of(vec, slice(None))
            vec = vec * sign
            ends = np.empty(vec.shape[:-2] + (k, 0, 2))
        else:
            sign = sign_of(vec, sites.sign_rows)
            vec = vec * sign
            ends = sites(vec)
        return ModalResult(omega, vec, ends, vec if T is None else reduced * sign, self.name)


__all__ = ["DenseModal", "symmetric_modes"]
