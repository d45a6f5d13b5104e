"""The data of a subset simulation: its options, its level arrays (:data:`ARRAY_KEYS`) and the
estimate from them. :mod:`pipeline.stats.subset` makes the arrays; a store reader can call
:func:`subset_estimate` on stored ones directly.

Per level k (Au & Beck 2001, eqs. 26-29): p_k = #{y < b_k} / N (the last level: b_k = b*) and
delta_k^2 = (1 - p_k) / (N p_k) (1 + gamma_k), gamma_k = 2 sum_{D >= 1} (n_D / N) rho_k(D), with
rho_k(D) the lag-D correlation of the indicator 1{y < b_k} along the chains and n_D the number of
lag-D pairs (N - D N_c for equal chains; level 0 has none, gamma_0 = 0). P = prod_k p_k, and
its coefficient of variation is sqrt(sum_k delta_k^2): this ignores the correlation between
levels (the seeds of level k + 1 are samples of level k, and several come from one chain) and
so tends to under-estimate the true CoV; ``cov_upper`` = sum_k delta_k assumes fully correlated
levels.

A second estimate follows the genealogy (Chan & Lai 2013, "Eve" variance estimators of
sequential Monte Carlo): with the thresholds held fixed, the descendants of distinct level-0
samples evolve independently, and P = (prod_{k<m} p_k / N) sum_i c_i with c_i the number of
last-level failing samples descending from level-0 sample i. So
``cov_lineage``^2 = sum_i (c_i - c_mean)^2 / (sum_i c_i)^2, which includes the chain
correlation within and between levels (at level 0 alone it is the binomial (1 - p)/(N p)). It
rests on the ``n_lineages`` level-0 samples with failing descendants (about 20 at P = 1e-6 with
N = 2000, p0 = 0.1) and becomes noisy when they are few.

Both under-estimate at 1e-6 (N = 2000, p0 = 0.1, linear limit state over 100 seeds: true CoV
0.35, Au-Beck 0.25, lineage 0.29, fully correlated 0.62; the lineage estimate is low in most
runs, not just noisy, also with thresholds fixed in advance), so an interval from either covers
the truth in only 79-94 % of the seeds at 95 %. The interval is therefore lognormal,
P exp(-+ z_c sqrt(ln(1 + c^2))), from ``cov_interval`` c = sqrt(max(cov, cov_lineage) cov_upper),
the geometric mean of the better estimate and the fully correlated bound; the lognormal form
because the estimator is a product of level estimates, right-skewed at these CoVs, and so
that the lower end stays positive. A heuristic, and conservative: over 100 seeds at 95 % it
covered the truth in 98-100 % of the runs on the linear (d = 16, 32; 1e-3, 1e-6) and sphere
(1e-6) cases, where the Au-Beck CoV alone gave 79-96 %, max(Au-Beck, lineage) 83-98 %; on a
strongly curved paraboloid (true CoV 1.15, Au-Beck 0.30) 86 % (benchmarks/bench_subset.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

from pipeline.codes import BoolArray, FloatArray, IntArray

#: ``SubsetResult.status`` values: still sampling, reached b*, stopped at ``max_levels``,
#: stopped because every sample tied at the level's quantile (no seed below it).
RUNNING = "running"
CONVERGED = "converged"
MAX_LEVELS = "max_levels"
STALLED = "stalled"


class SubsetError(ValueError):
    """Invalid options, arrays or use of the ask/tell protocol of a subset simulation."""


PROPOSALS = ("adaptive", "unit", "acs")

#: Keys of :meth:`SubsetSampler.to_arrays` and their per-level shapes (L levels in front).
ARRAY_KEYS: dict[str, str] = {
    "z": "(N, d) standard-normal samples, chain-major (chain c's states are contiguous)",
    "y": "(N,) responses",
    "aux": "(N, n_aux) caller's per-sample values, carried along the chains like y",
    "chain": "(N,) chain number (level 0: the sample index)",
    "step": "(N,) position along the chain (0: the seed)",
    "parent": "(N,) the seed's sample index in the previous level (level 0: -1)",
    "threshold": "() level threshold: intermediate b_k, or b* at a converged final level",
    "n_below": "() samples below the threshold",
    "acceptance": "() accepted moves / proposed moves (level 0: NaN)",
    "scale": "() proposal scale lambda at the end of the level",
    "evaluations": "() model evaluations of the level",
}


def check_int(name: str, v: object, low: int) -> int:
    """``v`` as an int, or :class:`SubsetError` unless it is an integer >= ``low``.

    Parameters
    ----------
    name : str
        The option's name, for the message.
    v : object
        The value; a ``bool`` is refused.
    low : int
        The smallest allowed value.

    Returns
    -------
    int
        ``v`` as a Python int.

    Raises
    ------
    SubsetError
        If ``v`` is not an int (or NumPy integer) >= ``low``.
    """
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
        raise SubsetError(f"{name}: {v!r} is not an integer >= {low}")
    return int(v)


@dataclass(frozen=True)
class SubsetOptions:
    """Settings of one subset simulation; validated on construction (:class:`SubsetError`).

    Parameters
    ----------
    dim : int
        Dimension d of the standard-normal space, >= 1.
    threshold : float
        b*: the event is y(z) < threshold (finite).
    samples_per_level : int
        N, samples per level, >= 2; N p0 must be an integer.
    p0 : float
        Target conditional probability per level, in (0, 0.5].
    max_levels : int
        Levels at most, level 0 included (1 = plain Monte Carlo), >= 1.
    seed : int
        Root of every random stream, >= 0.
    spawn_prefix : tuple of int
        Leading spawn-key entries (e.g. a grid point), so several runs can share ``seed``.
    proposal : {"adaptive", "unit", "acs"}
        Proposal spread of the component steps (see :mod:`pipeline.stats.subset`).
    target_acceptance : float
        a* of the adaptive spread, in (0, 1).
    initial_scale : float
        lambda at level 1 of the adaptive spread, > 0.
    confidence : float
        Level of the interval, in (0, 1).
    n_aux : int
        Columns of the caller's per-sample values passed to ``tell`` (>= 0).
    """

    dim: int
    threshold: float
    samples_per_level: int = 2000
    p0: float = 0.1
    max_levels: int = 8
    seed: int = 0
    spawn_prefix: tuple[int, ...] = ()
    proposal: str = "adaptive"
    target_acceptance: float = 0.44
    initial_scale: float = 0.6
    confidence: float = 0.95
    n_aux: int = 0

    def __post_init__(self) -> None:
        check_int("dim", self.dim, 1)
        n = check_int("samples_per_level", self.samples_per_level, 2)
        check_int("max_levels", self.max_levels, 1)
        check_int("seed", self.seed, 0)
        check_int("n_aux", self.n_aux, 0)
        if not isinstance(self.spawn_prefix, tuple):
            raise SubsetError(f"spawn_prefix: {self.spawn_prefix!r} is not a tuple of integers")
        for i, k in enumerate(self.spawn_prefix):
            check_int(f"spawn_prefix[{i}]", k, 0)
        for name, v in (("threshold", self.threshold), ("p0", self.p0),
                        ("target_acceptance", self.target_acceptance),
                        ("initial_scale", self.initial_scale), ("confidence", self.confidence)):
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise SubsetError(f"{name}: {v!r} is not a number")
        if not math.isfinite(self.threshold):
            raise SubsetError(f"threshold: {self.threshold!r} is not a finite number")
        if not 0.0 < self.p0 <= 0.5:
            raise SubsetError(f"p0: {self.p0!r} is outside the allowed range (0, 0.5]")
        nc = n * self.p0
        if abs(nc - round(nc)) > 1e-9 * n or round(nc) < 1:
            raise SubsetError(f"samples_per_level * p0: {n} * {self.p0} = {nc:g} must be an "
                              "integer >= 1 (the number of chains)")
        if self.proposal not in PROPOSALS:
            raise SubsetError(f"proposal: {self.proposal!r}; allowed: {', '.join(PROPOSALS)}")
        if not 0.0 < self.target_acceptance < 1.0:
            raise SubsetError(f"target_acceptance: {self.target_acceptance!r} is outside the "
                              "allowed range (0, 1)")
        if not 0.0 < self.initial_scale < math.inf:
            raise SubsetError(f"initial_scale: {self.initial_scale!r} is outside the allowed "
                              "range (0, inf)")
        if not 0.0 < self.confidence < 1.0:
            raise SubsetError(f"confidence: {self.confidence!r} is outside the allowed range "
                              "(0, 1)")

    @property
    def n_chains(self) -> int:
        """N_c = N p0: chains per level (and samples below an intermediate threshold)."""
        return round(self.samples_per_level * self.p0)


@dataclass(frozen=True)
class SubsetResult:
    """Estimate of a subset simulation; plain numbers and arrays.

    ``probability`` is prod_k p_k; ``cov`` the Au-Beck coefficient of variation with
    independent levels (it under-estimates: see the module docstring), ``cov_upper`` the one
    with fully correlated levels, ``cov_lineage`` the genealogy estimate (from
    ``n_lineages`` level-0 ancestors), ``ci`` the lognormal interval from ``cov_interval`` =
    sqrt(max(cov, cov_lineage) cov_upper). Unless
    ``status == "converged"`` the estimate is not reliable (it may be 0, then ``ci`` is
    (0, bound)) and ``bound`` = the estimated probability of the last level's event, which
    contains the target event, is what to report. Per level (length L): ``thresholds``,
    ``conditional_probabilities``, ``level_cov``, ``gamma``, ``acceptance``,
    ``level_evaluations``. ``final_z`` (N, d), ``final_y``, ``final_aux`` are the last level's
    samples, ``failing`` their mask y < b* and ``final_lineage`` their level-0 ancestor;
    ``z_mean``, ``z_std``, ``z_se`` (and ``aux_...``) the mean, standard deviation and the
    standard error of the mean over the failing ones (the disorder given the event). The
    failing samples descend from only ``n_lineages`` level-0 samples, so the standard error is
    the cluster (ratio-estimator) one over lineages, sqrt(sum_i (S_i - n_i mean)^2) / n with
    S_i, n_i the sum and count of lineage i: std / sqrt(n) would be several times too small.
    ``design_point`` is the failing sample of smallest |z| over all levels (NaN if none),
    ``design_beta`` its norm.
    """

    probability: float
    cov: float
    cov_upper: float
    cov_lineage: float
    cov_interval: float
    n_lineages: int
    ci: tuple[float, float]
    confidence: float
    status: str
    bound: float
    evaluations: int
    threshold: float
    thresholds: FloatArray
    conditional_probabilities: FloatArray
    level_cov: FloatArray
    gamma: FloatArray
    acceptance: FloatArray
    level_evaluations: IntArray
    final_z: FloatArray
    final_y: FloatArray
    final_aux: FloatArray
    failing: BoolArray
    final_lineage: IntArray
    z_mean: FloatArray
    z_std: FloatArray
    z_se: FloatArray
    aux_mean: FloatArray
    aux_std: FloatArray
    aux_se: FloatArray
    design_point: FloatArray
    design_beta: float

    @property
    def converged(self) -> bool:
        """True when the last level reached b* (the estimate is an estimate, not a bound)."""
        return self.status == CONVERGED

    @property
    def n_levels(self) -> int:
        """Levels sampled, level 0 included."""
        return int(self.thresholds.size)

    @property
    def plain_mc_evaluations(self) -> float:
        """Plain Monte Carlo evaluations for the same CoV: (1 - P) / (P cov^2)."""
        return plain_mc_evaluations(self.probability, self.cov)

    def conditional(self, values: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Mean, standard deviation and standard error of the mean of ``values`` over the
        failing last-level samples (the standard error clustered by lineage, as ``z_se``).

        Parameters
        ----------
        values : ndarray, shape (N, ...)
            One row per last-level sample, aligned with ``final_z`` (e.g. the disorder
            factors F^-1(Phi(z)) per car).

        Returns
        -------
        mean, std, se : ndarray, shape values.shape[1:]
            NaN without failing samples (std, se: with fewer than two).
        """
        v = np.asarray(values, dtype=float)
        if v.ndim == 0 or v.shape[0] != self.failing.size:
            raise SubsetError(f"values: shape {v.shape}; expected ({self.failing.size}, ...), "
                              "one row per last-level sample")
        return _moments(v[self.failing], self.final_lineage[self.failing])


