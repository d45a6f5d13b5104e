"""Active learning (pipeline.stats.active) on analytic limit states: does its interval cover
the truth, and with how many evaluations?

Run: ``python benchmarks/bench_active.py [--seeds 20] [--first 1] [--cases lin16-3 ...]
[--samples 4000] [--batch 8] [--budget 500] [--correction 250] [--jobs 2]``

Cases (``shape dim - log10 p``): ``lin16-3``, ``lin16-6``, ``lin32-3``, ``lin32-6`` (y = beta -
sum(z) / sqrt(d), P = Phi(-beta) exactly) and ``curved16-3``, ``curved16-6``, ``curved32-3``,
``curved32-6`` (y = beta - z_1 + k sum_{j>1} (log(1 + z_j^2) - c), k = 0.3 / sqrt(d): curved in
every other variable and not a polynomial; its P by 4e5 draws of the conditional expectation).
Each seed runs the learner without the engine (initial design 2d, rounds of ``--batch``,
target CoV 0.1, at most ``--budget`` evaluations, ``--correction`` of them kept for the
correction stage); printed per case: the coverage of the 95 %
intervals, the mean estimate / truth, the empirical CoV over the seeds against the mean
reported CoV, the evaluations (mean and max) and the seconds per run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
from scipy.special import ndtr, ndtri

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.stats.active import active_learning  # noqa: E402

Limit = Callable[[np.ndarray], np.ndarray]


def case(name: str) -> tuple[Limit, int, float]:
    """The limit state, dimension and exact (or 4e5-draw) probability of a case name."""
    shape, rest = name.rstrip("0123456789-").rstrip("0123456789"), name
    dim = int(rest[len(shape):].split("-")[0])
    p = 10.0 ** -int(rest.split("-")[1])
    beta = -float(ndtri(p))
    if shape == "lin":
        return (lambda z: beta - z.sum(axis=1) / math.sqrt(dim)), dim, p
    k = 0.3 / math.sqrt(dim)
    c = 0.6358
    s = (np.log1p(np.random.default_rng(7).standard_normal((400_000, dim - 1)) ** 2)
         - c).sum(axis=1)
    truth = float(ndtr(-(beta + k * s)).mean())
    return (lambda z: beta - z[:, 0] + k * (np.log1p(z[:, 1:] ** 2) - c).sum(axis=1)), dim, truth


def one_seed(name: str, batch: int, budget: int, samples: int, correction: int,
             seed: int) -> tuple[float, bool, float, int, bool, float]:
    """One learner run: estimate, interval covers the truth, CoV, evaluations, converged, s."""
    fn, dim, truth = case(name)
    t0 = time.perf_counter()
    r = active_learning(fn, dim, 0.0, seed=seed, initial=2 * dim, batch=batch,
                        max_evaluations=budget, samples_per_level=samples, target_cov=0.1,
                        correction=correction)
    return (r.probability, r.ci[0] <= truth <= r.ci[1], r.cov, r.evaluations, r.converged,
            time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=1)
    ap.add_argument("--cases", nargs="+", default=["lin16-3", "lin16-6", "lin32-3", "lin32-6",
                                                   "curved16-3", "curved16-6", "curved32-3",
                                                   "curved32-6"])
    ap.add_argument("--samples", type=int, default=4000, help="surrogate samples per level")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--budget", type=int, default=500)
    ap.add_argument("--correction", type=int, default=250,
                    help="evaluations kept for the correction stage (0: none)")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    args = ap.parse_args()
    print("| case | truth | seeds | covered | mean P / truth | empirical CoV | mean CoV "
          "| evaluations mean (max) | converged | s per run |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        truth = case(name)[2]
        seeds = range(args.first, args.first + args.seeds)
        job = partial(one_seed, name, args.batch, args.budget, args.samples, args.correction)
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as ex:
                rows = list(ex.map(job, seeds))
        else:
            rows = [job(s) for s in seeds]
        p = np.array([x[0] for x in rows])
        cov = np.array([x[2] for x in rows])
        ev = np.array([x[3] for x in rows])
        print(f"| {name} | {truth:.4g} | {len(rows)} | {sum(x[1] for x in rows)}/{len(rows)} | "
              f"{p.mean() / truth:.3f} | {p.std(ddof=1) / p.mean() if p.size > 1 else math.nan:.3f}"
              f" | {np.mean(cov[np.isfinite(cov)]):.3f} | {ev.mean():.0f} ({ev.max()}) | "
              f"{sum(x[4] for x in rows)}/{len(rows)} | "
              f"{np.mean([x[5] for x in rows]):.0f} |", flush=True)


if __name__ == "__main__":
    main()
