"""``pipeline verify --sample K`` against ``pipeline run``, side by side on the same workers.

Run: ``python benchmarks/bench_verify.py [--realizations N] [--sample K] [--workers W]``
(default: the demo study as shipped, 5000 realizations at each of its 2 grid points, and
``--sample 2000``, 2 workers: about two minutes on 2 idle cores; ``--sample`` equal to all the
realizations is the full check).

``pipeline run`` writes the store, then ``pipeline verify STORE --sample K`` checksums every
chunk, checks every value and recomputes K realizations bit for bit on the same number of
workers; both are subprocesses timed from start to exit (start-up, the cluster's included on
both sides). The closing line compares the seconds per realization: verify's (per recomputed
realization) against the run's (per computed realization). Criterion (issue 24): verify no
slower per realization than the run (ratio >= 1); issue 13's, for the full check: >= 0.5.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import record  # noqa: E402
from pipeline.study.running.scheduler import BLAS_ENV  # noqa: E402


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(":")
    env.update(BLAS_ENV)
    return env


def _timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n"
                         f"{proc.stderr}")
    return seconds, proc.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realizations", type=int, default=None,
                        help="realizations per grid point (default: the demo's own)")
    parser.add_argument("--sample", type=int, default=2000,
                        help="realizations verify recomputes (default 2000)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    text = (ROOT / "studies" / "demo.toml").read_text()
    per_point = tomllib.loads(text)["realizations"]
    if args.realizations is not None:
        per_point = args.realizations
        text = re.sub(r"(?m)^realizations = \d+", f"realizations = {per_point}", text,
                      count=1)  # the top-level key, not [analyses.loci] realizations
    points = 1
    for axis in tomllib.loads(text).get("sweep", []):
        points *= len(axis["values"])
    n = per_point * points
    k = min(args.sample, n)
    with tempfile.TemporaryDirectory(prefix="bench-verify-") as tmp:
        study = Path(tmp) / "demo.toml"
        study.write_text(text)
        store = Path(tmp) / "demo.zarr"
        py = [sys.executable, "-m", "pipeline"]
        t_run, out_run = _timed(py + ["run", str(study), "--store", str(store), "--workers",
                                      str(args.workers), "--no-progress"])
        t_ver, out_ver = _timed(py + ["verify", str(store), "--sample", str(k), "--workers",
                                      str(args.workers)])
        load = os.getloadavg()[0]
    r_run, r_ver = n / t_run, k / t_ver
    print(f"run     {n} realizations, {args.workers} workers: {t_run:.1f} s, "
          f"{r_run:.1f} realizations/s")
    print(f"        {out_run.strip()}")
    print(f"verify  --sample {k}, {args.workers} workers: {t_ver:.1f} s, {r_ver:.1f} "
          "realizations/s")
    print("        " + "\n        ".join(out_ver.strip().splitlines()[:4]))
    crit = "criterion >= 1" if k < n else "full check, criterion >= 0.5"
    line = (f"verify --sample {k} against run ({n} realizations, {args.workers} workers): "
            f"{1e3 / r_ver:.1f} ms against {1e3 / r_run:.1f} ms per realization, ratio "
            f"{r_ver / r_run:.2f} ({crit}); load average {load:.2f}")
    print(line)
    record("verify" if k < n else "verify_full", line, ratio=round(r_ver / r_run, 2),
           sample=k, realizations=n)


if __name__ == "__main__":
    main()
