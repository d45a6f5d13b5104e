"""SIGKILL a `pipeline run` twice, resume, and get exactly the uninterrupted store."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline.study import resolve_study, run_study, store_info
from pipeline.study.definition.disorder import draw_factors

N_BLOCKS = 12
#: 12 blocks of 100; most of a block's time is its 100 modal solves with localization
#: measures, so the blocks stay long enough to be interrupted whichever stability search runs


@pytest.fixture(scope="module")
def killable_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    return study(
        name="killable",
        realizations=1200,
        analyses={"modal": {"n_modes": 16}, "critical_speed": {"u_max": 1.0},
                  "loci": {"u_max": 1.0, "n_u": 5, "realizations": 1}},
        run={"block_size": 100},
    )


def _ledger(store: Path) -> np.ndarray:
    try:
        return np.asarray(zarr.open_array(store / "_ledger" / "block_writes", mode="r")[...])
    except (FileNotFoundError, KeyError, ValueError, OSError):
        return np.zeros((1, N_BLOCKS), dtype=int)


def _run_and_kill(start_cli: Callable[..., subprocess.Popen[str]], study_file: Path, store: Path,
                  at_least: int, timeout: float = 120.0) -> int:
    """Start `pipeline run`, SIGKILL its whole process group once >= at_least blocks are done."""
    proc = start_cli("run", str(study_file), "--store", str(store), "--workers", "1",
                     "--no-progress", start_new_session=True, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout
        while np.count_nonzero(_ledger(store)) < at_least:
            assert proc.poll() is None, "the run ended before it could be interrupted"
            assert time.monotonic() < deadline, "no progress"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # client, nanny and worker alike
        proc.wait(timeout=30)
    return int(np.count_nonzero(_ledger(store)))


@pytest.mark.slow
def test_sigkill_twice_then_resume_equals_uninterrupted(
        tmp_path: Path, write_study: Callable[..., Path], science: Callable[[Path], xr.Dataset],
        run_cli: Callable[..., subprocess.CompletedProcess[str]],
        start_cli: Callable[..., subprocess.Popen[str]], killable_study: dict[str, Any]) -> None:
    study_file = write_study(killable_study)
    store = tmp_path / "killed.zarr"
    first = _run_and_kill(start_cli, study_file, store, at_least=1)
    assert 1 <= first < N_BLOCKS
    second = _run_and_kill(start_cli, study_file, store, at_least=first + 4)
    assert first < second < N_BLOCKS
    done = run_cli("run", str(study_file), "--store", str(store), "--workers", "1",
                   "--no-progress", timeout=300)
    assert done.returncode == 0, done.stderr
    left = N_BLOCKS - second
    assert f"this run: {left} block{'s' if left != 1 else ''}," in done.stdout
    assert f"{second} blocks already done" in done.stdout

    rs = resolve_study(killable_study)
    reference = tmp_path / "reference.zarr"
    run_study(rs, reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))

    # every block entered exactly once, every realization present with its own draws
    ledger = _ledger(store)
    assert ledger.shape == (1, N_BLOCKS) and np.all(ledger == 1)
    assert np.asarray(zarr.open_array(store / "_ledger" / "point_writes", mode="r")[...]
                      ).tolist() == [1]
    ds = science(store)
    assert np.all(ds.n_solves.values > 0)  # 0 would mean never computed
    p = rs.points[0]
    f = draw_factors(p.study, p.base, rs.seed, 0, range(rs.realizations), rs.factor_fields)
    np.testing.assert_array_equal(ds.factor_k_f.values, f["k_f"])
    np.testing.assert_array_equal(ds.factor_mass.values, f["mass"])
    info = store_info(store)
    assert info["complete"] and info["rewritten_blocks"] == 0
