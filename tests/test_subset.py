"""Subset simulation (pipeline.stats.subset) on limit states of known probability, its
determinism and resume, input validation; FORM design points (pipeline.stats.form).

The full repetition over >= 50 seeds per case (coverage, bias, CoV) is
benchmarks/bench_subset.py; here a few seeds per case keep the file fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from pipeline.stats import (
    SUBSET_ARRAY_KEYS,
    DesignPointSearch,
    SubsetError,
    SubsetOptions,
    SubsetSampler,
    design_point_from_samples,
    form_design_point,
    plain_mc_evaluations,
    subset_estimate,
    subset_simulation,
)
from pipeline.stats.subset_stats import level_gamma, lineage_cov, lineages, lognormal_interval


def linear(d: int, p: float):
    """y = beta - sum(z) / sqrt(d), P[y < 0] = Phi(-beta) = p."""
    beta = float(-st.norm.ppf(p))
    return lambda z: beta - z.sum(axis=1) / math.sqrt(d)


def run(fn, opts: SubsetOptions, block: int | None = None, reverse: bool = False):
    """Drive a sampler like an engine: blocks of ``block`` rows, optionally last block first."""
    s = SubsetSampler(opts)
    while (z := s.ask()) is not None:
        step = block or max(len(z), 1)
        parts = [(i, fn(z[i:i + step])) for i in range(0, len(z), step)]
        if reverse:
            parts = parts[::-1]
        y = np.empty(len(z))
        for i, v in parts:
            y[i:i + len(v)] = v
        s.tell(y)
    return s


def same_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return all(np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")
               for k in SUBSET_ARRAY_KEYS)


# -- analytic cases ------------------------------------------------------------------------

@pytest.mark.parametrize("d", [16, 32])
@pytest.mark.parametrize("p", [1e-3, 1e-6])
def test_linear_levels(d: int, p: float) -> None:
    """N = 2000, p0 = 0.1: the levels, their cost, and the estimate within 3 of its standard
    deviations (the 95 % interval's coverage: the repeated-seed test and the benchmark)."""
    r = subset_simulation(linear(d, p), d, 0.0, samples_per_level=2000, seed=7)
    assert r.converged and r.status == "converged"
    m = round(-math.log10(p))
    assert r.n_levels in (m, m + 1)
    assert np.allclose(r.conditional_probabilities[:-1], 0.1, atol=0.005)
    # level 0: 2000; then each level grows its ~200 seeds to 2000 states (seeds not re-run)
    n_seeds = np.rint(r.conditional_probabilities[:-1] * 2000)
    assert r.level_evaluations[0] == 2000
    np.testing.assert_array_less(r.level_evaluations[1:], 2000 - n_seeds + 1)
    assert np.all(r.level_evaluations[1:] > 0.99 * (2000 - n_seeds))
    assert r.evaluations == r.level_evaluations.sum()
    assert np.all((r.acceptance[1:] > 0.3) & (r.acceptance[1:] < 0.7))
    assert 0.1 < r.cov < 0.4 and r.cov <= r.cov_upper
    s = math.sqrt(math.log1p(max(r.cov, r.cov_lineage) ** 2))
    assert abs(math.log(r.probability / p)) < 3 * s
    assert r.ci[0] < r.probability < r.ci[1]
    # the gain over plain Monte Carlo at the same CoV: ~5 at 1e-3, ~1000 at 1e-6
    assert r.evaluations < plain_mc_evaluations(p, r.cov) / (3 if p > 1e-4 else 300)


def test_linear_cov_matches_au_beck_over_seeds() -> None:
    """12 seeds (N = 1000) per case, d = 16, 32 and P = 1e-3, 1e-6: the empirical CoV within a
    factor 1.5 of the mean Au-Beck CoV pooled over the cases (a factor 2 per case: 12 seeds
    leave the empirical CoV uncertain by about +-40 %; the benchmark repeats each case over
    100 seeds), the mean within 3 standard errors of the truth, >= 10 of 12 intervals
    covering it."""
    emp2, ab2 = [], []
    for d in (16, 32):
        for p in (1e-3, 1e-6):
            fn = linear(d, p)
            rs = [subset_simulation(fn, d, 0.0, samples_per_level=1000, seed=100 + i)
                  for i in range(12)]
            est = np.array([r.probability for r in rs])
            emp = est.std(ddof=1) / est.mean()
            au_beck = float(np.mean([r.cov for r in rs]))
            assert 1 / 2 < emp / au_beck < 2, (d, p, emp, au_beck)
            assert abs(est.mean() / p - 1) < 3 * emp / math.sqrt(len(rs)), (d, p)
            assert sum(r.ci[0] <= p <= r.ci[1] for r in rs) >= 10, (d, p)
            emp2.append(emp**2)
            ab2.append(au_beck**2)
    assert 1 / 1.5 < math.sqrt(np.mean(emp2) / np.mean(ab2)) < 1.5


def test_chi_square_nonlinear() -> None:
    """y = c - |z|^2 < 0 outside a sphere: P = chi2.sf(c, d), here 1e-5 in d = 16."""
    d, p = 16, 1e-5
    c = float(st.chi2.isf(p, d))
    for seed in (1, 2, 3):
        r = subset_simulation(lambda z, c=c: c - np.einsum("ij,ij->i", z, z), d, 0.0,
                              seed=seed)
        assert r.converged
        assert r.ci[0] <= p <= r.ci[1], (seed, r.probability, r.ci)
        assert np.all(np.sum(r.final_z[r.failing] ** 2, axis=1) > c)
        assert np.all(np.abs(r.z_mean) < 5 * r.z_se)  # the failing directions average to 0


def test_conditional_moments_and_aux() -> None:
    """Given s = sum(z)/sqrt(d) > beta, every z_i has mean E[s | s > beta] / sqrt(d); the aux
    column is carried with its sample along the chains."""
    d, p = 16, 1e-4
    beta = float(-st.norm.ppf(p))

    def fn(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = z.sum(axis=1) / math.sqrt(d)
        return beta - s, np.stack([s, 2 * s], axis=1)

    r = subset_simulation(fn, d, 0.0, seed=3, n_aux=2)
    assert r.converged
    s_mean = st.norm.pdf(beta) / st.norm.sf(beta)  # E[s | s > beta]
    # each component is uncertain: the failing samples descend from ~20 level-0 samples
    assert 10 < r.n_lineages < 60
    assert np.all(np.abs(r.z_mean - s_mean / math.sqrt(d)) < 4 * r.z_se)
    assert np.all(r.z_se > 2 * r.z_std / np.sqrt(r.failing.sum()))  # not std / sqrt(n)
    np.testing.assert_allclose(r.aux_mean, [s_mean, 2 * s_mean], rtol=0.02)
    # aux is exactly the value of the sample it belongs to
    np.testing.assert_array_equal(r.final_aux, fn(r.final_z)[1])
    m, sd, se = r.conditional(r.final_z)
    np.testing.assert_array_equal(m, r.z_mean)
    np.testing.assert_array_equal(sd, r.z_std)
    np.testing.assert_array_equal(se, r.z_se)
    with pytest.raises(SubsetError, match="values: shape"):
        r.conditional(np.zeros((5, 2)))


def test_ties_at_the_quantile() -> None:
    """Responses capped on the safe side (like u_cr capped at u_max): only 5 % of level 0 lies
    below the cap, so the first threshold is the cap itself, with ~100 seeds grown to 20
    states; the estimate stays right."""
    d, p = 16, 1e-5
    beta = float(-st.norm.ppf(p))
    cap = beta - float(st.norm.isf(0.05))

    def fn(z: np.ndarray) -> np.ndarray:
        return np.minimum(beta - z.sum(axis=1) / math.sqrt(d), cap)

    s = run(fn, SubsetOptions(dim=d, threshold=0.0, seed=5))
    a = s.to_arrays()
    assert a["threshold"][0] == cap and 60 < a["n_below"][0] < 140
    assert a["step"][1].max() + 1 == math.ceil(2000 / a["n_below"][0])
    r = s.result()
    assert r.converged and r.ci[0] <= p <= r.ci[1]
    assert r.conditional_probabilities[0] == a["n_below"][0] / 2000


def test_max_levels_and_stalled() -> None:
    d, p = 8, 1e-9
    r = subset_simulation(linear(d, p), d, 0.0, samples_per_level=500, max_levels=3, seed=1)
    assert r.status == "max_levels" and not r.converged and r.n_levels == 3
    # P[y < b_2] contains the event; ~1e-3 (fewer seeds than N p0 where repeated chain
    # states tie at the quantile)
    assert r.bound == pytest.approx(1e-3, rel=0.1) and r.bound > p
    assert r.bound == pytest.approx(np.prod(r.conditional_probabilities[:-1]) * 0.1, rel=0.1)
    assert r.probability <= r.bound and r.ci[0] <= r.ci[1]
    r = subset_simulation(lambda z: np.ones(len(z)), 4, 0.0, samples_per_level=100, seed=1)
    assert r.status == "stalled" and r.probability == 0 and r.ci == (0.0, 0.0)
    assert r.n_levels == 1 and math.isnan(r.design_beta)
    # +inf responses ("stable up to u_max") are accepted and never fail
    r = subset_simulation(lambda z: np.where(z[:, 0] < 0, np.inf, 3.0 - z[:, 0]), 2, 0.0,
                          samples_per_level=1000, seed=2)
    assert r.converged and r.ci[0] <= st.norm.sf(3.0) <= r.ci[1]


# -- determinism and resume ----------------------------------------------------------------

def test_batches_do_not_change_anything() -> None:
    d, p = 16, 1e-4
    fn = linear(d, p)
    opts = SubsetOptions(dim=d, threshold=0.0, samples_per_level=500, seed=11)
    ref = run(fn, opts).to_arrays()
    for block, rev in ((1, False), (7, True), (64, False), (333, True)):
        assert same_arrays(run(fn, opts, block, rev).to_arrays(), ref)
    r1 = subset_simulation(fn, d, 0.0, samples_per_level=500, seed=11)
    r2 = subset_simulation(fn, d, 0.0, samples_per_level=500, seed=11, batch_size=13)
    assert r1.probability == r2.probability and r1.cov == r2.cov and r1.ci == r2.ci
    # another seed or spawn prefix gives other streams
    other = run(fn, SubsetOptions(dim=d, threshold=0.0, samples_per_level=500, seed=11,
                                  spawn_prefix=(3,))).to_arrays()
    assert not np.array_equal(other["z"][0], ref["z"][0])


def test_resume_from_arrays_is_identical() -> None:
    d = 16
    beta = float(-st.norm.ppf(1e-5))

    def fn(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return beta - z.sum(axis=1) / math.sqrt(d), z[:, :3] ** 2

    opts = SubsetOptions(dim=d, threshold=0.0, samples_per_level=500, seed=21, n_aux=3)
    full = SubsetSampler(opts)
    while (z := full.ask()) is not None:
        full.tell(*fn(z))
    ref, res = full.to_arrays(), full.result()
    n_lev = ref["y"].shape[0]
    assert n_lev >= 4
    for k in range(n_lev + 1):
        part = {key: v[:k] for key, v in ref.items()}
        s = SubsetSampler.from_arrays(opts, part)
        assert s.levels_completed == k and s.done == (k == n_lev)
        while (z := s.ask()) is not None:
            s.tell(*fn(z))
        assert same_arrays(s.to_arrays(), ref)
        r = s.result()
        assert (r.probability, r.cov, r.cov_lineage, r.ci) == (
            res.probability, res.cov, res.cov_lineage, res.ci)
    # interrupted mid-level: to_arrays holds the completed levels only; resuming redoes the rest
    s = SubsetSampler(opts)
    while s.levels_completed < 2 or s.round < 4:
        z = s.ask()
        assert z is not None
        s.tell(*fn(z))
    mid = s.to_arrays()
    assert mid["y"].shape[0] == 2
    s = SubsetSampler.from_arrays(opts, mid)
    while (z := s.ask()) is not None:
        s.tell(*fn(z))
    assert same_arrays(s.to_arrays(), ref)
    # the estimate from the arrays alone, as a store reader computes it
    r = subset_estimate(ref, 0.0, status=res.status)
    assert (r.probability, r.cov, r.ci) == (res.probability, res.cov, res.ci)


def test_from_arrays_refuses_other_runs() -> None:
    d = 8
    fn = linear(d, 1e-4)
    opts = SubsetOptions(dim=d, threshold=0.0, samples_per_level=200, seed=1)
    a = run(fn, opts).to_arrays()
    with pytest.raises(SubsetError, match="level 0 samples differ"):
        SubsetSampler.from_arrays(SubsetOptions(dim=d, threshold=0.0, samples_per_level=200,
                                                seed=2), a)
    bad = {k: v.copy() for k, v in a.items()}
    bad["z"][2, 57, 3] += 1e-12
    with pytest.raises(SubsetError, match="level 2 does not replay"):
        SubsetSampler.from_arrays(opts, bad)
    with pytest.raises(SubsetError, match="does not replay"):
        SubsetSampler.from_arrays(SubsetOptions(dim=d, threshold=0.0, samples_per_level=200,
                                                seed=1, proposal="unit"), a)
    with pytest.raises(SubsetError, match="z has shape"):
        SubsetSampler.from_arrays(SubsetOptions(dim=d + 1, threshold=0.0,
                                                samples_per_level=200, seed=1), a)
    with pytest.raises(SubsetError, match="missing scale"):
        SubsetSampler.from_arrays(opts, {k: v for k, v in a.items() if k != "scale"})


# -- protocol and validation ---------------------------------------------------------------

def test_ask_tell_protocol() -> None:
    opts = SubsetOptions(dim=3, threshold=0.0, samples_per_level=20, seed=1)
    s = SubsetSampler(opts)
    with pytest.raises(SubsetError, match="tell: nothing asked"):
        s.tell(np.zeros(20))
    z = s.ask()
    assert z is not None and z.shape == (20, 3)
    np.testing.assert_array_equal(s.ask(), z)  # the same candidates until told
    np.testing.assert_array_equal(s.pending_rows(), np.arange(20))
    with pytest.raises(SubsetError, match=r"y: shape \(19,\); the round asked for 20"):
        s.tell(np.zeros(19))
    with pytest.raises(SubsetError, match="y: NaN"):
        s.tell(np.full(20, np.nan))
    with pytest.raises(SubsetError, match="result: no level completed"):
        s.result()
    assert s.tell(3.0 - z.sum(axis=1))  # level 0 complete
    r = s.result()  # partial: the completed levels
    assert r.status == "running" and not r.converged
    z = s.ask()
    assert z is not None and z.shape[0] <= 2 and s.round == 1
    assert set(s.pending_rows()) <= set(range(0, 20, 10)) | set(range(1, 20, 10))
    s = SubsetSampler(SubsetOptions(dim=3, threshold=0.0, samples_per_level=20, n_aux=2))
    s.ask()
    with pytest.raises(SubsetError, match="aux: missing; n_aux = 2"):
        s.tell(np.zeros(20))
    with pytest.raises(SubsetError, match=r"aux: shape \(20, 3\); expected \(20, 2\)"):
        s.tell(np.zeros(20), np.zeros((20, 3)))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"p0": 0.0}, r"p0: 0.0 is outside the allowed range \(0, 0.5\]"),
    ({"p0": 0.6}, r"p0: 0.6 is outside the allowed range \(0, 0.5\]"),
    ({"p0": 0.15, "samples_per_level": 1001},
     r"samples_per_level \* p0: 1001 \* 0.15 = 150.15 must be an integer >= 1"),
    ({"p0": 0.1, "samples_per_level": 5}, r"= 0.5 must be an integer >= 1"),
    ({"samples_per_level": 1}, r"samples_per_level: 1 is not an integer >= 2"),
    ({"samples_per_level": 100.0}, r"samples_per_level: 100.0 is not an integer >= 2"),
    ({"dim": 0}, r"dim: 0 is not an integer >= 1"),
    ({"max_levels": 0}, r"max_levels: 0 is not an integer >= 1"),
    ({"seed": -1}, r"seed: -1 is not an integer >= 0"),
    ({"threshold": math.inf}, r"threshold: inf is not a finite number"),
    ({"proposal": "gauss"}, r"proposal: 'gauss'; allowed: adaptive, unit"),
    ({"target_acceptance": 1.0}, r"target_acceptance: 1.0 is outside the allowed range"),
    ({"initial_scale": 0.0}, r"initial_scale: 0.0 is outside the allowed range \(0, inf\)"),
    ({"confidence": 1.5}, r"confidence: 1.5 is outside the allowed range \(0, 1\)"),
    ({"n_aux": -1}, r"n_aux: -1 is not an integer >= 0"),
    ({"spawn_prefix": (1, -2)}, r"spawn_prefix\[1\]: -2 is not an integer >= 0"),
    ({"spawn_prefix": [1]}, r"spawn_prefix: \[1\] is not a tuple of integers"),
    ({"p0": "0.1"}, r"p0: '0.1' is not a number"),
])
def test_option_validation(kwargs: dict[str, object], message: str) -> None:
    base: dict[str, object] = {"dim": 4, "threshold": 0.0, "samples_per_level": 100}
    with pytest.raises(ValueError, match=message):
        SubsetOptions(**(base | kwargs))  # type: ignore[arg-type]