def plain_mc_evaluations(probability: float, cov: float) -> float:
    """Plain Monte Carlo sample size for coefficient of variation ``cov``: (1 - P)/(P cov^2).

    Parameters
    ----------
    probability : float
        The probability P.
    cov : float
        The coefficient of variation to reach.

    Returns
    -------
    float
        The sample size (inf when P or cov is 0).
    """
    if not (probability > 0 and cov > 0):
        return math.inf
    return (1.0 - probability) / (probability * cov * cov)


def lognormal_interval(probability: float, cov: float, confidence: float
                       ) -> tuple[float, float]:
    """Interval P exp(-+ z_c s), s^2 = ln(1 + cov^2), the upper end at most 1.

    Parameters
    ----------
    probability, cov : float
        Estimate and its coefficient of variation.
    confidence : float
        Two-sided level in (0, 1).

    Returns
    -------
    (lower, upper) : tuple of float
        (0, 1) when P <= 0 or cov is not finite.
    """
    if not (probability > 0 and math.isfinite(cov)):
        return 0.0, 1.0
    zc = float(ndtri(0.5 + confidence / 2))
    s = math.sqrt(math.log1p(cov * cov))
    return probability * math.exp(-zc * s), min(1.0, probability * math.exp(zc * s))


def level_gamma(indicator: BoolArray, chain: IntArray) -> float:
    """Au-Beck correlation factor gamma of one level's indicator.

    Parameters
    ----------
    indicator : ndarray of bool, shape (N,)
        1{y < b_k}, chain-major (a chain's states contiguous and in order).
    chain : ndarray of int, shape (N,)
        Chain number of each sample (all distinct at level 0: gamma = 0).

    Returns
    -------
    float
        2 sum_D (n_D / N) R(D) / R(0), R(D) the mean of I I' over the lag-D pairs minus p^2
        and R(0) = p (1 - p); 0 when p is 0 or 1.
    """
    ind = np.asarray(indicator, dtype=float)
    ch = np.asarray(chain)
    n = ind.size
    p = float(ind.mean()) if n else 0.0
    r0 = p * (1.0 - p)
    gamma = 0.0
    if r0 <= 0.0:
        return gamma
    for lag in range(1, n):
        same = ch[:-lag] == ch[lag:]
        n_pairs = int(np.count_nonzero(same))
        if n_pairs == 0:
            break  # chains are contiguous: no pair at lag D, none beyond it
        r = float(np.sum((ind[:-lag] * ind[lag:])[same])) / n_pairs - p * p
        gamma += 2.0 * (n_pairs / n) * r / r0
    return gamma


