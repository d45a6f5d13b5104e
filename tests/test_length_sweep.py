"""The train length as a sweep axis (issue 15): padded car/coupler/branch dims, resume,
reproducibility across block sizes and workers, the long-train kernel path, the derived data."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline.results import (
    flow_mode_shapes,
    length_coord,
    length_sweep,
    localization_sides,
    measure,
    summarize,
)
from pipeline.study import StudyError, resolve_study, run_study
from pipeline.study.running.kernel import BlockTask, compute_block
from pipeline.study.store.layout import LONG_SEARCH_NAME, SEARCH_NAME
from pipeline.study.verify.verify import verify_store

LENGTHS = [3, 5]


Sweep = Callable[..., dict[str, Any]]


@pytest.fixture
def sweep(study: Callable[..., dict[str, Any]]) -> Sweep:
    """A small LTB study sweeping model.n_cars over ``lengths`` (default LENGTHS)."""

    def make(block_size: int = 2, lengths: list[int] | None = None, **changes: object
             ) -> dict[str, Any]:
        data = study(realizations=6, seed=77, model={"preset": "LTB", "n_cars": 16},
                     disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                                "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
                     analyses={"modal": {"n_modes": 4},
                               "critical_speed": {"u_max": 8.8},
                               "loci": {"u_max": 2.0, "n_u": 5, "realizations": 1}},
                     sweep=[{"name": "n_cars", "path": "model.n_cars",
                             "values": LENGTHS if lengths is None else lengths}],
                     run={"block_size": block_size})
        data.update(changes)
        return data

    return make


def test_padding_of_a_length_sweep(tmp_path: Path, sweep: Sweep) -> None:
    rs = resolve_study(sweep())
    assert rs.n_cars == 5 and rs.n_dof == 10 and rs.varying_length
    assert rs.padded_sizes(rs.points[0]) == {"car": 3, "coupler": 2, "branch": 12}
    run_study(rs, tmp_path / "s.zarr", workers=0, progress=False)
    with xr.open_zarr(tmp_path / "s.zarr") as ds:
        assert ds.sizes["car"] == 5 and ds.sizes["coupler"] == 4 and ds.sizes["branch"] == 20
        assert length_coord(ds) == "n_cars"
        assert ds.attrs["critical_speed_search"] == SEARCH_NAME  # all trains short
        short, full = ds.isel(n_cars=0), ds.isel(n_cars=1)
        for name in ("mode_shape", "factor_k_f", "ordered_mode_shape"):
            assert "padding" in ds[name].attrs
            v = short[name].values
            assert np.isnan(v[..., 3:, :] if name.endswith("mode_shape") else v[..., 3:]).all()
            own = v[..., :3, :] if name.endswith("mode_shape") else v[..., :3]
            assert np.isfinite(own).all()
            assert np.isfinite(full[name].values).all()
        lam = short["loci_eigenvalue_real"].values
        assert np.isnan(lam[..., 12:]).all() and np.isfinite(lam[..., :12]).all()
        assert "padding" not in ds["frequency"].attrs
        s = summarize(ds)
        want = (ds["localization_factor"] * xr.DataArray(LENGTHS, dims="n_cars",
                                                          coords={"n_cars": LENGTHS}))
        np.testing.assert_allclose(s["gamma_n_mean"].values,
                                   want.mean("realization").values, rtol=1e-12)
    report = verify_store(tmp_path / "s.zarr", sample=12, seed=0)
    assert report.ok, report.problems


def test_padded_block_equals_the_unswept_train(tmp_path: Path, sweep: Sweep) -> None:
    """The N = 3 point of the sweep holds exactly the values of a study of N = 3 alone (with
    the same grid-point seed key), padded."""
    rs = resolve_study(sweep())
    p = rs.points[0]
    out = compute_block(BlockTask(p, rs.seed, 0, 0, 2, rs.factor_fields, True))
    run_study(rs, tmp_path / "s.zarr", workers=0, progress=False)
    with xr.open_zarr(tmp_path / "s.zarr") as ds:
        stored = ds["mode_shape"].isel(n_cars=0, realization=slice(0, 2)).values
    np.testing.assert_array_equal(stored[:, :, :3, :], out["mode_shape"])


def test_length_sweep_resume_and_block_size(tmp_path: Path, sweep: Sweep,
                                             science: Callable[[Path], xr.Dataset]) -> None:
    ref = tmp_path / "ref.zarr"
    run_study(resolve_study(sweep(block_size=2)), ref, workers=0, progress=False)
    # interrupted: two blocks not in the ledger, their data blank
    cut = tmp_path / "cut.zarr"
    run_study(resolve_study(sweep(block_size=2)), cut, workers=0, progress=False)
    root = zarr.open_group(cut, mode="r+", use_consolidated=False)
    ledger = root["_ledger/block_writes"]
    ledger[0, 1] = 0
    ledger[1, 2] = 0
    again = run_study(resolve_study(sweep(block_size=2)), cut, workers=0, progress=False)
    assert again.blocks_computed == 2 and again.complete
    xr.testing.assert_identical(science(ref), science(cut))
    # another block size: the same numbers
    other = tmp_path / "other.zarr"
    run_study(resolve_study(sweep(block_size=3)), other, workers=0, progress=False)
    xr.testing.assert_identical(science(ref), science(other))


@pytest.mark.slow
def test_length_sweep_on_two_workers(tmp_path: Path, sweep: Sweep,
                                     science: Callable[[Path], xr.Dataset]) -> None:
    run_study(resolve_study(sweep(block_size=2)), tmp_path / "one.zarr", workers=0,
              progress=False)
    run_study(resolve_study(sweep(block_size=4)), tmp_path / "two.zarr", workers=2,
              progress=False)
    xr.testing.assert_identical(science(tmp_path / "one.zarr"), science(tmp_path / "two.zarr"))


def test_length_sweep_refusals(sweep: Sweep) -> None:
    with pytest.raises(StudyError, match=r"analyses.modal.n_modes: 8 outside .*n_cars=3"):
        resolve_study(sweep(analyses={"modal": {"n_modes": 8}}))
    bad = sweep(lengths=[3, 5])
    bad["sweep"][0]["values"] = [3, 1]  # type: ignore[index]
    with pytest.raises(StudyError, match="model.n_cars"):
        resolve_study(bad)


def test_length_sweep_derived_data(tmp_path: Path, sweep: Sweep) -> None:
    run_study(resolve_study(sweep()), tmp_path / "s.zarr", workers=0, progress=False)
    with xr.open_zarr(tmp_path / "s.zarr") as ds:
        d = length_sweep(ds, n_omega=6, n_cells=300, n_chains=2).compute()
        # the other readers take each grid point's own N, not the padded car dim
        n = xr.DataArray(LENGTHS, dims="n_cars", coords={"n_cars": LENGTHS})
        xr.testing.assert_allclose(measure(ds, "gamma_n"), ds["localization_factor"] * n)
        sides = localization_sides(ds, summarize(ds).compute())
        for i, length in enumerate(LENGTHS):
            mode, r = int(sides.attrs["shape_mode"]), int(sides["shape_realization"][i])
            gamma = float(ds["localization_factor"].sel(n_cars=length, mode=mode,
                                                        realization=r))
            assert float(sides["shape_gamma_n"][i]) == pytest.approx(gamma * length)
            assert int(sides["shape_n_cars"][i]) == length  # the figure draws its own cars
            assert np.isfinite(sides["ordered_shape"][i][:length]).all()
    assert list(d["n_cars"].values) == LENGTHS
    assert d["gamma_n_mean"].shape == (2, 4)
    assert np.all((d["strong_fraction"] >= 0) & (d["strong_fraction"] <= 1))
    assert np.isfinite(d.attrs["xi_inf"]) and d.attrs["n_strong_predicted"] > 0
    assert "critical_speed_mean" in d and "ordered_critical_speed" in d
    # mode shapes span the point's own cars, at u = 0 and with flow
    with xr.open_zarr(tmp_path / "s.zarr") as ds:
        for u in (0.0, 1.0):
            for length in LENGTHS:
                f = flow_mode_shapes(ds, u, point={"n_cars": length})
                assert f["shape"].sizes["car"] == length
                assert np.isfinite(f["shape"].values).all()


@pytest.mark.slow
def test_long_train_point_takes_the_banded_paths(tmp_path: Path, sweep: Sweep) -> None:
    """A grid point above DENSE_MAX_CARS: banded modes equal to the dense ones (to rounding)
    and the windowed critical speed; the store says which search ran."""
    data = sweep(lengths=[16, 128], analyses={"modal": {"n_modes": 4},
                                              "critical_speed": {"u_max": 15.0}})
    data["realizations"] = 2
    rs = resolve_study(data)
    run_study(rs, tmp_path / "l.zarr", workers=0, progress=False)
    with xr.open_zarr(tmp_path / "l.zarr") as ds:
        assert ds.attrs["critical_speed_search"] == LONG_SEARCH_NAME
        long = ds.isel(n_cars=1)
        assert np.isfinite(long["frequency"].values).all()
        assert np.isfinite(long["critical_speed"].values).all()
    from pipeline.dynamics import modal_analysis
    from pipeline.study.definition.disorder import disordered_batch, draw_factors

    p = rs.points[1]
    f = draw_factors(p.study, p.base, rs.seed, p.index, range(1), rs.factor_fields)
    member = disordered_batch(p.base, f, 1).member(0)
    dense = modal_analysis(member, 4)
    with xr.open_zarr(tmp_path / "l.zarr") as ds:
        got = ds["frequency"].isel(n_cars=1, realization=0).values
    np.testing.assert_allclose(got, dense.omega, rtol=1e-10)
