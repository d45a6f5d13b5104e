"""Rare-event studies ([rare_event]): validation, the run through the engine, SIGKILL mid-level
and resume to the identical store, block-size independence, info and verify."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr

from pipeline.report import build_report
from pipeline.study import read_state, resolve_study, run_study, store_info, verify_store
from pipeline.study.definition.config import StudyError
from pipeline.study.errors import StoreError
from pipeline.study.store.layout import SEARCH_NAME, search_mismatch
from pipeline.study.store.reader import check_resumable


@pytest.fixture(scope="module")
def rare_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """4-car LTB train, k_f = k_b uniform [0, 0.1]; 20 samples per level (2 chains)."""
    out = study(
        name="rare_small", seed=3, model={"preset": "LTB", "n_cars": 4},
        disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                   "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
        analyses={"critical_speed": {"u_max": 15.0}},
        rare_event={"below": 10.5, "p0": 0.1, "samples_per_level": 20, "max_levels": 4},
        run={"block_size": 7},
    )
    del out["realizations"]
    return out


@pytest.fixture(scope="module")
def rare(study: Callable[..., dict[str, Any]],
         rare_study: dict[str, Any]) -> Callable[..., dict[str, Any]]:
    """The small rare-event study with changes to its [rare_event] table."""
    def make(**changes: Any) -> dict[str, Any]:
        out = study(rare_study)
        out["rare_event"] = {**rare_study["rare_event"], **changes}
        return out

    return make


def _load(path: Path) -> xr.Dataset:
    with xr.open_zarr(path, consolidated=False) as ds:
        return ds.load()


@pytest.mark.parametrize(("changes", "key"), [
    ({"p0": 0.7}, "rare_event.p0"),
    ({"p0": 0.0}, "rare_event.p0"),
    ({"samples_per_level": 5}, "rare_event.samples_per_level"),
    ({"samples_per_level": 25}, "samples_per_level"),  # 25 x 0.1 is not an integer
    ({"max_levels": 0}, "rare_event.max_levels"),
    ({"below": -1.0}, "rare_event.below"),
    ({"below": 20.0}, "rare_event.below"),  # above u_max
    ({"below_kmh": 500.0}, "below"),  # both given
    ({"confidence": 1.5}, "rare_event.confidence"),
    ({"target_cov": 0.0}, "rare_event.target_cov"),
    ({"proposal": "gibbs"}, "rare_event.proposal"),
    ({"seeds": 3}, "rare_event.seeds"),
    ({"importance_samples": 50}, "importance_samples"),
    ({"importance_samples": -1}, "rare_event.importance_samples"),
])
def test_bad_rare_event_tables_name_the_key(changes: dict[str, Any], key: str,
                                            rare: Callable[..., dict[str, Any]]) -> None:
    with pytest.raises(StudyError) as err:
        resolve_study(rare(**changes))
    assert key in str(err.value)


def test_rare_event_refuses_what_it_cannot_do(study: Callable[..., dict[str, Any]],
                                               rare_study: dict[str, Any]) -> None:
    data = study(rare_study, realizations=100)
    with pytest.raises(StudyError, match="realizations"):
        resolve_study(data)
    data = study(rare_study, analyses={"modal": {"n_modes": 4},
                                 "critical_speed": {"u_max": 15.0}})
    with pytest.raises(StudyError, match="analyses.modal"):
        resolve_study(data)
    data = study(rare_study, analyses={"modal": {"n_modes": 4}})
    with pytest.raises(StudyError, match="critical_speed"):
        resolve_study(data)


def test_plain_study_identity_unchanged_by_the_rare_event_key(
        study: Callable[..., dict[str, Any]]) -> None:
    # the study hash of a plain study must not see the new (absent) table
    rs = resolve_study(study())
    assert "rare_event" not in rs.identity_json


@pytest.mark.slow
def test_rare_run_kill_mid_level_resume_identical(
        tmp_path: Path, rare_study: dict[str, Any], rare: Callable[..., dict[str, Any]],
        write_study: Callable[..., Path], subprocess_env: dict[str, str],
        pipeline_cmd: Callable[..., list[str]]) -> None:
    ref = tmp_path / "ref.zarr"
    summary = run_study(resolve_study(rare_study), ref, workers=0, progress=False)
    assert summary.levels_done >= 2
    a = _load(ref)
    assert int(a.model_evaluations) == int(a.level_evaluations.sum())
    lo, hi = a.event_probability_ci.values
    assert lo <= float(a.event_probability) <= hi
    # killed in the middle of level 1 (its third round), with another block size
    study_file = write_study(rare())
    killed = tmp_path / "killed.zarr"
    env = {**subprocess_env, "PIPELINE_FAULT": "kill:rare:round@3"}
    cmd = pipeline_cmd("run", str(study_file), "--store", str(killed), "--workers", "0",
                       "--no-progress", "--block-size", "3")
    proc = subprocess.run(cmd, env=env, capture_output=True, timeout=600)
    assert proc.returncode == -9, proc.stderr.decode()
    assert store_info(killed)["levels_done"] == 1 and not store_info(killed)["complete"]
    proc = subprocess.run(cmd, env=subprocess_env, capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode()
    b = _load(killed)
    assert a.attrs == b.attrs and a.attrs["critical_speed_search"] == SEARCH_NAME
    xr.testing.assert_identical(a, b)
    for name in a.data_vars:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name
    # info and verify understand the store
    out = subprocess.run(pipeline_cmd("info", str(killed)), env=subprocess_env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "level 1: threshold" in out.stdout
    out = subprocess.run(pipeline_cmd("verify", str(killed), "--sample", "3"),
                         env=subprocess_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "OK" in out.stdout
    # the report has the rare-event section
    rep = build_report(killed, tmp_path / "report")
    assert rep.ok and "rare_event" in rep.figures
    assert "Rare event" in rep.html.read_text()


def test_rare_store_records_its_search(tmp_path: Path, rare_study: dict[str, Any]) -> None:
    """Like a plain store, a rare-event store names its critical-speed search, and a store
    whose search is not this pipeline's is not resumed."""
    import zarr

    rs = resolve_study(rare_study)
    path = tmp_path / "r.zarr"
    run_study(rs, path, workers=0, progress=False)
    check_resumable(read_state(path), rs, False)
    assert read_state(path).attrs["critical_speed_search"] == SEARCH_NAME
    root = zarr.open_group(str(path), mode="r+")
    root.attrs["critical_speed_search"] = "another search"
    with pytest.raises(StoreError, match="another search"):
        check_resumable(read_state(path), rs, False)
    assert search_mismatch(None, 16) is None  # a store from before the attr: the dense search
    assert "another search" in str(search_mismatch("another search", 16))



