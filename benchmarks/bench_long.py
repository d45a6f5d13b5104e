"""Long trains (issue 15): banded assembly, banded modes and the windowed critical-speed
search against the dense paths, as ratios within one run. The pipeline is measured through
its public front doors only: ``modal_analysis`` and ``critical_speed`` with their automatic
choice of method (banded modes, windowed search), against ``method="dense"`` and bare LAPACK.

    python benchmarks/bench_long.py [--quick] [--repeat K]      # the table of all ratios
    python benchmarks/bench_long.py accuracy --model LTB --cars 256 --realizations 50

Trains: the paper's LTB or LEB train with k_f, k_b of each car raised by one uniform [0, 0.1]
draw (docs/model.md, "Disorder"). Timings are best of K (assembly, modes, eigvals) or the
median over realizations (critical speed), with one BLAS thread; the load average is printed,
since the machine is shared.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.linalg as sl  # noqa: E402

from pipeline import critical_speed, modal_analysis  # noqa: E402
from pipeline.dynamics.eigensolve import StateSolver  # noqa: E402
from pipeline.localization import mode_measures  # noqa: E402
from pipeline.model.banded import assemble_banded  # noqa: E402
from pipeline.model.matrices import TrainBatch, assemble, solver_parts  # noqa: E402
from pipeline.model.parameters import TrainParameters  # noqa: E402
from pipeline.model.trains import assemble_train  # noqa: E402

U_MAX = {"LTB": 15.0, "LEB": 30.0}


def trains(model: str, n_cars: int, count: int, seed: int) -> TrainBatch:
    """``count`` disordered trains (k_f, k_b sharing one uniform [0, 0.1] draw per car)."""
    rng = np.random.default_rng(seed)
    p = TrainParameters.paper(model, n_cars)  # type: ignore[arg-type]
    out = []
    for _ in range(count):
        d = 1 + rng.uniform(0.0, 0.1, n_cars)
        out.append(p.replace(k_f=p.k_f * d, k_b=p.k_b * d))
    return TrainBatch.stack(out)


def best_of(f: Callable[[], Any], k: int) -> float:
    t = math.inf
    for _ in range(k):
        t0 = time.perf_counter()
        f()
        t = min(t, time.perf_counter() - t0)
    return t


def exponent(ns: list[int], ts: list[float]) -> float:
    """Least-squares slope of log t against log N."""
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def bench_assembly(k: int, quick: bool) -> list[str]:
    rows = ["| N | dense assemble (ms) | banded (ms) | ratio |", "|---|---|---|---|"]
    for N in ((256, 512) if quick else (256, 1024, 2048)):
        b = trains("LTB", N, 1, 1)
        assemble_banded(b)  # (the first call of a length builds its scatter pattern)
        td = best_of(lambda b=b: assemble(b), k)
        tb = best_of(lambda b=b: assemble_banded(b), k)
        rows.append(f"| {N} | {td * 1e3:.1f} | {tb * 1e3:.2f} | {td / tb:.0f} |")
    big = trains("LTB", 8192, 1, 1)
    assemble_banded(big)
    tb = best_of(lambda: assemble_banded(big), k)
    rows.append(f"| 8192 | (not formed: 2.1 GB per part) | {tb * 1e3:.1f} | |")
    return rows


def bench_modal(k: int, quick: bool, model: str) -> tuple[list[str], dict[str, float]]:
    rows = [f"| {model} N | dense eigh (s) | banded, 16 modes (ms) | ratio | max rel. err. w^2 "
            "| subspace angle | max diff PR / MAC / gamma |", "|---|---|---|---|---|---|---|"]
    ns = (256, 512) if quick else (256, 512, 1024, 2048)
    tbs = []
    out: dict[str, float] = {}
    for N in ns:
        b = trains(model, N, 1, 2)
        dp, T = solver_parts(b)
        K, M = dp.K0[0], dp.M[0]
        kd = 1 if N >= 1024 else k
        td = best_of(lambda K=K, M=M: sl.eigh(K, M), kd)
        tb = best_of(lambda b=b: modal_analysis(b, 16), k)  # (auto: banded above 256 DOFs)
        tbs.append(tb)
        res = modal_analysis(b, 16)
        assert res.method == "banded", res.method
        ref = modal_analysis(b, 16, method="dense")
        err = float(np.max(np.abs(res.omega**2 - ref.omega**2) / ref.omega**2))
        ang = float(sl.subspace_angles(res.shapes[0], ref.shapes[0]).max())
        Mf = assemble_train(b, include_shear=True).M
        m1 = mode_measures(res.end_displacements, res.shapes, Mf, ref.shapes[0])
        m2 = mode_measures(ref.end_displacements, ref.shapes, Mf, ref.shapes[0])
        dm = [float(np.nanmax(np.abs(np.asarray(m1[key], float) - np.asarray(m2[key], float))))
              for key in ("participation_ratio", "mac", "localization_factor")]
        rows.append(f"| {N} | {td:.3f} | {tb * 1e3:.1f} | {td / tb:.0f} | {err:.1e} | {ang:.1e} "
                    f"| {dm[0]:.0e} / {dm[1]:.0e} / {dm[2]:.0e} |")
        out[f"ratio_{N}"] = td / tb
    out["exponent"] = exponent(list(ns), tbs)
    rows.append(f"| exponent of the banded cost, N = {ns[0]}..{ns[-1]} | | "
                f"{out['exponent']:.2f} | | | | |")
    return rows, out


def one_eigvals(b: TrainBatch, u: float, k: int, penalty: bool = False) -> float:
    """Best-of-k time of one dense eigvals of the search's state matrix A (4N x 4N; for the
    exact LEB form 2(N + 1) x 2(N + 1), or its 4N x 4N penalty form with ``penalty``)."""
    m = b.member(0) if b.size > 1 else b
    mb = m if isinstance(m, TrainBatch) else TrainBatch.from_parameters(m)
    parts = assemble_train(mb, include_shear=True) if penalty else solver_parts(mb)[0]
    A = StateSolver(parts).transposed_state(np.array([0]), np.array([u]))[0]
    return best_of(lambda: np.linalg.eigvals(A), k)


def bench_critical(k: int, quick: bool, model: str, reals: int) -> tuple[list[str], float]:
    rows = [f"| {model} N | state size | one dense eigvals (s) | windowed critical_speed, "
            "median (s) | ratio | windows | window solves | max window shift | dense fallbacks "
            "| ratio to one 4N eigvals (LEB penalty form) |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    ns = (128, 256) if quick else (64, 128, 256, 512, 1024)
    med = []
    for N in ns:
        b = trains(model, N, reals, 3)
        te = one_eigvals(b, 9.0, 1 if N >= 512 else k)
        ts, res = [], []
        for i in range(reals):
            m = b.member(i)
            t0 = time.perf_counter()
            res.append(critical_speed(m, U_MAX[model]))  # (auto: windowed above 96 cars)
            ts.append(time.perf_counter() - t0)
        tm = float(np.median(ts))
        med.append(tm)
        n_state = 2 * solver_parts(b.member(0))[0].n
        t4 = (f"{tm / one_eigvals(b, 9.0, 1 if N >= 512 else k, penalty=True):.2f}"
              if model == "LEB" else "")
        rows.append(f"| {N} | {n_state} | {te:.3f} | {tm:.3f} | {tm / te:.2f} "
                    f"| {np.median([_detail(r, 'n_windows') for r in res]):.0f} "
                    f"| {np.median([r.n_solves for r in res]):.0f} "
                    f"| {max(_detail(r, 'window_shift') for r in res):.1e} "
                    f"| {sum(_dense(r) for r in res)} | {t4} |")
    i0 = list(ns).index(256)
    e = exponent(list(ns)[i0:], med[i0:])
    rows.append(f"| exponent N = 256..{ns[-1]} | | | {e:.2f} | | | | |")
    return rows, e


def _detail(r: Any, key: str) -> float:
    """A windowed result's diagnostic (0 when the dense method ran)."""
    return float(np.asarray(r.details.get(key, [0.0])).reshape(-1)[0])


