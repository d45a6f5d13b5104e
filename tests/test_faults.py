"""Faults: a worker killed mid-task on a real dask.distributed cluster, and numerical faults
(ill-conditioned or garbage solves) that must end up flagged in the store, never stored as
valid numbers.

The client killed and resumed is covered by tests/test_study_kill.py (the engine's test).
"""

from __future__ import annotations

import copy
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline.codes import InstabilityKind, SearchFlag, SolverFlag
from pipeline.dynamics import CriticalSpeed, ModalResult
from pipeline.study import BlockTask, compute_block, resolve_study, run_study
from pipeline.study.running import kernel as kernel_module
from pipeline.study.verify.verify import verify_store

MODAL_ILL_CONDITIONED = SolverFlag.ILL_CONDITIONED
MODAL_INVALID = SolverFlag.MODAL_INVALID
MODAL_RESIDUAL = SolverFlag.MODAL_RESIDUAL
MODE_AMBIGUOUS = SolverFlag.MODE_AMBIGUOUS
ONSET_INCONSISTENT = SolverFlag.ONSET_INCONSISTENT
SEARCH_FAILED = SolverFlag.SEARCH_FAILED
STABILITY_INVALID = SolverFlag.STABILITY_INVALID

# ------------------------------------------------------------------ worker killed mid-task
#: 16-car LTB up to u = 9.5: ~0.15 s per realization, so a block of 5 is ~0.7 s in flight.
KILL_STUDY: dict[str, Any] = {
    "name": "worker_kill",
    "realizations": 40,
    "seed": 4242,
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 9.5}},
    "run": {"block_size": 5},
}


def _dask_exe() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


def _wait(predicate: Any, timeout: float, what: str, poll: float = 0.05) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def cluster(tmp_path: Path, subprocess_env: dict[str, str]
            ) -> Iterator[tuple[str, dict[str, subprocess.Popen[bytes]]]]:
    """`dask scheduler` and two single-threaded `dask worker`s on 127.0.0.1 (no nannies, so a
    SIGKILL really removes a worker)."""
    env = subprocess_env
    sched_file = tmp_path / "scheduler.json"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(name: str, args: list[str]) -> None:
        with (logs / f"{name}.log").open("wb") as log:
            procs[name] = subprocess.Popen(_dask_exe() + args, env=env, cwd=tmp_path,
                                           stdout=log, stderr=subprocess.STDOUT)

    try:
        start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0",
                            "--no-dashboard", "--scheduler-file", str(sched_file)])
        _wait(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60,
              "the scheduler file")
        import json

        address = json.loads(sched_file.read_text())["address"]
        for name in ("w1", "w2"):
            start(name, ["worker", address, "--nthreads", "1", "--no-nanny", "--name", name,
                         "--no-dashboard", "--host", "127.0.0.1"])
        yield address, procs
    finally:
        for proc in reversed(list(procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _blocks_done(store: Path) -> int:
    try:
        ledger = zarr.open_group(store / "_ledger", mode="r", use_consolidated=False)
        bw = ledger["block_writes"]
        assert isinstance(bw, zarr.Array)
        return int(np.count_nonzero(np.asarray(bw[...])))
    except Exception:  # not created yet, or a chunk being written
        return 0


@pytest.mark.slow
def test_worker_killed_mid_task_is_rescheduled_and_the_store_is_exact(
        cluster: tuple[str, dict[str, subprocess.Popen[bytes]]], tmp_path: Path,
        write_study: Callable[..., Path], science: Callable[[Path], xr.Dataset],
        start_cli: Callable[..., subprocess.Popen[str]]) -> None:
    from distributed import Client

    address, procs = cluster
    study_file = write_study(KILL_STUDY)
    store = tmp_path / "killed.zarr"
    with Client(address, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)
        run = start_cli("run", str(study_file), "--store", str(store), "--scheduler", address,
                        "--no-progress", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            _wait(lambda: _blocks_done(store) >= 1, 90, "the first block in the ledger")

            def busy_worker() -> str | None:
                info = client.scheduler_info()["workers"]
                for addr, keys in client.processing().items():
                    if keys and any(str(k).startswith("pipeline-block") for k in keys):
                        return str(info[addr]["name"])
                return None

            victim = _wait(busy_worker, 30, "a worker with a block task in flight")
            lost = client.processing()
            procs[victim].send_signal(signal.SIGKILL)
            procs[victim].wait(timeout=10)
            assert _blocks_done(store) < 8, "killed too late: every block was already done"
            out, err = run.communicate(timeout=180)
        finally:
            if run.poll() is None:
                run.kill()
        assert run.returncode == 0, err
        assert "40/40 realizations" in out and "complete" in out
        remaining = {str(w["name"]) for w in client.scheduler_info()["workers"].values()}
        assert victim not in remaining and len(remaining) == 1
    assert any(keys for keys in lost.values())
    ledger = zarr.open_group(store / "_ledger", mode="r", use_consolidated=False)
    bw = ledger["block_writes"]
    assert isinstance(bw, zarr.Array)
    assert np.asarray(bw[...]).tolist() == [[1] * 8]  # each block written once, none lost
    reference = tmp_path / "undisturbed.zarr"
    run_study(resolve_study(KILL_STUDY), reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))
    assert verify_store(store, sample=2, seed=0).ok


# ------------------------------------------------------------------ numerical faults
#: 4-car LTB, every realization flutters below u = 15 (~0.03 s per realization).
SMALL: dict[str, Any] = {
    "name": "small",
    "realizations": 6,
    "seed": 99,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 15.0}},
    "run": {"block_size": 6},
}
MODAL_FLOATS = ("frequency", "mode_shape", "participation_ratio", "localization_factor",
                "mac_ordered", "mac_best")
