"""The report of real small studies run through the engine: files, HTML in headless Chromium,
completion of a half-finished store, and every figure function checked on its artists."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import xarray as xr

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


# small_store, sweep_store, half_store and empty_store: session fixtures in conftest.py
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
    row = table[table["label"] == "mean u_cr (unstable realizations)"].iloc[0]
    assert row["statistic"] == "critical_speed_mean"  # machine-readable key beside the label
    u = small["critical_speed"].values
    assert row["estimate"] == pytest.approx(np.nanmean(u))
    assert row["physical_estimate"] == pytest.approx(np.nanmean(small["critical_speed_kmh"]))
    split = pd.read_csv(report.tables["instability_split"])
    assert split["count"].sum() == 8


def test_report_in_headless_chromium(report: Any, tmp_path: Path,
                                     chromium: Callable[..., Any]) -> None:
    with chromium(report.html) as (page, errors):
        images = page.evaluate(
            "Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
        shot = tmp_path / "report.png"
        page.screenshot(path=str(shot), full_page=True)
        docs = ROOT / "docs"
        docs.mkdir(exist_ok=True)
        page.screenshot(path=str(docs / "report_example.png"),
                        clip={"x": 0, "y": 0, "width": 1280, "height": 1700})
    assert len(images) == len(report.figures)
    assert all(done and width > 0 for _, done, width in images), images
    assert errors == []
    assert shot.stat().st_size > 50_000


@pytest.mark.slow
def test_half_finished_store_states_completion(half_store: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    store = half_store
    out = tmp_path / "half_report"
    assert cli_main(["report", str(store), "--out", str(out)]) == 0
    assert "4/8 realizations" in capsys.readouterr().out
    text = (out / "index.html").read_text(encoding="utf-8")
    assert "Partly complete: 4 / 8 realizations done (50%), 2 / 4 blocks done" in text
    assert "4 / 8 realizations done, 2 / 4 blocks" in text  # footer
    table = pd.read_csv(out / "tables" / "summary.csv")
    n = table[table["label"] == "realizations in the u_cr statistics"]["estimate"]
    assert n.iloc[0] == 4
    assert (out / "figures" / "mode_shapes_u0.png").exists()


def test_store_with_no_block_done(empty_store: Path, tmp_path: Path) -> None:
    res = build_report(empty_store, tmp_path / "r")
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
    # every point in the page's tables (was: one point, "width = 0.3, k_eta = 0.3", shown)
    assert "no infinite-chain" in text and "Per-point tables and figures show" not in text
    modes_table = text.split('<table class="modes">')[1].split("</table>")[0]
    assert modes_table.split("<tbody>")[1].count("<tr") == 9 * 3  # 9 points x 3 modes
    table = pd.read_csv(res.tables["summary"])
    assert {"width", "k_eta"} <= set(table.columns) and len(table.groupby(["width", "k_eta"])) == 9
    assert "Regime map" in text and "sweep_gamma_n_mean" not in res.figures  # a plane: maps
    labels = {"width = 0.01, k_eta = 0.01", "width = 0.3, k_eta = 0.3"}
    for key in ("mode_shapes_u0", "localization", "strong_probability", "convergence"):
        assert labels <= set(res.figure_points[key]) and len(res.figure_points[key]) == 9, key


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
    r = fig_critical_speed(results.critical_speed_histogram(small))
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
def test_docs_reports_snippet_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """docs/statistics.md's first store example on the demo study (its two grid points), 4
    realizations each (the doc-example suite checks its printed lines too)."""
    import tomllib

    from pipeline.study import resolve_study, run_study

    text = (ROOT / "docs" / "statistics.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "open_zarr" in b]
    assert blocks, "docs/statistics.md has no ```python block that opens a store"
    demo = tomllib.loads((ROOT / "studies" / "demo.toml").read_text(encoding="utf-8"))
    demo["realizations"] = 4
    demo["analyses"].pop("loci", None)
    run_study(resolve_study(demo), tmp_path / "results" / "demo.zarr", workers=0,
              progress=False)
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "docs/statistics.md", "exec"), {"__name__": "__docs__"})
    out = capsys.readouterr().out
    assert "P(strong localization), mode 1:" in out and "km/h" in out


# ----------------------------------------------------------------------------- how it reads
def test_mode_colours_at_most_eight_and_shared() -> None:
    from pipeline.report._common import GROUPED_FROM, mode_color, mode_group

    assert len({mode_color(m) for m in range(1, 40)}) <= 8
    assert mode_color(GROUPED_FROM) == mode_color(16) and mode_group(16) == "modes 8+"
    assert len({mode_color(m) for m in range(1, GROUPED_FROM + 1)}) == GROUPED_FROM


def test_report_reads_well(report: Any, small: xr.Dataset) -> None:
    from PIL import Image

    from pipeline.report._common import DPI

    for png in report.figures.values():
        assert png.with_suffix(".svg").stat().st_size <= 2_000_000
        dpi = Image.open(png).info["dpi"]
        assert round(dpi[0]) == DPI == 200
    table = pd.read_csv(report.tables["summary"])
    assert table["statistic"].str.fullmatch(r"[a-z0-9_]+").all()  # machine-readable keys
    assert {"localization_factor_mean", "strong_probability", "weak_probability",
            "critical_speed_q5"} <= set(table["statistic"])
    assert table["label"].notna().all()
    text = report.html.read_text(encoding="utf-8")
    modes_table = text.split('<table class="modes">')[1].split("</table>")[0]
    assert modes_table.count("<tr><td>") == small.sizes["mode"]  # one row per mode
    assert "<th>mode</th>" in modes_table and "± " in modes_table


def test_critical_speed_histogram_on_the_bulk(small: xr.Dataset) -> None:
    d = small.copy(deep=True)
    u = d["critical_speed"].values
    i = int(np.flatnonzero(np.isfinite(u))[0])
    u[i] = 80.0  # an outlier far past the rest
    h = results.critical_speed_histogram(d)
    assert h.attrs["above"] == 1 and h.attrs["high"] < 80.0
    assert int(h["count"].sum()) == int(np.isfinite(u).sum()) - 1
    r = fig_critical_speed(h)
    assert r["outside"].startswith("not shown: 1 above")
    assert r["axes"][0].get_xlim()[1] < 80.0 and "not shown" in r["axes"][0].get_title(loc="left")


def test_infinite_chain_is_a_density_with_words(small: xr.Dataset) -> None:
    r = fig_infinite_chain(results.chain_and_train(small, n_omega=8, n_cells=800, n_chains=2))
    assert r["density"].get_rasterized() and r["band"].get_alpha() >= 0.3
    title = r["axes"][0].get_title(loc="left")
    assert "k_f and k_b" in title and "k_fb" not in title and "uniform" in title


def test_flag_banner_names_bits_and_exclusions() -> None:
    from pipeline.codes import SolverFlag
    from pipeline.report.build import flag_text

    ambiguous = results.FlagCount(SolverFlag.MODE_AMBIGUOUS, 19, "uncertain onset mode",
                                  results.exclusions(SolverFlag.MODE_AMBIGUOUS))
    assert ambiguous.excludes == ()
    text = flag_text([ambiguous])
    assert "bit 64 mode_ambiguous" in text and "in 19: left out of no statistic" in text
    assert "first-instability table" in text
    unstable = results.exclusions(SolverFlag.STABILITY_INVALID)
    assert "critical_speed_mean" in unstable
    assert any("first-instability" in x for x in unstable)
    assert results.exclusions(SolverFlag.MODAL_INVALID) == ("all",)
    both = flag_text([ambiguous, results.FlagCount(SolverFlag.STABILITY_INVALID, 2, "x",
                                                   unstable)])
    assert "bit 2 stability_invalid (x) in 2: left out of the u_cr statistics" in both


def test_figures_never_drawn_empty(small: xr.Dataset) -> None:
    one = small.isel(realization=slice(0, 1))
    with pytest.raises(results.DataUnavailable, match="one completed realization"):
        results.convergence_panels(one)


def test_weak_and_strong_side_by_side(sweep_store: Path) -> None:
    from pipeline.report import fig_classes_side_by_side

    ds, _ = open_store(sweep_store)
    s = results.summarize(ds).compute()
    data = results.localization_sides(ds, s)
    assert data.attrs["dim"] == "width" and data.sizes["side"] == 3
    np.testing.assert_allclose(data["probability"].sum("localization_class"), 1.0)
    want = s["class_probability"].sel(k_eta=0.3, width=0.01, localization_class="strong")
    np.testing.assert_allclose(data["probability"].isel(side=0).sel(
        localization_class="strong"), want)
    r = fig_classes_side_by_side(data)
    assert len(r["axes"]) == 6 and set(r["verdicts"]) == {"width = 0.01", "width = 0.1",
                                                          "width = 0.3"}
    heights = [sum(b.get_height() for b in bc) for bc in r["bars"]["width = 0.3"]]
    assert sum(heights) == pytest.approx(s.sizes["mode"])
    with pytest.raises(results.DataUnavailable, match="one grid point"):
        results.localization_sides(results.at_point(ds, {"width": 0.1, "k_eta": 0.3}), s)


# ----------------------------------------------------------------------------- every point
#: A one-dim sweep of three disorder widths with critical speeds, loci and a stopping rule:
#: 8-car LTB, 6 realizations per point (the widest stops at 3 or 6 by the rule).
REPORT_SWEEP_1D: dict[str, Any] = {
    "name": "report-sweep-1d",
    "description": "three disorder widths (report tests)",
    "realizations": 6, "seed": 7,
    "model": {"preset": "LTB", "n_cars": 8},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}, "critical_speed": {"u_max": 14.0},
                 "loci": {"u_max": 14.0, "n_u": 29, "realizations": 1}},
    "sweep": [{"name": "width", "path": "disorder[0].distribution.high",
               "values": [0.02, 0.1, 0.3]}],
    "stopping": {"statistic": "critical_speed_mean", "target": 0.3, "check_every": 3},
    "run": {"block_size": 3},
}
WIDTHS = ("width = 0.02", "width = 0.1", "width = 0.3")
#: The figures that show each sweep point (a panel or a colour each).
PER_POINT = ("mode_shapes_u0", "mode_shapes_flow", "argand", "critical_speed", "localization",
             "strong_probability", "convergence")


@pytest.fixture(scope="module")
def sweep1d_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.study import resolve_study, run_study

    path = tmp_path_factory.mktemp("sweep1d") / "sweep1d.zarr"
    run_study(resolve_study(REPORT_SWEEP_1D), path, workers=0, overwrite=True, progress=False)
    return path


@pytest.fixture(scope="module")
def sweep1d_report(sweep1d_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    return build_report(sweep1d_store, tmp_path_factory.mktemp("sweep1d_report") / "out",
                        chain=False)


def _rows(table_html: str) -> list[list[str]]:
    body = table_html.split("<tbody>")[1].split("</tbody>")[0]
    return [re.findall(r"<td>(.*?)</td>", r) for r in body.split("</tr>") if "<td>" in r]


def test_sweep_tables_have_a_row_per_point(sweep1d_report: Any) -> None:
    res = sweep1d_report
    assert res.ok, res.failures
    text = res.html.read_text(encoding="utf-8")
    tables = text.split('<table class="modes')[1:]
    per_mode, train = _rows(tables[0]), _rows(tables[1])
    assert [(r[0], r[1]) for r in per_mode] == [(w, m) for w in ("0.02", "0.1", "0.3")
                                                for m in ("1", "2", "3")]
    assert [r[0] for r in train] == ["0.02", "0.1", "0.3"]  # one row per point
    assert "mean u_cr (unstable realizations)" in tables[1].split("</thead>")[0]
    split = _rows(text.split("<h3>First instability: kind and mode</h3>")[1])
    assert {r[0] for r in split} == {"0.02", "0.1", "0.3"}
    csv = pd.read_csv(res.tables["summary"])
    assert sorted(csv["width"].unique()) == [0.02, 0.1, 0.3]
    # the sweep's axis in words: derived from the swept key (the study gives no description)
    assert "disorder strength of k_f, k_b (upper bound of the uniform relative" in text


def test_sweep_figures_show_every_point(sweep1d_report: Any, sweep1d_store: Path) -> None:
    from pipeline.report.build import labelled_summary
    from pipeline.report.figures import REPORT_FIGURES
    from pipeline.report.registry import FigureContext

    res = sweep1d_report
    for key in PER_POINT:
        assert sorted(res.figure_points[key]) == sorted(WIDTHS), key
    # a one-dim sweep: lines against the value, not regime maps
    assert {"sweep_gamma_n_mean", "sweep_strong_probability",
            "sweep_critical_speed_mean"} <= set(res.figures)
    assert not any(k.startswith("regime_map") for k in res.figures)
    text = res.html.read_text(encoding="utf-8")
    assert "Regime map" not in text and "Mean γN of mode 1 against width" in text
    ds, _ = open_store(sweep1d_store)
    ctx = FigureContext(ds, labelled_summary(results.summarize(ds).compute(), ds),
                        results.default_point(ds), chain=False)
    spec = {f.key: f for f in REPORT_FIGURES}
    line = spec["sweep_gamma_n_mean"].render(ctx)
    assert line["axes"][0].get_xlabel().startswith("width: disorder strength of k_f, k_b")
    np.testing.assert_allclose(line["values"], ctx.summary["gamma_n_mean"].sel(mode=1))
    shapes = spec["mode_shapes_u0"].render(ctx)  # one panel per point, titled with it
    titles = [a.get_title(loc="left") for a in shapes["axes"] if a.axison]
    assert [t.split(" (")[0] for t in titles] == list(WIDTHS)
    loc = spec["localization"].render(ctx)  # one hue level (box colour) per point
    boxes = {tuple(np.round(p.get_facecolor(), 3)) for p in loc["axes"][0].patches}
    assert len(boxes) == 3
    conv = spec["convergence"].render(ctx)
    u_lines = {k: v for k, v in conv["lines"].items() if k.startswith("critical_speed_mean @")}
    assert len({v.get_color() for v in u_lines.values()}) == len(u_lines) >= 2
    g = conv["lines"]["localization_factor_mean[1] @ width = 0.1"].get_ydata()
    assert g[-1] == pytest.approx(float(ctx.summary["localization_factor_mean"].sel(
        mode=1, width=0.1)))


def test_convergence_draws_the_stopping_threshold(sweep1d_store: Path) -> None:
    from pipeline.report.figures.convergence import convergence_data

    ds, _ = open_store(sweep1d_store)
    point = {"width": 0.3}
    one = results.at_point(ds, point)
    data = results.convergence_panels(ds, point=point)
    data["stop_n"] = one["stopping_realizations"].astype(float)
    r = fig_convergence(data)
    est = r["lines"]["critical_speed_mean"].get_ydata()
    upper, lower, stop = r["thresholds"]["critical_speed_mean"]
    np.testing.assert_allclose(upper.get_ydata(), est + 0.3)  # estimate ± the rule's target
    np.testing.assert_allclose(lower.get_ydata(), est - 0.3)
    assert stop.get_xdata()[0] == int(one["stopping_realizations"])
    assert r["points"] == [""]
    from pipeline.report.registry import FigureContext

    stacked = convergence_data(FigureContext(ds, results.summarize(ds), results.default_point(
        ds)))
    assert stacked.sizes["point"] == 3
    np.testing.assert_array_equal(stacked["stop_n"], ds["stopping_realizations"])


def test_sweep_axis_words_from_the_study(sweep1d_store: Path) -> None:
    from pipeline.study import resolve_study

    ds, _ = open_store(sweep1d_store)
    assert results.sweep_axis_words(ds, "width") == (
        "disorder strength of k_f, k_b (upper bound of the uniform relative imperfection δ)", "")
    d = ds.copy()
    study = results.study_attrs(ds)
    study["sweep"][0].update(description="upper bound of δ", units="%")  # type: ignore[index]
    d.attrs["study"] = __import__("json").dumps(study)
    assert results.sweep_label(d, "width") == "upper bound of δ (%)"
    # units is optional: a study without it keeps its hash (and the stored study its text)
    spec = dict(REPORT_SWEEP_1D, sweep=[dict(REPORT_SWEEP_1D["sweep"][0], units="")])
    assert resolve_study(spec).study_hash == resolve_study(REPORT_SWEEP_1D).study_hash
    spec = dict(REPORT_SWEEP_1D, sweep=[dict(REPORT_SWEEP_1D["sweep"][0], units="1")])
    assert resolve_study(spec).study_hash != resolve_study(REPORT_SWEEP_1D).study_hash
    assert "units" not in results.study_attrs(ds)["sweep"][0]  # type: ignore[index]


def test_sweep_report_in_headless_chromium(sweep1d_report: Any, tmp_path: Path,
                                           chromium: Callable[..., Any]) -> None:
    with chromium(sweep1d_report.html) as (page, errors):
        first_cells = page.evaluate(
            "Array.from(document.querySelectorAll('table.modes')).map(t => "
            "Array.from(t.tBodies[0].rows).map(r => r.cells[0].textContent))")
        shown = page.evaluate(
            "Object.fromEntries(Array.from(document.querySelectorAll('figure[data-points]'))"
            ".map(f => [f.id, f.dataset.points.split(' | ')]))")
        images = page.evaluate(
            "Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
        shot = tmp_path / "sweep_report.png"
        page.screenshot(path=str(shot), full_page=True)
    per_mode, train = first_cells
    assert per_mode == [w for w in ("0.02", "0.1", "0.3") for _ in range(3)]
    assert train == ["0.02", "0.1", "0.3"]
    for key in PER_POINT:
        assert sorted(shown[key]) == sorted(WIDTHS), key
    assert all(done and width > 0 for _, done, width in images), images
    assert errors == []
