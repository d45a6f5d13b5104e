"""The engine and the store: layout, identical results whatever the layout, resume rules."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

import pipeline
from pipeline.study import (
    SCHEMA_VERSION,
    StoreError,
    read_state,
    resolve_study,
    run_study,
    store_info,
)
from pipeline.study.definition.disorder import draw_factors

USER_VARIABLES = ("critical_speed", "instability_kind", "instability_mode", "onset_frequency",
                  "frequency", "mode_shape", "n_solves", "solver_flag", "ordered_frequency",
                  "ordered_critical_speed", "ordered_mode_shape", "loci_eigenvalue_real",
                  "loci_eigenvalue_imag", "ordered_loci_eigenvalue_real", "factor_k_f",
                  "factor_k_b", "factor_mass", "factor_inertia")
MEASURES = ("participation_ratio", "localization_factor", "localization_length", "peak_car",
            "mac_ordered", "localization_class")


def _tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.slow
def test_worker_count_and_block_size_do_not_change_the_store(
        tmp_path: Path, study: Callable[..., dict[str, Any]],
        science: Callable[[Path], xr.Dataset]) -> None:
    one = run_study(resolve_study(study(run={"block_size": 50})), tmp_path / "one.zarr",
                    workers=1, progress=False)
    two = run_study(resolve_study(study(run={"block_size": 128})), tmp_path / "two.zarr",
                    workers=2, progress=False)
    assert one.complete and two.complete and one.workers == 1 and two.workers == 2
    a, b = science(tmp_path / "one.zarr"), science(tmp_path / "two.zarr")
    xr.testing.assert_identical(a, b)
    assert np.count_nonzero(a.instability_kind.values == 1) > 0  # some flutter below 8.8
    assert np.count_nonzero(a.instability_kind.values == 0) > 0
    with xr.open_zarr(tmp_path / "one.zarr") as ds:
        assert ds.critical_speed.encoding["chunks"] == (50,)
    with xr.open_zarr(tmp_path / "two.zarr") as ds:
        assert ds.mode_shape.encoding["chunks"] == (128, 6, 16, 2)


def test_store_schema(tmp_path: Path, study: Callable[..., dict[str, Any]]) -> None:
    rs = resolve_study(study(realizations=60, run={"block_size": 25}))
    run_study(rs, tmp_path / "s.zarr", workers=0, progress=False)
    ds = xr.open_zarr(tmp_path / "s.zarr")
    names = set(ds.data_vars)
    assert set(USER_VARIABLES) <= names
    assert set(MEASURES) <= names
    assert ds.attrs["localization_measures"] is True
    assert ds.localization_class.attrs["flag_meanings"] == "extended weak strong"
    assert ds.frequency.dims == ("realization", "mode")
    assert ds.mode_shape.dims == ("realization", "mode", "car", "end")
    assert ds.factor_k_f.dims == ("realization", "car")
    assert ds.loci_eigenvalue_real.dims == ("loci_realization", "u", "branch")
    assert ds.ordered_mode_shape.dims == ("mode", "car", "end")
    assert ds.end.values.tolist() == ["front", "back"]
    assert ds.mode.values.tolist() == [1, 2, 3, 4, 5, 6]
    assert ds.car.values[0] == 1 and ds.coupler.size == 15
    assert ds.branch_mode.values[:4].tolist() == [1, 1, 2, 2]
    assert ds.branch_sign.values[:4].tolist() == [1, -1, 1, -1]
    for name in names:
        assert "units" in ds[name].attrs and ds[name].attrs["long_name"], name
    assert ds.critical_speed_kmh.attrs["units"] == "km/h"
    kind = ds.instability_kind
    assert kind.dtype == np.int8
    assert kind.attrs["flag_values"] == [0, 1, 2, 3]  # 3: failed (issue 12 item 2)
    assert kind.attrs["flag_meanings"] == "none flutter divergence failed"
    assert ds.solver_flag.dtype == np.int8 and int(ds.solver_flag.max()) == 0
    none = kind.values == 0
    assert np.all(ds.instability_mode.values[none] == 0)
    assert np.all(np.isnan(ds.critical_speed.values[none]))
    assert np.all(ds.instability_mode.values[~none] >= 1)
    a = ds.attrs
    assert a["schema_version"] == SCHEMA_VERSION and isinstance(a["schema_version"], int)
    assert a["pipeline_version"] == pipeline.__version__
    assert a["seed"] == 12345 and a["study_hash"] == rs.study_hash
    assert '"realizations":60' in a["study"]
    # the stored factors recompute the realization's draws
    p = rs.points[0]
    f = draw_factors(p.study, p.base, rs.seed, 0, range(60), rs.factor_fields)
    np.testing.assert_array_equal(ds.factor_k_f.values, f["k_f"])
    ds.close()
    info = store_info(tmp_path / "s.zarr")
    assert info["complete"] and info["blocks_done"] == 3 and info["realizations_done"] == 60


def test_resume_refusals_and_overwrite(
        tmp_path: Path, study: Callable[..., dict[str, Any]]) -> None:
    path = tmp_path / "r.zarr"
    first = run_study(resolve_study(study(realizations=40, analyses={"modal": {"n_modes": 3}},
                                          run={"block_size": 10})), path, workers=0,
                      progress=False)
    assert first.blocks_computed == 4
    digest = _tree_digest(path)
    again = run_study(resolve_study(study(realizations=40, analyses={"modal": {"n_modes": 3}},
                                          run={"block_size": 10}, name="renamed")), path,
                      workers=0, progress=False)
    assert again.blocks_computed == 0 and again.blocks_skipped == 4 and again.complete
    other = resolve_study(study(realizations=40, seed=1, analyses={"modal": {"n_modes": 3}},
                                run={"block_size": 10}))
    with pytest.raises(StoreError, match="holds a different study"):
        run_study(other, path, workers=0, progress=False)
    same_bigger_blocks = resolve_study(study(realizations=40, analyses={"modal": {"n_modes": 3}},
                                             run={"block_size": 20}))
    with pytest.raises(StoreError, match="was written with block_size 10, this run uses 20"):
        run_study(same_bigger_blocks, path, workers=0, progress=False)
    assert _tree_digest(path) == digest  # refusals leave the store untouched
    replaced = run_study(other, path, workers=0, overwrite=True, progress=False)
    assert replaced.blocks_computed == 4
    assert read_state(path).attrs["study_hash"] == other.study_hash
    not_a_store = tmp_path / "notes"
    not_a_store.mkdir()
    (not_a_store / "keep.txt").write_text("precious")
    with pytest.raises(StoreError, match="not a pipeline store"):
        run_study(other, not_a_store, workers=0, overwrite=True, progress=False)
    with pytest.raises(StoreError, match="no zarr.json"):
        run_study(other, not_a_store, workers=0, progress=False)
    assert (not_a_store / "keep.txt").read_text() == "precious"


def test_sweep_store(tmp_path: Path, study: Callable[..., dict[str, Any]]) -> None:
    data = study(realizations=12, analyses={"modal": {"n_modes": 2}}, run={"block_size": 5},
                 sweep=[{"name": "strength", "path": "disorder[0].distribution.high",
                         "values": [0.05, 0.2]},
                        {"name": "defect", "path": ["disorder[1].distribution.low",
                                                    "disorder[1].distribution.high"],
                         "values": [[0.0, 0.01], [0.1, 0.3], [0.5, 0.6]]}])
    rs = resolve_study(data)
    run_study(rs, tmp_path / "w.zarr", workers=0, progress=False)
    ds = xr.open_zarr(tmp_path / "w.zarr").load()
    assert ds.frequency.dims == ("strength", "defect", "realization", "mode")
    assert ds.strength.values.tolist() == [0.05, 0.2]
    assert ds.defect_1.values.tolist() == [0.01, 0.3, 0.6]
    assert ds.ordered_frequency.dims == ("strength", "defect", "mode")
    kf = ds.factor_k_f.sel(strength=0.2).values
    assert kf.max() > 1.1 and kf.max() <= 1.2
    m = ds.factor_mass.isel(strength=0, defect=2).values
    assert m.min() >= 1.5 and m.max() <= 1.6
    p = rs.points[5]  # (strength 1, defect 2): its own stream, key (point 5, realization)
    f = draw_factors(p.study, p.base, rs.seed, 5, range(12), rs.factor_fields)
    np.testing.assert_array_equal(ds.factor_mass.isel(strength=1, defect=2).values, f["mass"])
    root = zarr.open_group(tmp_path / "w.zarr", mode="r")
    assert root["frequency"].chunks == (1, 1, 5, 2)
    assert root["_ledger/block_writes"].shape == (6, 3)
    assert np.all(root["_ledger/block_writes"][...] == 1)


def test_a_second_writer_is_refused(tmp_path: Path, study: Callable[..., dict[str, Any]]) -> None:
    from pipeline.study.store.lock import store_lock

    path = tmp_path / "busy.zarr"
    rs = resolve_study(study(realizations=10, analyses={"modal": {"n_modes": 2}}))
    with store_lock(path):  # as if another `pipeline run` were writing it
        with pytest.raises(StoreError, match=r"another 'pipeline run' \(pid \d+\) is writing"):
            run_study(rs, path, workers=0, progress=False)
    assert not path.exists()
    assert run_study(rs, path, workers=0, progress=False).complete