SPEED_FLOATS = ("critical_speed", "critical_speed_kmh", "onset_frequency")


def _block(data: dict[str, Any]) -> dict[str, np.ndarray]:
    rs = resolve_study(data)
    p = rs.points[0]
    return compute_block(BlockTask(p, rs.seed, 0, 0, rs.realizations, rs.factor_fields, True))


def _assert_invalid(out: dict[str, np.ndarray], i: int, modal: bool, speed: bool) -> None:
    for name in MODAL_FLOATS if modal else ():
        if name in out:
            assert np.all(np.isnan(out[name][i])), name
    for name in ("peak_car", "mac_best_mode") if modal else ():
        if name in out:
            assert np.all(out[name][i] == 0), name
    for name in SPEED_FLOATS if speed else ():
        assert np.isnan(out[name][i]), name
    if speed:  # "failed" (issue 12: an invalid critical speed never reads as stable)
        assert out["instability_kind"][i] == InstabilityKind.FAILED
        assert out["instability_mode"][i] == 0


def _assert_valid(out: dict[str, np.ndarray], i: int) -> None:
    assert out["solver_flag"][i] == 0
    for name in MODAL_FLOATS:
        if name in out:
            assert np.all(np.isfinite(out[name][i])), name
    assert out["instability_kind"][i] != 0 and np.isfinite(out["critical_speed"][i])


def test_the_guards_pass_sound_realizations() -> None:
    out = _block(SMALL)
    assert out["solver_flag"].tolist() == [0] * 6
    assert np.all(out["instability_kind"] == 1)


def test_ill_conditioned_realization_is_flagged_and_nan_in_the_store(tmp_path: Path) -> None:
    """Real parameters, no patching: a support 1e12 times stiffer than the others leaves
    the low frequencies (and the onset) at the mercy of rounding."""
    data = copy.deepcopy(SMALL)
    data["disorder"].append({"kind": "local", "properties": ["k_f"], "car": 2,
                             "factor": 1e12})
    store = tmp_path / "ill.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    with xr.open_zarr(store) as ds:
        flag = ds.solver_flag.values
        assert np.all(flag & MODAL_ILL_CONDITIONED) and np.all(flag & MODAL_INVALID)
        assert np.all(flag & STABILITY_INVALID)
        assert np.all(np.isnan(ds.frequency.values)) and np.all(np.isnan(ds.critical_speed))
        assert np.all(np.isfinite(ds.factor_k_f.values))  # the draws stay
        attrs = ds.solver_flag.attrs
        assert "ill_conditioned" in attrs["flag_meanings"].split()
        assert attrs["flag_masks"][attrs["flag_meanings"].split().index("ill_conditioned")] \
            == MODAL_ILL_CONDITIONED
        assert "NaN" in attrs["comment"]
    report = verify_store(store, sample=2, seed=1)
    assert report.ok, str(report)  # NaN explained by the flag, and reproduced bit for bit


def test_garbage_modal_solve_is_flagged(monkeypatch: pytest.MonkeyPatch) -> None:
    real = kernel_module.modal_analysis

    def garbage(system: Any, n_modes: int | None = None, **kw: Any) -> ModalResult:
        res = real(system, n_modes, **kw)
        omega, shapes, ends = (np.array(a, copy=True) for a in
                               (res.omega, res.shapes, res.end_displacements))
        if omega.ndim == 2 and omega.shape[0] > 2:
            omega[1, 0] *= 1.5  # a wrong frequency for a correct shape
            shapes[2, :, 1] = np.nan  # a failed solve
            ends[2, 1] = np.nan
        return ModalResult(omega, shapes, ends)

    monkeypatch.setattr(kernel_module, "modal_analysis", garbage)
    out = _block(SMALL)
    flag = out["solver_flag"]
    for i in (1, 2):
        assert flag[i] & MODAL_RESIDUAL and flag[i] & MODAL_INVALID
        # its conditioning is unknown, so its critical speed is not trusted either
        assert flag[i] & STABILITY_INVALID and not flag[i] & MODAL_ILL_CONDITIONED
        _assert_invalid(out, i, modal=True, speed=True)
    for i in (0, 3, 4, 5):
        _assert_valid(out, i)