@pytest.mark.slow
def test_importance_stage_through_the_engine_kill_and_resume(
        tmp_path: Path, rare_study: dict[str, Any], rare: Callable[..., dict[str, Any]],
        write_study: Callable[..., Path], subprocess_env: dict[str, str],
        pipeline_cmd: Callable[..., list[str]]) -> None:
    """importance_samples: the stage runs after the same levels, its estimate replaces the
    subset one when usable, a kill after it (before the final values) resumes to the
    identical store, and the stage's key leaves stores without it (and their hash) alone."""
    plain_ref = tmp_path / "subset.zarr"
    subset_only = rare(samples_per_level=100)
    run_study(resolve_study(subset_only), plain_ref, workers=0, progress=False)
    s = _load(plain_ref)
    assert not [v for v in s.data_vars if str(v).startswith(("importance_", "subset_"))]
    assert "importance_samples" not in s.attrs
    with_is = rare(samples_per_level=100, importance_samples=200)
    assert resolve_study(with_is).study_hash != resolve_study(subset_only).study_hash
    ref = tmp_path / "ref.zarr"
    summary = run_study(resolve_study(with_is), ref, workers=0, progress=False)
    a = _load(ref)
    assert a.sizes["importance_sample"] == 200 and a.attrs["importance_samples"] == 200
    for name in s.data_vars:  # the levels are those of the study without the stage
        if str(name).startswith(("level_", "sample_")):
            assert np.array_equal(a[name].values, s[name].values, equal_nan=True), name
    assert float(a.subset_probability) == float(s.event_probability)
    assert int(a.model_evaluations) == int(a.level_evaluations.sum()) + 200
    assert int(a.importance_used) == 1 and int(a.importance_hits) >= 10
    assert float(a.event_probability) == float(a.importance_probability)
    assert float(a.event_cov) == float(a.importance_cov) < float(s.event_cov_interval)
    assert np.all(a.importance_weight.values <= 10.0 + 1e-12)
    assert summary.probability == float(a.event_probability)
    assert summary.evaluations == int(a.model_evaluations)
    study_file = write_study(with_is)
    killed = tmp_path / "killed.zarr"
    cmd = pipeline_cmd("run", str(study_file), "--store", str(killed), "--workers", "0",
                       "--no-progress", "--block-size", "3")
    proc = subprocess.run(cmd, env={**subprocess_env, "PIPELINE_FAULT": "kill:rare:importance@1"},
                          capture_output=True, timeout=600)
    assert proc.returncode == -9, proc.stderr.decode()
    assert not store_info(killed)["complete"]
    proc = subprocess.run(cmd, env=subprocess_env, capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode()
    b = _load(killed)
    xr.testing.assert_identical(a, b)
    out = subprocess.run(pipeline_cmd("info", str(killed)), env=subprocess_env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "importance  200 samples after the levels" in out.stdout
    out = subprocess.run(pipeline_cmd("verify", str(killed), "--sample", "2"),
                         env=subprocess_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "importance sample" in out.stdout, out.stdout + out.stderr
    rep = build_report(killed, tmp_path / "report")
    assert rep.ok and "The estimate is the importance stage's" in rep.html.read_text()
    import zarr

    w = zarr.open_array(str(killed / "importance_weight"), mode="r+")
    w[0] = w[0] * 2
    tampered = verify_store(killed, sample=0)
    assert not tampered.ok and any("importance_weight" in str(p) for p in tampered.problems)
