"""`pipeline run --scheduler`: real `dask scheduler` and `dask worker` processes on localhost."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import xarray as xr
from _study_helpers import pipeline_cmd, science, study, subprocess_env, write_study

from pipeline.study import resolve_study, run_study

SMALL = study(name="remote", realizations=60,
              analyses={"modal": {"n_modes": 4}, "critical_speed": {"u_max": 1.0, "du": 0.25},
                        "loci": {"u_max": 1.0, "n_u": 5, "realizations": 2}},
              run={"block_size": 20})


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    if exe.exists():
        return [str(exe), *args]
    found = shutil.which("dask")
    assert found, "the dask command line is not installed"
    return [found, *args]


def _wait_for_port(port: int, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "dask scheduler exited"
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"no scheduler on port {port}")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.mark.slow
def test_run_through_an_external_scheduler(tmp_path: Path) -> None:
    port, dash, wdash = _free_port(), _free_port(), _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = subprocess_env()
    procs: list[subprocess.Popen[bytes]] = []
    try:
        sched = subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", str(port),
                  "--dashboard-address", f"127.0.0.1:{dash}"),
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sched)
        _wait_for_port(port, sched)
        worker = subprocess.Popen(
            _dask("worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads",
                  "1", "--dashboard-address", f"127.0.0.1:{wdash}",
                  "--local-directory", str(tmp_path / "dask-worker")),
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(worker)
        study_file = write_study(tmp_path, SMALL)
        store = tmp_path / "remote.zarr"
        run = subprocess.run(pipeline_cmd("run", str(study_file), "--store", str(store),
                                          "--scheduler", address, "--no-progress"),
                             env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        assert "60/60 realizations" in run.stdout and "complete" in run.stdout
        assert "realizations/s, 1 worker)" in run.stdout
    finally:
        for proc in reversed(procs):
            _stop(proc)
    reference = tmp_path / "local.zarr"
    run_study(resolve_study(SMALL), reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))
