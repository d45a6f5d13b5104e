"""Subset simulation (or active learning) against plain Monte Carlo on the train, at p ~ 1e-3,
through the engine.

Run: ``python benchmarks/bench_rare_train.py --plain STORE [STORE ...] [--seeds 5]
[--first 1] [--samples 1000] [--below 8.43] [--workers 2] [--importance N]
[--method active_learning --max-evaluations 1500]``
(``--importance N``: ``rare_event.importance_samples = N``, the importance stage after the
levels; ``--first``: the first seed, so that two processes can split the seeds).

The model is the demo's 10 % point: the paper's 16-car LTB train, k_f and k_b of each car
raised by a uniform 0-10 % (one draw per car, d = 16 standard-normal variables), critical speed
searched up to u_max = 15. The event is u_cr < ``below`` (8.43: p ~ 1e-3).

Plain Monte Carlo: the realizations of the given plain-study stores of that model (their
written blocks; one-point studies of this model with any seed and size, e.g. 120 000
realizations with seed 777123; the demo, a two-point sweep, is refused), p = k / n with its
Wilson interval and binomial CoV. Subset simulation: ``--seeds`` runs of the rare-event study
(seeds 1 .. S) through ``pipeline.run_study``, each with its own estimate, interval and CoVs.
Printed: every estimate with its interval; whether the subset intervals and the plain one
overlap; the evaluations each method used; and the ratio of evaluations at equal CoV, plain (1
- p) / (p c^2) over the subset's mean evaluations, for three CoVs c of the subset estimate: the
empirical one over the seeds (the honest one, noisy with few seeds), the mean Au-Beck CoV
(``event_cov``) and the mean interval CoV (``event_cov_interval``, conservative).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr
from scipy import stats as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.study import resolve_study, run_study  # noqa: E402

MODEL: dict[str, Any] = {
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"critical_speed": {"u_max": 15.0}},
}


def check_plain(path: Path) -> None:
    """SystemExit unless ``path`` is a one-point store of MODEL (the benchmark's train and
    disorder, critical speeds up to the same u_max): the demo, a two-point sweep, is not."""
    import json

    with xr.open_zarr(path, consolidated=False) as ds:
        study = json.loads(ds.attrs["study"])
    same = (study.get("model", {}).get("preset") == MODEL["model"]["preset"]
            and study.get("model", {}).get("n_cars") == MODEL["model"]["n_cars"]
            and not study.get("sweep")
            and [{k: d.get(k) for k in ("kind", "properties", "distribution")}
                 for d in study.get("disorder", [])] == [
                {k: d.get(k) for k in ("kind", "properties", "distribution")}
                for d in MODEL["disorder"]]
            and (study.get("analyses", {}).get("critical_speed") or {}).get("u_max")
            == MODEL["analyses"]["critical_speed"]["u_max"])
    if not same:
        raise SystemExit(f"{path}: not a one-point store of the benchmark's model (LTB, "
                         "N = 16, k_f/k_b uniform [0, 0.1] per car, u_max 15, no sweep)")


def plain_counts(stores: list[Path], below: float) -> tuple[int, int]:
    """(events, realizations) over the written blocks of plain-study stores."""
    k = n = 0
    for path in stores:
        check_plain(path)
        writes = np.asarray(zarr.open_array(str(path / "_ledger" / "block_writes"),
                                            mode="r")[...]).reshape(-1)
        bs = int(zarr.open_group(str(path / "_ledger"), mode="r").attrs["block_size"])
        with xr.open_zarr(path, consolidated=False) as ds:
            u = np.asarray(ds["critical_speed"].values).reshape(-1)
        rows = np.concatenate([np.arange(b * bs, min((b + 1) * bs, u.size))
                               for b in np.flatnonzero(writes > 0)] or [np.empty(0, int)])
        k += int(np.count_nonzero(u[rows] < below))  # NaN (stable up to u_max): no event
        n += int(rows.size)
    return k, n


def wilson(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    z = float(st.norm.ppf(0.5 + conf / 2))
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return c - h, c + h


def subset_run(seed: int, below: float, n: int, p0: float, workers: int,
               tmp: Path, importance: int = 0, method: str = "subset",
               max_evaluations: int = 1500) -> dict[str, float]:
    rare: dict[str, Any] = {"below": below, "p0": p0, "samples_per_level": n,
                            "max_levels": 8, "importance_samples": importance}
    if method == "active_learning":  # n: samples per level of the simulation on the surrogate
        rare = {"below": below, "p0": p0, "samples_per_level": n, "max_levels": 12,
                "method": method, "max_evaluations": max_evaluations, "learning_batch": 100,
                "initial_samples": 200, "target_cov": 0.1}
    data = {"name": f"bench_rare_{seed}", "seed": seed, **MODEL, "rare_event": rare,
            "run": {"block_size": 25 if method == "active_learning" else 50}}
    store = tmp / f"rare_{seed}.zarr"
    t0 = time.perf_counter()
    run_study(resolve_study(data), store, workers=workers, progress=False)
    with xr.open_zarr(store, consolidated=False) as ds:
        lo, hi = (float(x) for x in ds.event_probability_ci.values)
        return {"p": float(ds.event_probability), "lo": lo, "hi": hi,
                "cov": float(ds.event_cov), "cov_int": float(ds.event_cov_interval),
                "evals": float(ds.model_evaluations), "seconds": time.perf_counter() - t0,
                "converged": float(ds.event_converged),
                "gamma": (float(np.nanmean(ds.level_gamma.values[1:])) if "level_gamma" in ds
                          else math.nan),
                "used": float(ds.importance_used) if "importance_used" in ds else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plain", nargs="+", type=Path, required=True,
                    help="plain-study stores of the model (their written blocks are used)")
    ap.add_argument("--below", type=float, default=8.43, help="event u_cr < below (8.43)")
    ap.add_argument("--seeds", type=int, default=5, help="subset runs (default 5)")
    ap.add_argument("--samples", type=int, default=1000, help="samples per level (1000)")
    ap.add_argument("--p0", type=float, default=0.1, help="p0 (0.1)")
    ap.add_argument("--workers", type=int, default=2, help="Dask workers (default 2)")
    ap.add_argument("--first", type=int, default=1, help="first seed (default 1)")
    ap.add_argument("--importance", type=int, default=0,
                    help="rare_event.importance_samples (default 0: subset simulation only)")
    ap.add_argument("--method", choices=("subset", "active_learning"), default="subset",
                    help="rare_event.method (active_learning: --samples is the surrogate's "
                         "samples per level, e.g. 5000)")
    ap.add_argument("--max-evaluations", type=int, default=1500,
                    help="active_learning: rare_event.max_evaluations (1500)")
    args = ap.parse_args()
    k, n = plain_counts(args.plain, args.below)
    p_mc = k / n
    lo_mc, hi_mc = wilson(k, n)
    cov_mc = math.sqrt((1 - p_mc) / (n * p_mc)) if k else math.inf
    print(f"event u_cr < {args.below}; plain Monte Carlo: {k} / {n} = {p_mc:.4g} "
          f"[{lo_mc:.3g}, {hi_mc:.3g}] (Wilson 95 %), CoV {cov_mc:.3f}, {n} evaluations\n")
    stage = (f", then {args.importance} importance samples (rare_event.importance_samples)"
             if args.importance else "")
    if args.method == "active_learning":
        print(f"active learning, at most {args.max_evaluations} searches, 100 per round, "
              f"{args.samples} samples per level on the surrogate (the column 'mean gamma' "
              "does not apply):\n")
    else:
        print(f"subset simulation, N = {args.samples}, p0 = {args.p0}, acs proposal{stage}:\n")
    print("| seed | P | 95 % interval | overlaps plain | event_cov | interval CoV "
          "| mean gamma | evaluations | importance used | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(args.first, args.first + args.seeds):
            r = subset_run(s, args.below, args.samples, args.p0, args.workers, Path(tmp),
                           args.importance, args.method, args.max_evaluations)
            rows.append(r)
            ok = r["lo"] <= hi_mc and lo_mc <= r["hi"]
            print(f"| {s} | {r['p']:.4g} | [{r['lo']:.3g}, {r['hi']:.3g}] | "
                  f"{'yes' if ok else 'NO'} | {r['cov']:.3f} | {r['cov_int']:.3f} | "
                  f"{r['gamma']:.2f} | {r['evals']:.0f} | {'yes' if r['used'] else 'no'} | "
                  f"{r['seconds']:.0f} |", flush=True)
    p = np.array([r["p"] for r in rows])
    ev = float(np.mean([r["evals"] for r in rows]))
    emp = float(p.std(ddof=1) / p.mean()) if p.size > 1 else math.nan
    covs = {"empirical over seeds": emp,
            "mean event_cov (Au-Beck, or the importance stage's)":
                float(np.mean([r["cov"] for r in rows])),
            "mean interval": float(np.mean([r["cov_int"] for r in rows]))}
    ref = p_mc if k else float(p.mean())
    print(f"\nmean subset estimate {p.mean():.4g} (se {p.std(ddof=1) / math.sqrt(p.size):.2g}"
          f" over {p.size} seeds); plain {p_mc:.4g} [{lo_mc:.3g}, {hi_mc:.3g}]; mean subset "
          f"evaluations {ev:.0f}\n")
    print("| subset CoV used | CoV | plain MC evaluations for that CoV | ratio plain / subset |")
    print("|---|---|---|---|")
    for name, c in covs.items():
        need = (1 - ref) / (ref * c * c) if c > 0 and math.isfinite(c) else math.nan
        print(f"| {name} | {c:.3f} | {need:.4g} | {need / ev:.1f} |")


if __name__ == "__main__":
    main()
