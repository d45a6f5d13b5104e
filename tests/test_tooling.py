"""Lint and type checks enforced through the test suite.

Runs the same `ruff check` and `mypy` as `python3 dev.py test`, using the tools installed in the
interpreter running pytest (the locked .venv), from the repository root so that pyproject.toml's
configuration applies. Any reported problem fails the test.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_PATHS = ["pipeline", "tests", "benchmarks", "dev.py"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_ruff_check_is_clean() -> None:
    paths = [p for p in LINT_PATHS if (ROOT / p).exists()]
    proc = _run("ruff", "check", "--no-fix", *paths)
    if proc.returncode != 0:
        pytest.fail(f"ruff check reported problems:\n{proc.stdout}{proc.stderr}", pytrace=False)


def test_mypy_is_clean() -> None:
    # No arguments: the packages to check come from [tool.mypy] in pyproject.toml.
    proc = _run("mypy")
    if proc.returncode != 0:
        pytest.fail(f"mypy reported problems:\n{proc.stdout}{proc.stderr}", pytrace=False)


def _pins(lock: Path) -> dict[str, str]:
    out = {}
    for line in lock.read_text().splitlines():
        if line and not line[0].isspace() and "==" in line and not line.startswith("#"):
            name, version = line.split(" ")[0].split("==")
            out[name] = version
    return out


def test_the_demo_lock_is_the_runtime_alone_with_the_dev_locks_pins() -> None:
    """environment.lock (the demo's .venv) holds the runtime only, at the dev lock's versions."""
    import tomllib

    runtime, dev = _pins(ROOT / "environment.lock"), _pins(ROOT / "environment-dev.lock")
    assert runtime and set(runtime) < set(dev)
    assert {n: dev[n] for n in runtime} == runtime
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    tooling = {r.split(">")[0].split("=")[0].strip().lower()
               for extra in ("test", "docs", "browser")
               for r in project["optional-dependencies"][extra]}
    assert tooling and not tooling & set(runtime), tooling & set(runtime)
    for name in ("pytest", "sphinx", "playwright", "mypy", "jupyter-client", "ipykernel"):
        assert name not in runtime and name in dev
