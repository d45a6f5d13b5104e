"""One front door: the public solvers are what the studies run, a stored realization's train
comes back through ``load_realization``, and every store kind has the same guarantees."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline import critical_speed, load_realization, modal_analysis
from pipeline.study import resolve_study, run_study, verify_store

#: The penalty-form LEB study of the issue: 10 cars, the couplers' shear spring as the joint
#: (k_eta = 2.8e9, 10^9 stiffer than the rest), k_f, k_b uniform on [0, 0.1], 40 trains.
PENALTY: dict[str, Any] = {
    "name": "leb_penalty", "realizations": 40, "seed": 7,
    "model": {"preset": "LEB", "n_cars": 10, "rigid_joints": False},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 30.0}},
    "run": {"block_size": 10},
}


def _load(path: Path) -> xr.Dataset:
    with xr.open_zarr(path, consolidated=False) as ds:
        return ds.load()


def test_penalty_form_study_stores_every_critical_speed(tmp_path: Path) -> None:
    """The study kernel refines a penalty form's onsets (as critical_speed does) and its guard
    follows the onset's branch in the penalty's coordinates: every realization gets a critical
    speed, equal to the exact-constraint study's (same seed) within 1e-8 (the penalty's own
    effect, 1/k_eta, is ~1e-10)."""
    pen, exact = tmp_path / "pen.zarr", tmp_path / "exact.zarr"
    run_study(resolve_study(PENALTY), pen, workers=0, progress=False)
    rigid = {**PENALTY, "name": "leb_exact", "model": {**PENALTY["model"], "rigid_joints": True}}
    run_study(resolve_study(rigid), exact, workers=0, progress=False)
    a, b = _load(pen), _load(exact)
    assert np.all(a.solver_flag.values == 0), a.solver_flag.values
    assert np.all(np.isfinite(a.critical_speed.values))
    assert np.all(b.solver_flag.values == 0)
    assert np.max(np.abs(a.critical_speed.values - b.critical_speed.values)) <= 1e-8
    assert np.array_equal(a.instability_mode.values, b.instability_mode.values)
    assert np.array_equal(a.instability_kind.values, b.instability_kind.values)


# ------------------------------------------------------------------ load_realization
def _kinds(study: Callable[..., dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """A small study of every shipped kind."""
    kfkb = [{"kind": "distributed", "properties": ["k_f", "k_b"],
             "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}]
    ltb = {"preset": "LTB", "n_cars": 6}
    speed = {"modal": {"n_modes": 3}, "critical_speed": {"u_max": 15.0}}
    return {
        "plain": study(name="plain", realizations=6, seed=1, model=ltb, disorder=kfkb,
                       analyses=speed, run={"block_size": 4}),
        "sweep": study(name="sweep", realizations=4, seed=2, model=ltb, disorder=kfkb,
                       analyses=speed, run={"block_size": 4},
                       sweep=[{"name": "high", "path": "disorder[0].distribution.high",
                               "values": [0.05, 0.3]}]),
        "stopping": study(name="stop", realizations=40, seed=3, model=ltb, disorder=kfkb,
                          analyses=speed, run={"block_size": 10},
                          stopping={"statistic": "critical_speed_mean", "target": 1.0,
                                    "check_every": 20}),
        # LEB trains of 8 and 150 cars: the long one takes the windowed search (> 144 cars)
        # and the banded modes
        "length": study(name="length", realizations=2, seed=4,
                        model={"preset": "LEB", "n_cars": 8}, disorder=kfkb,
                        analyses={"modal": {"n_modes": 4}, "critical_speed": {"u_max": 30.0}},
                        run={"block_size": 2},
                        sweep=[{"name": "n_cars", "path": "model.n_cars",
                                "values": [8, 150]}]),
        "chain": study(name="chain", realizations=4, seed=5,
                       model={"preset": "chain", "n_cars": 12},
                       disorder=[{"kind": "distributed", "properties": ["k"],
                                  "distribution": {"type": "uniform", "low": -0.2,
                                                   "high": 0.2}}],
                       analyses={"modal": {"n_modes": 5}}, run={"block_size": 4}),
    }


def _points(ds: xr.Dataset) -> list[dict[str, Any]]:
    from pipeline.study.store.schema import read_names_attr

    sweep = list(read_names_attr(ds.attrs.get("sweep_dims")))
    if not sweep:
        return [{}]
    import itertools

    return [dict(zip(sweep, vals, strict=True)) for vals in itertools.product(
        *(ds[d].values.tolist() for d in sweep))]


KINDS = ["plain", "sweep", "stopping", "length", "chain"]


@pytest.fixture(scope="module", params=KINDS)
def kind_store(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
               study: Callable[..., dict[str, Any]]) -> tuple[dict[str, Any], Path]:
    """(study, complete store) of each kind of `_kinds`, run once per module."""
    data = _kinds(study)[request.param]
    path = tmp_path_factory.mktemp(request.param) / f"{request.param}.zarr"
    run_study(resolve_study(data), path, workers=0, progress=False)
    return data, path


def _travels(path: Path, tmp_path: Path) -> None:
    """The store opens as a DataTree and round-trips through netCDF (the default engine)."""
    tree = xr.open_datatree(path, engine="zarr")
    assert "_ledger" in tree.children
    ds = xr.open_zarr(path)
    nc = tmp_path / f"{path.stem}.nc"
    ds.to_netcdf(nc)
    with xr.open_dataset(nc) as back:
        assert set(back.data_vars) == set(ds.data_vars)
        assert back.attrs["sweep_dims"] == ds.attrs["sweep_dims"]
        for name in ds.data_vars:
            assert np.array_equal(back[name].values, ds[name].values, equal_nan=True), name


def test_every_store_kind_travels(kind_store: tuple[dict[str, Any], Path],
                                  tmp_path: Path) -> None:
    """xr.open_datatree and xr.open_zarr(store).to_netcdf work, values unchanged."""
    _travels(kind_store[1], tmp_path)


def test_load_realization_gives_the_stored_values(kind_store: tuple[dict[str, Any], Path]
                                                  ) -> None:
    """Each stored realization's train, rebuilt by load_realization, gives the stored critical
    speed, kind, mode and onset frequency through the public critical_speed (a chain has no
    flow: its stored frequencies through the public modal_analysis), bit for bit."""
    data, path = kind_store
    ds = _load(path)
    checked = 0
    for pt in _points(ds):
        sel = ds.sel(pt) if pt else ds
        n = int(sel.stopping_realizations) if "stopping_realizations" in sel else \
            ds.sizes["realization"]
        for r in range(n):
            train = load_realization(path, r, **pt)
            if "critical_speed" in ds:
                u_max = data["analyses"]["critical_speed"]["u_max"]
                cs = critical_speed(train, u_max)
                stored = sel.isel(realization=r)
                assert np.array_equal(cs.u, stored.critical_speed.values, equal_nan=True), \
                    (pt, r, cs.u, float(stored.critical_speed))
                assert cs.mode == int(stored.instability_mode)
                assert np.array_equal(cs.frequency, stored.onset_frequency.values,
                                      equal_nan=True)
            else:
                m = modal_analysis(train, ds.sizes["mode"])
                assert np.array_equal(m.omega, sel.isel(realization=r).frequency.values)
            checked += 1
    assert checked >= 4
    with pytest.raises(KeyError):
        load_realization(path, 0, no_such_dim=1)


def test_load_realization_of_rare_event_samples(tmp_path: Path,
                                                study: Callable[..., dict[str, Any]]) -> None:
    """A rare-event store's level samples and importance samples come back as trains whose
    critical speed is the stored one, bit for bit."""
    data = study(name="rare", seed=3, model={"preset": "LTB", "n_cars": 4},
                 disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                            "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
                 analyses={"critical_speed": {"u_max": 15.0}},
                 rare_event={"below": 10.5, "samples_per_level": 20, "max_levels": 4,
                             "importance_samples": 100},
                 run={"block_size": 7})
    del data["realizations"]
    path = tmp_path / "rare.zarr"
    run_study(resolve_study(data), path, workers=0, progress=False)
    ds = _load(path)
    n_levels = int((ds.level_evaluations > 0).sum())
    assert n_levels >= 2
    for level in range(n_levels):
        for i in (0, 7, 19):
            cs = critical_speed(load_realization(path, i, level=level), 15.0)
            assert np.array_equal(cs.u, ds.sample_critical_speed.values[level, i],
                                  equal_nan=True), (level, i)
    for i in (0, 50, 99):
        cs = critical_speed(load_realization(path, i, level="importance"), 15.0)
        assert np.array_equal(cs.u, ds.importance_critical_speed.values[i], equal_nan=True)
    with pytest.raises(KeyError, match="level"):
        load_realization(path, 0)


# ------------------------------------------------------------------ one store kind
def test_rare_store_has_the_guarantees_of_a_plain_one(tmp_path: Path,
                                                      study: Callable[..., dict[str, Any]],
                                                      small_store: Path) -> None:
    """Consolidated metadata (xr.open_zarr without a warning), xr.open_datatree with the
    ledger as a child, checksums: a flipped byte in a level chunk and one in a final chunk are
    both found by verify."""
    data = study(name="rare", seed=3, model={"preset": "LTB", "n_cars": 4},
                 disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                            "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
                 analyses={"critical_speed": {"u_max": 15.0}},
                 rare_event={"below": 10.5, "samples_per_level": 20, "max_levels": 4},
                 run={"block_size": 7})
    del data["realizations"]
    path = tmp_path / "rare.zarr"
    run_study(resolve_study(data), path, workers=0, progress=False)
    for store in (path, small_store):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            xr.open_zarr(store).close()  # consolidated, no warning
            tree = xr.open_datatree(store, engine="zarr")
        assert "_ledger" in tree.children and "point_writes" in tree["_ledger"].data_vars
    _travels(path, tmp_path)
    assert verify_store(path, sample=2).ok
    for name, key in (("sample_critical_speed", "c/1/0"), ("event_probability", "c")):
        chunk = path / name / key
        raw = bytearray(chunk.read_bytes())
        raw[len(raw) // 2] ^= 0x01
        chunk.write_bytes(bytes(raw))
        report = verify_store(path, sample=0)
        assert not report.ok and any(name in str(p) and "checksum" in str(p)
                                     for p in report.problems), str(report)
        # the sound levels before the damaged one are counted, none replayed
        assert report.replayed == 0 and report.levels == (1 if key == "c/1/0" else 2), \
            str(report)
        raw[len(raw) // 2] ^= 0x01
        chunk.write_bytes(bytes(raw))
    assert verify_store(path, sample=0).ok
    root = zarr.open_group(str(path), mode="r")
    assert any(type(c).__name__ == "Crc32cCodec" for c in root["sample_z"].metadata.codecs)
