"""``pipeline verify``: a sound store passes; a tampered value, a tampered draw, a lost chunk,
an unexplained NaN or edited study attrs fail, each named, with a non-zero exit status."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr

from pipeline.cli import EXIT_FAILED, EXIT_INVALID, EXIT_OK, main
from pipeline.study import SCHEMA_VERSION, StoreError, resolve_study, run_study
from pipeline.study.verify.verify import verify_store

#: 4-car LTB, modes, a critical speed up to u = 14 (some realizations stable: NaN speeds
#: that verify must accept) and the loci of one realization; 3 blocks of 3 (the last 2).
STUDY: dict[str, Any] = {
    "name": "verified",
    "realizations": 8,
    "seed": 31,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 14.0},
                 "loci": {"u_max": 1.0, "n_u": 3, "realizations": 1}},
    "run": {"block_size": 3},
}


@pytest.fixture(scope="module")
def clean_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = tmp_path_factory.mktemp("verify") / "clean.zarr"
    run_study(resolve_study(STUDY), store, workers=0, progress=False)
    return store


@pytest.fixture
def store(clean_store: Path, tmp_path: Path) -> Path:
    """A private copy of the clean store, to damage."""
    path = tmp_path / "copy.zarr"
    shutil.copytree(clean_store, path)
    return path


def _array(store: Path, name: str) -> zarr.Array:
    arr = zarr.open_group(store, mode="r+", use_consolidated=False)[name]
    assert isinstance(arr, zarr.Array)
    return arr


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    capsys.readouterr()
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out + out.err


def test_clean_store_verifies_bit_for_bit(clean_store: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    kind = np.asarray(_array(clean_store, "instability_kind")[...])
    assert np.any(kind == 0) and np.any(kind == 1)  # NaN speeds (stable) are in the store
    report = verify_store(clean_store, sample=8, seed=0)
    assert report.ok, str(report)
    assert sorted(r for _, r in report.sampled) == list(range(8))
    assert report.blocks_done == report.blocks_total == 3
    assert report.chunks_checked > 3 * 15
    code, out = _cli(capsys, "verify", str(clean_store), "--sample", "3")
    assert code == EXIT_OK, out
    assert "OK" in out and "recomputed  3 realizations bit for bit" in out


def test_tampered_value_is_named(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    freq = _array(store, "frequency")
    freq[5, 2] = float(freq[5, 2]) * (1 + 1e-15) + 1e-15  # one number, a few ulps off
    report = verify_store(store, sample=8, seed=0)
    assert not report.ok
    [problem] = report.problems
    assert problem.kind == "mismatch" and problem.variable == "frequency"
    assert problem.realization == 5
    assert "frequency: realization 5" in problem.message and "mode 3" in problem.message
    code, out = _cli(capsys, "verify", str(store), "--sample", "8")
    assert code == EXIT_FAILED
    assert "FAILED" in out and "frequency: realization 5" in out


def test_tampered_draw_is_named(store: Path) -> None:
    _array(store, "factor_k_b")[2, 1] = 1.05
    report = verify_store(store, sample=8, seed=0)
    assert not report.ok
    assert {(p.variable, p.realization) for p in report.problems} == {("factor_k_b", 2)}
    assert "car 2" in report.problems[0].message


def test_tampered_critical_speed_is_named(store: Path) -> None:
    kind = np.asarray(_array(store, "instability_kind")[...])
    r = int(np.flatnonzero(kind == 1)[0])
    cs = _array(store, "critical_speed")
    cs[r] = float(cs[r]) + 0.01
    report = verify_store(store, sample=8, seed=0)
    assert [(p.variable, p.realization) for p in report.problems] == [("critical_speed", r)]


def test_missing_chunk_is_reported(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (store / "mode_shape" / "c" / "1" / "0" / "0" / "0").unlink()  # block 1: realizations 3-5
    (store / "ordered_frequency" / "c" / "0").unlink()
    report = verify_store(store, sample=0)
    assert not report.ok
    kinds = {(p.kind, p.variable) for p in report.problems}
    assert kinds == {("missing_chunk", "mode_shape"), ("missing_chunk", "ordered_frequency")}
    text = str(report)
    assert "mode_shape/c/1/0/0/0 (block 1, realizations 3-5) is missing" in text
    code, out = _cli(capsys, "verify", str(store), "--sample", "1")
    assert code == EXIT_FAILED and "missing" in out


def test_every_chunk_of_a_done_block_is_on_disk(clean_store: Path) -> None:
    """All-NaN / all-zero chunks are written too, so a missing chunk always means lost data."""
    kind = np.asarray(_array(clean_store, "instability_kind")[...])
    flag = np.asarray(_array(clean_store, "solver_flag")[...])
    assert not flag.any()  # all-zero: zarr would skip these chunks by default
    for b in range(3):
        assert (clean_store / "solver_flag" / "c" / str(b)).is_file()
    stable_block = [b for b in range(3) if np.all(kind[3 * b:3 * b + 3] == 0)]
    for b in stable_block:  # an all-NaN critical_speed chunk, if the draws gave one
        assert (clean_store / "critical_speed" / "c" / str(b)).is_file()


def test_unexplained_nan_is_reported(store: Path) -> None:
    _array(store, "participation_ratio")[7, 0] = np.nan
    report = verify_store(store, sample=0)
    assert [(p.kind, p.variable, p.realization) for p in report.problems] == [
        ("unexpected_nan", "participation_ratio", 7)]
    assert "solver_flag does not mark it invalid" in report.problems[0].message


def test_flag_without_nan_is_reported(store: Path) -> None:
    _array(store, "solver_flag")[4] = 1  # says "modal values invalid" but they are there
    report = verify_store(store, sample=0)
    assert report.problems and all(p.kind == "flag" and p.realization == 4
                                   for p in report.problems)


def test_edited_study_attrs_are_reported(store: Path) -> None:
    root = zarr.open_group(store, mode="r+", use_consolidated=False)
    study = json.loads(str(root.attrs["study"]))
    study["seed"] = 32
    root.attrs["study"] = json.dumps(study)
    report = verify_store(store, sample=1, seed=0)
    assert not report.ok
    assert report.problems[0].kind == "study" and "study_hash" in report.problems[0].message


def test_incomplete_store_verifies_what_is_done(store: Path) -> None:
    ledger = zarr.open_group(store / "_ledger", mode="r+", use_consolidated=False)
    bw = ledger["block_writes"]
    assert isinstance(bw, zarr.Array)
    bw[0, 2] = 0
    shutil.rmtree(store / "frequency" / "c" / "2")  # not done: its chunks may be absent
    report = verify_store(store, sample=8, seed=0)
    assert report.ok, str(report)
    assert report.blocks_done == 2 and len(report.sampled) == 6
    assert any("incomplete store" in n for n in report.notes)


def test_sweep_store_names_the_grid_point(tmp_path: Path) -> None:
    data = copy.deepcopy(STUDY)
    data["analyses"] = {"modal": {"n_modes": 2}}
    data["realizations"] = 2
    data["sweep"] = [{"name": "k_alpha", "path": "model.dimensionless.k_alpha",
                      "values": [20.0, 30.0]}]
    store = tmp_path / "sweep.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    assert verify_store(store, sample=4).ok
    _array(store, "frequency")[1, 0, 1] = 0.5
    report = verify_store(store, sample=4)
    [problem] = report.problems
    assert problem.point == 1 and problem.realization == 0
    assert "point 1 (k_alpha=30.0) realization 0" in problem.message


def test_not_a_store_or_newer_schema_is_refused(store: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(StoreError, match="no zarr.json"):
        verify_store(tmp_path)
    root = zarr.open_group(store, mode="r+", use_consolidated=False)
    root.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StoreError, match="newer pipeline"):
        verify_store(store)
    code, out = _cli(capsys, "verify", str(store))
    assert code == EXIT_INVALID and f"schema_version {SCHEMA_VERSION + 1}" in out