# -- statistics helpers --------------------------------------------------------------------

def test_gamma_and_lineage_formulas() -> None:
    # chains whose indicator is constant: rho(D) = 1, gamma = 2 sum (1 - D/L) = L - 1
    n_c, length = 50, 10
    chain = np.repeat(np.arange(n_c), length)
    ind = np.repeat(np.arange(n_c) % 5 == 0, length)
    assert level_gamma(ind, chain) == pytest.approx(length - 1)
    assert level_gamma(ind, np.arange(ind.size)) == 0.0  # level 0: no chains
    assert level_gamma(np.ones(20, bool), np.repeat(np.arange(2), 10)) == 0.0
    # level 0 alone: the lineage CoV is the binomial one
    fail = np.zeros(1000, bool)
    fail[:37] = True
    cov, n = lineage_cov(lineages(np.full((1, 1000), -1)), fail)
    assert n == 37 and cov == pytest.approx(math.sqrt((1 - 0.037) / (1000 * 0.037)))
    assert lineage_cov(np.arange(10), np.zeros(10, bool)) == (math.inf, 0)
    parent = np.array([[-1, -1, -1, -1], [1, 1, 3, 3], [2, 2, 2, 0]])
    np.testing.assert_array_equal(lineages(parent), [3, 3, 3, 1])
    # two lineages of 3 and 1 failing samples among 4 level-0 samples
    cov, n = lineage_cov(lineages(parent), np.ones(4, bool))
    assert n == 2 and cov == pytest.approx(math.sqrt(2**2 + 1 + 1 + 0) / 4)
    lo, hi = lognormal_interval(1e-6, 0.3, 0.95)
    assert lo * hi == pytest.approx(1e-12) and hi / 1e-6 == pytest.approx(
        math.exp(1.959964 * math.sqrt(math.log1p(0.09))), rel=1e-6)
    assert lognormal_interval(0.0, 0.3, 0.95) == (0.0, 1.0)
    assert plain_mc_evaluations(1e-6, 0.1) == pytest.approx((1 - 1e-6) / 1e-8)


