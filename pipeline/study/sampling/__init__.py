"""The sampling algorithms, one file each behind one interface (:mod:`.base`): plain Monte
Carlo, the stopping rule, subset simulation with its importance stage, and the Sobol indices of
a sensitivity study."""

from __future__ import annotations

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.sampling.base import Sampler
from pipeline.study.sampling.plain import PlainMonteCarlo
from pipeline.study.sampling.sensitivity import SobolSensitivity
from pipeline.study.sampling.stopping import StoppingMonteCarlo
from pipeline.study.sampling.subset import SubsetSimulation

#: name -> algorithm, in the order a study is matched against them (the first that runs it)
SAMPLERS: dict[str, type[Sampler]] = {s.name: s for s in (
    SubsetSimulation, SobolSensitivity, StoppingMonteCarlo, PlainMonteCarlo)}


def sampler_for(rs: ResolvedStudy) -> type[Sampler]:
    """The algorithm that runs a study.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.

    Returns
    -------
    type
        The first of :data:`SAMPLERS` whose ``runs(rs)`` holds.
    """
    return next(s for s in SAMPLERS.values() if s.runs(rs))


__all__ = ["SAMPLERS", "Sampler", "sampler_for"]
