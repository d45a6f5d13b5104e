"""The documentation cannot rot: the Sphinx build (the docs/ pages, the tutorial notebook
executed at the build, and the API reference from the docstrings) passes with warnings as
errors, the table of shipped studies is the study files', and the README stays a front page.
(Every example on the pages runs in tests/test_doc_examples.py.)"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_sphinx_builds_with_warnings_as_errors(tmp_path: Path) -> None:
    """The site builds, with the API reference and the tutorial notebook executed in it (myst-nb,
    ``nb_execution_mode = "force"``: a failing cell fails the build)."""
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
         str(DOCS), str(tmp_path / "html")],
        cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    html = tmp_path / "html"
    api = (html / "api.html").read_text(encoding="utf-8")
    for name in ("build_report", "summarize", "run_study", "localization_sides",
                 "critical_speed_histogram", "TrainParameters", "load_realization",
                 "critical_speed", "modal_analysis"):
        assert name in api, name
    for page in ("statistics", "store", "report", "troubleshooting", "architecture",
                 "tutorial"):
        assert (html / f"{page}.html").exists()
    import pipeline

    anchors = set(re.findall(r'id="([\w.]+)"', api))
    for name in pipeline.__all__:  # every public function and class has its entry
        if callable(getattr(pipeline, name)) and not isinstance(getattr(pipeline, name), dict):
            assert any(a.endswith(f".{name}") for a in anchors), name
    # the tutorial's cells ran at the build: their outputs are on the page
    text = (html / "tutorial.html").read_text(encoding="utf-8")
    assert "tutorial.zarr written: 2 grid points x 24 realizations" in text
    assert "width 0.1: P(strong) mode 1:" in text and "km/h" in text
    assert re.search(r"\{1: \d", text)  # u_cr grouped by the kind of the first instability
    assert re.search(r'<img[^>]+src="_images/[^"]+\.png"', text), "the figure cell drew nothing"
    assert 'href="tutorial.html"' in (html / "index.html").read_text(encoding="utf-8")


def test_readme_is_a_front_page() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text) <= 12_000
    for link in re.findall(r"\]\((docs/[^)#]+)", text):
        assert (ROOT / link).exists(), link
    for cmd in ("python3 dev.py demo", "python3 dev.py test", "python3 dev.py docs"):
        assert cmd in text, cmd


def test_readme_performance_table_is_the_benchmarks_recorded_output() -> None:
    """The README's performance table is what benchmarks/perf_table.py renders from
    benchmarks/data/latest.json (the benchmarks' own recorded closing figures), not a hand
    edit; and every benchmark the table names exists."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "perf_table.py"),
                           "--check"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for name in set(re.findall(r"`(bench_[a-z_]+)`", text)):
        assert (ROOT / "benchmarks" / f"{name}.py").exists(), name


# ------------------------------------------------------------------ the shipped-studies table
def _analyses(data: dict[str, object]) -> str:
    an = data.get("analyses", {})
    assert isinstance(an, dict)
    out = []
    if "modal" in an:
        out.append(f"{an['modal']['n_modes']} modes")
    if "critical_speed" in an:
        out.append(f"critical speed (u ≤ {an['critical_speed']['u_max']:g})")
    if "loci" in an:
        out.append(f"loci of {an['loci'].get('realizations', 3)}")
    if "sensitivity" in an:
        sens = an["sensitivity"]
        outputs = sens.get("outputs", ["critical_speed"])
        out.append(f"Sobol indices of {' and '.join(outputs)} "
                   f"({sens['base_samples']} base samples)")
    return ", ".join(out)


def _count(data: dict[str, object]) -> str:
    rare = data.get("rare_event")
    if isinstance(rare, dict):
        if rare.get("method") == "active_learning":
            return f"at most {rare['max_evaluations']} searches (active learning)"
        return f"levels of {rare['samples_per_level']} samples"
    n = f"{data['realizations']:,}".replace(",", " ")
    sweep = data.get("sweep") or []
    assert isinstance(sweep, list)
    grid = " × ".join(str(len(s["values"])) for s in sweep)
    stop = " (at most; stopping rule)" if "stopping" in data else ""
    return f"{n} per grid point ({grid} points){stop}" if grid else f"{n}{stop}"


def studies_table() -> str:
    """The table of docs/studies.md "Shipped studies", made from the study files themselves:
    one row per file of studies/ (its description, realizations or samples, grid, analyses)
    and one for the ten files of studies/table2/."""
    import tomllib

    rows = ["| study | what (its `description`) | realizations | analyses |",
            "|---|---|---|---|"]
    for path in sorted((ROOT / "studies").glob("*.toml")):
        d = tomllib.loads(path.read_text(encoding="utf-8"))
        rows.append(f"| `{path.stem}` | {d.get('description', '')} | {_count(d)} | "
                    f"{_analyses(d)} |")
    cells = [tomllib.loads(p.read_text(encoding="utf-8"))
             for p in sorted((ROOT / "studies" / "table2").glob("*.toml"))]
    counts = sorted({c["realizations"] for c in cells}, reverse=True)
    rows.append(f"| `table2/*.toml` ({len(cells)} files) | the cells of the paper's Table 2 "
                f"(`pipeline table2` runs them all) | "
                + f"{counts[0]:,}".replace(",", " ") + " per distributed cell, "
                f"{counts[-1]} per local cell | "
                + " / ".join(sorted({_analyses(c) for c in cells}))
                + " |")
    return "\n".join(rows) + "\n"


def test_studies_table_is_the_study_files() -> None:
    """docs/studies.md lists every shipped study as its file says (regenerate the table with
    ``python -c "import tests.test_docs as t; print(t.studies_table())"``)."""
    page = (DOCS / "studies.md").read_text(encoding="utf-8")
    want = studies_table()
    assert want in page, "docs/studies.md's table of shipped studies is out of date; it " \
                         "should read:\n" + want
