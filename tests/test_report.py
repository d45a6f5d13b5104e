"""The report of real small studies run through the engine: files, HTML in headless Chromium,
completion of a half-finished store, and every figure function checked on its artists."""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from _report_store import SMALL, SWEEP, partial_store, run_store

import pipeline
from pipeline import results
from pipeline.cli import main as cli_main
from pipeline.dynamics.flow_modes import mode_shapes_at_speed
from pipeline.localization.measures import STRONG_GAMMA_N, STRONG_PR, WEAK_MAC
from pipeline.report import (
    FigureUnavailable,
    build_report,
    fig_argand,
    fig_convergence,
    fig_critical_speed,
    fig_infinite_chain,
    fig_localization,
    fig_mode_shapes,
    fig_regime_map,
    fig_strong_probability,
)
from pipeline.results import open_store, ordered_parameters, realization_parameters

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def small_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_store(SMALL, tmp_path_factory.mktemp("small") / "small.zarr")


@pytest.fixture(scope="module")
def small(small_store: Path) -> xr.Dataset:
    ds, _ = open_store(small_store)
    return ds.load()


@pytest.fixture(scope="module")
def small_summary(small: xr.Dataset) -> xr.Dataset:
    return results.summarize(small)


@pytest.fixture(scope="module")
def report(small_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    return build_report(small_store, tmp_path_factory.mktemp("report") / "out")


@pytest.fixture(scope="module")
def sweep_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_store(SWEEP, tmp_path_factory.mktemp("sweep") / "sweep.zarr")


# ----------------------------------------------------------------------------- the report
def test_report_files(report: Any, small: xr.Dataset) -> None:
    assert report.ok, report.failures
    expected = {"mode_shapes_u0", "mode_shapes_flow", "argand", "critical_speed",
                "localization", "strong_probability", "convergence", "infinite_chain"}
    assert set(report.figures) == expected
    for png in report.figures.values():
        assert png.stat().st_size > 5000 and png.with_suffix(".svg").stat().st_size > 5000
    text = report.html.read_text(encoding="utf-8")
    assert text.count('src="data:image/png;base64,') == len(expected)
    assert not re.search(r'(src|href)="(https?:|//|file:)', text)  # self-contained
    assert "Complete: 8 / 8 realizations done, 4 / 4 blocks done" in text
    for needle in ("report-small", "seed 11", f"pipeline {pipeline.__version__}", "km/h", "Wilson"):
        assert needle in text
    table = pd.read_csv(report.tables["summary"])
    row = table[table["statistic"] == "mean u_cr (unstable realizations)"].iloc[0]
    u = small["critical_speed"].values
    assert row["estimate"] == pytest.approx(np.nanmean(u))
    assert row["physical_estimate"] == pytest.approx(np.nanmean(small["critical_speed_kmh"]))
    split = pd.read_csv(report.tables["instability_split"])
    assert split["count"].sum() == 8


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin")
def test_report_in_headless_chromium(report: Any, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(report.html.resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot), full_page=True)
            docs = ROOT / "docs"
            docs.mkdir(exist_ok=True)
            page.screenshot(path=str(docs / "report_example.png"),
                            clip={"x": 0, "y": 0, "width": 1280, "height": 1700})
        finally:
            browser.close()
    assert len(images) == len(report.figures)
    assert all(done and width > 0 for _, done, width in images), images
    assert errors == []
    assert shot.stat().st_size > 50_000


@pytest.mark.slow
def test_half_finished_store_states_completion(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    store = partial_store(SMALL, tmp_path / "half.zarr", blocks=2)
    out = tmp_path / "half_report"
    assert cli_main(["report", str(store), "--out", str(out)]) == 0
    assert "4/8 realizations" in capsys.readouterr().out
    text = (out / "index.html").read_text(encoding="utf-8")
    assert "Partly complete: 4 / 8 realizations done (50%), 2 / 4 blocks done" in text
    assert "4 / 8 realizations done, 2 / 4 blocks" in text  # footer
    table = pd.read_csv(out / "tables" / "summary.csv")
    n = table[table["statistic"] == "realizations in the u_cr statistics"]["estimate"]
    assert n.iloc[0] == 4
    assert (out / "figures" / "mode_shapes_u0.png").exists()


def test_store_with_no_block_done(tmp_path: Path) -> None:
    res = build_report(partial_store(SMALL, tmp_path / "empty.zarr", blocks=0), tmp_path / "r")
    assert res.ok, res.failures
    assert res.completion["realizations_done"] == 0
    text = res.html.read_text(encoding="utf-8")
    assert "Partly complete: 0 / 8 realizations done (0%), 0 / 4 blocks done" in text
    assert "Mode shapes at u = 0: not shown, no completed realization" in " ".join(res.notes)
    assert "argand" in res.figures  # the ordered train's loci are there already


def test_sweep_report_maps_and_notes(sweep_store: Path, tmp_path: Path) -> None:
    res = build_report(sweep_store, tmp_path / "rep", chain=False)
    assert res.ok, res.failures
    assert {"regime_map_gamma_n_mean", "regime_map_strong_probability"} <= set(res.figures)
    notes = " ".join(res.notes)
    assert "Critical speed: not shown, the store has no critical_speed" in notes
    assert "Argand diagram: not shown" in notes
    assert "no infinite-chain γ function" in notes
    text = res.html.read_text(encoding="utf-8")
    assert "no infinite-chain" in text and "width = 0.3, k_eta = 0.3" in text
    table = pd.read_csv(res.tables["summary"])
    assert {"width", "k_eta"} <= set(table.columns) and len(table.groupby(["width", "k_eta"])) == 9


# ----------------------------------------------------------------------------- figures
def test_mode_shapes_segments_are_cars_times_trains(small: xr.Dataset) -> None:
    r = fig_mode_shapes(results.flow_mode_shapes(small, realizations=[0, 3]))
    n_cars = small.sizes["car"]
    assert len(r["axes"]) == 3 and sorted(r["segments"]) == [1, 2, 3]
    for m, segs in r["segments"].items():
        assert len(segs) == 3  # ordered + two realizations
        assert sum(len(lc.get_segments()) for lc in segs) == n_cars * 3
        ends = small["mode_shape"].sel(mode=m).isel(realization=3).values
        drawn = np.asarray(segs[2].get_segments())  # (car, 2 points, xy)
        np.testing.assert_allclose(drawn[:, 0, 1], ends[:, 0] / np.abs(ends).max())
        np.testing.assert_allclose(drawn[:, 1, 1], ends[:, 1] / np.abs(ends).max())
        np.testing.assert_allclose(drawn[:, 0, 0], np.arange(n_cars))
        np.testing.assert_allclose(drawn[:, 1, 0], np.arange(n_cars) + 1)


def test_mode_shapes_with_flow_from_stored_draws(small: xr.Dataset) -> None:
    params = realization_parameters(small, {}, 1)
    np.testing.assert_allclose(params.k_f, ordered_parameters(small, {}).k_f
                               * small["factor_k_f"].isel(realization=1).values)
    r = fig_mode_shapes(results.flow_mode_shapes(small, 9.0, realizations=[1], modes=(1, 2)))
    ends, _ = mode_shapes_at_speed(params, 9.0, 2)
    drawn = np.asarray(r["segments"][2][1].get_segments())
    np.testing.assert_allclose(drawn[:, 0, 1], ends[1][:, 0])
    assert all(len(s) == 2 for s in r["segments"].values())


def test_argand_marks_the_ordered_onset(small: xr.Dataset) -> None:
    r = fig_argand(small)
    assert {("ordered", 1), ("ordered", 2), ("ordered", 3), ("realization 0", 1)} <= set(
        r["lines"])
    ordered = [o for o in r["onsets"] if o[0] == "ordered"]
    u_ord = float(small["ordered_critical_speed"])
    assert ordered and min(o[2] for o in ordered) == pytest.approx(u_ord, abs=0.05)
    ln = r["lines"][("ordered", 1)]
    branch = np.flatnonzero((small["branch_mode"].values == 1)
                            & (small["branch_sign"].values == 1))[0]
    np.testing.assert_allclose(ln.get_ydata(),
                               small["ordered_loci_eigenvalue_imag"].values[:, branch])


def test_critical_speed_marks_the_ordered_value(small: xr.Dataset) -> None:
    r = fig_critical_speed(small)
    u_ord = float(small["ordered_critical_speed"])
    assert len(r["ordered_lines"]) == 2
    for ln in r["ordered_lines"]:
        assert ln.get_xdata()[0] == pytest.approx(u_ord)
    u = np.sort(small["critical_speed"].values[np.isfinite(small["critical_speed"].values)])
    np.testing.assert_allclose(r["ecdf"].get_xdata()[1:], u)
    assert r["ecdf"].get_ydata()[-1] == pytest.approx(u.size / 8)
    modes = set(small["instability_mode"].values.tolist())
    assert {int(c.split()[-1]) for c in r["categories"]} == modes
    heights = sum(p.get_height() for p in r["axes"][0].patches)
    assert heights == pytest.approx(u.size)


def test_localization_and_strong_probability(small: xr.Dataset,
                                             small_summary: xr.Dataset) -> None:
    r = fig_localization(small)
    n = small.sizes["car"]
    thr = r["thresholds"]
    assert thr["localization_factor"].get_ydata()[0] == pytest.approx(STRONG_GAMMA_N / n)
    assert thr["participation_ratio"].get_ydata()[0] == pytest.approx(STRONG_PR)
    assert thr["mac_ordered"].get_ydata()[0] == pytest.approx(WEAK_MAC)
    assert r["axes"][0].get_ylabel().startswith("γ")
    p = fig_strong_probability(small_summary)
    (label, eb) = p["errorbars"][0]
    np.testing.assert_allclose(eb.lines[0].get_ydata(),
                               small_summary["strong_probability"].values)


def test_convergence_ends_at_the_summary(small: xr.Dataset, small_summary: xr.Dataset) -> None:
    r = fig_convergence(results.convergence_panels(small))
    g = r["lines"]["localization_factor_mean[1]"].get_ydata()
    assert g[-1] == pytest.approx(float(small_summary["localization_factor_mean"].sel(mode=1)))
    u = r["lines"]["critical_speed_mean"].get_ydata()
    assert u[-1] == pytest.approx(float(small_summary["critical_speed_mean"]))
    assert len(r["axes"]) == 4


def test_regime_map_values(sweep_store: Path) -> None:
    ds, _ = open_store(sweep_store)
    s = results.summarize(ds).compute()
    r = fig_regime_map(s, statistic="gamma_n_mean")
    want = s["gamma_n_mean"].sel(mode=1).transpose("k_eta", "width").values
    np.testing.assert_allclose(r["values"], want)
    np.testing.assert_allclose(np.asarray(r["mesh"].get_array()).reshape(want.shape), want)
    assert [t.get_text() for t in r["axes"][0].get_xticklabels()] == ["0.01", "0.1", "0.3"]
    # weak coupling and strong disorder localize more than strong coupling and weak disorder
    assert want[0, -1] > want[-1, 0]
    with pytest.raises(FigureUnavailable, match="sweep"):
        fig_regime_map(results.summarize(
            xr.open_zarr(sweep_store, consolidated=False).isel(width=0, k_eta=0)))


def test_infinite_chain_beside_finite_train(small: xr.Dataset) -> None:
    r = fig_infinite_chain(results.chain_and_train(small, n_omega=8, n_cells=800, n_chains=2))
    assert r["gamma"].shape == (8,) and np.all(r["gamma"] > 0)
    w = small["frequency"].values
    assert r["omega"][0] < w.min() and r["omega"][-1] > w.max()
    with pytest.raises(FigureUnavailable, match="infinite-chain"):
        fig_infinite_chain(results.chain_and_train(small, chain=False))


# ----------------------------------------------------------------------------- docs snippet
def test_docs_reports_snippet_runs(small_store: Path, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    text = (ROOT / "docs" / "statistics.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "open_zarr" in b]
    assert blocks, "docs/statistics.md has no ```python block that opens a store"
    (tmp_path / "results").mkdir()
    shutil.copytree(small_store, tmp_path / "results" / "demo.zarr")
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "docs/statistics.md", "exec"), {"__name__": "__docs__"})
    out = capsys.readouterr().out
    assert "P(strong localization), mode 1:" in out and "km/h" in out
