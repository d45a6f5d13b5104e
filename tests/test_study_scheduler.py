"""`pipeline run --scheduler`: real `dask scheduler` and `dask worker` processes on localhost,
plain `tcp://` and `tls://` (certificates made with trustme)."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import xarray as xr

from pipeline.study import resolve_study, run_study


@pytest.fixture(scope="module")
def remote_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    return study(name="remote", realizations=60,
                 analyses={"modal": {"n_modes": 4}, "critical_speed": {"u_max": 1.0},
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
def test_run_through_an_external_scheduler(tmp_path: Path, write_study: Callable[..., Path],
                                           science: Callable[[Path], xr.Dataset],
                                           subprocess_env: dict[str, str],
                                           run_cli: Callable[..., subprocess.CompletedProcess[str]],
                                           remote_study: dict[str, Any]) -> None:
    port, dash, wdash = _free_port(), _free_port(), _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = subprocess_env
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
        study_file = write_study(remote_study)
        store = tmp_path / "remote.zarr"
        run = run_cli("run", str(study_file), "--store", str(store), "--scheduler", address,
                      "--no-progress", timeout=300)
        assert run.returncode == 0, run.stderr
        assert "60/60 realizations" in run.stdout and "complete" in run.stdout
        assert "realizations/s, 1 worker)" in run.stdout
    finally:
        for proc in reversed(procs):
            _stop(proc)
    reference = tmp_path / "local.zarr"
    run_study(resolve_study(remote_study), reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))


@pytest.fixture(scope="module")
def tls_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A CA and a certificate for 127.0.0.1 signed by it (scheduler, workers and client share
    it), and a second CA that signed nothing of this cluster."""
    import trustme

    d = tmp_path_factory.mktemp("tls")
    ca, other = trustme.CA(), trustme.CA()
    cert = ca.issue_cert("127.0.0.1", "localhost")
    out = {"ca": d / "ca.pem", "cert": d / "cert.pem", "key": d / "key.pem",
           "other_ca": d / "other-ca.pem"}
    ca.cert_pem.write_to_path(str(out["ca"]))
    other.cert_pem.write_to_path(str(out["other_ca"]))
    cert.cert_chain_pems[0].write_to_path(str(out["cert"]))
    cert.private_key_pem.write_to_path(str(out["key"]))
    out["key"].chmod(0o600)
    return out


def test_run_and_verify_through_a_tls_scheduler(
        tmp_path: Path, write_study: Callable[..., Path], study: Callable[..., dict[str, Any]],
        science: Callable[[Path], xr.Dataset], subprocess_env: dict[str, str],
        run_cli: Callable[..., subprocess.CompletedProcess[str]],
        tls_files: dict[str, Path]) -> None:
    """`dask scheduler --protocol tls` and a `dask worker` with certificates made here: a study
    runs through `--scheduler tls://...` with the --tls-* options, and `pipeline verify`
    recomputes it there with the certificates from Dask's configuration (environment
    variables); a client with the certificates of another CA is refused."""
    port, dash = _free_port(), _free_port()
    address = f"tls://127.0.0.1:{port}"
    tls = ["--tls-ca-file", str(tls_files["ca"]), "--tls-cert", str(tls_files["cert"]),
           "--tls-key", str(tls_files["key"])]
    procs: list[subprocess.Popen[bytes]] = []
    spec = study(name="tls", realizations=8, model={"preset": "LTB", "n_cars": 8},
                 analyses={"modal": {"n_modes": 3}}, run={"block_size": 4})
    store = tmp_path / "tls.zarr"
    try:
        sched = subprocess.Popen(
            _dask("scheduler", "--protocol", "tls", "--host", "127.0.0.1", "--port", str(port),
                  "--dashboard-address", f"127.0.0.1:{dash}", *tls),
            env=subprocess_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sched)
        _wait_for_port(port, sched)
        procs.append(subprocess.Popen(
            _dask("worker", address, "--nworkers", "1", "--nthreads", "1",
                  "--dashboard-address", "127.0.0.1:0", "--local-directory",
                  str(tmp_path / "dask-worker"), *tls),
            env=subprocess_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        run = run_cli("run", str(write_study(spec)), "--store", str(store), "--scheduler",
                      address, *tls, "--no-progress", timeout=300)
        assert run.returncode == 0, run.stderr
        assert "8/8 realizations" in run.stdout and "1 worker)" in run.stdout
        assert "warning" not in run.stderr
        config = {"DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(tls_files["ca"]),
                  "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": str(tls_files["cert"]),
                  "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": str(tls_files["key"])}
        ver = run_cli("verify", str(store), "--sample", "8", "--scheduler", address,
                      env=config, timeout=300)
        assert ver.returncode == 0, ver.stdout + ver.stderr
        assert ver.stdout.startswith(f"verify {store}: OK"), ver.stdout
        assert re.search(r"recomputed  8 realizations bit for bit .*, 1 worker$", ver.stdout,
                         re.M), ver.stdout
        stranger = run_cli("run", str(write_study(spec, name="again.toml")), "--store",
                           str(tmp_path / "never.zarr"), "--scheduler", address,
                           "--tls-ca-file", str(tls_files["other_ca"]), "--tls-cert",
                           str(tls_files["cert"]), "--tls-key", str(tls_files["key"]),
                           "--no-progress", timeout=300)
        assert stranger.returncode == 1
        assert stranger.stderr.startswith(f"pipeline: error: cannot reach the Dask scheduler "
                                          f"at {address} within 10 s"), stranger.stderr
    finally:
        for proc in reversed(procs):
            _stop(proc)
    reference = tmp_path / "local.zarr"
    run_study(resolve_study(spec), reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))
