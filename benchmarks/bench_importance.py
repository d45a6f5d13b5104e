"""Experiment (issue 16, not a product feature): importance sampling after subset simulation,
guided by a surrogate fitted to the subset samples, on limit states of known probability and
on the train at p ~ 1e-3 through the engine's block evaluator.

Run: ``python benchmarks/bench_importance.py analytic [--seeds 20]`` (a few minutes) and
``python benchmarks/bench_importance.py train --plain STORE [--seeds 20] [--importance 1000]
[--margin loo|fit]`` (about 50 s per seed on one core; ``--first`` picks the first seed, so
two processes can split the seeds). Results and what they mean: docs/rare_events.md
("Beyond subset simulation") and benchmarks/results.md.

Why. Subset simulation at P ~ 1e-3 saves plain Monte Carlo's evaluations by 3-5 times only:
three levels of correlated chains (13 times at most even with uncorrelated chains, p0 = 0.1).
Its samples, though, trace the response from the bulk down to the event. This stage fits a
cheap surrogate to them and spends its evaluations where the surrogate says the event is
(multifidelity importance sampling: Peherstorfer, Cui, Marzouk & Willcox 2016), with a
defensive share from the prior, so that the estimate is unbiased whatever the surrogate: a
poor one only raises the variance, and every weight is at most 1 / alpha.

Method, with u = Phi(z) (the disorder's own probability scale):

1. Surrogate: a quadratic polynomial s(u) (full when there are >= 10 samples per term, else
   with squares only: 1 + 2d terms), fitted by weighted least squares to every subset sample
   (responses y - b*, capped; weight 1 / (1 + max(y - b*, 0) / sd(y))).
2. Surrogate event F~ = {s(u) < m}: m is the largest leave-one-out prediction over the subset
   samples in the event (at least 0) plus the leave-one-out residual spread over the lowest
   fifth of the responses (``--margin fit``: in-sample predictions and residuals instead).
3. Proposal: q = alpha phi + (1 - alpha) phi 1[F~] / P~ with fixed counts: round(alpha n)
   samples from the prior, the rest from the prior restricted to F~ (rejection on s, no model
   evaluation); P~ from at least SURROGATE_DRAWS rejection draws.
4. Estimate: P = mean(w 1[y < b*]), w = 1 / (alpha + (1 - alpha) 1[F~] / P~) (balance
   heuristic); CoV from the sample variance plus P~'s; lognormal interval. Fewer than
   MIN_HITS samples in the event: not usable (the subset estimate stands).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import special

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from pipeline.codes import FloatArray  # noqa: E402
from pipeline.stats import subset_simulation  # noqa: E402
from pipeline.stats.subset_stats import lognormal_interval  # noqa: E402

ALPHA = 0.1  #: the prior's share of the samples (defensive mixture)
KEY = 1_000_000  #: spawn-key element of this stage's streams (levels use 0 .. max_levels - 1)
BATCH = 200_000  #: rejection draws per batch
SURROGATE_DRAWS = 1_000_000  #: at least this many draws estimate P~
MAX_DRAWS = 200_000_000  #: give up beyond this (F~ too small for its samples)
MIN_HITS = 10  #: fewer samples in the event: the estimate is not used


class ImportanceError(ValueError):
    """The stage cannot run (no failing subset sample, or F~ too small to sample)."""


@dataclass(frozen=True)
class QuadraticSurrogate:
    """s(u) = constant + linear.u + u.quadratic.u, and the surrogate event s(u) < margin."""

    constant: float
    linear: FloatArray
    quadratic: FloatArray
    margin: float
    residual_std: float

    def __call__(self, u: FloatArray) -> FloatArray:
        """s(u) of the rows of ``u`` (shape (m, d))."""
        u = np.asarray(u, dtype=float)
        return self.constant + u @ self.linear + np.einsum("ij,ij->i", u @ self.quadratic, u)


def _features(u: FloatArray) -> FloatArray:
    iu = np.triu_indices(u.shape[1])
    return np.hstack([np.ones((u.shape[0], 1)), u, u[:, iu[0]] * u[:, iu[1]]])


def fit_surrogate(z: FloatArray, y: FloatArray, *, cap: float, margin: str = "loo"
                  ) -> QuadraticSurrogate:
    """Fit the quadratic surrogate of y (the response minus b*; y < 0 is the event).

    Parameters
    ----------
    z : ndarray, shape (n, d)
        The subset samples (standard-normal coordinates).
    y : ndarray, shape (n,)
        Their responses minus the event's threshold; +inf (e.g. stable up to u_max) allowed.
    cap : float
        Responses above it (and +inf) count as ``cap``.
    margin : {"loo", "fit"}
        Leave-one-out or in-sample predictions and residuals set the margin.

    Returns
    -------
    QuadraticSurrogate

    Raises
    ------
    ImportanceError
        Without failing samples, or with fewer samples than the surrogate's terms.
    """
    z, y = np.asarray(z, dtype=float), np.asarray(y, dtype=float)
    n, d = z.shape
    n_terms = 1 + d + d * (d + 1) // 2
    fail = y < 0
    if not fail.any():
        raise ImportanceError("no subset sample lies in the event")
    if n < 2 * (1 + 2 * d):
        raise ImportanceError(f"{n} subset samples fit no surrogate of {1 + 2 * d} "
                              f"terms (need >= {2 * (1 + 2 * d)})")
    u = special.ndtr(z)
    yc = np.minimum(y, cap)
    full = n >= 10 * n_terms
    x = _features(u) if full else np.hstack([np.ones((n, 1)), u, u * u])
    wt = 1.0 / (1.0 + np.maximum(yc, 0.0) / (float(np.std(yc)) + 1e-300))
    a = x * wt[:, None]
    q, r = np.linalg.qr(a)
    coef = np.linalg.solve(r, q.T @ (yc * wt))
    lev = np.minimum(np.einsum("ij,ij->i", q, q), 1.0 - 1e-12)
    s = x @ coef
    loo = yc - (yc - s) / (1.0 - lev) if margin == "loo" else s  # leave-one-out predictions
    near = yc <= np.quantile(yc, 0.2)
    res = float(np.std((loo - yc)[near]))
    quad = np.zeros((d, d))
    if full:
        iu = np.triu_indices(d)
        quad[iu] = coef[1 + d:]
        quad = (quad + quad.T) / 2
    else:
        quad[np.diag_indices(d)] = coef[1 + d:]
    return QuadraticSurrogate(float(coef[0]), coef[1:1 + d].copy(), quad,
                              max(float(loo[fail].max()), 0.0) + res, res)


@dataclass(frozen=True)
class ImportancePlan:
    """The importance samples: ``z`` (n, d), the first ``n_prior`` from the prior; ``inside``
    (n,) whether each lies in F~; ``surrogate_probability`` P~ from ``draws`` draws."""

    z: FloatArray
    n_prior: int
    inside: np.ndarray
    surrogate_probability: float
    draws: int


def _rng(seed: int, key: tuple[int, ...]) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def importance_plan(surrogate: QuadraticSurrogate, n: int, dim: int, seed: int,
                    prefix: tuple[int, ...] = ()) -> ImportancePlan:
    """Draw the ``n`` importance samples (no model evaluation).

    Parameters
    ----------
    surrogate : QuadraticSurrogate
        From :func:`fit_surrogate`.
    n : int
        Samples; round(ALPHA n) of them from the prior.
    dim : int
        The dimension d.
    seed : int
        The study seed.
    prefix : tuple of int
        The spawn-key prefix (as the subset sampler's).

    Returns
    -------
    ImportancePlan

    Raises
    ------
    ImportanceError
        If F~ holds fewer than n - n_prior of ``MAX_DRAWS`` prior draws.
    """
    n_prior = round(ALPHA * n)
    prior = _rng(seed, (*prefix, KEY, 0, 0)).standard_normal((n_prior, dim))
    need, kept, inside, draws, b = n - n_prior, [], 0, 0, 0
    while draws < SURROGATE_DRAWS or inside < need:
        if draws >= MAX_DRAWS:
            raise ImportanceError(f"the surrogate event holds {inside} of {draws} prior draws; "
                                  f"{need} are needed")
        u = _rng(seed, (*prefix, KEY, 1, b)).random((BATCH, dim))
        hit = surrogate(u) < surrogate.margin
        if inside < need:
            kept.append(u[hit][:need - inside])
        inside += int(np.count_nonzero(hit))
        draws += BATCH
        b += 1
    restricted = special.ndtri(np.clip(np.vstack(kept), 1e-300, 1.0 - 2**-53))
    z = np.vstack([prior, restricted])
    ins = surrogate(special.ndtr(z)) < surrogate.margin
    ins[n_prior:] = True
    return ImportancePlan(z, n_prior, ins, inside / draws, draws)


@dataclass(frozen=True)
class ImportanceResult:
    """The estimate of the stage (see the module docstring); ``weights`` per sample."""

    probability: float
    cov: float
    ci: tuple[float, float]
    weights: FloatArray
    hits: int
    outside: int
    surrogate_probability: float

    @property
    def usable(self) -> bool:
        """At least ``MIN_HITS`` samples in the event (else the subset estimate stands)."""
        return self.hits >= MIN_HITS and self.probability > 0


def importance_estimate(plan: ImportancePlan, y: FloatArray, confidence: float,
                        interval: Callable[[float, float, float], tuple[float, float]]
                        ) -> ImportanceResult:
    """The estimate from the plan's responses.

    Parameters
    ----------
    plan : ImportancePlan
        The samples.
    y : ndarray, shape (n,)
        Their responses minus b* (event: y < 0).
    confidence : float
        Level of the interval.
    interval : callable
        ``interval(p, cov, confidence)`` -> (lower, upper), e.g. the lognormal one.

    Returns
    -------
    ImportanceResult
    """
    y = np.asarray(y, dtype=float)
    n, pt = y.size, plan.surrogate_probability
    w = 1.0 / (ALPHA + (1.0 - ALPHA) * plan.inside / pt)
    fail = y < 0
    f = np.where(fail, w, 0.0)
    p = float(f.mean())
    if p > 0:
        rel = float(np.var(f, ddof=1)) / (n * p * p) + (1.0 - pt) / (plan.draws * pt)
        cov = math.sqrt(rel)
        ci = interval(p, cov, confidence)
    else:
        cov, ci = math.inf, (0.0, math.nan)
    return ImportanceResult(p, cov, (float(ci[0]), float(ci[1])), w,
                            int(np.count_nonzero(fail)),
                            int(np.count_nonzero(fail & ~plan.inside)), pt)


def subset_importance(fn: Callable[[FloatArray], FloatArray], dim: int, seed: int, *,
                      n_sus: int = 500, n_is: int = 1000, cap: float = math.inf,
                      margin: str = "loo") -> tuple[Any, ImportanceResult | None]:
    """Subset simulation of P[fn(z) < 0] (aCS, p0 = 0.1), then the importance stage on a
    surrogate of all its samples; None when it did not converge or F~ cannot be sampled."""
    zs: list[FloatArray] = []
    ys: list[FloatArray] = []

    def recorded(z: FloatArray) -> FloatArray:
        y = np.asarray(fn(z), dtype=float).reshape(-1)
        zs.append(np.array(z))
        ys.append(y)
        return y

    r = subset_simulation(recorded, dim, 0.0, samples_per_level=n_sus, seed=seed,
                          proposal="acs", max_levels=12)
    if not r.converged:
        return r, None
    try:
        s = fit_surrogate(np.vstack(zs), np.concatenate(ys), cap=cap, margin=margin)
        plan = importance_plan(s, n_is, dim, seed)
    except ImportanceError:
        return r, None
    return r, importance_estimate(plan, fn(plan.z), 0.95, lognormal_interval)


def summary(name: str, truth: float, rows: list[tuple[Any, ImportanceResult | None]],
            n_is: int) -> str:
    """One table row: both estimators over the seeds against the truth."""
    out = [name]
    for label, vals in (("subset", [(r.probability, r.cov_interval, r.ci, r.evaluations)
                                    for r, _ in rows]),
                        ("+IS", [(i.probability, i.cov, i.ci, r.evaluations + n_is)
                                 for r, i in rows if i is not None and i.usable])):
        if len(vals) < 2:
            out.append(f"{label}: usable in {len(vals)}/{len(rows)}")
            continue
        p = np.array([v[0] for v in vals])
        emp = float(p.std(ddof=1) / p.mean())
        ev = float(np.mean([v[3] for v in vals]))
        cover = np.mean([v[2][0] <= truth <= v[2][1] for v in vals])
        gain = (1 - truth) / (truth * emp**2) / ev
        out.append(f"{label} ({len(vals)}/{len(rows)}): mean/P {p.mean() / truth:.3f}, CoV "
                   f"{emp:.3f} (estimated {np.mean([v[1] for v in vals]):.3f}), covers "
                   f"{cover:.2f}, {ev:.0f} evaluations, gain {gain:.1f}x")
    return " | ".join(out)


def analytic(seeds: int, n_is: int, margin: str) -> None:
    import bench_subset as bs

    cases = [bs.Case("linear", 16, 1e-3, "linear"), bs.Case("linear", 32, 1e-3, "linear"),
             bs.Case("orthant", 16, 1e-3, "orthant"), bs.Case("linear", 32, 1e-6, "linear"),
             bs.Case("orthant", 16, 1e-6, "orthant"), bs.Case("sphere", 16, 1e-6, "sphere"),
             bs.Case("paraboloid", 16, bs.paraboloid_probability(16), "paraboloid")]
    for c in cases:
        t = time.perf_counter()
        rows = [subset_importance(c.fn(), c.dim, s, n_is=n_is, margin=margin)
                for s in range(seeds)]
        print(summary(f"{c.name} d={c.dim} P={c.probability:.1e}", c.probability, rows, n_is),
              f"({time.perf_counter() - t:.0f} s)", flush=True)


def train(plain: list[Path], first: int, seeds: int, n_is: int, margin: str,
          below: float) -> None:
    import bench_rare_train as brt

    from pipeline.study import resolve_study
    from pipeline.study.rare_engine import _Evaluator

    for pth in plain:
        brt.check_plain(pth)
    k, n = brt.plain_counts(plain, below)
    lo, hi = brt.wilson(k, n)
    print(f"plain Monte Carlo: {k}/{n} = {k / n:.4g} [{lo:.3g}, {hi:.3g}]", flush=True)
    data = {**brt.MODEL, "name": "bench_importance", "seed": 1,
            "rare_event": {"below": below, "samples_per_level": 500}}
    ev = _Evaluator(resolve_study(data), None, 0)
    u_max = float(brt.MODEL["analyses"]["critical_speed"]["u_max"])

    def fn(z: FloatArray) -> FloatArray:
        return ev(z)[0] - below

    rows = []
    for s in range(first, first + seeds):
        t = time.perf_counter()
        r, i = subset_importance(fn, 16, s, n_is=n_is, cap=u_max - below, margin=margin)
        rows.append((r, i))
        line = (f"seed {s}: subset {r.probability:.3g} [{r.ci[0]:.3g}, {r.ci[1]:.3g}] "
                f"({r.evaluations})")
        if i is not None:
            line += (f"; +IS {i.probability:.3g} [{i.ci[0]:.3g}, {i.ci[1]:.3g}] CoV {i.cov:.3f}"
                     f", {i.hits} hits, {i.outside} outside, "
                     f"P~/P {i.surrogate_probability * n / k:.0f}"
                     f", overlap {i.ci[0] <= hi and i.ci[1] >= lo}")
        print(line, f"({time.perf_counter() - t:.0f} s)", flush=True)
    print(summary("train", k / n, rows, n_is))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["analytic", "train"])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--importance", type=int, default=1000)
    ap.add_argument("--margin", choices=["loo", "fit"], default="loo")
    ap.add_argument("--plain", type=Path, nargs="+")
    ap.add_argument("--below", type=float, default=8.43)
    a = ap.parse_args()
    if a.what == "analytic":
        analytic(a.seeds, a.importance, a.margin)
    else:
        if not a.plain:
            ap.error("train needs --plain STORE")
        train(a.plain, a.first, a.seeds, a.importance, a.margin, a.below)


if __name__ == "__main__":
    main()