def test_garbage_critical_speed_is_flagged(monkeypatch: pytest.MonkeyPatch) -> None:
    real = kernel_module.critical_speed

    def garbage(system: Any, u_max: float = 15.0, **kw: Any) -> CriticalSpeed:
        res = {k: np.array(v, copy=True) for k, v in real(system, u_max, **kw).arrays().items()}
        res["u"][1] += 0.3  # an onset 0.3 too high: already unstable below it
        res["frequency"][2] += 0.2  # the right speed, the wrong frequency
        # "stable up to u_max" for a train still fluttering at u_max
        res["u"][4], res["kind"][4], res["mode"][4], res["frequency"][4] = (math.nan, 0, 0,
                                                                            math.nan)
        res["flag"][3] |= SearchFlag.BRACKET  # the search gave up on this one
        return CriticalSpeed.from_arrays(res, "dense")

    monkeypatch.setattr(kernel_module, "critical_speed", garbage)
    out = _block(SMALL)
    flag = out["solver_flag"]
    for i in (1, 2, 4):
        assert flag[i] & ONSET_INCONSISTENT and flag[i] & STABILITY_INVALID, (i, flag[i])
    assert flag[3] & SEARCH_FAILED and flag[3] & STABILITY_INVALID
    for i in (1, 2, 3, 4):
        assert not flag[i] & MODAL_INVALID
        _assert_invalid(out, i, modal=False, speed=True)
        assert np.all(np.isfinite(out["frequency"][i]))
    for i in (0, 5):
        _assert_valid(out, i)


def test_batched_search_flags_are_mapped(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fast search returns a flag per realization (pipeline.dynamics.search: 1 residual,
    2 bracket/budget, 4 ambiguous mode, 8 degenerate K0); the kernel maps and enforces them."""
    real = kernel_module.critical_speed

    def batch_search(system: Any, u_max: float, **kw: Any) -> CriticalSpeed:
        res = dict(real(system, u_max, **kw).arrays())
        res["flag"] = np.array([0, 1, 2, 4, 8, 16], dtype=np.int8)
        return CriticalSpeed.from_arrays(res, "dense")

    monkeypatch.setattr(kernel_module, "critical_speed", batch_search)
    out = _block(SMALL)
    flag = out["solver_flag"]
    _assert_valid(out, 0)
    assert flag[1] & ONSET_INCONSISTENT and flag[1] & STABILITY_INVALID
    for i in (2, 4, 5):
        assert flag[i] & SEARCH_FAILED and flag[i] & STABILITY_INVALID
    for i in (1, 2, 4, 5):
        _assert_invalid(out, i, modal=False, speed=True)
    assert flag[3] == MODE_AMBIGUOUS  # u and the frequency are kept, the mode is doubtful
    assert np.isfinite(out["critical_speed"][3]) and out["instability_mode"][3] > 0


def test_nan_is_never_stored_as_a_valid_result(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: Path) -> None:
    """Whatever a solver returns, an unflagged realization holds finite values (NaN only
    where the schema gives it a meaning), and verify agrees with the store."""
    real = kernel_module.modal_analysis

    def sometimes_nan(system: Any, n_modes: int | None = None, **kw: Any) -> ModalResult:
        res = real(system, n_modes, **kw)
        omega = np.array(res.omega, copy=True)
        if omega.ndim == 2 and omega.shape[0] > 1:  # not the ordered reference
            omega[::3, -1] = np.nan
        return ModalResult(omega, res.shapes, res.end_displacements)

    monkeypatch.setattr(kernel_module, "modal_analysis", sometimes_nan)
    data = copy.deepcopy(SMALL)
    data["run"] = {"block_size": 4}
    store = tmp_path / "nan.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    with xr.open_zarr(store) as ds:
        ok = ds.solver_flag.values == 0
        assert 0 < ok.sum() < ok.size
        for name in ds.data_vars:
            var = ds[name]
            if "realization" not in var.dims or var.dtype.kind != "f":
                continue
            vals = var.values.reshape(var.sizes["realization"], -1)
            if name in SPEED_FLOATS:
                stable = ds.instability_kind.values == 0
                assert np.all(np.isfinite(vals[ok & ~stable])), name
            elif name == "localization_length":
                assert not np.any(np.isnan(vals[ok])), name
            else:
                assert np.all(np.isfinite(vals[ok])), name
        assert np.all(np.isnan(ds.frequency.values[~ok]))
    report = verify_store(store, sample=6)
    assert report.ok, str(report)
