"""The documentation's examples run: every ``python`` block of the pages below whose first
line is ``# (run by tests/test_doc_examples.py)`` is executed in a fresh directory, and the
``# ...`` lines that follow a ``print(...)`` are the output it must print."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARK = "# (run by tests/test_doc_examples.py)"
PAGES = ("docs/store.md", "docs/architecture.md")
_BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def _blocks() -> list[tuple[str, int, str]]:
    out = []
    for page in PAGES:
        text = (ROOT / page).read_text(encoding="utf-8")
        for i, m in enumerate(_BLOCK.finditer(text)):
            code = m.group(1)
            if code.startswith(MARK) or page == "docs/architecture.md":
                out.append((page, i, code))
    return out


def _expected(code: str) -> list[str]:
    """The comment lines right after each ``print(`` line: the output, in order."""
    lines, out, after_print = code.splitlines(), [], False
    for line in lines:
        if line.startswith("print("):
            after_print = True
            continue
        if after_print and line.startswith("# "):
            out.append(line[2:])
            continue
        after_print = False
    return out


@pytest.mark.parametrize(("page", "index", "code"), _blocks(),
                         ids=[f"{p}#{i}" for p, i, _ in _blocks()])
def test_documented_example_runs(page: str, index: int, code: str, tmp_path: Path) -> None:
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            exec(compile(code, f"{page}#{index}", "exec"), {"__name__": "__doc_example__"})
    finally:
        os.chdir(here)
    printed = buf.getvalue().splitlines()
    for want in _expected(code):
        assert want in printed, (want, printed)
