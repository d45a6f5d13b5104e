"""Fixtures shared by the test suite (pytest finds them here; no test imports a helper module).

Studies
    ``study`` (session)
        ``study(base=None, **changes)``: a deep copy of ``base`` with top-level keys replaced.
        Without ``base`` it is the *light* study (``LIGHT`` below: 16-car LTB, k_f = k_b and
        mass disorder, modes, a light critical-speed scan, loci of two realizations).
        A module whose study is the light one with changes makes it a fixture from this;
        a study spelled out in full stays a plain module constant.
    ``toml_text`` (session)
        ``toml_text(data) -> str``: the minimal TOML writer for study dicts.
    ``write_study``
        ``write_study(data, name="study.toml", directory=tmp_path) -> Path``: the study dict
        written as TOML.

Stores
    ``science`` (session)
        ``science(path) -> xr.Dataset``: a store's Dataset, loaded, without the attrs that
        legitimately differ between runs (``block_size``); compare two with
        ``xr.testing.assert_identical``.
    ``small_store``, ``sweep_store`` (session)
        Complete stores of ``REPORT_SMALL`` (12-car LTB, 8 realizations, modes, critical
        speeds, loci) and ``REPORT_SWEEP`` (a 3 x 3 sweep of disorder width x k_eta, modes),
        run once per session in this process. Read them; copy one before changing it.
    ``half_store``, ``empty_store`` (session)
        ``REPORT_SMALL`` as an interrupted run leaves it: the reference tasks and the first
        2 (of 4) blocks, or no block, written.

The command line as a subprocess
    ``subprocess_env``
        A fresh environment dict for ``python -m pipeline`` and Dask processes: this
        checkout first on ``PYTHONPATH`` and one BLAS thread per process, as the engine's
        workers.
    ``pipeline_cmd`` (session)
        ``pipeline_cmd(*args) -> list[str]``: ``[python, "-m", "pipeline", *args]``.
    ``run_cli`` (session)
        ``run_cli(*args, env=None, **kwargs) -> CompletedProcess[str]``: runs it to the end
        from the checkout with that environment (``env`` adds variables), output captured as
        text; ``kwargs`` go to ``subprocess.run`` (``timeout=``).
    ``cli``
        ``cli(*argv) -> (exit code, stdout, stderr)``: ``pipeline.cli.main`` in this process,
        its output captured (``capsys``).
    ``start_cli`` (session)
        ``start_cli(*args, env=None, **kwargs) -> Popen[str]``: the same, started in the
        background (``kwargs`` go to ``subprocess.Popen``: ``stdout=``, ``start_new_session=``).

``pyproject.toml`` keeps ``pythonpath = ["."]``: the venv's editable install points at one
checkout, and "." makes pytest import the package of the checkout it runs in (a worktree, or
a clone that is not installed), as ``subprocess_env`` does for subprocesses.
"""

from __future__ import annotations

import contextlib
import copy
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr

from pipeline.study import (
    BlockTask,
    PointTask,
    compute_block,
    compute_point,
    resolve_study,
    run_study,
)
from pipeline.study.running.scheduler import BLAS_ENV
from pipeline.study.store.prepare import prepare_store

ROOT = Path(__file__).resolve().parents[1]

