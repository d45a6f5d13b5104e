"""A constraint imposed by a penalty, kept apart from the rest of the model.

Some models impose a constraint G q = 0 by stiff springs and dampers on the violation G q: the
penalty energy is 1/2 sum_j k_j (G q)_j^2 and its dissipation 1/2 sum_j c_j (G q')_j^2 (the LEB
train's rigid joints by its couplers' shear spring, ``rigid_joints=False``). Assembled into
K0 = K_soft + G^T diag(k) G, a penalty 10^9 times the soft terms rounds them away: the soft
information below eps k_j is lost in the sum itself, before any solve.

:class:`PenaltyForm` keeps the two apart: the soft parts (everything but the penalty), the
violation operator G with the penalty's stiffness and damping, and the coordinates
q = T z + S g, where the columns of T span the constrained motions (G T = 0) and S puts each
violation on its own coordinate (G S = I). In (z, g) the penalty is exactly
blockdiag(0, diag k) + lambda blockdiag(0, diag c): the soft parts W^T X W (W = [T S]) never
meet k, so P(lambda, u) x can be evaluated to rounding relative to its terms
(:mod:`pipeline.dynamics.penalty`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model.base import MatrixParts


@dataclass(frozen=True)
class PenaltyForm:
    """The parts of a penalty-constrained model, the penalty kept apart (batched over B).

    Attributes
    ----------
    soft : MatrixParts
        (B, n, n) each: every term but the penalty's spring and damper.
    G : numpy.ndarray
        (B, m, n) the constraint violation operator, one row per penalty spring.
    stiffness, damping : numpy.ndarray
        (B, m) the penalty springs k_j and dampers c_j on (G q)_j.
    T : numpy.ndarray
        (B, n, n - m) basis of the constrained motions, G T = 0.
    S : numpy.ndarray
        (B, n, m) G S = I: column j violates constraint j alone, by 1.
    """

    soft: MatrixParts
    G: FloatArray
    stiffness: FloatArray
    damping: FloatArray
    T: FloatArray
    S: FloatArray

    @property
    def W(self) -> FloatArray:
        """The coordinate change q = W (z, g), W = [T S] (B, n, n)."""
        return np.concatenate([self.T, self.S], axis=-1)

    def reduced(self) -> MatrixParts:
        """The soft parts in the (z, g) coordinates, W^T X W (the penalty is not in them).

        Returns
        -------
        MatrixParts
            (B, n, n) each; the z coordinates first, the m violations g last.
        """
        return self.soft.project(self.W)

    def full(self) -> MatrixParts:
        """The assembled parts in the full DOFs: the soft parts plus G^T diag(k or c) G.

        Returns
        -------
        MatrixParts
            (B, n, n) each (rounded as any assembly: the soft terms lose digits to k).
        """
        Gt = np.swapaxes(self.G, -1, -2)
        s = self.soft
        return MatrixParts(s.M, s.C0 + Gt @ (self.damping[..., None] * self.G), s.C1,
                           s.K0 + Gt @ (self.stiffness[..., None] * self.G), s.K2)


__all__ = ["PenaltyForm"]
