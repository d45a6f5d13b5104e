"""The per-mode localization measures, declared once (:data:`MEASURES`), and the block of
modes they are computed from (:class:`ModeData`, each intermediate result computed once).

The store's measure variables (:mod:`pipeline.study.store.schema`), :func:`mode_measures` and the
statistics derive from :data:`MEASURES`; adding a measure is one entry there. The measures
themselves are the functions of :mod:`pipeline.localization.measures`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.codes import FloatArray, LocalizationClass
from pipeline.localization.measures import (
    NOISE_FLOOR,
    car_amplitudes,
    localization_class,
    localization_factor,
    mac,
    participation_ratio,
    peak_car,
)

__all__ = ["MEASURES", "Measure", "ModeData", "mode_measures"]


class ModeData:
    """A block of modes and the intermediate results its measures share (each computed once).

    Parameters
    ----------
    end_displacements : array_like
        (..., n_modes, N, 2) car-end displacements (front, back) of the modes.
    shapes : array_like
        (..., 2N, n_modes) mass-normalised mode shapes (columns are modes).
    M : array_like
        (..., 2N, 2N) the realization's mass matrix.
    reference_shapes : array_like
        (2N, n_ref) or (..., 2N, n_ref), n_ref >= n_modes: the ordered train's modes, lowest
        first.
    noise_floor : float
        Relative noise floor of the localization-factor fit (:func:`localization_factor`).
    """

    def __init__(self, end_displacements: ArrayLike, shapes: ArrayLike, M: ArrayLike,
                 reference_shapes: ArrayLike, noise_floor: float = NOISE_FLOOR) -> None:
        self.amplitudes = car_amplitudes(end_displacements)
        self.n_cars = int(self.amplitudes.shape[-1])
        self.noise_floor = noise_floor
        self.shapes = np.asarray(shapes, dtype=float)
        self.n_modes = int(self.shapes.shape[-1])
        self.reference_shapes = np.asarray(reference_shapes, dtype=float)
        if self.reference_shapes.shape[-1] < self.n_modes:
            raise ValueError(
                f"reference_shapes: need at least n_modes = {self.n_modes} reference modes "
                f"(columns), got shape {self.reference_shapes.shape}"
            )
        self.M = M

    @cached_property
    def participation_ratio(self) -> FloatArray:
        """Participation ratio per mode, (..., n_modes) (:func:`participation_ratio`)."""
        return participation_ratio(self.amplitudes)

    @cached_property
    def gamma(self) -> FloatArray:
        """Localization factor gamma per car."""
        return localization_factor(self.amplitudes, self.noise_floor)

    @cached_property
    def gamma_n(self) -> FloatArray:
        """gamma N, the strong-localization criterion's variable."""
        return np.asarray(self.gamma * self.n_cars)

    @cached_property
    def mac(self) -> FloatArray:
        """(..., n_modes, n_ref) mass-weighted MAC against every reference mode."""
        return mac(self.shapes, self.reference_shapes, self.M)

    @cached_property
    def mac_same_rank(self) -> FloatArray:
        """MAC against the reference mode of the same rank, (..., n_modes)."""
        k = self.n_modes
        return np.asarray(np.diagonal(self.mac[..., :k, :k], axis1=-2, axis2=-1))

    @cached_property
    def best_match(self) -> NDArray[np.intp]:
        """0-based rank of the reference mode with the largest MAC, (..., n_modes)."""
        return np.argmax(self.mac, axis=-1)


def _length(d: ModeData) -> FloatArray:
    with np.errstate(divide="ignore"):
        return np.asarray(1.0 / d.gamma)


@dataclass(frozen=True)
class Measure:
    """One per-mode localization measure.

    ``name`` is the store variable (for ``stored`` measures; the derived ones are for summaries
    only), ``units`` and ``description`` its CF ``units`` and ``long_name``, ``dtype`` its store
    dtype. ``compute`` gives its values (..., n_modes) from a :class:`ModeData`; ``key`` is its
    key in :func:`mode_measures`' result (the name unless an older key is kept). ``inf_allowed``:
    +inf is a value (a flat envelope), not a failed one; ``codes``: the enumeration of an integer
    code (its CF ``flag_values`` / ``flag_meanings``); ``bins``: (first edge, last edge, number
    of edges) of the fixed histogram ``pipeline.results.summarize`` gives it (None: no density).
    """

    name: str
    units: str
    description: str
    dtype: str
    compute: Callable[[ModeData], NDArray[np.generic]]
    stored: bool = True
    key: str = ""
    inf_allowed: bool = False
    codes: type[IntEnum] | None = None
    bins: tuple[float, float, int] | None = None

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", self.name)


