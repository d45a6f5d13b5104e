"""Benchmarks of the critical-speed search and of the u = 0 localization study (not tests).

Run: ``python benchmarks/run_all.py`` (about 10 minutes on 2 idle cores) or ``--quick``
(about 1 minute). Prints a markdown report and writes it to ``benchmarks/results.md``.

(a) eigen-solves per realization of the fast search (median, max) against a 300-point scan;
(b) pipeline time per realization against the bare LAPACK time of the same solves;
(c) speed-up of 2 worker processes over 1, each running whole blocks;
(d) agreement of u_cr with the reference (0.01 scan of max Re lambda + Brent) on the paper's
    distributed cases (LTB, delta uniform on [0, 0.1]: k_f/k_b sharing one draw per car, m
    with J scaled, k_alpha, k_eta), and of the mode number with the dense tracker on a subset;
(e) u = 0 localization study throughput (batched modal solve, plus mode_measures);
(f) time per realization against N, and the Lyapunov estimator's time against chain length.

BLAS runs on one thread per process (set here before numpy is imported). OPENBLAS_CORETYPE,
if the machine sets it, is left alone; the kernel in use is printed. Timings are CPU time of
the process (time.process_time) unless stated, the best of a few repetitions, so that other
load on the machine disturbs them less; the ratios are what to read.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import concurrent.futures as cf  # noqa: E402
import multiprocessing as mp  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.dynamics import critical_speed, modal_analysis  # noqa: E402
from pipeline.dynamics.eigensolve import StateSolver  # noqa: E402
from pipeline.model import (  # noqa: E402
    TrainBatch,
    TrainParameters,
    solver_parts,
)

CASES = ("k_f/k_b", "m (J with m)", "k_alpha", "k_eta")
DENSE_SCAN = 300


# ----------------------------------------------------------------------------- draws
def disordered_batch(case: str, n: int, seed: int, n_cars: int = 16,
                     amp: float = 0.1) -> TrainBatch:
    """n realizations of the paper's LTB train with one distributed imperfection."""
    base = TrainParameters.paper("LTB", n_cars)
    rng = np.random.default_rng(seed)
    fields = TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS
    arrays = {k: np.repeat(np.asarray(getattr(base, k))[None], n, axis=0) for k in fields}
    if case == "k_f/k_b":
        d = 1 + rng.uniform(0, amp, (n, n_cars))
        arrays["k_f"] = arrays["k_f"] * d
        arrays["k_b"] = arrays["k_b"] * d
    elif case == "m (J with m)":
        d = 1 + rng.uniform(0, amp, (n, n_cars))
        arrays["mass"] = arrays["mass"] * d
        arrays["inertia"] = arrays["inertia"] * d
    elif case == "k_alpha":
        arrays["k_alpha"] = arrays["k_alpha"] * (1 + rng.uniform(0, amp, (n, n_cars - 1)))
    else:
        arrays["k_eta"] = arrays["k_eta"] * (1 + rng.uniform(0, amp, (n, n_cars - 1)))
    return TrainBatch(base, arrays)


def _sub(batch: TrainBatch, sl: slice) -> TrainBatch:
    return TrainBatch(batch.base, {k: v[sl] for k, v in batch.arrays.items()})


