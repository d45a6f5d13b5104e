"""``pipeline verify --sample K`` against ``pipeline run``, side by side on the same workers.

Run: ``python benchmarks/bench_verify.py [--realizations N] [--workers W]`` (default: the demo
study, 10 000 realizations, 2 workers: about three minutes on 2 idle cores).

``pipeline run`` writes the store, then ``pipeline verify STORE --sample N`` recomputes every
realization of it (a full check) on the same number of workers; both are subprocesses and are
timed from start to exit (cluster start-up included on both sides). The criterion (issue 13):
verify recomputes at no less than half the realizations per second of the run. Verify also
reads and checksums every chunk and compares every variable bit for bit, which the run does not.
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
    parser.add_argument("--realizations", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    text = (ROOT / "studies" / "demo.toml").read_text()
    assert tomllib.loads(text)["realizations"] >= 1
    text = re.sub(r"(?m)^realizations = \d+", f"realizations = {args.realizations}", text,
                  count=1)  # the top-level key, not [analyses.loci] realizations
    with tempfile.TemporaryDirectory(prefix="bench-verify-") as tmp:
        study = Path(tmp) / "demo.toml"
        study.write_text(text)
        store = Path(tmp) / "demo.zarr"
        py = [sys.executable, "-m", "pipeline"]
        t_run, out_run = _timed(py + ["run", str(study), "--store", str(store), "--workers",
                                      str(args.workers), "--no-progress"])
        t_ver, out_ver = _timed(py + ["verify", str(store), "--sample",
                                      str(args.realizations), "--workers", str(args.workers)])
        load = os.getloadavg()[0]
    n = args.realizations
    r_run, r_ver = n / t_run, n / t_ver
    print(f"run     {n} realizations, {args.workers} workers: {t_run:.1f} s, "
          f"{r_run:.1f} realizations/s")
    print(f"        {out_run.strip()}")
    print(f"verify  --sample {n}, {args.workers} workers: {t_ver:.1f} s, {r_ver:.1f} "
          "realizations/s")
    print("        " + "\n        ".join(out_ver.strip().splitlines()[:4]))
    print(f"ratio verify/run: {r_ver / r_run:.2f} (criterion >= 0.5); load average {load:.2f}")


if __name__ == "__main__":
    main()
