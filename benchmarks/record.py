"""The benchmarks' closing figures, kept for the README's performance table.

A benchmark that ends with a criterion calls :func:`record` with its closing line and the
numbers in it; they go to ``benchmarks/data/latest.json`` under the benchmark's key, with the
date, the commit, the machine's core count and its load average at the end of the run (the
last run of each benchmark replaces the one before). ``python benchmarks/perf_table.py``
renders the README's performance table from that file alone, and
``tests/test_docs.py`` checks that the README holds exactly that rendering: no figure in the
table is copied by hand. Commit ``latest.json`` together with the README it regenerated.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import subprocess
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LATEST = ROOT / "benchmarks" / "data" / "latest.json"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain",
                                "--untracked-files=no", "pipeline"],
                               capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def load(path: Path = LATEST) -> dict[str, dict[str, Any]]:
    """Every recorded benchmark: key -> {"line", "values", "date", "commit", "cores",
    "load"} (empty if nothing was recorded)."""
    if not path.exists():
        return {}
    data: dict[str, dict[str, Any]] = json.loads(path.read_text(encoding="utf-8"))
    return data


def record(key: str, line: str, path: Path = LATEST, **values: float | int | str) -> None:
    """Keep a benchmark's closing ``line`` and its ``values`` under ``key`` (replacing the
    last run's)."""
    data = load(path)
    data[key] = {"line": line, "values": values,
                 "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d"),
                 "commit": _commit(), "cores": len(os.sched_getaffinity(0)),
                 "load": round(os.getloadavg()[0], 2)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