# -- FORM ----------------------------------------------------------------------------------

def test_form_design_point() -> None:
    d, p = 16, 1e-6
    beta = float(-st.norm.ppf(p))
    fn = linear(d, p)
    r = subset_simulation(fn, d, 0.0, samples_per_level=1000, seed=4)
    z0, b0 = design_point_from_samples(r.final_z, r.final_y, 0.0)
    assert b0 >= r.design_beta > beta - 1e-9  # all levels' failing samples vs the last level's
    f = form_design_point(fn, r.design_point, 0.0)
    assert f.converged and f.evaluations == f.iterations * (d + 1) <= 3 * (d + 1)
    assert f.beta == pytest.approx(beta, abs=1e-6)
    np.testing.assert_allclose(f.alpha, np.full(d, 1 / math.sqrt(d)), atol=1e-6)
    assert f.probability == pytest.approx(p, rel=1e-5)
    # a curved surface, kappa beta = 0.8: plain HL-RF oscillates; damped, it converges
    para = lambda z: 4.0 - z[:, 0] + 0.1 * np.sum(z[:, 1:] ** 2, axis=1)  # noqa: E731
    z_start = np.r_[4.5, np.full(d - 1, 0.3)]
    f = form_design_point(para, z_start, 0.0)
    assert f.converged and f.beta == pytest.approx(4.0, abs=2e-3) and f.iterations < 20
    with pytest.raises(SubsetError, match="z0: must be a non-empty finite vector"):
        DesignPointSearch(np.full(3, np.nan), 0.0)
    with pytest.raises(SubsetError, match=r"step: 0.0 is outside the allowed range"):
        DesignPointSearch(np.zeros(3), 0.0, step=0.0)
