"""Two workers against one on the same study, and the machine's own ceiling, in one run.

Run: ``python benchmarks/bench_scale_out.py`` (``studies/ltb_distributed_kf_kb.toml``: 2000
realizations in blocks of 100, 16 modes, measures, critical speed, loci of 3; about two
minutes on 2 idle cores) or ``--realizations N`` for a shorter check of the same study.

The study runs through :func:`pipeline.run_study` (the engine ``pipeline run`` uses: its task
plan, its local Dask cluster) on 1 and on 2 workers, ``--repeat`` times each, alternately;
the time of a run is the span from its first task's submission to its last result (the
engine's executor, timed where it submits and hands back: the cluster's start-up and
shut-down are left out, every task counts, the reference task's loci too). The ceiling: bare
LAPACK ``dgeev`` tasks (left and right vectors of 64 x 64 matrices, the search's solve), as
many and as long as the study's blocks, on local clusters of 1 and 2 workers started the same
way, between the study's runs. The best of each is kept (other processes only ever slow a run
down). The closing line holds the speed-up, the ceiling and the load average (criterion:
speed-up >= 1.85).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zarr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

from benchmarks.record import record  # noqa: E402
from pipeline.study import load_study, run_study  # noqa: E402
from pipeline.study.running.scheduler import DaskExecutor, dask_client  # noqa: E402

STUDY = ROOT / "studies" / "ltb_distributed_kf_kb.toml"


def bare_task(seconds: float) -> float:
    """dgeev (left and right vectors) of 64 x 64 matrices for about ``seconds`` of CPU."""
    from scipy.linalg import lapack

    rng = np.random.default_rng(0)
    A = np.asfortranarray(rng.standard_normal((8, 64, 64)))
    lw = int(lapack.dgeev_lwork(64, compute_vl=1, compute_vr=1)[0])
    t0 = time.process_time()
    k = 0
    while time.process_time() - t0 < seconds:
        lapack.dgeev(A[k % 8], compute_vl=1, compute_vr=1, lwork=lw)
        k += 1
    return float(k)


def ceiling_span(workers: int, tasks: int, seconds: float) -> float:
    """Wall seconds of ``tasks`` bare tasks of ``seconds`` each on a local cluster (warmed)."""
    from distributed import wait

    with dask_client(workers, None) as (client, _):
        wait(client.map(bare_task, [0.05] * workers, pure=False))  # the pool is up and warm
        t0 = time.perf_counter()
        wait(client.map(bare_task, [seconds] * tasks, pure=False))
        return time.perf_counter() - t0


def study_span(study: Path, store: Path, workers: int) -> tuple[float, float]:
    """(seconds from the first task's submission to the last result, CPU seconds of the
    blocks) of one run: the engine's executor is timed where it submits and hands back."""
    marks: list[float] = []
    submit, next_result = DaskExecutor.submit, DaskExecutor.next_result

    def timed_submit(self: DaskExecutor, task: Any) -> None:
        if not marks:
            marks.append(time.perf_counter())
        submit(self, task)

    def timed_next(self: DaskExecutor) -> Any:
        out = next_result(self)
        del marks[1:]
        marks.append(time.perf_counter())
        return out

    DaskExecutor.submit, DaskExecutor.next_result = timed_submit, timed_next  # type: ignore
    try:
        run_study(load_study(study), store, workers=workers, overwrite=True, progress=False)
    finally:
        DaskExecutor.submit, DaskExecutor.next_result = submit, next_result  # type: ignore
    cpu = np.asarray(zarr.open_array(store / "_ledger" / "block_cpu_seconds", mode="r")[...])
    return marks[-1] - marks[0], float(np.nansum(cpu))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realizations", type=int, default=None,
                        help="realizations of the study (default: the shipped 2000)")
    parser.add_argument("--repeat", type=int, default=2, help="runs per worker count")
    args = parser.parse_args(argv)
    text = STUDY.read_text()
    if args.realizations is not None:
        text = re.sub(r"(?m)^realizations = \d+", f"realizations = {args.realizations}", text,
                      count=1)
    best: dict[str, dict[int, float]] = {"study": {}, "bare": {}}
    with tempfile.TemporaryDirectory(prefix="bench-scale-out-") as tmp:
        study = Path(tmp) / STUDY.name
        study.write_text(text)
        rs = load_study(study)
        blocks = rs.n_blocks * len(rs.points)
        task_seconds = 0.0
        for rep in range(max(args.repeat, 1)):
            for workers in (1, 2):
                span, cpu = study_span(study, Path(tmp) / "s.zarr", workers)
                task_seconds = cpu / blocks
                best["study"][workers] = min(best["study"].get(workers, np.inf), span)
                bare = ceiling_span(workers, blocks, task_seconds)
                best["bare"][workers] = min(best["bare"].get(workers, np.inf), bare)
                print(f"run {rep + 1}, {workers} worker{'s' if workers > 1 else ''}: study "
                      f"{span:.1f} s over its tasks ({rs.realizations * len(rs.points)} "
                      f"realizations, {blocks} blocks of {task_seconds:.2f} s CPU), bare "
                      f"dgeev tasks {bare:.1f} s", flush=True)
    speedup = best["study"][1] / best["study"][2]
    ceiling = best["bare"][1] / best["bare"][2]
    line = (f"scale-out: {rs.name} on 2 workers {speedup:.2f}x one worker (criterion >= 1.85; "
            f"best of {args.repeat}: {best['study'][1]:.1f} s / {best['study'][2]:.1f} s); "
            f"machine ceiling (bare dgeev tasks, same pools) {ceiling:.2f}x; "
            f"{speedup / ceiling:.0%} of it; load average {os.getloadavg()[0]:.2f}")
    print(line)
    record("scale_out", line, speedup=round(speedup, 2), ceiling=round(ceiling, 2),
           realizations=rs.realizations * len(rs.points))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
