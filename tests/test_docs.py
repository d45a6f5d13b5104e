"""The documentation cannot rot: the Sphinx build (the docs/ pages and the API reference from
the docstrings) passes with warnings as errors, the tutorial notebook runs cell by cell, and
the README stays a front page."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_sphinx_builds_with_warnings_as_errors(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
         str(DOCS), str(tmp_path / "html")],
        cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    api = (tmp_path / "html" / "api.html").read_text(encoding="utf-8")
    for name in ("build_report", "summarize", "run_study", "localization_sides",
                 "critical_speed_histogram", "TrainParameters"):
        assert name in api, name
    for page in ("statistics", "store", "report", "troubleshooting", "architecture"):
        assert (tmp_path / "html" / f"{page}.html").exists()


def test_tutorial_notebook_runs(tmp_path: Path) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(DOCS / "tutorial.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.get("outputs", []))
    assert "tutorial.zarr written: 2 grid points x 24 realizations" in text
    assert "width 0.1: P(strong) mode 1:" in text and "km/h" in text
    assert re.search(r"\{1: \d", text)  # u_cr grouped by the kind of the first instability
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, "the figure cell drew nothing"


def test_readme_is_a_front_page() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text) <= 12_000
    for link in re.findall(r"\]\((docs/[^)#]+)", text):
        assert (ROOT / link).exists(), link
    for cmd in ("python3 dev.py demo", "python3 dev.py test", "python3 dev.py docs"):
        assert cmd in text, cmd
