"""Importance sampling after subset simulation (pipeline.stats.importance): unbiased and
covering on limit states of known probability, refusing itself where its surrogate fails,
deterministic, with bounded weights. Repetitions over 20 seeds, 1e-6 and the train:
benchmarks/bench_importance.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from pipeline.stats import subset_importance
from pipeline.stats.importance import (
    ALPHA,
    ImportanceError,
    fit_surrogate,
    importance_plan,
)

BETA3 = float(-st.norm.ppf(1e-3))


def _linear(d: int, beta: float):
    return lambda z: beta - z.sum(axis=1) / math.sqrt(d)


def _orthant(p: float, k: int = 6):
    c = float(st.norm.ppf(p ** (1 / k)))
    return lambda z: np.max(z[:, :k] - c, axis=1)


@pytest.mark.parametrize(("name", "fn", "dim", "truth"), [
    ("linear d=16", _linear(16, BETA3), 16, 1e-3),
    ("linear d=32", _linear(32, BETA3), 32, 1e-3),
    ("orthant d=16", _orthant(1e-3), 16, 1e-3),
])
def test_unbiased_and_covering_with_fewer_evaluations(name: str, fn, dim: int,
                                                      truth: float) -> None:
    est, cov, covered, evals = [], [], 0, []
    for seed in range(6):
        r, imp = subset_importance(fn, dim, 0.0, seed=seed)
        assert imp is not None and imp.usable, name
        assert imp.outside == 0 and np.all(imp.weights <= 1 / ALPHA + 1e-12)
        est.append(imp.probability)
        cov.append(imp.cov)
        covered += imp.ci[0] <= truth <= imp.ci[1]
        evals.append(r.evaluations + 1000)
    est_a = np.array(est)
    assert abs(est_a.mean() / truth - 1) < 0.15, (name, est_a / truth)
    assert covered >= 5, (name, covered)
    emp = est_a.std(ddof=1) / est_a.mean()
    assert emp < 0.2 and 0.5 < np.mean(cov) / emp < 2.0, (name, emp, np.mean(cov))
    # plain Monte Carlo would need (1 - P) / (P cov^2) evaluations for this CoV
    assert (1 - truth) / (truth * emp**2) / np.mean(evals) > 10, name


def test_a_surrogate_that_misses_the_event_is_not_used() -> None:
    """Outside a sphere the quadratic in u = Phi(z) cannot follow |z|: the restricted samples
    find (almost) nothing, and the stage says so instead of answering."""
    d = 16
    c = float(st.chi2.isf(1e-6, d))
    r, imp = subset_importance(lambda z: c - np.einsum("ij,ij->i", z, z), d, 0.0, seed=0)
    assert r.converged and imp is not None and not imp.usable


def test_plan_is_deterministic_and_restricted() -> None:
    rng = np.random.default_rng(0)
    z = rng.standard_normal((600, 4))
    y = 2.0 - z.sum(axis=1)
    s = fit_surrogate(z, y, cap=np.inf)
    a, b = importance_plan(s, 200, 4, seed=5), importance_plan(s, 200, 4, seed=5)
    assert np.array_equal(a.z, b.z) and a.surrogate_probability == b.surrogate_probability
    assert a.n_prior == 20 and a.inside[20:].all()
    assert not np.array_equal(a.z, importance_plan(s, 200, 4, seed=6).z)
    with pytest.raises(ImportanceError, match="no subset sample lies in the event"):
        fit_surrogate(z, np.abs(y) + 1.0, cap=np.inf)
