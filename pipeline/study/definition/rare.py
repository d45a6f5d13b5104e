"""The ``[rare_event]`` table of a study file and the checks of a study that has one
(:mod:`pipeline.study.definition.config` uses them; docs/rare_events.md)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from pipeline.study.errors import StudyError

if TYPE_CHECKING:
    from pipeline.study.definition.config import Study
    from pipeline.study.definition.resolve import ResolvedStudy


class RareEvent(BaseModel):
    """``[rare_event]``: the probability that the critical speed falls below a threshold,
    P[u_cr < below], by subset simulation in the standard-normal image of the disorder
    (:mod:`pipeline.study.sampling.subset`, docs/rare_events.md).

    ``below`` is dimensionless (or ``below_kmh`` a train speed); each level has
    ``samples_per_level`` samples and conditional probability about ``p0``; at most
    ``max_levels`` levels (level 0 included). ``target_cov``, optional, is only checked: the
    store records whether the estimate's CoV met it (``event_cov_target_met``).
    ``confidence``: level of the interval. ``proposal``: the chains' move (``acs``:
    adaptive conditional sampling, Papaioannou et al. 2015; ``adaptive``: component-wise
    modified Metropolis with the same adaptive spread). ``importance_samples`` > 0 adds an
    importance-sampling stage of that many evaluations after the levels, guided by a surrogate
    of u_cr fitted to all subset samples (:mod:`pipeline.stats.importance`); its estimate
    replaces the subset one when usable.

    ``method`` chooses the algorithm: ``"subset"`` (the default: everything above) or
    ``"active_learning"`` (:mod:`pipeline.study.sampling.active`): a Gaussian-process
    surrogate of u_cr in the standard-normal space, refined where the sign of u_cr - below is
    uncertain, its probability from subset simulation on the surrogate
    (``samples_per_level``, ``p0`` and ``max_levels`` are then that simulation's). It spends
    at most ``max_evaluations`` critical-speed searches (default 1500), ``learning_batch``
    per round (default 100; a study-file key, not the block size, so that the store does not
    depend on how the rounds are split), the first ``initial_samples`` (default 100, a
    multiple of ``learning_batch``) from the disorder itself, and stops when its
    classification error is below ``target_cov`` / 2 (default target 0.1) in two rounds in a
    row; its interval combines the sampling and the classification error.
    ``correction_samples`` (default: half of ``max_evaluations``; 0: none) of those searches
    are kept for the correction stage (:mod:`pipeline.stats.correction`): the learned surrogate
    becomes an importance-sampling density, and the true searches on its samples correct its
    estimate and measure its classification error, until the CoV is ``target_cov``; the interval
    is then that of the corrected estimate. ``surrogate_space``: the GP's inputs, ``"uniform"``
    (default: u = Phi(z), each variable's probability scale, bounded, where
    the critical speed of a bounded disorder is smooth) or ``"normal"`` (z itself).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    below: float | None = Field(default=None, gt=0, le=1000, allow_inf_nan=False)
    below_kmh: float | None = Field(default=None, gt=0, le=100_000, allow_inf_nan=False)
    p0: float = Field(default=0.1, ge=0.01, le=0.5)
    samples_per_level: int = Field(default=2000, ge=10, le=1_000_000)
    max_levels: int = Field(default=8, ge=1, le=30)
    target_cov: float | None = Field(default=None, gt=0, le=10, allow_inf_nan=False)
    confidence: float = Field(default=0.95, ge=0.5, lt=1)
    proposal: Literal["acs", "adaptive"] = "acs"
    importance_samples: int = Field(default=0, ge=0, le=1_000_000)
    method: Literal["subset", "active_learning"] = "subset"
    max_evaluations: int = Field(default=1500, ge=10, le=1_000_000)
    learning_batch: int = Field(default=100, ge=1, le=100_000)
    initial_samples: int = Field(default=100, ge=2, le=1_000_000)
    surrogate_space: Literal["uniform", "normal"] = "uniform"
    correction_samples: int | None = Field(default=None, ge=0, le=1_000_000)

    @model_validator(mode="after")
    def _check(self) -> RareEvent:
        if (self.below is None) == (self.below_kmh is None):
            raise ValueError("below: give exactly one of 'below' (dimensionless u, > 0) or "
            "'below_kmh' (km/h, > 0)")
        n = self.samples_per_level
        nc = n * self.p0
        if abs(nc - round(nc)) > 1e-9 * n or round(nc) < 2:
            raise ValueError(f"samples_per_level: {n} x p0 = {nc:g} must be an integer >= 2 "
            "(the chains per level); e.g. 2000 with p0 = 0.1")
        if self.method == "active_learning":
            if self.initial_samples % self.learning_batch:
                raise ValueError(f"initial_samples: {self.initial_samples} must be a multiple "
                                 f"of learning_batch = {self.learning_batch}")
            if self.max_evaluations < self.initial_samples + self.learning_batch:
                raise ValueError(f"max_evaluations: {self.max_evaluations} leaves no learning "
                                 f"round after the {self.initial_samples} initial samples "
                                 f"(rounds of learning_batch = {self.learning_batch})")
            free = self.max_evaluations - self.initial_samples - self.learning_batch
            if self.correction_samples is not None and self.correction_samples > free:
                raise ValueError(f"correction_samples: {self.correction_samples} must lie in "
                                 f"[0, {free}]: max_evaluations = {self.max_evaluations} minus "
                                 f"the {self.initial_samples} initial samples and one learning "
                                 f"round of {self.learning_batch}")
            if self.importance_samples:
                raise ValueError("importance_samples: the importance stage belongs to "
                                 "method = 'subset'; remove it")
        if 0 < self.importance_samples < 100:
            raise ValueError(f"importance_samples: {self.importance_samples} must be 0 (no "
            "importance-sampling stage) or >= 100")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        # without the stage the dump (and so the study hash of every store made before the
        # key existed) stays what it was
        out: dict[str, Any] = handler(self)
        if not self.importance_samples:
            out.pop("importance_samples", None)
        if self.method == "subset":  # the same for the active-learning keys
            for key in ("method", "max_evaluations", "learning_batch", "initial_samples",
                        "surrogate_space", "correction_samples"):
                out.pop(key, None)
        elif self.correction_samples is None:
            out.pop("correction_samples", None)
        return out

    @property
    def active(self) -> bool:
        """``method = "active_learning"``."""
        return self.method == "active_learning"

    @property
    def correction(self) -> int:
        """Active learning: the searches kept for the correction stage, ``correction_samples``
        or by default half of ``max_evaluations`` (at most what the learning leaves)."""
        if self.correction_samples is not None:
            return self.correction_samples
        free = self.max_evaluations - self.initial_samples - self.learning_batch
        return max(0, min(self.max_evaluations // 2, free))

    @property
    def cov_goal(self) -> float:
        """The CoV the active-learning run stops at: ``target_cov``, default 0.1."""
        return self.target_cov if self.target_cov is not None else 0.1

    @property
    def max_rounds(self) -> int:
        """Active learning: rounds at most (the initial ones, then learning rounds)."""
        return self.max_evaluations // self.learning_batch

    @property
    def n_chains(self) -> int:
        """Chains per level, samples_per_level x p0."""
        return round(self.samples_per_level * self.p0)


def rare_sample_slots(rare: object) -> int:
    """The ``realizations`` a rare-event study stands for: levels x samples per level (1 when
    the table is not readable: its own checks then name the key).

    Parameters
    ----------
    rare : object
        The raw ``[rare_event]`` table of a study file, before validation.

    Returns
    -------
    int
        ``samples_per_level x max_levels`` (defaults 2000 and 8), clipped to [1, 10^8]; 1 if
        ``rare`` is not a mapping or the two values are not integers.
    """
    if not isinstance(rare, Mapping):
        return 1
    if rare.get("method") == "active_learning":
        try:
            return min(max(int(rare.get("max_evaluations", 1500)), 1), 100_000_000)
        except (TypeError, ValueError, OverflowError):
            return 1
    try:
        n, levels = int(rare.get("samples_per_level", 2000)), int(rare.get("max_levels", 8))
    except (TypeError, ValueError, OverflowError):  # OverflowError: int(inf)
        return 1
    return min(max(n * levels, 1), 100_000_000)


def rare_event_problem(study: Study) -> str | None:
    """What is wrong with a ``[rare_event]`` study beyond its own table, or None: it needs the
    critical-speed analysis and only it, no sweep and no stopping rule, and random
    (distributed) disorder whose distributions have an inverse CDF; ``below`` under u_max.

    Parameters
    ----------
    study : Study
        A validated study (None without ``[rare_event]``).

    Returns
    -------
    str or None
        The message, naming the key.
    """
    if study.rare_event is None:
        return None
    an = study.analyses
    if an.critical_speed is None:
        return ("rare_event: needs [analyses.critical_speed] (the event is u_cr < "
            "below, searched up to its u_max)")
    for key, given in (("modal", an.modal), ("loci", an.loci)):
        if given is not None:
            return (f"analyses.{key}: a rare-event study computes only the critical "
            f"speed of its samples; remove [analyses.{key}]")
    if study.sweep:
        return ("sweep: not supported with [rare_event] (one threshold, one train); "
            "write one study per sweep value")
    if study.stopping is not None:
        return ("stopping: not used with [rare_event] (the levels stop at rare_event.below); "
            "remove [stopping]")
    re, u_max = study.rare_event, an.critical_speed.u_max
    if re.below is not None and re.below >= u_max:
        return (f"rare_event.below: {re.below:g} must be below "
            f"analyses.critical_speed.u_max = {u_max:g} (the search limit)")
    distributed = [(i, e) for i, e in enumerate(study.disorder)
                   if e.kind == "distributed"]
    if not distributed:
        return ("rare_event: the disorder has no distributed (random) entry, so "
            "nothing is random and there is no probability to estimate; add a "
            "[[disorder]] with kind = 'distributed'")
    for i, entry in distributed:
        if not entry.distribution.inverse_cdf:
            return (f"disorder[{i}].distribution.type: {entry.distribution.type!r} "
            "has no inverse CDF, which a rare-event study needs (its samples "
            "are x = F^-1(Phi(z))); use a distribution that has one")
    return None


def event_threshold(rs: ResolvedStudy) -> float:
    """b* in dimensionless u: ``below``, or ``below_kmh`` converted with the ordered train.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.

    Returns
    -------
    float
        The event threshold b* (the event is u_cr < b*).

    Raises
    ------
    StudyError
        If ``below_kmh`` converts to a u not below ``analyses.critical_speed.u_max``.
    """
    re, cs = rs.study.rare_event, rs.study.analyses.critical_speed
    assert re is not None and cs is not None
    if re.below is not None:
        return float(re.below)
    assert re.below_kmh is not None
    per_u = float(np.asarray(rs.model.u_to_kmh(rs.points[0].base, 1.0)))
    u = float(re.below_kmh) / per_u
    if u >= cs.u_max:
        raise StudyError(f"rare_event.below_kmh: {re.below_kmh:g} km/h is u = {u:.4g}, not "
                         f"below analyses.critical_speed.u_max = {cs.u_max:g}")
    return u


__all__ = ["RareEvent", "event_threshold", "rare_event_problem", "rare_sample_slots"]