#: 16-car LTB train, k_f = k_b uniform [0, 0.1] (one draw per car) and mass uniform [0, 0.05];
#: modes at u = 0, a light critical-speed scan (coarse grid up to u = 8.8: about one in six
#: realizations flutters below 8.8) and the loci of two realizations.
LIGHT: dict[str, Any] = {
    "name": "light",
    "realizations": 200,
    "seed": 12345,
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [
        {"kind": "distributed", "properties": ["k_f", "k_b"],
         "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}},
        {"kind": "distributed", "properties": ["mass"],
         "distribution": {"type": "uniform", "low": 0.0, "high": 0.05}},
    ],
    "analyses": {
        "modal": {"n_modes": 6},
        "critical_speed": {"u_max": 8.8},
        "loci": {"u_max": 2.0, "n_u": 11, "realizations": 2},
    },
    "run": {"block_size": 50},
}

#: 12 cars (the ordered 12-car LTB train flutters at u = 10.6 in mode 1), k_f = k_b disorder
#: uniform on [0, 0.1] per car (the paper's distributed imperfection), 4 modes.
REPORT_SMALL: dict[str, Any] = {
    "name": "report-small",
    "description": "k_f, k_b uniform [0, 0.1], 12-car LTB (report tests)",
    "realizations": 8,
    "seed": 11,
    "model": {"preset": "LTB", "n_cars": 12},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4},
                 "critical_speed": {"u_max": 12.0},
                 "loci": {"u_max": 12.0, "n_u": 49, "realizations": 2}},
    "run": {"block_size": 2},
}

#: Two sweep dims (disorder width x coupler shear stiffness), modes only: the regime map.
REPORT_SWEEP: dict[str, Any] = {
    "name": "report-sweep",
    "realizations": 6,
    "seed": 5,
    "model": {"preset": "LTB", "n_cars": 10},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}},
    "sweep": [
        {"name": "width", "path": "disorder[0].distribution.high", "values": [0.01, 0.1, 0.3],
         "description": "upper bound of the k_f, k_b imperfection"},
        {"name": "k_eta", "path": "model.dimensionless.k_eta", "values": [0.01, 0.03, 0.3],
         "description": "coupler shear stiffness k_eta / k0"},
    ],
    "run": {"block_size": 3},
}


