"""The statistics registry: one value function for numpy blocks and xarray stores, and the
tables that derive from it."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from pipeline.localization import MEASURES as LOCALIZATION_MEASURES
from pipeline.results import DEFAULT_BINS, MEASURES
from pipeline.stats import CONVERGENCE_STATISTICS, STATISTICS, StatisticError, statistic
from pipeline.study.definition.config import STOPPING_STATISTICS
from pipeline.study.store.schema import VARIABLES


def _store(R: int = 40, modes: int = 3, cars: int = 5, seed: int = 0) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    u = rng.normal(9.0, 0.5, R)
    u[rng.random(R) < 0.3] = np.nan
    return xr.Dataset(
        {"localization_factor": (("realization", "mode"), rng.gamma(2.0, 0.3, (R, modes))),
         "participation_ratio": (("realization", "mode"), rng.random((R, modes))),
         "mac_ordered": (("realization", "mode"), rng.random((R, modes))),
         "frequency": (("realization", "mode"), rng.random((R, modes))),
         "localization_class": (("realization", "mode"),
                                rng.integers(0, 3, (R, modes)).astype(np.int8)),
         "critical_speed": ("realization", u),
         "ordered_critical_speed": ((), 9.1),
         "mode_shape": (("realization", "mode", "car", "end"), np.zeros((R, modes, cars, 2)))},
        coords={"realization": np.arange(R), "mode": np.arange(1, modes + 1)})


@pytest.mark.parametrize("ordered", [9.1, np.nan])
def test_one_value_function_for_blocks_and_stores(ordered: float) -> None:
    ds = _store().assign(ordered_critical_speed=((), ordered))
    for name, stat in STATISTICS.items():
        on_store = stat.compute(ds, ds.sizes["car"]).transpose("realization", ...).values
        block = {v: np.asarray(ds[v].values) for v in stat.reads}
        on_block = np.asarray(stat.compute(block, ds.sizes["car"]))
        assert on_block.tobytes() == on_store.tobytes(), name
        assert on_store.dtype == np.float64
        if stat.kind == "proportion":
            assert set(np.unique(on_store)) <= {0.0, 1.0}, name
    below = STATISTICS["below_ordered_probability"].compute(ds)
    u = ds["critical_speed"].values
    expect = ~np.isnan(u) & (np.nan_to_num(u, nan=np.inf) < (np.inf if np.isnan(ordered)
                                                              else ordered))
    np.testing.assert_array_equal(below.values, expect.astype(float))


def test_declarations_agree_with_the_store_and_the_measures() -> None:
    for stat in STATISTICS.values():
        for v in stat.reads:
            assert v in VARIABLES, (stat.name, v)
        assert VARIABLES[stat.reads[0]].needs == stat.needs, stat.name
        measure = LOCALIZATION_MEASURES.get(stat.quantity)
        if measure is not None:
            assert measure.units == stat.units, stat.name
        assert stat.label and stat.summary and stat.description
    assert set(STOPPING_STATISTICS) == set(CONVERGENCE_STATISTICS) == set(STATISTICS)
    assert list(MEASURES) == ["localization_factor", "gamma_n", "participation_ratio",
                              "mac_ordered", "frequency"]
    for name, edges in {"localization_factor": np.linspace(0.0, 3.0, 61),
                        "gamma_n": np.linspace(0.0, 48.0, 49),
                        "participation_ratio": np.linspace(0.0, 1.0, 41),
                        "mac_ordered": np.linspace(0.0, 1.0, 41)}.items():
        assert DEFAULT_BINS[name].tobytes() == edges.tobytes()


def test_missing_variables_and_unknown_names() -> None:
    with pytest.raises(StatisticError, match="choose one of"):
        statistic("median_gamma")
    with pytest.raises(StatisticError, match="needs ordered_critical_speed"):
        STATISTICS["below_ordered_probability"].compute({"critical_speed": np.ones(3)})
    with pytest.raises(StatisticError, match="number of cars"):
        STATISTICS["gamma_n_mean"].compute({"localization_factor": np.ones(3)})
