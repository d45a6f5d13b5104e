"""Engine benchmark: peak memory against the number of realizations, throughput against workers.

Run: ``python benchmarks/bench_engine.py`` (about three minutes on 2 idle cores).

1. Memory. The same modal study (16-car LTB, k_f/k_b and mass disorder, 16 modes and their
   localization measures at u = 0, blocks of 500) with 2 000 and with 20 000 realizations, each
   ``pipeline run`` in a subprocess on 2 workers. The peak of the summed RSS of the client and
   all its descendants (nanny, workers) is sampled every 20 ms with psutil. In-flight blocks are
   bounded, so the ratio should stay near 1 (criterion: below 1.5).
2. Throughput. A light critical-speed study (modes plus a stability scan to u = 2, 2400
   realizations in 12 blocks) with 1 and with 2 workers, alternately, ``--repeat`` times each
   (the best of each is kept: other processes on the machine only ever slow a run down).
   Throughput is realizations divided by the span from the first task's start to the last
   task's end, both taken from the store's ledger (worker clocks), so cluster start-up does
   not count (criterion: ratio above 1.8).

Both runs of a pair happen in this one invocation; the ratios are what to read, the absolute
times depend on the machine and its load (printed with the load average).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import zarr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.study.running.scheduler import BLAS_ENV  # noqa: E402

MODAL = """
name = "bench-modal-{n}"
realizations = {n}
seed = 4242

[model]
preset = "LTB"
n_cars = 16

[[disorder]]
kind = "distributed"
properties = ["k_f", "k_b"]
distribution = {{ type = "uniform", low = 0.0, high = 0.1 }}

[[disorder]]
kind = "distributed"
properties = ["mass"]
distribution = {{ type = "uniform", low = 0.0, high = 0.1 }}

[analyses.modal]
n_modes = 16

[run]
block_size = 500
"""

LIGHT = """
name = "bench-light"
realizations = 2400
seed = 4243

[model]
preset = "LTB"
n_cars = 16

[[disorder]]
kind = "distributed"
properties = ["k_f", "k_b"]
distribution = {{ type = "uniform", low = 0.0, high = 0.1 }}

[analyses.modal]
n_modes = 16

[analyses.critical_speed]
u_max = 2.0
du = 0.1

[run]
block_size = 200
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env.update(BLAS_ENV)  # one BLAS thread per process, as the engine's workers
    return env


def _tree_rss(proc: psutil.Process) -> int:
    total = 0
    try:
        procs = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return total


def run_measured(study: Path, store: Path, workers: int) -> tuple[int, float]:
    """`pipeline run` in a subprocess: (peak RSS of its process tree in bytes, wall seconds)."""
    cmd = [sys.executable, "-m", "pipeline", "run", str(study), "--store", str(store),
           "--workers", str(workers), "--no-progress", "--overwrite"]
    t0 = time.perf_counter()
    proc = psutil.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _tree_rss(proc))
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"benchmark run failed: {' '.join(cmd)}\n{err.decode()}")
    print("   ", out.decode().strip())
    return peak, wall


def ledger_throughput(store: Path) -> tuple[float, float]:
    """(realizations per second over the tasks' span, CPU seconds per realization)."""
    def ledger(name: str) -> np.ndarray:
        return np.asarray(zarr.open_array(store / "_ledger" / name, mode="r")[...])

    started, finished = ledger("block_started_unix"), ledger("block_finished_unix")
    cpu = ledger("block_cpu_seconds")
    root = zarr.open_group(store, mode="r")
    n = int(root.attrs["n_realizations"])  # type: ignore[arg-type]
    span = float(np.nanmax(finished) - np.nanmin(started))
    return n / span, float(np.nansum(cpu)) / n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=2000)
    parser.add_argument("--large", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=2, help="throughput runs per worker count")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a criterion fails")
    args = parser.parse_args(argv)
    print(f"machine: {psutil.cpu_count(logical=False)} cores "
          f"({psutil.cpu_count()} logical), load average {os.getloadavg()[0]:.2f}")
    ok = True
    with tempfile.TemporaryDirectory(prefix="bench-engine-") as tmp:
        tmpd = Path(tmp)
        rss = {}
        for n in (args.small, args.large):
            study = tmpd / f"modal-{n}.toml"
            study.write_text(MODAL.format(n=n))
            print(f"memory: {n} realizations, 2 workers")
            rss[n], wall = run_measured(study, tmpd / f"modal-{n}.zarr", 2)
            print(f"    peak RSS (client + workers) {rss[n] / 2**20:.0f} MiB, wall {wall:.1f} s")
        mem_ratio = rss[args.large] / rss[args.small]
        print(f"RESULT peak RSS ratio {args.large} / {args.small} realizations: "
              f"{mem_ratio:.3f} (criterion < 1.5: {'ok' if mem_ratio < 1.5 else 'FAILED'})")
        ok &= mem_ratio < 1.5

        light = tmpd / "light.toml"
        light.write_text(LIGHT.format())
        rate: dict[int, float] = {1: 0.0, 2: 0.0}
        for rep in range(max(args.repeat, 1)):
            for workers in (1, 2):
                print(f"throughput: light critical-speed study, {workers} worker(s), "
                      f"run {rep + 1}")
                store = tmpd / f"light-{workers}-{rep}.zarr"
                _, wall = run_measured(light, store, workers)
                r, cpu = ledger_throughput(store)
                rate[workers] = max(rate[workers], r)
                print(f"    {r:.1f} realizations/s over the tasks' span ({cpu * 1e3:.1f} ms CPU "
                      f"per realization, wall {wall:.1f} s with start-up)")
                shutil.rmtree(store)
        speedup = rate[2] / rate[1]
        print(f"RESULT throughput ratio 2 / 1 workers: {speedup:.2f} (best of {args.repeat}: "
              f"{rate[2]:.1f} / {rate[1]:.1f} realizations/s) "
              f"(criterion >= 1.8: {'ok' if speedup >= 1.8 else 'FAILED'}); load average "
              f"{os.getloadavg()[0]:.2f}")
        ok &= speedup >= 1.8
    return 0 if ok or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
