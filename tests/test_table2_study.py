"""Table 2 through the study engine: the ten study files of ``studies/table2/`` run by
:func:`pipeline.cases.table2.run_table2` (in process), 200 realizations per distributed cell."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.cases.table2 import COLUMNS, MODELS, PAPER, format_table2, run_table2
from pipeline.cli import main

N = 200


@pytest.fixture(scope="module")
def cells(tmp_path_factory: pytest.TempPathFactory) -> list:
    return run_table2(N, workers=0, store_dir=tmp_path_factory.mktemp("table2"))


def test_all_ten_cells_match_the_paper(cells: list) -> None:
    assert len(cells) == len(MODELS) * len(COLUMNS) == 10
    for c in cells:
        assert c.verdict == PAPER[(c.model, c.column)], (c.model, c.column, c.p_strong)
        if c.deterministic:
            assert c.n == 1
            assert c.p_strong == 1.0  # every local defect traps a mode
        else:
            assert c.n == N
            lo, hi = c.ci
            assert lo - 1e-12 <= c.p_strong <= hi + 1e-12
            # far from the 50 % line: the whole 95 % interval lies on one side
            assert (lo > 0.9) if c.verdict == "ML" else (hi < 0.1)


def test_table_text(cells: list) -> None:
    text = format_table2(cells)
    assert "agreement with the paper: 10/10 cells" in text
    assert text.count("(local, exact)") == 4


def test_cli_verb(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table2", "--realizations", "20", "--store-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Table 2 (u = 0)")
    assert len(list(tmp_path.glob("*.zarr"))) == 10
