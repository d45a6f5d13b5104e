"""Subset simulation on limit states of known probability, repeated over many seeds.

Run: ``python benchmarks/bench_subset.py`` (100 seeds per case, about 6 minutes on one core;
``--jobs 2`` splits the seeds over two processes, ``--seeds 20`` for a quick look).

For each case (N = 2000 samples per level, p0 = 0.1, adaptive proposal unless stated) and
seeds 0 .. S-1 it reports: the mean estimate over the truth; the empirical CoV (std / mean of
the estimates over the seeds) against the means of the Au-Beck, lineage and interval CoVs;
how often the 95 % interval covers the truth: the shipped one (lognormal from
``cov_interval``), lognormal ones from the Au-Beck CoV, from max(Au-Beck, lineage) and from
the fully correlated bound, and the normal one from the Au-Beck CoV; the mean model
evaluations; and the plain Monte Carlo evaluations for the empirical CoV,
(1 - P) / (P CoV^2), with their ratio to the evaluations used.

Cases: the linear g = beta - sum(z) / sqrt(d) (P = Phi(-beta)) in d = 16, 32 at 1e-3 and 1e-6
(and d = 16 at 1e-4);
the outside of a sphere g = c - |z|^2 (P = chi2.sf(c, d)) in d = 16 at 1e-6; a paraboloid
g = 4 - z_1 + 0.1 sum_{i>1} z_i^2 in d = 16 (P = 2.31e-7 by quadrature over the chi-square law
of the other 15 components; FORM says 3.2e-5): strongly curved, a hard case. The second table
compares the proposals ("adaptive": component-wise modified Metropolis with the Papaioannou et
al. 2015 scaling, "acs": their adaptive conditional sampling, "unit": sigma = 1), with the
gain over plain Monte Carlo at equal (empirical) CoV.

The third table (``--tables p0``) is the gain at p = 1e-3 against p0 (1000 samples per level
with ``--samples 1000``, aCS) on the linear case and on an orthant, the event that z_1 .. z_6
all lie below c = Phi^-1(P^(1/6)) (a parallel system, P = Phi(c)^6, d = 16): the geometry of
the train's early flutter, where the first six cars must all be nearly unstiffened. With
uncorrelated chains (gamma = 0) subset simulation at p = 1e-3, p0 = 0.1 saves at most
1 / (p (9 + 18) / N) / (2.8 N) = 13 times plain Monte Carlo's evaluations.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import integrate
from scipy import stats as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.stats import plain_mc_evaluations, subset_simulation  # noqa: E402

Z95 = float(st.norm.ppf(0.975))


@dataclass(frozen=True)
class Case:
    name: str
    dim: int
    probability: float
    kind: str  # linear | sphere | paraboloid | orthant
    proposal: str = "adaptive"
    p0: float = 0.1

    def fn(self) -> Callable[[np.ndarray], np.ndarray]:
        d = self.dim
        if self.kind == "linear":
            beta = float(-st.norm.ppf(self.probability))
            return lambda z: beta - z.sum(axis=1) / math.sqrt(d)
        if self.kind == "sphere":
            c = float(st.chi2.isf(self.probability, d))
            return lambda z: c - np.einsum("ij,ij->i", z, z)
        if self.kind == "orthant":
            c = float(st.norm.ppf(self.probability ** (1 / ORTHANT_K)))
            return lambda z: np.max(z[:, :ORTHANT_K] - c, axis=1)
        return lambda z: 4.0 - z[:, 0] + 0.1 * np.sum(z[:, 1:] ** 2, axis=1)


ORTHANT_K = 6  # the orthant case: z_1 .. z_6 all below c


def paraboloid_probability(d: int) -> float:
    """P[z_1 > 4 + 0.1 X], X ~ chi2(d - 1)."""
    f = lambda x: st.norm.sf(4.0 + 0.1 * x) * st.chi2.pdf(x, d - 1)  # noqa: E731
    return float(integrate.quad(f, 0, np.inf, limit=200)[0])


CASES = [
    Case("linear", 16, 1e-3, "linear"),
    Case("linear", 32, 1e-3, "linear"),
    Case("linear", 16, 1e-4, "linear"),
    Case("linear", 16, 1e-6, "linear"),
    Case("linear", 32, 1e-6, "linear"),
    Case("sphere", 16, 1e-6, "sphere"),
    Case("paraboloid", 16, paraboloid_probability(16), "paraboloid"),
]
PROPOSAL_CASES = [Case("linear", 32, 1e-3, "linear", p) for p in ("adaptive", "acs")] + [
    Case("linear", 32, 1e-6, "linear", p) for p in ("adaptive", "acs", "unit")] + [
    Case("sphere", 16, 1e-6, "sphere", p) for p in ("adaptive", "acs", "unit")]
P0_CASES = [Case(kind, 16, 1e-3, kind, "acs", p0) for p0 in (0.1, 0.2, 0.25, 0.5)
            for kind in ("linear", "orthant")]


def one(case: Case, seed: int, n: int) -> tuple[float, ...]:
    r = subset_simulation(case.fn(), case.dim, 0.0, samples_per_level=n, seed=seed,
                          proposal=case.proposal, p0=case.p0, max_levels=20)
    return (r.probability, r.cov, r.cov_lineage, r.ci[0], r.ci[1], float(r.evaluations),
            float(np.nanmean(r.acceptance)), float(np.mean(r.gamma[1:])), float(r.n_levels),
            float(r.converged), float(r.n_lineages), r.cov_upper, r.cov_interval)


_DONE: dict[tuple[Case, int, int], dict[str, float]] = {}


def run_case(case: Case, seeds: int, n: int, pool: ProcessPoolExecutor | None
             ) -> dict[str, float]:
    key = (case, seeds, n)
    if key not in _DONE:
        _DONE[key] = _run_case(case, seeds, n, pool)
    return _DONE[key]


def _run_case(case: Case, seeds: int, n: int, pool: ProcessPoolExecutor | None
              ) -> dict[str, float]:
    args = [(case, s, n) for s in range(seeds)]
    rows = list(pool.map(one, *zip(*args, strict=True))) if pool else [one(*a) for a in args]
    a = np.array(rows)
    p_true = case.probability
    est, ab, lin, lo, hi, ev, acc, gam, lev, conv, nlin, up, cint = a.T
    emp = float(est.std(ddof=1) / est.mean())

    def cover_log(c: np.ndarray) -> float:
        return float(np.mean(np.abs(np.log(est / p_true)) <= Z95 * np.sqrt(np.log1p(c**2))))

    return {
        "mean/P": float(est.mean() / p_true), "mean_se": emp / math.sqrt(seeds),
        "emp_cov": emp, "ab_cov": float(ab.mean()), "lin_cov": float(lin.mean()),
        "ratio": emp / float(ab.mean()),
        "cover": float(np.mean((lo <= p_true) & (p_true <= hi))),
        "cover_ab_log": cover_log(ab), "cover_max_log": cover_log(np.maximum(ab, lin)),
        "cover_up_log": cover_log(up), "int_cov": float(cint.mean()),
        "cover_ab_norm": float(np.mean(np.abs(est - p_true) <= Z95 * ab * est)),
        "acc": float(acc.mean()), "gamma": float(gam.mean()), "levels": float(lev.mean()),
        "converged": float(conv.mean()), "lineages": float(nlin.mean()),
        "evals": float(ev.mean()), "mc_evals": plain_mc_evaluations(p_true, emp),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=100, help="seeds per case (default 100)")
    ap.add_argument("--samples", type=int, default=2000, help="samples per level (2000)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--tables", default="cases,proposals,p0",
                    help="comma-separated: cases, proposals, p0 (default all)")
    args = ap.parse_args()
    tables = set(args.tables.split(","))
    t0 = time.perf_counter()
    pool = ProcessPoolExecutor(args.jobs) if args.jobs > 1 else None
    if "cases" in tables:
        _table_cases(args, pool)
    if "proposals" in tables:
        _table_proposals(args, pool)
    if "p0" in tables:
        _table_p0(args, pool)
    if pool:
        pool.shutdown()
    print(f"\n{time.perf_counter() - t0:.0f} s")


def _table_cases(args: argparse.Namespace, pool: ProcessPoolExecutor | None) -> None:
    print(f"subset simulation, N = {args.samples}, p0 = 0.1, {args.seeds} seeds per case, "
          "95 % intervals\n")
    print("| case | d | P | mean P^/P (+- se) | emp CoV | Au-Beck CoV | emp/AB | lineage CoV "
          "| interval CoV | coverage: shipped | AB | max(AB, lin) | upper | AB normal | levels "
          "| evaluations | plain MC for emp CoV | gain |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in CASES:
        r = run_case(c, args.seeds, args.samples, pool)
        print(f"| {c.name} | {c.dim} | {c.probability:.3g} | {r['mean/P']:.3f} "
              f"(+- {r['mean_se']:.3f}) | {r['emp_cov']:.3f} | {r['ab_cov']:.3f} | "
              f"{r['ratio']:.2f} | {r['lin_cov']:.3f} | {r['int_cov']:.3f} | {r['cover']:.2f} | "
              f"{r['cover_ab_log']:.2f} | {r['cover_max_log']:.2f} | {r['cover_up_log']:.2f} | "
              f"{r['cover_ab_norm']:.2f} | {r['levels']:.2f} | "
              f"{r['evals']:.0f} | {r['mc_evals']:.3g} | {r['mc_evals'] / r['evals']:.0f} |",
              flush=True)


def _table_proposals(args: argparse.Namespace, pool: ProcessPoolExecutor | None) -> None:
    print("\nproposals (same seeds):\n")
    print("| case | d | proposal | acceptance | mean gamma (levels >= 1) | emp CoV "
          "| Au-Beck CoV | lineage CoV | lineages | coverage (shipped) | mean P^/P "
          "| evaluations | gain |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in PROPOSAL_CASES:
        r = run_case(c, args.seeds, args.samples, pool)
        print(f"| {c.name} | {c.dim} | {c.proposal} | {r['acc']:.2f} | {r['gamma']:.2f} | "
              f"{r['emp_cov']:.3f} | {r['ab_cov']:.3f} | {r['lin_cov']:.3f} | "
              f"{r['lineages']:.0f} | {r['cover']:.2f} | {r['mean/P']:.3f} | "
              f"{r['evals']:.0f} | {r['mc_evals'] / r['evals']:.1f} |", flush=True)


def _table_p0(args: argparse.Namespace, pool: ProcessPoolExecutor | None) -> None:
    print(f"\ngain at p = 1e-3 against p0 (aCS, N = {args.samples}, {args.seeds} seeds):\n")
    print("| case | p0 | mean P^/P | emp CoV | Au-Beck CoV | mean gamma | evaluations "
          "| gain (emp CoV) | gain (Au-Beck CoV) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in P0_CASES:
        r = run_case(c, args.seeds, args.samples, pool)
        ab = plain_mc_evaluations(c.probability, r["ab_cov"])
        print(f"| {c.name} | {c.p0:g} | {r['mean/P']:.3f} | {r['emp_cov']:.3f} | "
              f"{r['ab_cov']:.3f} | {r['gamma']:.2f} | {r['evals']:.0f} | "
              f"{r['mc_evals'] / r['evals']:.1f} | {ab / r['evals']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