def lineages(parent: IntArray) -> IntArray:
    """The level-0 ancestor of every last-level sample.

    Parameters
    ----------
    parent : ndarray of int, shape (L, N)
        Per level, the seed's sample index in the previous level (level 0: unused).

    Returns
    -------
    ndarray of int, shape (N,)
    """
    par = np.asarray(parent)
    idx = np.arange(par.shape[1])
    for k in range(par.shape[0] - 1, 0, -1):
        idx = par[k][idx]
    return np.asarray(idx, dtype=np.intp)


def lineage_cov(lineage: IntArray, failing: BoolArray) -> tuple[float, int]:
    """Genealogy CoV of a subset estimate (see the module docstring).

    Parameters
    ----------
    lineage : ndarray of int, shape (N,)
        Level-0 ancestor of each last-level sample (:func:`lineages`).
    failing : ndarray of bool, shape (N,)
        The last level's failing samples.

    Returns
    -------
    cov : float
        sqrt(sum_i (c_i - c_mean)^2) / sum_i c_i over the N level-0 samples i, c_i the failing
        descendants of i (inf without a failing sample).
    n_lineages : int
        Level-0 samples with failing descendants.
    """
    fail = np.asarray(failing, dtype=bool)
    if not fail.any():
        return math.inf, 0
    c = np.bincount(np.asarray(lineage)[fail], minlength=fail.size).astype(float)
    total = float(c.sum())
    dev = c - total / c.size
    return math.sqrt(float(dev @ dev)) / total, int(np.count_nonzero(c))


