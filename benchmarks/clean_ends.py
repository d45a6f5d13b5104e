"""Clean ends under load: ``--runs`` small studies (8-car LTB searched up to u = 25, above its
first onset 18.2; 60 realizations, 2 workers) run one after another while ``--burners``
CPU-bound processes keep the cores busy; every run must exit 0 and print nothing on stderr but
its one summary line (no traceback, no Dask log line).
Then one run is interrupted with SIGINT to its process group, as a terminal's Ctrl-C: exit 130
and one line.

    python benchmarks/clean_ends.py [--runs 20] [--burners 2]

Prints one line per run and a closing line ``clean ends: R/R runs without a traceback ...``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = """\
name = "clean_end"
realizations = {n}
seed = 7

[model]
preset = "LTB"
n_cars = 8

[[disorder]]
kind = "distributed"
properties = ["k_f", "k_b"]
distribution = {{ type = "uniform", low = 0.0, high = 0.1 }}

[analyses.modal]
n_modes = 4

[analyses.critical_speed]
u_max = 25.0

[run]
block_size = 10
"""


def _burn() -> None:
    while True:
        pass


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _noise(stderr: str) -> list[str]:
    """stderr lines that are neither the progress bar nor empty."""
    lines = [ln for ln in stderr.replace("\r", "\n").splitlines() if ln.strip()]
    return [ln for ln in lines if "realization/s" not in ln and "realizations/s" not in ln
            and not ln.startswith("clean_end:")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="number of small runs (default 20)")
    ap.add_argument("--burners", type=int, default=2, help="CPU-bound processes beside them")
    args = ap.parse_args()
    # a shell's background job starts with SIGINT ignored, and children inherit that: the
    # runs must get Ctrl-C as a terminal's foreground job does
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    burners = [mp.Process(target=_burn, daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    clean, t0 = 0, time.monotonic()
    try:
        with tempfile.TemporaryDirectory(prefix="clean-ends-") as tmp:
            study = Path(tmp) / "clean_end.toml"
            study.write_text(STUDY.format(n=60))
            for i in range(args.runs):
                store = Path(tmp) / f"s{i}.zarr"
                proc = subprocess.run(
                    [sys.executable, "-m", "pipeline", "run", str(study), "--store", str(store),
                     "--workers", "2"], env=_env(), capture_output=True, text=True, timeout=600)
                noise = _noise(proc.stderr)
                ok = proc.returncode == 0 and not noise and "Traceback" not in proc.stderr
                clean += ok
                print(f"run {i + 1:2d}: exit {proc.returncode}, {len(noise)} stray stderr lines"
                      + ("" if ok else f": {noise[:3]}"), flush=True)
            study.write_text(STUDY.format(n=4000))
            store = Path(tmp) / "interrupted.zarr"
            proc2 = subprocess.Popen(
                [sys.executable, "-m", "pipeline", "run", str(study), "--store", str(store),
                 "--workers", "2", "--no-progress"], env=_env(), stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, start_new_session=True)
            marker = store / "_ledger" / "block_writes" / "c" / "0" / "0"
            deadline = time.monotonic() + 300
            while not marker.exists() and time.monotonic() < deadline and proc2.poll() is None:
                time.sleep(0.05)
            os.killpg(proc2.pid, signal.SIGINT)
            _, err = proc2.communicate(timeout=300)
            lines = [ln for ln in err.splitlines() if ln.strip()]
    finally:
        for b in burners:
            b.terminate()
    print(f"Ctrl-C: exit {proc2.returncode}, {len(lines)} stderr line(s): {lines[:2]}")
    print(f"clean ends: {clean}/{args.runs} runs without a traceback beside {args.burners} "
          f"CPU-bound processes ({time.monotonic() - t0:.0f} s); Ctrl-C exit "
          f"{proc2.returncode} with {len(lines)} line")
    return 0 if clean == args.runs and proc2.returncode == 130 and len(lines) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
