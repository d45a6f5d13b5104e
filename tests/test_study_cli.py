"""The command line: exit codes, one-line errors naming the key, lazy report/verify wiring."""

from __future__ import annotations

import subprocess
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipeline.cli import main


@pytest.fixture(scope="module")
def tiny_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    return study(name="tiny", realizations=20, analyses={"modal": {"n_modes": 3}},
                 run={"block_size": 10})


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def test_invalid_study_exits_2_with_the_key(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str],
                                            study: Callable[..., dict[str, Any]],
                                            write_study: Callable[..., Path],
                                            tiny_study: dict[str, Any]) -> None:
    bad = study(tiny_study)
    bad["disorder"][0]["distribution"]["high"] = -0.5
    path = write_study(bad)
    store = tmp_path / "never.zarr"
    assert main(["run", str(path), "--store", str(store), "--workers", "0"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("pipeline: error: disorder[0].distribution.high: must be >= low")
    assert not store.exists()  # validated before the store is touched
    assert main(["validate", str(path)]) == 2
    _one_error_line(capsys)


def test_run_info_resume_and_conflict(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      study: Callable[..., dict[str, Any]],
                                      write_study: Callable[..., Path],
                                      tiny_study: dict[str, Any]) -> None:
    path = write_study(tiny_study)
    store = tmp_path / "tiny.zarr"
    assert main(["validate", str(path)]) == 0
    assert "tiny: valid; 20 realizations" in capsys.readouterr().out
    assert main(["run", str(path), "--store", str(store), "--workers", "0",
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("tiny: 20/20 realizations (1 grid point) complete")
    assert main(["info", str(store)]) == 0
    info = capsys.readouterr().out
    assert "2/2 blocks of 10, 20/20 realizations" in info and ": complete" in info
    assert main(["run", str(path), "--store", str(store), "--workers", "0",
                 "--no-progress"]) == 0
    assert "nothing to compute (2 blocks already done)" in capsys.readouterr().out
    other = write_study(study(tiny_study, seed=99), "other.toml")
    assert main(["run", str(other), "--store", str(store), "--workers", "0"]) == 2
    assert "holds a different study" in _one_error_line(capsys)
    assert main(["run", str(path), "--store", str(store), "--workers", "0",
                 "--block-size", "5"]) == 2
    assert "was written with block_size 10" in _one_error_line(capsys)
    assert main(["run", str(other), "--store", str(store), "--workers", "0", "--overwrite",
                 "--no-progress"]) == 0
    assert main(["info", str(tmp_path)]) == 2
    assert "not a Zarr store" in _one_error_line(capsys)


def test_default_store_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                            capsys: pytest.CaptureFixture[str],
                            write_study: Callable[..., Path], tiny_study: dict[str, Any]) -> None:
    path = write_study(tiny_study)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(path), "--workers", "0", "--no-progress"]) == 0
    assert (tmp_path / "results" / "tiny.zarr" / "zarr.json").is_file()


def test_report_and_verify_are_wired_lazily(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """The CLI imports the report and verify modules only when their verb runs, passes the
    arguments through and maps the result's ``ok`` to the exit status (0 / 1)."""
    calls: list[tuple[object, ...]] = []

    class Result:
        def __init__(self, ok: bool) -> None:
            self.ok = ok

        def __str__(self) -> str:
            return f"ok={self.ok}"

    report = types.ModuleType("pipeline.report")
    report.build_report = lambda store, out: calls.append(("report", store, out)) or Result(True)  # type: ignore[attr-defined]
    verify = types.ModuleType("pipeline.study.verify.verify")
    verify.verify_store = (  # type: ignore[attr-defined]
        lambda store, sample, workers, scheduler, security: calls.append(("verify", store,
                                                                            sample))
        or Result(sample != 3))
    monkeypatch.setitem(sys.modules, "pipeline.report", report)
    monkeypatch.setitem(sys.modules, "pipeline.study.verify.verify", verify)
    assert main(["report", "s.zarr", "--out", "rep"]) == 0
    assert main(["verify", "s.zarr", "--sample", "7"]) == 0
    assert calls == [("report", "s.zarr", "rep"), ("verify", "s.zarr", 7)]
    assert main(["verify", "s.zarr", "--sample", "3"]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == "ok=False"


def test_module_entry_point(run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    proc = run_cli("--help", timeout=120)
    assert proc.returncode == 0
    for command in ("run", "info", "report", "verify"):
        assert command in proc.stdout
    bad = run_cli("run", timeout=120)
    assert bad.returncode == 2 and "STUDY" in bad.stderr


def test_info_tells_a_running_store(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    write_study: Callable[..., Path],
                                    tiny_study: dict[str, Any]) -> None:
    from pipeline.study.store.lock import store_lock

    path = write_study(tiny_study)
    store = tmp_path / "tiny.zarr"
    assert main(["run", str(path), "--store", str(store), "--workers", "0",
                 "--no-progress"]) == 0
    capsys.readouterr()
    with store_lock(store):
        assert main(["info", str(store)]) == 0
        assert "being written by 'pipeline run' (pid " in capsys.readouterr().out
    assert main(["info", str(store)]) == 0
    assert ": complete" in capsys.readouterr().out


@pytest.mark.parametrize(("error", "printed"), [
    (OSError(28, "No space left on device"), False),  # ENOSPC: already reported in one line
    (OSError(5, "Input/output error"), True),
    (ValueError("a bug"), True),
])
def test_unawaited_disk_full_tasks_stay_silent(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                               error: Exception, printed: bool) -> None:
    """zarr's sibling chunk writes that also hit the full disk are never awaited; asyncio
    would log each with a traceback after the one-line error (a flaky CI failure)."""
    import asyncio
    import gc

    assert main(["info", str(tmp_path / "absent.zarr")]) == 2  # installs the filter

    async def write() -> None:
        raise error

    loop = asyncio.new_event_loop()
    task = loop.create_task(write())
    loop.run_until_complete(asyncio.sleep(0))
    del task
    gc.collect()
    loop.close()
    logged = [r for r in caplog.records if "never retrieved" in r.getMessage()]
    assert bool(logged) == printed, logged
