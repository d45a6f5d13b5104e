"""The system the solvers take: a batch of trains (any model's parameter sets) and its
matrices, each assembled once, when first asked for.

Every solver front door (:func:`pipeline.dynamics.modal_analysis`,
:func:`pipeline.dynamics.critical_speed`) turns its argument into a :class:`System` by
:meth:`System.of`: one train (a batch of one whose results drop the batch axis), a
:class:`~pipeline.model.TrainBatch`, a sequence of parameter sets, or a system already built
(the study kernel builds one per block and hands the same one to the modal solve, the
critical-speed search and the guards, so a block's matrices are assembled once). A system can
also be given directly by its matrix parts (:meth:`System.from_parts`: hand-built reference
problems with no train behind them).

What a system holds, each computed on first use:

- ``full``: the parts in the model's full DOFs (their mass matrix weighs the MACs);
- ``parts``, ``T``: the solvers' dense parts, ``full`` projected on the model's constraint
  basis T when it has one (a train's rigid joints), and T;
- ``banded``: the solvers' parts in band storage, for a model with a banded assembly;
- ``penalty``: the model's penalty form (a constraint imposed by stiff springs, kept apart),
  or None.

A long train (a banded model with more than :data:`LONG_CARS` sites) is assembled banded, in
O(N), and its dense forms (``full``, ``parts``) are the band's, so that its modes, its
critical speed and the guards that check them all see one assembly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TypeAlias, cast

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model.banded import BandedParts, assemble_banded, solver_parts_banded
from pipeline.model.base import MatrixParts, Model, Parameters, SiteMap, TrainBatch
from pipeline.model.parameters import TrainParameters
from pipeline.model.penalty import PenaltyForm
from pipeline.model.registry import model_of

#: trains (banded models) with more sites than this are assembled banded (O(N)); their dense
#: parts are the band's
LONG_CARS = 96

#: what the front doors take: one parameter set, a batch, a sequence of parameter sets, or a
#: system already built
Trains: TypeAlias = "Parameters | TrainBatch[Parameters] | Sequence[Parameters] | System"


@dataclass(frozen=True, eq=False)
class System:
    """A batch of parameter sets of one model and their matrices (each built on first use).

    Parameters
    ----------
    batch : TrainBatch or None
        The realizations (None for a system given by its matrix parts alone).
    single : bool
        Built from one parameter set: the front doors' results drop the batch axis.
    given : MatrixParts or None
        The matrix parts of a system without a train (:meth:`from_parts`).
    """

    batch: TrainBatch[Parameters] | None
    single: bool = False
    given: MatrixParts | None = None

    # ------------------------------------------------------------------ building
    @classmethod
    def of(cls, trains: Trains) -> System:
        """The system of a front door's argument.

        Parameters
        ----------
        trains : Parameters, TrainBatch, sequence of Parameters or System
            One train (a batch of one, ``single``), a batch, parameter sets sharing their
            scalars and options (stacked, :meth:`TrainBatch.stack`), or a system (as it is).

        Returns
        -------
        System
        """
        if isinstance(trains, System):
            return trains
        if isinstance(trains, TrainBatch):
            return cls(trains)
        if isinstance(trains, Sequence):
            return cls(TrainBatch.stack(list(trains)))
        return cls(TrainBatch.from_parameters(trains), single=True)

    @classmethod
    def from_parts(cls, parts: MatrixParts) -> System:
        """A system given by its matrix parts alone (no model: no constraint, no band, no
        penalty form, no site map).

        Parameters
        ----------
        parts : MatrixParts
            (B, n, n) each.

        Returns
        -------
        System
            A batch of B (its results keep the batch axis).
        """
        return cls(None, given=parts)

    def member(self, i: int) -> System:
        """Member ``i`` alone, as a system of one (results without the batch axis).

        Parameters
        ----------
        i : int
            The member, 0 .. size - 1.

        Returns
        -------
        System
        """
        if self.batch is None:
            p = self.parts
            return System(None, True, MatrixParts(*(x[i:i + 1] for x in (
                p.M, p.C0, p.C1, p.K0, p.K2))))
        return System(TrainBatch(self.batch.base, {k: v[i:i + 1] for k, v in
                                                   self.batch.arrays.items()}), True)

    # ------------------------------------------------------------------ what it is
    @cached_property
    def model(self) -> Model[Parameters] | None:
        """The model of the parameter sets (None for a system given by its parts)."""
        return None if self.batch is None else model_of(self.batch.base)

    @property
    def base(self) -> Parameters:
        """The shared scalars and options (the batch's ``base`` parameter set)."""
        if self.batch is None:
            raise ValueError("a system given by its matrix parts has no parameters")
        return self.batch.base

    @cached_property
    def size(self) -> int:
        """B, the members of the batch."""
        if self.batch is None:
            return int(self.parts.M.shape[0])
        return self.batch.size

    @cached_property
    def n_sites(self) -> int:
        """Sites (cars) of each member (0 for a system given by its parts)."""
        return 0 if self.batch is None else self.batch.n_sites

    @cached_property
    def n_dof(self) -> int:
        """Degrees of freedom the solvers see."""
        return self.parts.n if self.model is None else self.model.n_dof(self.base)

    @cached_property
    def has_flow(self) -> bool:
        """The matrices depend on the flow speed (a critical speed exists)."""
        return True if self.model is None else self.model.has_flow

    @cached_property
    def long(self) -> bool:
        """A banded model with more than :data:`LONG_CARS` sites: assembled banded."""
        return self.model is not None and self.model.banded and self.n_sites > LONG_CARS

    # ------------------------------------------------------------------ matrices
    @cached_property
    def full(self) -> MatrixParts:
        """The parts in the model's full DOFs (B, n_full, n_full)."""
        if self.model is None:
            return self.parts
        assert self.batch is not None
        if self.long:
            return assemble_banded(cast("TrainBatch[TrainParameters]", self.batch)).dense()
        return self.model.assemble(self.batch)

    @cached_property
    def T(self) -> FloatArray | None:
        """The constraint basis (B, n_full, n_dof), q = T w, or None."""
        if self.model is None:
            return None
        assert self.batch is not None
        return self.model.basis(self.batch)

    @cached_property
    def parts(self) -> MatrixParts:
        """The solvers' dense parts (B, n_dof, n_dof): ``full`` projected on ``T``."""
        if self.given is not None:
            return self.given
        if self.long:
            assert self.banded is not None
            return self.banded.dense()
        return self.full if self.T is None else self.full.project(self.T)

    @cached_property
    def banded(self) -> BandedParts | None:
        """The solvers' parts in band storage (None for a model without a banded assembly)."""
        if self.model is None or not self.model.banded:
            return None
        assert self.batch is not None
        return solver_parts_banded(cast("TrainBatch[TrainParameters]", self.batch))

    @cached_property
    def sites(self) -> SiteMap | None:
        """The model's map from mode shapes to site displacements (None without a model)."""
        if self.model is None:
            return None
        assert self.batch is not None
        return self.model.site_map(self.batch)

    @cached_property
    def penalty(self) -> PenaltyForm | None:
        """The model's penalty form (a constraint imposed by stiff springs), or None."""
        if self.model is None:
            return None
        assert self.batch is not None
        return self.model.penalty_form(self.batch)

    def site_arrays(self, name: str) -> FloatArray:
        """A per-site or per-coupler field of every member, (B, N) or (B, N - 1).

        Parameters
        ----------
        name : str
            The field (e.g. ``half_length``).

        Returns
        -------
        numpy.ndarray
        """
        if self.batch is None:
            raise ValueError("a system given by its matrix parts has no parameters")
        return np.asarray(self.batch.arrays[name])


__all__ = ["LONG_CARS", "System", "Trains"]
