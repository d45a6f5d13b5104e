"""Importance sampling after subset simulation (pipeline.stats.importance) on limit states of
known probability, and on the train at p ~ 1e-3 through the engine's block evaluator.

Run: ``python benchmarks/bench_importance.py analytic [--seeds 20]`` (the 1e-3 cases take a minute;
the 1e-6 ones about two minutes per seed, for the rejection sampler's ~10^8 draws) and
``python benchmarks/bench_importance.py train --plain STORE [--seeds 20] [--importance 4000]
[--margin loo|fit] [--per-term 5]`` (about one minute per seed on one core; ``--first`` picks
the first seed, so two processes can split the seeds). Subset simulation with 500 samples per
level (aCS, p0 = 0.1), then the importance stage. Printed per case: both estimators over the
seeds against the truth (mean / truth, CoV over the seeds and estimated, coverage of the 95 %
intervals, evaluations, and the gain: plain Monte Carlo's (1 - P) / (P CoV^2) evaluations for
the CoV over the seeds, over the mean evaluations). Results: benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from pipeline.codes import FloatArray  # noqa: E402
from pipeline.stats import subset_importance  # noqa: E402
from pipeline.stats.importance import PER_TERM, ImportanceResult  # noqa: E402

OPTIONS: dict[str, Any] = {"margin": "loo", "per_term": PER_TERM}

def run_one(fn: Callable[[FloatArray], FloatArray], dim: int, seed: int, n_is: int, *,
            cap: float = math.inf) -> tuple[Any, ImportanceResult | None]:
    """Subset simulation of P[fn(z) < 0] (500 per level, aCS), then the importance stage."""
    return subset_importance(fn, dim, 0.0, importance_samples=n_is, cap=cap, seed=seed,
                             max_levels=12, margin=OPTIONS["margin"],
                             per_term=OPTIONS["per_term"])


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


def analytic(seeds: int, n_is: int) -> None:
    import bench_subset as bs

    cases = [bs.Case("linear", 16, 1e-3, "linear"), bs.Case("linear", 32, 1e-3, "linear"),
             bs.Case("orthant", 16, 1e-3, "orthant"), bs.Case("linear", 32, 1e-6, "linear"),
             bs.Case("orthant", 16, 1e-6, "orthant"), bs.Case("sphere", 16, 1e-6, "sphere"),
             bs.Case("paraboloid", 16, bs.paraboloid_probability(16), "paraboloid")]
    for c in cases:
        t = time.perf_counter()
        rows = [run_one(c.fn(), c.dim, s, n_is)
                for s in range(seeds)]
        print(summary(f"{c.name} d={c.dim} P={c.probability:.1e}", c.probability, rows, n_is),
              f"({time.perf_counter() - t:.0f} s)", flush=True)


def train(plain: list[Path], first: int, seeds: int, n_is: int, below: float) -> None:
    import bench_rare_train as brt

    from pipeline.study import BlockTask, compute_block, resolve_study

    for pth in plain:
        brt.check_plain(pth)
    k, n = brt.plain_counts(plain, below)
    lo, hi = brt.wilson(k, n)
    print(f"plain Monte Carlo: {k}/{n} = {k / n:.4g} [{lo:.3g}, {hi:.3g}]", flush=True)
    data = {**brt.MODEL, "name": "bench_importance", "seed": 1,
            "rare_event": {"below": below, "samples_per_level": 500}}
    rs = resolve_study(data)
    u_max = float(brt.MODEL["analyses"]["critical_speed"]["u_max"])

    def fn(z: FloatArray) -> FloatArray:
        """u_cr (+inf: none) of the rows of z, through the study kernel, in this process."""
        out = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, z.shape[0],
                                      rs.factor_fields, False, normal=z))
        u = np.asarray(out["critical_speed"], dtype=float)
        return np.where(np.isnan(u), np.inf, u) - below

    rows = []
    for s in range(first, first + seeds):
        t = time.perf_counter()
        r, i = run_one(fn, 16, s, n_is, cap=u_max - below)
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
    ap.add_argument("--per-term", type=float, default=PER_TERM,
                    help="subset samples per term needed for the full quadratic surrogate")
    a = ap.parse_args()
    OPTIONS.update(margin=a.margin, per_term=a.per_term)
    if a.what == "analytic":
        analytic(a.seeds, a.importance)
    else:
        if not a.plain:
            ap.error("train needs --plain STORE")
        train(a.plain, a.first, a.seeds, a.importance, a.below)


if __name__ == "__main__":
    main()
