"""The report of every shipped sweep study, checked in headless Chromium: every sweep point of
the study file has its row in the tables and its panel or colour in every per-point figure.

The studies are the shipped files with their sweeps whole (every point) and a few realizations
per point, so that the report's layout, not the ensemble, is what is tested."""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipeline.report import build_report
from pipeline.report._common import point_label
from pipeline.report.tables import format_value

ROOT = Path(__file__).resolve().parents[1]
#: Every shipped study with a [[sweep]] (test_every_shipped_sweep_study_is_here checks the list).
SWEEP_STUDIES = ("demo", "leb_length_sweep", "ltb_defect_sweep", "ltb_strength_coupling_sweep",
                 "regime_map_leb", "regime_map_ltb")
#: The figures that show each sweep point (a panel or a colour each), where they apply.
PER_POINT = ("mode_shapes_u0", "mode_shapes_flow", "argand", "critical_speed", "localization",
             "strong_probability", "convergence")
#: Figures every one of these studies has (they all store mode shapes and the measures).
ALWAYS = ("mode_shapes_u0", "localization", "strong_probability", "convergence")
#: Realizations per point: enough for every statistic of the report (spreads, classes).
REALIZATIONS = 4


def _small(name: str) -> dict[str, Any]:
    spec = tomllib.loads((ROOT / "studies" / f"{name}.toml").read_text(encoding="utf-8"))
    spec["realizations"] = REALIZATIONS
    spec.setdefault("run", {})["block_size"] = 2
    if "stopping" in spec:
        spec["stopping"]["check_every"] = 2
        spec["stopping"].pop("min_realizations", None)
    loci = spec.get("analyses", {}).get("loci")
    if loci:
        loci["realizations"] = 1
        loci["n_u"] = min(int(loci.get("n_u", 61)), 61)
    return spec


def _expected_points(spec: dict[str, Any]) -> tuple[list[str], list[tuple[str, ...]]]:
    """The study file's sweep points, in C order (from the file, not the store): their labels
    in the figures and their leading cells in the tables."""
    sweeps = spec["sweep"]
    combos = list(itertools.product(*(s["values"] for s in sweeps)))
    labels = [point_label({s["name"]: v for s, v in zip(sweeps, c, strict=True)})
              for c in combos]
    return labels, [tuple(format_value(v) for v in c) for c in combos]


def test_every_shipped_sweep_study_is_here() -> None:
    with_sweep = sorted(p.stem for p in (ROOT / "studies").glob("*.toml")
                        if "sweep" in tomllib.loads(p.read_text(encoding="utf-8")))
    assert with_sweep == sorted(SWEEP_STUDIES)


#: What the browser test reads off the page: the tables' heads and rows, the points each
#: figure shows, and whether every image loaded.
PAGE_FACTS = (
    "({tables: Array.from(document.querySelectorAll('table.modes')).map(t => ("
    "{heads: Array.from(t.tHead.rows[0].cells).map(c => c.textContent),"
    " rows: Array.from(t.tBodies[0].rows).map(r => Array.from(r.cells)"
    ".map(c => c.textContent))})),"
    " shown: Object.fromEntries(Array.from(document.querySelectorAll("
    "'figure[data-points]')).map(f => [f.id, f.dataset.points.split(' | ')])),"
    " images: Array.from(document.images).map(i => [i.alt, i.complete,"
    " i.naturalWidth])})")


@pytest.mark.parametrize("name", SWEEP_STUDIES)
def test_shipped_sweep_report_in_headless_chromium(name: str, tmp_path: Path,
                                                   chromium: Callable[..., Any]) -> None:
    from pipeline.study import resolve_study, run_study

    spec = _small(name)
    store = tmp_path / f"{name}.zarr"
    run_study(resolve_study(spec), store, workers=0, overwrite=True, progress=False)
    res = build_report(store, tmp_path / "report", chain=False)
    assert res.ok, res.failures
    points, cells = _expected_points(spec)
    dims = [s["name"] for s in spec["sweep"]]
    with chromium(res.html) as (page, errors):
        facts = page.evaluate(PAGE_FACTS)
    assert errors == []
    assert all(done and width > 0 for _, done, width in facts["images"]), facts["images"]
    # the tables: the per-mode table has every point in the study file's order, each with the
    # same modes, the per-train table (with a critical speed) one row per point; rows start
    # with the point's values
    per_mode, *rest = facts["tables"]
    train = rest[:1]  # the per-train table: with a critical speed only
    for table in (per_mode, *train):
        assert [h.split(" ")[0] for h in table["heads"][:len(dims)]] == dims, table["heads"]
    for table in train:
        assert [tuple(r[:len(dims)]) for r in table["rows"]] == cells
    keyed = [tuple(r[:len(dims)]) for r in per_mode["rows"]]
    assert list(dict.fromkeys(keyed)) == cells
    assert len({keyed.count(k) for k in cells}) == 1
    # the per-point figures: a panel or a colour for every point
    shown = facts["shown"]
    assert set(ALWAYS) <= set(shown), sorted(shown)
    for key in PER_POINT:
        if key in shown:
            assert sorted(shown[key]) == sorted(points), key
    assert sorted(res.figure_points["mode_shapes_u0"]) == sorted(points)