def _moments(v: FloatArray, lineage: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    n, shape = v.shape[0], v.shape[1:]
    nan = np.full(shape, np.nan)
    if n == 0:
        return nan, nan.copy(), nan.copy()
    mean = v.mean(axis=0)
    if n == 1:
        return np.asarray(mean), nan, nan.copy()
    # cluster standard error of a ratio estimator: residuals summed per lineage
    _, grp = np.unique(lineage, return_inverse=True)
    flat = (v - mean).reshape(n, -1)
    sums = np.zeros((int(grp.max()) + 1, flat.shape[1]))
    np.add.at(sums, grp, flat)
    se = np.sqrt(np.sum(sums * sums, axis=0)).reshape(shape) / n
    return np.asarray(mean), np.asarray(v.std(axis=0, ddof=1)), np.asarray(se)


def subset_estimate(arrays: Mapping[str, np.ndarray], threshold: float, *,
                    confidence: float = 0.95, status: str = RUNNING) -> SubsetResult:
    """The estimate from the level arrays of a subset simulation.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        ``SubsetSampler.to_arrays()`` (keys ``z``, ``y``, ``aux``, ``chain``, ``parent``,
        ``threshold``, ``n_below``, ``acceptance``, ``evaluations`` used), at least one level.
    threshold : float
        b* of the run.
    confidence : float
        Level of the interval, in (0, 1).
    status : str
        The run's status (``SubsetSampler.status``); with "running" the result is the
        estimate of the completed levels, read like an unconverged one.

    Returns
    -------
    SubsetResult
    """
    y = np.asarray(arrays["y"], dtype=float)
    if y.ndim != 2 or y.shape[0] < 1:
        raise SubsetError(f"arrays: y has shape {y.shape}; expected (levels >= 1, N)")
    z = np.asarray(arrays["z"], dtype=float)
    aux = np.asarray(arrays["aux"], dtype=float)
    chain = np.asarray(arrays["chain"])
    thr = np.asarray(arrays["threshold"], dtype=float)
    m, n = y.shape
    p = np.empty(m)
    gamma = np.empty(m)
    for k in range(m):
        ind = y[k] < (thr[k] if k < m - 1 else threshold)
        p[k] = np.count_nonzero(ind) / n
        gamma[k] = level_gamma(ind, chain[k])
    with np.errstate(divide="ignore", invalid="ignore"):
        # 1 + gamma < 0 is estimation noise (chains are positively correlated): no variance < 0
        delta = np.where(p > 0, np.sqrt((1 - p) / (n * p) * np.maximum(1 + gamma, 0.0)), np.inf)
    prob = float(np.prod(p))
    cov = float(np.sqrt(np.sum(delta * delta)))
    bound = float(np.prod(p[:-1]) * int(np.asarray(arrays["n_below"])[-1]) / n)
    failing = y[-1] < threshold
    lineage = lineages(np.asarray(arrays["parent"]))
    cov_lin, n_lin = lineage_cov(lineage, failing)
    cov_upper = float(np.sum(delta))
    cov_ci = math.sqrt(max(cov, cov_lin) * cov_upper)
    ci = lognormal_interval(prob, cov_ci, confidence) if prob > 0 else (0.0, bound)
    z_mean, z_std, z_se = _moments(z[-1][failing], lineage[failing])
    aux_mean, aux_std, aux_se = _moments(aux[-1][failing], lineage[failing])
    fz = z[y < threshold]
    dp = (fz[int(np.argmin(np.einsum("ij,ij->i", fz, fz)))].copy() if fz.shape[0]
          else np.full(z.shape[-1], np.nan))
    ev = np.asarray(arrays["evaluations"]).astype(np.intp)
    return SubsetResult(
        probability=prob, cov=cov, cov_upper=cov_upper, cov_lineage=cov_lin,
        cov_interval=cov_ci,
        n_lineages=n_lin, ci=ci,
        confidence=confidence, status=status, bound=bound, evaluations=int(ev.sum()),
        threshold=float(threshold), thresholds=thr.copy(), conditional_probabilities=p,
        level_cov=delta, gamma=gamma,
        acceptance=np.asarray(arrays["acceptance"], dtype=float).copy(), level_evaluations=ev,
        final_z=z[-1].copy(), final_y=y[-1].copy(), final_aux=aux[-1].copy(), failing=failing,
        final_lineage=lineage, z_mean=z_mean, z_std=z_std, z_se=z_se, aux_mean=aux_mean,
        aux_std=aux_std, aux_se=aux_se, design_point=dp,
        design_beta=float(np.linalg.norm(dp)))


__all__ = ["ARRAY_KEYS", "CONVERGED", "MAX_LEVELS", "PROPOSALS", "RUNNING", "STALLED",
           "SubsetError", "SubsetOptions", "SubsetResult", "check_int", "level_gamma",
           "lineage_cov", "lineages", "lognormal_interval", "plain_mc_evaluations",
           "subset_estimate"]
