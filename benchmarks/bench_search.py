"""Search and study benchmarks of issue 24 (items 1, 2 and 8 for them): ratios in one run.

Run: ``python benchmarks/bench_search.py`` (about four minutes on 2 loaded cores; ``--quick``
about one). BLAS on one thread (set before numpy is imported). Prints:

- a profile (cProfile, by function) of one block of ``studies/ltb_distributed_kf_kb.toml``
  (100 realizations: modes, measures, critical speed, guards), as the kernel computes it;
- (a) end-to-end: that study at ``--realizations`` (4000) with one worker
  (``pipeline run --workers 1``, a subprocess, start-up included), per realization, against
  the public :func:`pipeline.critical_speed` on batches of the same trains (the study's own
  draws, its block size), per realization, in the same run: wall time, and CPU time (the
  run's: every process it started and waited for, ``getrusage``; the search's: this
  process), which a machine shared with other work disturbs less than wall time;
- (b) eigvals-equivalents: the search (:func:`pipeline.critical_speed`, dense) on a batch of
  256 16-car LTB trains (k_f/k_b disorder), per realization, divided by the time of one
  ``scipy.linalg.eigvals`` of the 4N x 4N state matrix measured in the same run (interleaved,
  best of ``--repeat``);
- (c) agreement: max |u - u_ref| over the realizations of ``benchmarks/data/
  search_reference.npz`` (1024 16-car LTB trains, 256 of each distributed case of the paper),
  the critical speeds of the search as it was before issue 24's changes (written by
  ``--write-reference`` with that code), and the count of changed kinds and mode numbers.

Absolute times depend on the load of the machine (the load average is printed); the ratios
are measured side by side and are what to read.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import pstats  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import zarr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from run_all import CASES, disordered_batch  # noqa: E402

from benchmarks.record import record  # noqa: E402
from pipeline.dynamics import System, critical_speed  # noqa: E402
from pipeline.dynamics.eigensolve import StateSolver  # noqa: E402
from pipeline.model import solver_parts  # noqa: E402
from pipeline.study.definition.disorder import disordered_batch as study_batch  # noqa: E402
from pipeline.study.definition.disorder import draw_factors  # noqa: E402
from pipeline.study.definition.resolve import load_study  # noqa: E402
from pipeline.study.running.kernel import BlockTask, compute_block  # noqa: E402

STUDY = ROOT / "studies" / "ltb_distributed_kf_kb.toml"
REFERENCE = ROOT / "benchmarks" / "data" / "search_reference.npz"
REF_PER_CASE = 256
REF_SEED = 2024


def _reference_batches() -> list[tuple[str, object]]:
    return [(case, disordered_batch(case, REF_PER_CASE, seed=REF_SEED + k))
            for k, case in enumerate(CASES)]


def write_reference(path: Path) -> None:
    """Critical speeds, kinds and modes of the reference realizations with this checkout."""
    u, kind, mode, case_of = [], [], [], []
    for k, (_, batch) in enumerate(_reference_batches()):
        r = critical_speed(batch, 15.0)
        u.append(np.asarray(r.u))
        kind.append(np.asarray(r.arrays()["kind"]))
        mode.append(np.asarray(r.mode))
        case_of.append(np.full(REF_PER_CASE, k))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, u=np.concatenate(u), kind=np.concatenate(kind),
                        mode=np.concatenate(mode), case=np.concatenate(case_of))
    print(f"reference: {sum(a.size for a in u)} realizations written to {path}")


def agreement(path: Path) -> tuple[str, dict[str, float]]:
    """(c) The search against the stored reference."""
    ref = np.load(path)
    u, kind, mode = [], [], []
    for _, batch in _reference_batches():
        r = critical_speed(batch, 15.0)
        u.append(np.asarray(r.u))
        kind.append(np.asarray(r.arrays()["kind"]))
        mode.append(np.asarray(r.mode))
    uu, kk, mm = np.concatenate(u), np.concatenate(kind), np.concatenate(mode)
    both = np.isfinite(uu) & np.isfinite(ref["u"])
    du = float(np.max(np.abs(uu[both] - ref["u"][both]))) if both.any() else 0.0
    nan_diff = int(np.count_nonzero(np.isfinite(uu) != np.isfinite(ref["u"])))
    changed = int(np.count_nonzero(kk != ref["kind"])) + int(np.count_nonzero(mm != ref["mode"]))
    return (f"(c) agreement: max |du| {du:.2e} over {uu.size} realizations against the "
            f"stored reference (criterion <= 1e-9); {int(np.count_nonzero(kk != ref['kind']))}"
            f" kinds and {int(np.count_nonzero(mm != ref['mode']))} mode numbers changed, "
            f"{nan_diff} found/not-found changed"), {
                "max_du": du, "realizations": int(uu.size), "changed": changed + nan_diff}


def _best(f, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def eigvals_equivalents(B: int, repeat: int) -> tuple[str, dict[str, float]]:
    """(b) Search time per realization / one scipy eigvals of the 4N x 4N state matrix."""
    batch = disordered_batch("k_f/k_b", B, seed=77)
    parts, _ = solver_parts(batch)
    idx = np.arange(B)
    A = np.ascontiguousarray(np.swapaxes(
        StateSolver(parts).transposed_state(idx, np.full(B, 9.0)), 1, 2))
    res = critical_speed(batch, 15.0)
    t_search, t_eig = float("inf"), float("inf")
    for _ in range(repeat):  # interleaved, best of each
        t_search = min(t_search, _best(lambda: critical_speed(batch, 15.0), 1))
        t_eig = min(t_eig, _best(lambda: [scipy.linalg.eigvals(a) for a in A], 1))
    per_real, per_eig = t_search / B, t_eig / B
    return (f"(b) eigvals-equivalents: search {1e3 * per_real:.2f} ms per realization "
            f"(batch of {B}, N = 16, {float(np.mean(res.n_solves)):.2f} solves), one "
            f"scipy.linalg.eigvals of the {A.shape[1]} x {A.shape[1]} state matrix "
            f"{1e3 * per_eig:.3f} ms: {per_real / per_eig:.2f} eigvals-equivalents per "
            f"realization (criterion <= 10)"), {"eigvals_equivalents": round(per_real / per_eig, 2),
                                                "batch": B}


def profile_block() -> str:
    """cProfile of one block of the study (100 realizations), by function."""
    rs = load_study(STUDY)
    task = BlockTask(rs.points[0], rs.seed, 0, 0, rs.block_size, rs.factor_fields, True)
    compute_block(task)  # warm (imports, caches)
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    compute_block(task)
    pr.disable()
    wall = time.perf_counter() - t0
    s = io.StringIO()
    st = pstats.Stats(pr, stream=s)
    st.sort_stats("tottime").print_stats(18)
    lines = [ln for ln in s.getvalue().splitlines() if ln.strip()]
    head = f"profile of one block ({rs.block_size} realizations, {wall:.2f} s under cProfile)"
    return "\n".join([head] + [ln.replace(str(ROOT) + "/", "") for ln in lines[2:]])


def _study_copy(n: int, tmp: Path) -> Path:
    lines = STUDY.read_text().splitlines()
    top = next(k for k, ln in enumerate(lines) if ln.startswith("realizations ="))
    lines[top] = f"realizations = {n}"  # the study's, not the loci's (under [analyses.loci])
    out = tmp / "study.toml"
    out.write_text("\n".join(lines) + "\n")
    return out


def end_to_end(n: int, n_search: int) -> tuple[str, dict[str, float]]:
    """(a) The study with one worker, per realization, against critical_speed alone."""
    rs = load_study(STUDY)
    point = rs.points[0]
    base = point.base
    u_max = rs.study.analyses.critical_speed.u_max
    bs = rs.block_size
    systems = []
    for start in range(0, n_search, bs):
        reals = range(start, min(start + bs, n_search))
        f = draw_factors(rs.study, base, rs.seed, point.index, reals, rs.factor_fields)
        systems.append(study_batch(base, f, len(reals)))

    def search_only() -> None:
        for b in systems:
            critical_speed(System(b), u_max)

    def cpu_search() -> tuple[float, float]:
        w, c = time.perf_counter(), time.process_time()
        search_only()
        return time.perf_counter() - w, time.process_time() - c

    with tempfile.TemporaryDirectory() as tmp:
        study = _study_copy(n, Path(tmp))
        store = Path(tmp) / "s.zarr"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        w_search, c_search = cpu_search()
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pipeline", "run", str(study), "--store",
                        str(store), "--workers", "1", "--no-progress"],
                       check=True, env=env, cwd=tmp, stdout=subprocess.DEVNULL)
        t_run = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        c_run = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        c_tasks = float(np.nansum(zarr.open_array(store / "_ledger" / "block_cpu_seconds",
                                                  mode="r")[...]))
        w2, c2 = cpu_search()  # before and after: the best of each
        w_search, c_search = min(w_search, w2), min(c_search, c2)
    ratio_wall = (t_run / n) / (w_search / n_search)
    ratio_cpu = (c_run / n) / (c_search / n_search)
    return (f"(a) end-to-end: {STUDY.name} at {n} realizations, one worker, "
            f"{1e3 * t_run / n:.2f} ms wall and {1e3 * c_run / n:.2f} ms CPU per realization "
            f"(start-up included; the tasks' own CPU {1e3 * c_tasks / n:.2f} ms); public "
            f"critical_speed on {n_search} of the same trains in blocks of {bs} "
            f"{1e3 * w_search / n_search:.2f} ms wall, {1e3 * c_search / n_search:.2f} ms CPU: "
            f"ratio {ratio_wall:.2f} wall, {ratio_cpu:.2f} CPU (criterion <= 1.3)"), {
                "ratio_wall": round(ratio_wall, 2), "ratio_cpu": round(ratio_cpu, 2),
                "ratio_tasks": round((c_tasks / n) / (c_search / n_search), 2),
                "realizations": n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (about a minute)")
    ap.add_argument("--realizations", type=int, default=4000, help="(a) study size")
    ap.add_argument("--repeat", type=int, default=3, help="(b) repetitions, best kept")
    ap.add_argument("--write-reference", action="store_true",
                    help=f"write {REFERENCE.relative_to(ROOT)} with this checkout and stop")
    ap.add_argument("--only", choices=("profile", "a", "b", "c"), action="append",
                    help="run only these parts (repeatable)")
    args = ap.parse_args(argv)
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass
    if args.write_reference:
        write_reference(REFERENCE)
        return 0
    parts = set(args.only or ("profile", "a", "b", "c"))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if "profile" in parts:
        print(profile_block())
    runs = {"b": ("search_eigvals", lambda: eigvals_equivalents(
                64 if args.quick else 256, 1 if args.quick else args.repeat)),
            "c": ("search_agreement", lambda: agreement(REFERENCE)),
            "a": ("end_to_end", lambda: end_to_end(
                400 if args.quick else args.realizations,
                min(400 if args.quick else args.realizations, 400)))}
    for part in ("b", "c", "a"):
        if part in parts:
            key, run = runs[part]
            line, values = run()
            print(line)
            if not args.quick:  # the table's rows are the full-size runs'
                record(key, line, **values)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