# ------------------------------------------------------------------ studies
def _study(base: dict[str, Any] | None = None, **changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(LIGHT if base is None else base)
    out.update(changes)
    return out


def _toml_text(data: dict[str, Any]) -> str:
    """A minimal TOML writer for the study dicts used in tests (tables, arrays, scalars)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return repr(v) if np.isfinite(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        return str(v)

    def table(prefix: str, d: dict[str, Any], array: bool = False) -> None:
        simple = {k: v for k, v in d.items() if not _is_table(v)}
        nested = {k: v for k, v in d.items() if _is_table(v)}
        if prefix:
            lines.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        for k, v in simple.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in nested.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, list):
                for item in v:
                    table(name, item, array=True)
            else:
                table(name, v)

    table("", data)
    return "\n".join(lines) + "\n"


def _is_table(v: Any) -> bool:
    return isinstance(v, dict) or (isinstance(v, list) and bool(v)
                                   and all(isinstance(x, dict) for x in v))


@pytest.fixture(scope="session")
def study() -> Callable[..., dict[str, Any]]:
    return _study


@pytest.fixture(scope="session")
def toml_text() -> Callable[[dict[str, Any]], str]:
    return _toml_text


@pytest.fixture
def write_study(tmp_path: Path) -> Callable[..., Path]:
    def write(data: dict[str, Any], name: str = "study.toml",
              directory: Path | None = None) -> Path:
        path = (tmp_path if directory is None else directory) / name
        path.write_text(_toml_text(data))
        return path

    return write


# ------------------------------------------------------------------ stores
def _science(path: Path) -> xr.Dataset:
    with xr.open_zarr(path) as ds:
        out = ds.load()
    out.attrs.pop("block_size", None)
    return out


@pytest.fixture(scope="session")
def science() -> Callable[[Path], xr.Dataset]:
    return _science


def _run_store(spec: dict[str, Any], path: Path) -> Path:
    """Run the whole study in this process (no Dask) into ``path``."""
    run_study(resolve_study(spec), path, workers=0, overwrite=True, progress=False)
    return path


def _partial_store(spec: dict[str, Any], path: Path, blocks: int) -> Path:
    """A store as an interrupted run leaves it: reference tasks and only the first ``blocks``
    blocks of every grid point written (the rest still the template's fill values)."""
    rs = resolve_study(spec)
    measures = True
    writer = prepare_store(rs, path, overwrite=True, measures=measures)
    fields = rs.factor_fields
    for p in rs.points:
        writer.write_point(p, compute_point(PointTask(p, rs.seed, fields, rs.n_loci, measures)))
        for b in range(blocks):
            start, stop = rs.block_range(b)
            writer.write_block(p, b, compute_block(
                BlockTask(p, rs.seed, b, start, stop, fields, measures)))
    return path


@pytest.fixture(scope="session")
def small_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run_store(REPORT_SMALL, tmp_path_factory.mktemp("small") / "small.zarr")


@pytest.fixture(scope="session")
def sweep_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run_store(REPORT_SWEEP, tmp_path_factory.mktemp("sweep") / "sweep.zarr")


@pytest.fixture(scope="session")
def half_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _partial_store(REPORT_SMALL, tmp_path_factory.mktemp("half") / "half.zarr", blocks=2)


@pytest.fixture(scope="session")
def empty_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _partial_store(REPORT_SMALL, tmp_path_factory.mktemp("empty") / "empty.zarr",
                          blocks=0)


# ------------------------------------------------------------------ the CLI as a subprocess
def _subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env.update(BLAS_ENV)  # one BLAS thread per process, as the engine's workers
    return env


def _pipeline_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


@pytest.fixture
def subprocess_env() -> dict[str, str]:
    return _subprocess_env()


@pytest.fixture(scope="session")
def pipeline_cmd() -> Callable[..., list[str]]:
    return _pipeline_cmd


@pytest.fixture(scope="session")
def run_cli() -> Callable[..., subprocess.CompletedProcess[str]]:
    def run(*args: str, env: Mapping[str, str] | None = None,
            **kwargs: Any) -> subprocess.CompletedProcess[str]:
        return subprocess.run(_pipeline_cmd(*args), env={**_subprocess_env(), **(env or {})},
                              cwd=ROOT, capture_output=True, text=True, **kwargs)

    return run


def _default_sigint() -> None:
    """In the child before exec: Ctrl-C as in a terminal. A pytest-xdist worker ignores
    SIGINT, and an ignored signal stays ignored across exec (Python then never raises
    KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def start_cli() -> Callable[..., subprocess.Popen[str]]:
    def start(*args: str, env: Mapping[str, str] | None = None,
              **kwargs: Any) -> subprocess.Popen[str]:
        kwargs.setdefault("preexec_fn", _default_sigint)
        return subprocess.Popen(_pipeline_cmd(*args), env={**_subprocess_env(), **(env or {})},
                                cwd=ROOT, text=True, **kwargs)

    return start


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[..., tuple[int, str, str]]:
    from pipeline.cli import main

    def call(*argv: str) -> tuple[int, str, str]:
        capsys.readouterr()
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = int(exc.code or 0)
        out = capsys.readouterr()
        return code, out.out, out.err

    return call


# ------------------------------------------------------------------ the report in a browser
#: Debian's chromium (python3 dev.py install-browser); the browser tests skip without it.
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


@contextlib.contextmanager
def _chromium_page(html: Path) -> Iterator[tuple[Any, list[str]]]:
    """A page of headless Chromium (Playwright) with ``html`` loaded, and the list its console
    errors and page errors are collected in."""
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(html.resolve().as_uri())
            page.wait_for_load_state("load")
            yield page, errors
        finally:
            browser.close()


@pytest.fixture(scope="session")
def chromium() -> Callable[[Path], contextlib.AbstractContextManager[tuple[Any, list[str]]]]:
    """``with chromium(html) as (page, errors):`` the report's page in headless Chromium (the
    test skips without Debian's chromium)."""
    if not CHROMIUM.exists():
        pytest.skip("needs Debian's chromium at /usr/bin")
    return _chromium_page
