"""Finite-chain localization measures of modes, vectorised over leading (..., n_modes) axes.

Every measure starts from the car amplitude

    A_j = max(|y_j - l_j alpha_j|, |y_j + l_j alpha_j|),

the larger of car j's two end displacements (front and back, the values plotted in the paper's
Figs 6-13). It is used rather than car j's share of kinetic energy because it is what the paper
reads localization from, it needs no mass matrix, and a yawing car whose centre stands still
still counts as moving.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.codes import BoolArray, FloatArray, LocalizationClass

#: Relative noise floor of the localization-factor fit: car amplitudes below this fraction of
#: the peak are left out. A dense symmetric eigensolver gives components with absolute errors of
#: a few 1e-16 relative to the largest one; 1e-11 keeps a margin of ~1e4 above that.
NOISE_FLOOR = 1e-11

#: Class codes returned by :func:`localization_class`: aliases of
#: :class:`pipeline.codes.LocalizationClass`, kept for the callers that import them from here.
EXTENDED = LocalizationClass.EXTENDED
WEAK = LocalizationClass.WEAK
STRONG = LocalizationClass.STRONG
CLASS_NAMES: tuple[str, ...] = tuple(c.label for c in LocalizationClass)

#: Strong localization: localization length at most N / 8 (gamma N >= 8; for the 16-car train
#: xi <= 2 cars, the envelope down to e^-4 ~ 2 % four cars either side of the peak) ...
STRONG_GAMMA_N = 8.0
#: ... or the mode is carried by a few cars: PR <= 0.15 (about 2.4 cars of 16; an extended mode
#: has PR ~ 2/3 or more). Catches modes split over two distant peaks, whose envelope fit is flat.
STRONG_PR = 0.15
#: Weak localization: not strong, but the shape has changed: MAC against the ordered mode of the
#: same rank below 0.9.
WEAK_MAC = 0.9


def car_amplitudes(end_displacements: ArrayLike) -> FloatArray:
    """Car amplitude A_j = max(|y_j - l_j alpha_j|, |y_j + l_j alpha_j|).

    ``end_displacements`` (..., N, 2) with the front and back end displacements in the last
    axis (as :attr:`pipeline.dynamics.modal.ModalResult.end_displacements`, (..., n_modes, N, 2)).
    Returns (..., N).
    """
    e = np.asarray(end_displacements, dtype=float)
    if e.ndim < 2 or e.shape[-1] != 2:
        raise ValueError(
            f"end_displacements: expected shape (..., N, 2) (front, back), got {e.shape}"
        )
    return np.asarray(np.max(np.abs(e), axis=-1))


def participation_ratio(amplitudes: ArrayLike) -> FloatArray:
    """PR = (sum_j A_j^2)^2 / (N sum_j A_j^4) over the last (car) axis.

    1 for equal amplitudes on all cars, ~2/3 for a sine-like extended mode, 1/N for a mode on
    one car. Amplitudes (..., N) -> (...).
    """
    a2 = np.asarray(amplitudes, dtype=float) ** 2
    n = a2.shape[-1]
    s2 = np.sum(a2, axis=-1)
    s4 = np.sum(a2 * a2, axis=-1)
    return np.asarray(s2 * s2 / (n * s4))


def peak_car(amplitudes: ArrayLike) -> NDArray[np.int64]:
    """1-based index of the car with the largest amplitude, (..., N) -> (...)."""
    return np.asarray(np.argmax(np.asarray(amplitudes), axis=-1) + 1, dtype=np.int64)


def _envelope(a: FloatArray, peak: NDArray[np.int64]) -> FloatArray:
    """Monotone envelope falling away from the peak: on each side of the peak, E_j is the
    largest amplitude at or beyond car j (seen from the peak). Nodes of an oscillating tail then
    do not count as decay; an extended mode has a flat envelope."""
    n = a.shape[-1]
    j = np.arange(n)
    right = np.flip(np.maximum.accumulate(np.flip(a, axis=-1), axis=-1), axis=-1)  # max k >= j
    left = np.maximum.accumulate(a, axis=-1)  # max k <= j
    return np.where(j >= peak[..., None], right, left)


def _fit_decay(lnr: FloatArray, d: FloatArray, keep: BoolArray) -> FloatArray:
    """Least-squares slope of ln r against d over the kept cars, negated; NaN if < 2 distances."""
    w = keep.astype(float)
    sw = np.sum(w, axis=-1)
    sd = np.sum(w * d, axis=-1)
    sy = np.sum(w * lnr, axis=-1)
    sdd = np.sum(w * d * d, axis=-1)
    sdy = np.sum(w * d * lnr, axis=-1)
    den = sw * sdd - sd * sd
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.where(den > 1e-9 * np.maximum(sw * sdd, 1.0),
                                   -(sw * sdy - sd * sy) / den, np.nan))


#: Share of the usable decay range ln(1 / noise_floor) fitted when the noise floor truncates a
#: mode's tail (see :func:`localization_factor`).
FIT_RANGE = 0.5


def localization_factor(amplitudes: ArrayLike, noise_floor: float = NOISE_FLOOR) -> FloatArray:
    """Decay rate per car of a mode's envelope (natural log, amplitude), (..., N) -> (...).

    Least-squares fit of ln E_j = c - gamma |j - j_peak| over the cars on *both* sides of the
    peak car j_peak (one intercept, one slope), where E is the monotone envelope of the car
    amplitudes (on each side, the largest A at or beyond car j as seen from the peak), so that
    nodes of an oscillating tail do not count as decay and an extended mode gives gamma ~ 0.

    - Peak at or near an end: only the cars that exist enter the fit, so the one-sided decay
      is measured; nothing is mirrored or extrapolated.
    - Noise floor: cars with E_j < ``noise_floor`` * A_peak (default 1e-11, ~1e4 times the
      rounding level of a dense eigensolver) are left out, so rounding-level tails do not
      flatten the fit. Cutting on the data biases the slope low, though (near the cut only
      cars that happen to lie above it survive: a truncated regression). So when the floor
      does cut a mode's tail, the fit is repeated over the cars within
      |j - j_peak| <= 0.5 ln(1 / noise_floor) / gamma_1 (:data:`FIT_RANGE`; gamma_1 from the
      first fit), where the mean tail lies ~12 e-folds above the floor and the cut hardly ever
      acts. On 2000-5000-car trains this brings the mean over the modes of a frequency window
      to 0-9 % (typically 1-4 %) below the infinite chain's Lyapunov exponent; the first fit
      alone is 5-12 % low.
    - If no car besides the peak remains, the mode sits on one car and gamma is reported as
      the lower bound ln(1 / noise_floor) (~25 per car). An all-zero mode gives NaN.

    gamma >= 0 by construction of the envelope.
    """
    a = np.asarray(amplitudes, dtype=float)
    n = a.shape[-1]
    peak = np.argmax(a, axis=-1)
    a_peak = np.take_along_axis(a, peak[..., None], axis=-1)
    env = _envelope(a, peak)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = env / a_peak
        keep = rel >= noise_floor
        lnr = np.log(np.where(keep, rel, 1.0))
    d = np.abs(np.arange(n) - peak[..., None]).astype(float)
    g1 = _fit_decay(lnr, d, keep)
    cut = ~np.all(keep, axis=-1) & (g1 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        d_max = np.where(cut, FIT_RANGE * np.log(1.0 / noise_floor) / g1, np.inf)
    g2 = _fit_decay(lnr, d, keep & (d <= d_max[..., None]))
    gamma = np.where(np.isfinite(g2), g2, g1)
    gamma = np.where(np.isfinite(gamma), gamma, np.log(1.0 / noise_floor))
    gamma = np.where(np.isfinite(a_peak[..., 0]) & (a_peak[..., 0] > 0), gamma, np.nan)
    return np.asarray(np.maximum(gamma, 0.0))


def localization_length(amplitudes: ArrayLike, noise_floor: float = NOISE_FLOOR) -> FloatArray:
    """xi = 1 / gamma in cars (inf for a flat envelope), (..., N) -> (...)."""
    g = localization_factor(amplitudes, noise_floor)
    with np.errstate(divide="ignore"):
        return np.asarray(1.0 / g)


def mac(shapes: ArrayLike, reference_shapes: ArrayLike, M: ArrayLike) -> FloatArray:
    """Mass-weighted modal assurance criterion MAC(phi, psi) = |phi^T M psi|^2 /
    ((phi^T M phi)(psi^T M psi)) between every mode and every reference mode.

    ``shapes`` (..., n, k) and ``reference_shapes`` (..., n, k_ref) (columns are modes; leading
    axes broadcast, so one set of ordered reference modes (n, k_ref) serves a whole batch),
    ``M`` the mass matrix (..., n, n). Returns (..., k, k_ref) in [0, 1]; its diagonal
    is the MAC against the reference mode of the same rank.
    """
    phi = np.asarray(shapes, dtype=float)
    psi = np.asarray(reference_shapes, dtype=float)
    Mx = np.asarray(M, dtype=float)
    if Mx.ndim < 2 or Mx.shape[-1] != Mx.shape[-2] or Mx.shape[-1] != phi.shape[-2]:
        raise ValueError(
            f"M: expected a mass matrix (..., {phi.shape[-2]}, {phi.shape[-2]}), got {Mx.shape}"
        )
    Mpsi = Mx @ psi
    Mphi = Mx @ phi
    cross = np.swapaxes(phi, -1, -2) @ Mpsi
    nphi = np.sum(phi * Mphi, axis=-2)
    npsi = np.sum(psi * Mpsi, axis=-2)
    return np.asarray(cross**2 / (nphi[..., :, None] * npsi[..., None, :]))


def localization_class(
    gamma_n: ArrayLike,
    participation: ArrayLike,
    mac_same_rank: ArrayLike | None = None,
) -> NDArray[np.int8]:
    """Classify modes: :class:`~pipeline.codes.LocalizationClass` codes (0 extended, 1 weak,
    2 strong).

    Strong: gamma N >= 8 (:data:`STRONG_GAMMA_N`) or PR <= 0.15 (:data:`STRONG_PR`).
    Weak: not strong, and MAC against the ordered mode of the same rank < 0.9
    (:data:`WEAK_MAC`). Extended otherwise (also when no MAC is given and the mode is not
    strong).

    How the numbers were chosen (paper train, N = 16, u = 0, 1000 realizations per
    distributed cell of Table 2 and two seeds, uniform delta on [0, 0.1]); "max gamma N" is
    the largest over the lowest three modes of a realization, "min PR" the smallest, quoted
    as 5 % / 50 % / 95 % quantiles:

    ====================  ===================  ==================  ===========
    cell                  max gamma N          min PR              P(strong)
    ====================  ===================  ==================  ===========
    LTB m distributed     11.9 / 15.5 / 17.4   0.067 / 0.088 / 0.15  1.000
    LTB k_f,k_b distr.    12.5 / 16.0 / 18.0   0.067 / 0.083 / 0.14  0.999-1.000
    LTB k_alpha, k_eta    < 0.02               > 0.67                0
    LEB m distributed     0.88 / 3.5 / 6.5     0.23 / 0.41 / 0.68    0.005-0.007
    LEB k_f,k_b distr.    0.92 / 3.5 / 6.6     0.23 / 0.40 / 0.68    0.007-0.009
    LEB k_alpha           < 0.002              0.72                  0
    local defects         15.5 - 23.4 (mode 1) 0.06 - 0.22           1
    ====================  ===================  ==================  ===========

    The two populations (LTB car disorder and local defects versus LEB car disorder and
    coupler disorder) meet around gamma N ~ 7-9 and PR ~ 0.15-0.25; the thresholds sit
    in that valley. The infinite chain agrees: gamma(omega) N from
    :func:`~pipeline.localization.infinite_chain_gamma` at the frequencies of the lowest
    modes is ~7-13 for the LTB train (k_f, k_b disorder, omega 0.380-0.390) but ~0.2-5 for the
    LEB train (omega 0.382-0.392), whose rigid joints couple the cars far more strongly. In
    Pierre's terms gamma N >= 8 means xi <= N / 8: the mode is confined well inside the
    train. LEB modes with gamma N ~ 2-6 are visibly reshaped (median MAC 0.6-0.8) but still
    spread over half the train or more: weak localization, as the paper (Figs 12-13) calls them.

    Parameters
    ----------
    gamma_n : array_like
        gamma N of the modes.
    participation : array_like
        Their participation ratios (same shape).
    mac_same_rank : array_like, optional
        Their MAC against the ordered mode of the same rank.

    Returns
    -------
    numpy.ndarray
        int8 class codes, the broadcast shape of the inputs.
    """
    gn = np.asarray(gamma_n, dtype=float)
    pr = np.asarray(participation, dtype=float)
    strong = (gn >= STRONG_GAMMA_N) | (pr <= STRONG_PR)
    if mac_same_rank is None:
        weak = np.zeros_like(strong)
    else:
        weak = np.asarray(mac_same_rank, dtype=float) < WEAK_MAC
    out = np.where(strong, STRONG, np.where(weak, WEAK, EXTENDED))
    return np.asarray(out, dtype=np.int8)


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
    compute: Callable[[ModeData], NDArray[Any]]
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
#: variables (:mod:`pipeline.study.schema`) and :func:`mode_measures` derive from it; adding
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
) -> dict[str, Any]:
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
    out: dict[str, Any] = {m.key: m.compute(d) for m in MEASURES.values()}
    out["best_match"] = d.best_match
    return out


__all__ = [
    "CLASS_NAMES",
    "EXTENDED",
    "FIT_RANGE",
    "MEASURES",
    "NOISE_FLOOR",
    "STRONG",
    "STRONG_GAMMA_N",
    "STRONG_PR",
    "WEAK",
    "WEAK_MAC",
    "Measure",
    "ModeData",
    "car_amplitudes",
    "localization_class",
    "localization_factor",
    "localization_length",
    "mac",
    "mode_measures",
    "participation_ratio",
    "peak_car",
]