def best_of(f: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.process_time()
        out = f()
        best = min(best, time.process_time() - t)
    return best, out


# ----------------------------------------------------------------------- (a) + (d)
def _agreement_task(args: tuple[str, int, int, int]) -> dict[str, Any]:
    case, n, seed, n_modes = args
    batch = disordered_batch(case, n, seed)
    t = time.process_time()
    fast = critical_speed(batch, 15.0)
    t_fast = time.process_time() - t
    t = time.process_time()
    ref = critical_speed(batch, 15.0, method="scan", du=0.01)
    t_ref = time.process_time() - t
    modes = []
    for i in range(min(n_modes, n)):
        d = critical_speed(batch.member(i), 15.0, method="tracking")
        modes.append((int(fast.mode[i]), d.mode, float(fast.u[i]), d.u))
    return {"case": case, "fast": fast.arrays(), "ref": ref.arrays(), "t_fast": t_fast,
            "t_ref": t_ref, "modes": modes}


def agreement(n_per_case: int, n_modes: int, workers: int) -> dict[str, Any]:
    chunk = 25
    tasks = []
    for ci, case in enumerate(CASES):
        for s in range(0, n_per_case, chunk):
            m = min(chunk, n_per_case - s)
            tasks.append((case, m, 1000 * ci + s, n_modes if s == 0 else 0))
    with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        parts = list(ex.map(_agreement_task, tasks))
    out: dict[str, Any] = {}
    for case in CASES:
        rs = [p for p in parts if p["case"] == case]
        cat = {k: np.concatenate([p["fast"][k] for p in rs]) for k in rs[0]["fast"]}
        ref = {k: np.concatenate([p["ref"][k] for p in rs]) for k in rs[0]["ref"]}
        modes = [m for p in rs for m in p["modes"]]
        out[case] = {"fast": cat, "ref": ref, "modes": modes,
                     "t_fast": sum(p["t_fast"] for p in rs), "t_ref": sum(p["t_ref"] for p in rs)}
    return out


def agreement_rows(res: dict[str, Any]) -> tuple[list[list[str]], dict[str, Any]]:
    rows, tot = [], {"n": 0, "missed": 0, "extra": 0, "dmax": 0.0, "solves": [], "modes": [0, 0]}
    for case, r in res.items():
        f, g = r["fast"], r["ref"]
        uf, ur = f["u"], g["u"]
        both = ~np.isnan(uf) & ~np.isnan(ur)
        dmax = float(np.max(np.abs(uf[both] - ur[both]))) if both.any() else 0.0
        missed = int(np.sum((uf > ur + 1e-6) | (np.isnan(uf) & ~np.isnan(ur))))
        extra = int(np.sum((uf < ur - 1e-6) | (~np.isnan(uf) & np.isnan(ur))))
        kinds = int(np.sum(f["kind"] != g["kind"]))
        ok_modes = sum(1 for m in r["modes"] if m[0] == m[1])
        ns = f["n_solves"]
        rows.append([case, str(uf.size), f"{np.median(ns):.0f}", str(int(ns.max())),
                     f"{ns.mean():.2f}", f"{dmax:.1e}", str(missed), str(extra), str(kinds),
                     str(int(np.sum(f["flag"] != 0))), f"{ok_modes}/{len(r['modes'])}",
                     f"{r['t_ref'] / r['t_fast']:.0f}x"])
        tot["n"] += uf.size
        tot["missed"] += missed
        tot["extra"] += extra
        tot["dmax"] = max(tot["dmax"], dmax)
        tot["solves"].append(ns)
        tot["modes"][0] += ok_modes
        tot["modes"][1] += len(r["modes"])
    tot["solves"] = np.concatenate(tot["solves"])
    return rows, tot


# --------------------------------------------------------------------------- (b)
class _Recorder:
    """Records every (member, u) the state solver is asked for (to replay as bare LAPACK)."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._orig = StateSolver.solve

    def __enter__(self) -> _Recorder:
        rec = self

        def solve(solver: StateSolver, idx: np.ndarray, u: np.ndarray) -> Any:
            rec.calls.append((solver.P0t, np.asarray(idx).copy(), np.asarray(u).copy()))
            return rec._orig(solver, idx, u)

        StateSolver.solve = solve  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        StateSolver.solve = self._orig  # type: ignore[method-assign]


def overhead(B: int, repeat: int) -> dict[str, float]:
    batch = disordered_batch("k_f/k_b", B, seed=77)
    parts, _ = solver_parts(batch)
    with _Recorder() as rec:
        res = critical_speed(batch, 15.0)
    # rebuild exactly the matrices that were solved
    mats = []
    full = StateSolver(parts)
    for _P0, idx, u in rec.calls:
        At = full.transposed_state(idx, u)
        mats.append(np.ascontiguousarray(np.swapaxes(At, 1, 2)))
    A = np.concatenate(mats)
    n_state = A.shape[0]
    dm = np.diagonal(parts.M, axis1=1, axis2=2)
    s = 1 / np.sqrt(dm)
    Ks = s[:, :, None] * parts.K0 * s[:, None, :]
    cols = np.flatnonzero(np.any(parts.K2 != 0, axis=(0, 1)))
    X = np.linalg.solve(parts.K0, parts.K2[:, :, cols])[:, cols, :]
    t_pipe, t_eig, t_eigh, t_small, t_geev = (float("inf"),) * 5
    from scipy.linalg import lapack

    lw = int(lapack.dgeev_lwork(A.shape[1], compute_vl=1, compute_vr=1)[0])

    def geev_lr() -> None:
        # as the search calls it: Fortran-ordered, in place (the copies are made untimed)
        for a in AF.pop():
            lapack.dgeev(a, compute_vl=1, compute_vr=1, lwork=lw, overwrite_a=1)

    AF: list[list[np.ndarray]] = []

    t_eig64 = float("inf")

    def eig_in_blocks() -> None:
        for s in range(0, A.shape[0], 64):
            np.linalg.eig(A[s:s + 64])

    for _ in range(repeat):  # interleaved, best of each
        t_pipe = min(t_pipe, best_of(lambda: critical_speed(batch, 15.0), 1)[0])
        t_eig = min(t_eig, best_of(lambda: np.linalg.eig(A), 1)[0])
        t_eig64 = min(t_eig64, best_of(eig_in_blocks, 1)[0])
        t_eigh = min(t_eigh, best_of(lambda: np.linalg.eigh(Ks), 1)[0])
        t_small = min(t_small, best_of(lambda: np.linalg.eigvals(X), 1)[0])
        AF.append([np.asfortranarray(a) for a in A])
        t_geev = min(t_geev, best_of(geev_lr, 1)[0])
    bare = t_eig + t_eigh + t_small
    return {"B": B, "solves": float(np.mean(res.n_solves)), "n_state": n_state / B,
            "pipe_ms": 1e3 * t_pipe / B, "bare_ms": 1e3 * bare / B,
            "eig_ms": 1e3 * t_eig / n_state, "ratio": t_pipe / bare,
            "ratio_geev": t_pipe / (t_geev + t_eigh + t_small),
            "eig64_ms": 1e3 * t_eig64 / n_state,
            "ratio_eig64": t_pipe / (t_eig64 + t_eigh + t_small),
            "geev_ms": 1e3 * (t_geev + t_eigh + t_small) / B}


# --------------------------------------------------------------------------- (c)
def _block_task(args: tuple[int, int]) -> float:
    """CPU seconds of one block (the wall clock is taken by the caller)."""
    seed, n = args
    t = time.process_time()
    critical_speed(disordered_batch("k_f/k_b", n, seed), 15.0)
    return time.process_time() - t


def _lapack_task(args: tuple[int, int]) -> float:
    """CPU seconds of ``n`` bare dgeev solves (left and right vectors) of 64 x 64 matrices:
    the machine's own 2-process scaling, with no Python, memory or scheduling in the way."""
    from scipy.linalg import lapack

    seed, n = args
    A = np.random.default_rng(seed).standard_normal((8, 64, 64))
    lw = int(lapack.dgeev_lwork(64, compute_vl=1, compute_vr=1)[0])
    t = time.process_time()
    for k in range(n):
        lapack.dgeev(A[k % 8], compute_vl=1, compute_vr=1, lwork=lw)
    return time.process_time() - t


def speedup(n_blocks: int, block: int, repeat: int) -> dict[str, float]:
    """Wall time of the same blocks on 1 and on 2 worker processes, alternately, best of each.

    Other processes on the machine only ever slow a run down, so the best run of each is the
    one least disturbed. The same pools also time bare LAPACK tasks of about the same length
    (``_lapack_task``), interleaved with the pipeline's: the speed-up this machine gives a
    compute-bound kernel at that moment, the ceiling for any code's.
    """
    tasks = [(500 + i, block) for i in range(n_blocks)]
    bare = [(i, 8 * block) for i in range(n_blocks)]  # ~8 solves per realization
    ctx = mp.get_context("spawn")
    walls = {(k, w): float("inf") for k in ("pipe", "bare") for w in (1, 2)}
    share = {1: 0.0, 2: 0.0}
    with cf.ProcessPoolExecutor(1, mp_context=ctx) as one, \
            cf.ProcessPoolExecutor(2, mp_context=ctx) as two:
        for ex, w in ((one, 1), (two, 2)):
            list(ex.map(_block_task, [(1, 2)] * (2 * w)))  # start and import in every worker
            list(ex.map(_lapack_task, [(1, 8)] * (2 * w)))
        for _ in range(repeat):
            for ex, w in ((one, 1), (two, 2)):
                for kind, fn, args in (("pipe", _block_task, tasks),
                                       ("bare", _lapack_task, bare)):
                    t = time.perf_counter()
                    cpu = sum(ex.map(fn, args))
                    wall = time.perf_counter() - t
                    if wall < walls[kind, w]:
                        walls[kind, w] = wall
                        if kind == "pipe":
                            share[w] = cpu / (w * wall)
    n = n_blocks * block
    t1, t2 = walls["pipe", 1], walls["pipe", 2]
    ceiling = walls["bare", 1] / walls["bare", 2]
    return {"n": n, "t1": t1, "t2": t2, "speedup": t1 / t2,
            "rate1": n / t1, "rate2": n / t2, "share1": share[1],
            "share2": share[2], "load": os.getloadavg()[0], "ceiling": ceiling,
            "efficiency": (t1 / t2) / ceiling}


# --------------------------------------------------------------------------- (e)
def localization_throughput(n: int, repeat: int) -> dict[str, Any]:
    batch = disordered_batch("k_f/k_b", n, seed=3)
    ordered = TrainBatch.from_parameters(TrainParameters.paper())
    try:
        from pipeline.localization import mode_measures
    except ImportError:  # pragma: no cover - another module's engineer writes it
        mode_measures = None
    reference = modal_analysis(ordered, 16)

    def modal_only() -> Any:
        return modal_analysis(batch, 16), solver_parts(batch)[0]

    def with_measures() -> Any:
        res, parts = modal_only()
        assert mode_measures is not None
        return mode_measures(res.end_displacements, res.shapes, parts.M, reference.shapes[0])

    t_modal, _ = best_of(modal_only, repeat)
    out: dict[str, Any] = {"n": n, "modal_rate": n / t_modal, "measures": mode_measures is not None}
    if mode_measures is not None:
        t_all, _ = best_of(with_measures, repeat)
        out["all_rate"] = n / t_all
    return out


# --------------------------------------------------------------------------- (f)
def scaling(sizes: list[tuple[int, int]]) -> list[dict[str, float]]:
    rows = []
    for N, B in sizes:
        batch = disordered_batch("k_f/k_b", B, seed=11, n_cars=N)
        t, res = best_of(lambda batch=batch: critical_speed(batch, 15.0), 1)
        parts, _ = solver_parts(batch)
        A = np.ascontiguousarray(np.swapaxes(StateSolver(parts).transposed_state(
            np.arange(B), np.full(B, 5.0)), 1, 2))
        te, _ = best_of(lambda A=A: np.linalg.eig(A), 1)
        rows.append({"N": N, "B": B, "ms": 1e3 * t / B, "solves": float(np.mean(res.n_solves)),
                     "eig_ms": 1e3 * te / B, "u_med": float(np.nanmedian(res.u))})
    return rows


def lyapunov_scaling(lengths: list[int], n_freq: int) -> list[dict[str, float]] | None:
    try:
        from pipeline.localization import cell_matrices, lyapunov_exponents
    except ImportError:  # pragma: no cover
        return None
    p = TrainParameters.paper()
    omega = np.linspace(0.37, 0.39, n_freq)
    rows = []
    for n in lengths:
        rng = np.random.default_rng(n)
        factors = {"k_fb": 1 + rng.uniform(0, 0.1, n)}
        t_build, T = best_of(lambda factors=factors: cell_matrices(p, omega, factors), 1)
        t_ly, g = best_of(lambda T=T: lyapunov_exponents(T), 1)
        rows.append({"n": n, "F": n_freq, "build_s": t_build, "lyap_s": t_ly,
                     "us_per_cell": 1e6 * t_ly / (n * n_freq), "shape": str(np.shape(g))})
    return rows


# --------------------------------------------------------------------------- report
def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def blas_info() -> str:
    try:
        from threadpoolctl import threadpool_info

        info = [f"{d.get('internal_api')} {d.get('version')} ({d.get('architecture')}, "
                f"{d.get('num_threads')} thread)" for d in threadpool_info()
                if d.get("user_api") == "blas"]
        return "; ".join(info) or "unknown"
    except ImportError:  # pragma: no cover
        return "threadpoolctl not installed"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (about a minute)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results.md"))
    args = ap.parse_args(argv)
    q = args.quick
    t0 = time.perf_counter()
    load = os.getloadavg()
    cmd = "python benchmarks/run_all.py" + (" --quick" if q else "")
    out = ["# Benchmark results", "",
           f"`{cmd}`, {time.strftime('%Y-%m-%d %H:%M')}; "
           f"{os.cpu_count()} cores, load average {load[0]:.2f}; BLAS: {blas_info()}; "
           f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}.", ""]

    def emit(s: str = "") -> None:
        print(s, flush=True)
        out.append(s)

    for line in out:
        print(line)
    n_per = 25 if q else 250
    n_modes = 2 if q else 10
    res = agreement(n_per, n_modes, workers=2)
    rows, tot = agreement_rows(res)
    ns = tot["solves"]
    emit("## (a) eigen-solves per realization, (d) agreement with the reference")
    emit("")
    emit(f"{tot['n']} realizations of the paper's distributed cases (LTB, N = 16, delta uniform "
         "on [0, 0.1]), u_max = 15. Reference: 0.01-step scan of max Re lambda and Brent to "
         "1e-12 (~950 eigenvalue solves per realization). Solves of the fast search count the "
         "u = 0 modal solve (2N) and the divergence solve (N) besides the 4N first-order ones.")
    emit("")
    emit(table(["case", "n", "solves median", "max", "mean", "max abs du", "missed earlier",
                "extra", "kind differs", "flagged", "mode = dense", "ref/fast CPU"], rows))
    emit("")
    emit(f"**(a)** median {np.median(ns):.0f}, max {ns.max()} eigen-solves per realization "
         f"(mean {ns.mean():.2f}) against {DENSE_SCAN} for a 300-point dense scan: "
         f"{DENSE_SCAN / ns.mean():.0f}x fewer.")
    emit(f"**(d)** max |du| = {tot['dmax']:.1e} over {tot['n']} realizations; missed earlier "
         f"crossings: {tot['missed']}; crossings the reference does not have: {tot['extra']}; "
         f"mode equal to the dense tracker's in {tot['modes'][0]}/{tot['modes'][1]} checked.")
    emit("")
    B = 64 if q else 256
    ov = overhead(B, 2 if q else 4)
    emit("## (b) overhead against bare LAPACK")
    emit("")
    emit(f"Block of {B} k_f/k_b realizations, assembly included. Bare: LAPACK "
         f"on exactly the {ov['n_state']:.2f} first-order matrices per realization the search "
         "solved (4N = 64), plus `eigh` (2N) and `eigvals` (N) for the u = 0 and divergence "
         "solves, three ways: `dgeev` with left and right vectors, one matrix at a time, "
         "Fortran-ordered and in place (the call the search makes); `numpy.linalg.eig` (right "
         f"vectors only) in stacks of 64 ({ov['eig64_ms']:.3f} ms per matrix); and `eig` in one "
         f"batched call ({ov['eig_ms']:.3f} ms per matrix).")
    emit("")
    worst = max(ov["ratio_geev"], ov["ratio_eig64"], ov["ratio"])
    emit(f"**(b)** pipeline {ov['pipe_ms']:.2f} ms per realization. Ratio to the bare time: "
         f"{ov['ratio_geev']:.2f} (dgeev, left and right vectors), {ov['ratio_eig64']:.2f} "
         f"(eig in stacks of 64), {ov['ratio']:.2f} (eig in one call); the largest: "
         f"**{worst:.2f}**.")
    emit("")
    n_blocks, block = (8, 16) if q else (48, 32)  # 48 blocks: the last one's tail is ~2 %
    sp = speedup(n_blocks, block, 2 if q else 3)
    emit("## (c) two workers")
    emit("")
    emit(f"{sp['n']} k_f/k_b realizations in {n_blocks} blocks of {block}, pools of "
         "spawned processes with 1 BLAS thread each, wall clock from submission to the last "
         "result (pools warmed first), runs on 1 and 2 workers alternated, best of each.")
    emit("")
    emit(f"**(c)** 1 worker {sp['t1']:.2f} s ({sp['rate1']:.0f} realizations/s), 2 workers "
         f"{sp['t2']:.2f} s ({sp['rate2']:.0f}/s): speed-up **{sp['speedup']:.2f}**. The "
         f"workers got {100 * sp['share1']:.0f} % (1 worker) and {100 * sp['share2']:.0f} % "
         "(2 workers) of their cores' time (CPU seconds / workers x wall; below ~95 % other "
         f"processes were competing; load average {sp['load']:.2f} after the runs). The "
         f"machine's own ceiling, bare LAPACK dgeev tasks of the same length in the same "
         f"pools, interleaved: **{sp['ceiling']:.2f}**; the pipeline reaches "
         f"{100 * sp['efficiency']:.0f} % of it.")
    emit("")
    lt = localization_throughput(1000 if q else 4000, 3)
    emit("## (e) u = 0 localization study")
    emit("")
    line = (f"**(e)** N = 16, {lt['n']} k_f/k_b realizations per batch (assembly + batched "
            f"symmetric modal solve, 16 modes): **{lt['modal_rate']:.0f} realizations/s**")
    if lt["measures"]:
        line += (f"; with `pipeline.localization.mode_measures` (PR, gamma, MAC, class): "
                 f"**{lt['all_rate']:.0f} realizations/s**")
    else:
        line += "; `pipeline.localization.mode_measures` not available"
    emit(line + " (one process).")
    emit("")
    sizes = [(16, 16), (32, 8), (64, 2), (128, 1)] if q else [(16, 64), (32, 16), (64, 4),
                                                              (128, 2)]
    sc = scaling(sizes)
    emit("## (f) scaling with the train length")
    emit("")
    emit(table(["N", "state size", "realizations", "ms per realization", "solves",
                "one 4N eig (ms)", "median u_cr"],
               [[str(r["N"]), str(4 * r["N"]), str(r["B"]), f"{r['ms']:.1f}",
                 f"{r['solves']:.1f}", f"{r['eig_ms']:.2f}", f"{r['u_med']:.3f}"] for r in sc]))
    emit("")
    ly = lyapunov_scaling([1000, 10000] if q else [1000, 10000, 100000], 8)
    if ly is None:
        emit("`pipeline.localization.lyapunov_exponents` not available.")
    else:
        emit("Lyapunov exponents of the 4 x 4 transfer-matrix product (k_f/k_b disorder, "
             "8 frequencies in the pass band), `pipeline.localization.lyapunov_exponents`:")
        emit("")
        emit(table(["cells", "frequencies", "build T (s)", "QR product (s)", "us per cell"],
                   [[str(r["n"]), str(r["F"]), f"{r['build_s']:.3f}", f"{r['lyap_s']:.3f}",
                     f"{r['us_per_cell']:.2f}"] for r in ly]))
    emit("")
    emit(f"Total wall time {time.perf_counter() - t0:.0f} s.")
    Path(args.out).write_text("\n".join(out) + "\n")
    print(f"\nwritten to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
