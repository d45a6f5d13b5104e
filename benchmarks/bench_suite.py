"""The README's test command on a fresh clone, timed: ``python3 dev.py test``.

Run: ``python benchmarks/bench_suite.py`` (about 12 minutes on 2 cores). The committed HEAD
is cloned into a temporary directory and ``python3 dev.py test`` runs there as a new user
would run it: the ``.venv`` built from ``environment-dev.lock``, then ruff, mypy and pytest
on every core. The closing line holds the wall time of the whole command, pytest's summary
line and the load average (criterion, issue 24: <= 10 minutes on 2 cores). Uncommitted
changes are not measured.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import record  # noqa: E402


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="bench-suite-") as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "dev.py", "test"], cwd=clone,
                              capture_output=True, text=True)
        seconds = time.perf_counter() - t0
    out = proc.stdout + proc.stderr
    summary = re.findall(r"=+ (\d+ (?:passed|failed).*?) =+", out)
    pytest_line = summary[-1] if summary else "no pytest summary"
    line = (f"suite: python3 dev.py test on a fresh clone {seconds:.0f} s "
            f"({seconds / 60:.1f} min; criterion <= 10 min), exit {proc.returncode}; "
            f"{pytest_line}; load average {os.getloadavg()[0]:.2f}")
    print(line)
    if proc.returncode == 0:
        record("suite", line, seconds=round(seconds))
    else:
        print(out[-4000:])
    return 0 if proc.returncode == 0 and seconds <= 600 else 1


if __name__ == "__main__":
    raise SystemExit(main())