def _registry(*measures: Measure) -> dict[str, Measure]:
    return {m.name: m for m in measures}


#: The per-mode measures, declared once: name -> :class:`Measure`. The store's measure
#: variables (:mod:`pipeline.study.store.schema`) and :func:`mode_measures` derive from it; adding
#: a measure is one entry here.
MEASURES: dict[str, Measure] = _registry(
    Measure("participation_ratio", "1", "participation ratio PR = (sum A_j^2)^2 / (N sum "
            "A_j^4), A_j the larger car-end displacement", "float64",
            lambda d: d.participation_ratio, bins=(0.0, 1.0, 41)),
    Measure("localization_factor", "1/car", "decay rate gamma per car of the mode envelope "
            "(natural log, amplitude)", "float64", lambda d: d.gamma, bins=(0.0, 3.0, 61)),
    Measure("gamma_n", "1", "gamma N: decay rate times the number of cars (the "
            "strong-localization criterion)", "float64", lambda d: d.gamma_n, stored=False,
            bins=(0.0, 48.0, 49)),
    Measure("localization_length", "car", "localization length 1/gamma (inf for a flat "
            "envelope)", "float64", _length, inf_allowed=True),
    Measure("peak_car", "1", "car (1-based) with the largest amplitude", "int16",
            lambda d: peak_car(d.amplitudes)),
    Measure("mac_ordered", "1", "mass-weighted MAC against the ordered train's mode of the "
            "same rank", "float64", lambda d: d.mac_same_rank, key="mac", bins=(0.0, 1.0, 41)),
    Measure("mac_best", "1", "largest mass-weighted MAC against any mode of the ordered "
            "train", "float64", lambda d: np.max(d.mac, axis=-1)),
    Measure("mac_best_mode", "1", "ordered-train mode (1-based) giving mac_best", "int16",
            lambda d: d.best_match + 1),
    Measure("localization_class", "1", "0 extended, 1 weak, 2 strong localization "
            "(pipeline.localization thresholds)", "int8",
            lambda d: localization_class(d.gamma_n, d.participation_ratio, d.mac_same_rank),
            codes=LocalizationClass),
)


def mode_measures(
    end_displacements: ArrayLike,
    shapes: ArrayLike,
    M: ArrayLike,
    reference_shapes: ArrayLike,
    noise_floor: float = NOISE_FLOOR,
) -> dict[str, NDArray[np.generic]]:
    """All per-mode measures of a block of modes (:data:`MEASURES`), for the Monte Carlo engine.

    Parameters
    ----------
    end_displacements : array_like
        (..., n_modes, N, 2), as returned by :func:`pipeline.dynamics.modal.modal_analysis`.
    shapes : array_like
        (..., 2N, n_modes), the mass-normalised mode shapes.
    M : array_like
        (..., 2N, 2N), the realization's mass matrix.
    reference_shapes : array_like
        (2N, n_ref) or (..., 2N, n_ref) with n_ref >= n_modes: the ordered train's modes,
        lowest first.
    noise_floor : float
        Relative noise floor of the localization-factor fit.

    Returns
    -------
    dict
        Arrays of shape (..., n_modes), one per measure under its ``key``:
        ``participation_ratio``, ``localization_factor`` (gamma per car), ``gamma_n``
        (gamma N), ``localization_length`` (1/gamma, cars), ``peak_car`` (1-based), ``mac``
        (against the ordered mode of the same rank), ``mac_best`` (largest MAC against any
        reference mode), ``mac_best_mode`` (1-based rank of that reference mode),
        ``localization_class``; and ``best_match``, the 0-based rank of ``mac_best_mode``.
    """
    d = ModeData(end_displacements, shapes, M, reference_shapes, noise_floor)
    out: dict[str, NDArray[np.generic]] = {m.key: m.compute(d) for m in MEASURES.values()}
    out["best_match"] = d.best_match
    return out
