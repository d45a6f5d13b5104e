"""Calibration of the run-time estimate (``pipeline validate``, ``pipeline run``'s ceiling).

Run: ``python benchmarks/bench_estimate.py`` (about two minutes on one core; ``--quick``:
N <= 64 only). Prints a table and the Python literal of
:data:`pipeline.study.running.preflight.COST_TABLE`, which is pasted there with the date.

For each model (LTB, LEB with rigid joints) and train length N, one process and one BLAS
thread, the study kernel's own task functions are timed on a small block of k_f/k_b
realizations (uniform [0, 0.1]), as a run computes them:

* ``modal_1``, ``modal_k``: ``compute_block`` with ``[analyses.modal]`` only, n_modes = 1 and
  n_modes = K = min(16, DOFs), with the localization measures (as ``pipeline run`` stores
  them): seconds per realization;
* ``critical``: ``[analyses.critical_speed]`` only (u_max = 30: every train of the table
  loses stability below it), per realization; ``critical_modal``: with the K modes too;
* ``locus``: one speed of the eigenvalue loci (``eigenvalue_loci`` of the ordered train on
  11 speeds, divided by 11), the unit of ``[analyses.loci]``'s point task.

Each entry is the CPU time (``time.process_time``, one BLAS thread) of the best of ``--repeat``
runs of a block sized to take about 0.3 s (at least one realization): CPU time, not wall time,
because the project's machine is shared, and the wall time of a loaded machine is mostly
waiting; a run's workers are CPU-bound, so its wall time is the CPU time over the workers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline.dynamics import System, eigenvalue_loci  # noqa: E402
from pipeline.model.base import TrainBatch  # noqa: E402
from pipeline.study import BlockTask, compute_block, resolve_study  # noqa: E402

LENGTHS = (4, 8, 16, 32, 64, 128, 256, 512)


def _study(preset: str, n: int, analyses: dict[str, object]) -> dict[str, object]:
    return {"name": "bench-estimate", "realizations": 10_000, "seed": 99,
            "model": {"preset": preset, "n_cars": n},
            "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                          "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
            "analyses": analyses}


def _per_realization(study: dict[str, object], repeat: int) -> float:
    rs = resolve_study(study)
    point = rs.points[0]

    def block(b: int) -> float:
        t = time.process_time()
        compute_block(BlockTask(point, rs.seed, 0, 0, b, rs.factor_fields, True))
        return time.process_time() - t

    first = block(1)
    b = int(min(64, max(1, 0.3 / max(first, 1e-6))))
    return min(block(b) / b for _ in range(repeat))


def _locus(preset: str, n: int, repeat: int) -> float:
    rs = resolve_study(_study(preset, n, {"modal": {"n_modes": 1}}))
    train = System(TrainBatch.from_parameters(rs.points[0].base))
    grid = np.linspace(0.0, 15.0, 11)
    best = np.inf
    for _ in range(repeat):
        t = time.process_time()
        eigenvalue_loci(train, grid)
        best = min(best, (time.process_time() - t) / grid.size)
    return float(best)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N <= 64 only")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--locus-max", type=int, default=256,
                    help="longest train whose loci are timed (dense, O(N^3))")
    args = ap.parse_args()
    lengths = tuple(n for n in LENGTHS if n <= 64) if args.quick else LENGTHS
    _per_realization(_study("LTB", 4, {"modal": {"n_modes": 1}}), 1)  # warm-up (imports, caches)
    print(f"# bench_estimate {time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{os.getloadavg()[0]:.1f}, one process, one BLAS thread")
    table: dict[str, dict[int, dict[str, float]]] = {}
    for preset in ("LTB", "LEB"):
        table[preset] = {}
        for n in lengths:
            dof = 2 * n if preset == "LTB" else n + 1
            k = min(16, dof)
            row = {
                "modal_1": _per_realization(_study(preset, n, {"modal": {"n_modes": 1}}),
                                            args.repeat),
                "modal_k": _per_realization(_study(preset, n, {"modal": {"n_modes": k}}),
                                            args.repeat),
                "critical": _per_realization(
                    _study(preset, n, {"critical_speed": {"u_max": 30.0}}), args.repeat),
                "critical_modal": _per_realization(
                    _study(preset, n, {"modal": {"n_modes": k},
                                       "critical_speed": {"u_max": 30.0}}), args.repeat),
            }
            if n <= args.locus_max:
                row["locus"] = _locus(preset, n, args.repeat)
            table[preset][n] = row
            print(f"{preset} N={n:4d} K={k:2d} " + " ".join(
                f"{key}={1e3 * v:9.3f}ms" for key, v in row.items()), flush=True)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")
    print("COST_TABLE = {")
    for preset, rows in table.items():
        print(f"    {preset!r}: {{")
        for n, row in rows.items():
            print(f"        {n}: {{" + ", ".join(f"{k!r}: {v:.4g}" for k, v in row.items())
                  + "},")
        print("    },")
    print("}")


if __name__ == "__main__":
    main()
