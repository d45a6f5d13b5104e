"""The checks of a grid point's study that need its assembled ordered train: disorder that
could make a property negative or that acts on nothing (a zero or unused property), local
defects on a car or coupler that exists, mode counts within the model's degrees of freedom,
and a stopping rule whose statistic the study computes. Each failure is a
:class:`~pipeline.study.definition.config.StudyError` naming the key and the allowed range.
"""

from __future__ import annotations

import numpy as np

from pipeline.model import Parameters, model_of
from pipeline.stats import STATISTICS
from pipeline.study.definition.config import DistributedDisorder, LocalDisorder, Study, StudyError
from pipeline.study.definition.disorder import n_uniforms

__all__ = ["check_analyses", "check_disorder"]


# ------------------------------------------------------------------ disorder checks
def check_disorder(study: Study, base: Parameters) -> None:
    """Reject disorder that can make a property negative, or that acts on nothing.

    Parameters
    ----------
    study : Study
        One grid point's study.
    base : Parameters
        Its ordered model.

    Raises
    ------
    StudyError
        Naming the disorder entry's key.
    """
    model = model_of(base)
    n = base.n_sites
    unused = model.unused_fields(base)
    for i, entry in enumerate(study.disorder):
        key = f"disorder[{i}]"
        for prop in entry.properties:
            if prop in unused:
                raise StudyError(f"{key}.properties: {prop} {unused[prop]}")
            nominal = np.asarray(getattr(base, prop))
            if isinstance(entry, DistributedDisorder) and not np.any(nominal != 0):
                raise StudyError(
                    f"{key}.properties: {prop} is 0 everywhere in the ordered {model.noun}, so "
                    f"a relative disorder has no effect; set model.dimensionless.{prop} first")
        if isinstance(entry, DistributedDisorder):
            _check_distribution(key, entry)
        else:
            _check_local(key, entry, base, n)


def _check_distribution(key: str, entry: DistributedDisorder) -> None:
    dist = entry.distribution
    has_mass = "mass" in entry.properties
    what = "mass" if has_mass else entry.properties[0]
    low = dist.lowest_delta()
    if low < -1 or (has_mass and low <= -1):
        if dist.lowest_field is None:  # unbounded below whatever its parameters
            raise StudyError(
                f"{key}.distribution.type: {dist.type!r} is unbounded and can make {what} "
                "negative; use type = 'truncated_normal' with low >= -1 (low > -1 for mass)")
        rng = "(-1, high]" if has_mass else "[-1, high]"
        raise StudyError(
            f"{key}.distribution.{dist.lowest_field}: {low:g} can make {what} negative (factor "
            f"1 + delta < 0); allowed range {rng}")
    try:
        dist.check_drawable()
    except ValueError as exc:
        field, text = dist.field_message(str(exc))
        raise StudyError(f"{key}.distribution{'.' + field if field else ''}: {text}") from None


def _check_local(key: str, entry: LocalDisorder, base: Parameters, n: int) -> None:
    model = model_of(base)
    coupler = entry.properties[0] in model.coupler_properties
    index_key, count = ("coupler", n - 1) if coupler else ("car", n)
    idx = entry.index
    if not 0 <= idx < count:
        raise StudyError(f"{key}.{index_key}: {idx + 1} outside the allowed range [1, {count}]")
    for prop in entry.properties:
        nominal = float(np.asarray(getattr(base, prop))[idx])
        if entry.factor is not None:
            if prop == "mass" and entry.factor <= 0:
                raise StudyError(f"{key}.factor: mass needs a factor > 0 (a car cannot be "
                                 f"massless), got {entry.factor:g}; allowed range (0, inf)")
        else:
            assert entry.value is not None
            if prop == "mass" and entry.value <= 0:
                raise StudyError(f"{key}.value: mass must be > 0, got {entry.value:g}; "
                                 "allowed range (0, inf)")
            if nominal == 0 and entry.value != 0:
                raise StudyError(
                    f"{key}.value: {prop} is 0 on {index_key} {idx + 1} of the ordered "
                    f"{model.noun}, so a relative disorder cannot set it; set "
                    f"model.dimensionless.{prop}")


def check_analyses(study: Study, base: Parameters) -> None:
    """Reject mode counts beyond the model's degrees of freedom, more loci realizations than
    realizations, and a stopping rule the study cannot evaluate.

    Parameters
    ----------
    study : Study
        One grid point's study.
    base : Parameters
        Its ordered model.

    Raises
    ------
    StudyError
        Naming the ``analyses`` or ``stopping`` key and its allowed range.
    """
    model = model_of(base)
    n_dof = model.n_dof(base)
    modal = study.analyses.modal
    if modal is not None and modal.n_modes > n_dof:
        raise StudyError(f"analyses.modal.n_modes: {modal.n_modes} outside the allowed range "
                         f"[1, {n_dof}] (the {model.noun}'s degrees of freedom)")
    loci = study.analyses.loci
    if loci is not None and loci.realizations > study.realizations:
        raise StudyError(f"analyses.loci.realizations: {loci.realizations} outside the allowed "
                         f"range [0, {study.realizations}] (realizations)")
    _check_stopping(study)
    _check_sensitivity(study)


def _check_sensitivity(study: Study) -> None:
    sens = study.analyses.sensitivity
    if sens is None:
        return
    d = n_uniforms(study)
    want = sens.base_samples * (d + 2)
    if study.realizations != want:
        raise StudyError(f"realizations: {study.realizations}, but a sensitivity study's "
                         f"realizations are the rows of its design: analyses.sensitivity."
                         f"base_samples x (d + 2) = {sens.base_samples} x ({d} + 2) = {want} "
                         f"(d = {d} disordered elements); set realizations = {want}")


def _check_stopping(study: Study) -> None:
    rule = study.stopping
    if rule is None:
        return
    if rule.min_realizations is not None and rule.min_realizations > study.realizations:
        raise StudyError(f"stopping.min_realizations: {rule.min_realizations} outside the "
                         f"allowed range [1, {study.realizations}] (realizations)")
    needs = STATISTICS[rule.statistic].needs
    an = study.analyses
    if needs == "critical_speed" and an.critical_speed is None:
        raise StudyError(f"stopping.statistic: {rule.statistic} needs [analyses.critical_speed]"
                         " in the study")
    if needs in ("modal", "measures"):
        if an.modal is None:
            raise StudyError(f"stopping.statistic: {rule.statistic} needs [analyses.modal] in "
                             "the study")
        if rule.mode is not None and rule.mode > an.modal.n_modes:
            raise StudyError(f"stopping.mode: {rule.mode} outside the allowed range "
                             f"[1, {an.modal.n_modes}] (analyses.modal.n_modes)")
