"""The regime-map study on a tiny grid: the shipped study file with a 3 x 3 sweep and few
realizations, run in process, then :mod:`pipeline.cases.regime_map` on its store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipeline import results
from pipeline.cases.regime_map import (
    effective_coupling,
    format_regime_map,
    regime_table,
    transition,
)
from pipeline.report import fig_regime_map_marked
from pipeline.results import open_store
from pipeline.study import load_study, read_study_file, resolve_study, run_study

ROOT = Path(__file__).resolve().parents[1]
SIGMA = [0.0009, 0.0072, 0.0577]
K_ETA = [0.0027762, 0.027762, 0.27762]
N = 100


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[xr.Dataset, xr.Dataset]:
    data = read_study_file(ROOT / "studies" / "regime_map_ltb.toml")
    data["realizations"] = N
    data["sweep"][0]["values"] = SIGMA
    data["sweep"][1]["values"] = K_ETA
    path = tmp_path_factory.mktemp("rm") / "tiny.zarr"
    run_study(resolve_study(data), path, workers=0, progress=False)
    ds, _ = open_store(path)
    return ds, regime_table(ds, n_cells=1000, n_chains=2)


def test_shipped_studies_resolve() -> None:
    for name in ("regime_map_ltb", "regime_map_leb"):
        rs = load_study(ROOT / "studies" / f"{name}.toml")
        assert rs.sweep_dims == ("sigma", "k_eta")
        assert len(rs.points) == 99
        assert 0.028868 in rs.sweep_values[0]  # the paper's sigma = 0.1 / sqrt(12)
    assert 0.027762 in load_study(ROOT / "studies" / "regime_map_ltb.toml").sweep_values[1]


def test_p_strong_rises_with_disorder_and_falls_with_coupling(store) -> None:
    _, t = store
    p = np.asarray(t["p_strong"].transpose("sigma", "k_eta").values)
    assert np.all(np.asarray(t["n"].values) == N)
    tol = 0.03  # cells at P ~ 1 may differ by one realization in a thousand
    assert np.all(np.diff(p, axis=0) >= -tol), p  # up in sigma
    assert np.all(np.diff(p, axis=1) <= tol), p  # down in coupling
    assert p[-1, 0] - p[0, -1] > 0.9  # strong disorder + weak coupling vs the opposite corner
    assert p[0, -1] == 0.0 and p[-1, 0] == 1.0
    g = np.asarray(t["gamma_n_mean"].values)
    assert np.all(np.diff(g, axis=0) > -0.5) and np.all(np.diff(g, axis=1) < 0.5)


def test_chain_gamma_tracks_the_finite_train(store) -> None:
    _, t = store
    c = np.asarray(t["chain_gamma_n"].values)
    g = np.asarray(t["gamma_n_mean"].values)
    assert np.all(np.isfinite(c))
    weak = g < 12  # away from single-car modes, where the finite fit saturates
    assert np.all(np.abs(c[weak] - g[weak]) <= 0.35 * g[weak] + 0.5)


def test_effective_coupling_and_transition(store) -> None:
    _, t = store
    R = np.asarray(t["R"].values)
    assert R[0] == pytest.approx(K_ETA[0] / 2, rel=0.05)  # weak coupler: k_eta / (k_f + k_b)
    assert np.all(np.diff(R) > 0)
    sc = np.asarray(t["sigma_c"].values)
    ratio = sc[np.isfinite(sc)] / R[np.isfinite(sc)]
    assert ratio.size >= 1 and np.all((ratio > 0.2) & (ratio < 1.5))
    # the mono-coupled closed form: omega_n^2 = 1 + 2 R (1 - cos(n pi / N))
    w1, w2 = 1.0, np.sqrt(1 + 2 * 0.01 * (1 - np.cos(np.pi / 16)))
    assert effective_coupling(w1, w2, 16) == pytest.approx(0.01)
    assert transition([1, 2, 4], np.array([[0.0], [0.5], [1.0]]))[0] == pytest.approx(2.0)


def test_text_and_figure(store, tmp_path: Path) -> None:
    ds, t = store
    text = format_regime_map(t)
    assert "P(strong), mode 1" in text and "sigma_c/R" in text
    png = tmp_path / "map.png"
    fig_regime_map_marked(t, results.summarize(ds), path=png)
    assert png.stat().st_size > 10_000