def _dense(r: Any) -> bool:
    """The train took the dense search (auto below the windows, or a windowed fallback)."""
    return bool(r.method == "dense" or _detail(r, "dense_fallback"))


def _dense_cached(path: str | None, key: str, sub: TrainBatch, u_max: float
                  ) -> list[tuple[float, int, int, int]]:
    """(u, kind, mode, flag) of the dense search of ``sub``, read from / added to a JSON
    lines cache (the dense search at N = 256 costs ~30 s per realization)."""
    import json

    cache: dict[str, list[list[float]]] = {}
    if path and os.path.exists(path):
        with open(path) as fh:
            for line in fh:
                rec = json.loads(line)
                cache[rec["key"]] = rec["res"]
    if key in cache:
        return [(float(r[0]), int(r[1]), int(r[2]), int(r[3])) for r in cache[key]]
    dr = critical_speed(sub, u_max, method="dense")
    res = [(float(u), int(k), int(m), int(f)) for u, k, m, f in zip(
        dr.u, dr.kind, dr.mode, dr.flag, strict=True)]  # type: ignore[arg-type]
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps({"key": key, "res": res}) + "\n")
    return res


def accuracy(model: str, n_cars: int, reals: int, seed: int, chunk: int,
             cache: str | None = None) -> list[str]:
    """Windowed against dense search on the same trains."""
    b = trains(model, n_cars, reals, seed)
    u_max = U_MAX[model]
    lines = []
    worst, same_kind, same_mode, dense_count = 0.0, 0, 0, 0
    t_long = t_dense = 0.0
    for s in range(0, reals, chunk):
        sub = TrainBatch(b.base, {k: v[s:s + chunk] for k, v in b.arrays.items()})
        t0 = time.perf_counter()
        lr = critical_speed(sub, u_max)  # (auto: windowed)
        t_long += time.perf_counter() - t0
        t0 = time.perf_counter()
        dr = _dense_cached(cache, f"{model}-{n_cars}-{seed}-{s}-{chunk}", sub, u_max)
        t_dense += time.perf_counter() - t0
        for i, (du_, dk, dm, dfl) in enumerate(dr):
            x = lr[i]
            du = abs(x.u - du_) if math.isfinite(du_) else (0.0 if not math.isfinite(x.u)
                                                             else math.inf)
            worst = max(worst, du)
            same_kind += int(x.kind == ("none", "flutter", "divergence", "failed")[dk])
            same_mode += int(x.mode == dm)
            dense_count += int(_dense(x))
            line = (f"{s + i:3d} u {x.u:.10f} dense {du_:.10f} du {du:.1e} kind {x.kind}/"
                    f"{dk} mode {x.mode}/{dm} flag {int(x.flag)}/{dfl} "
                    f"windows {_detail(x, 'n_windows'):.0f} shift "
                    f"{_detail(x, 'window_shift'):.1e} {'dense' if _dense(x) else 'windows'}")
            print(line, flush=True)
            lines.append(line)
    lines.append(f"{model} N={n_cars}, {reals} realizations: max |du| {worst:.1e}, same kind "
                 f"{same_kind}/{reals}, same mode {same_mode}/{reals}, dense fallbacks "
                 f"{dense_count}; time windowed {t_long:.1f} s, dense search {t_dense:.1f} s "
                 "(0 if cached)")
    print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="table", choices=("table", "accuracy"))
    ap.add_argument("--only", default=None, choices=("assembly", "modal", "critical"))
    ap.add_argument("--models", default="LTB,LEB", help="comma-separated: LTB,LEB")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--model", default="LTB", choices=("LTB", "LEB"))
    ap.add_argument("--cars", type=int, default=256)
    ap.add_argument("--realizations", type=int, default=50)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--critical-realizations", type=int, default=3)
    ap.add_argument("--dense-cache", default=None, help="JSON lines cache of dense results")
    a = ap.parse_args(argv)
    if a.what == "accuracy":
        accuracy(a.model, a.cars, a.realizations, a.seed, a.chunk, a.dense_cache)
        return 0
    print(f"# bench_long, {time.strftime('%Y-%m-%d %H:%M')}, load average {load()}, "
          f"{os.cpu_count()} CPUs, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    if a.only in (None, "assembly"):
        print("\n## Assembly (LTB)\n")
        print("\n".join(bench_assembly(a.repeat, a.quick)), flush=True)
    models = [m for m in ("LTB", "LEB") if m in a.models.split(",")]
    for model in models if a.only in (None, "modal") else ():
        print(f"\n## Modes at u = 0 ({model}, 16 lowest)\n")
        print("\n".join(bench_modal(a.repeat, a.quick, model)[0]), flush=True)
    for model in models if a.only in (None, "critical") else ():
        print(f"\n## Critical speed ({model}, u_max = {U_MAX[model]:g})\n")
        print("\n".join(bench_critical(a.repeat, a.quick, model,
                                       a.critical_realizations)[0]), flush=True)
    print(f"\nload average at the end {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
