"""Sphinx configuration: the Markdown pages of docs/ (MyST), the tutorial notebook (myst-nb,
executed at every build: a failing cell or one running past the timeout fails the build) and
the API reference (autodoc + numpydoc). Built by ``python3 dev.py docs`` and, with warnings as
errors, by the tests."""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# the notebook's kernel is another process: it imports this checkout's package too
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(
    os.pathsep)

import pipeline  # noqa: E402

project = "train-localization-pipeline"
author = "the pipeline's authors"
release = version = pipeline.__version__
extensions = ["sphinx.ext.autodoc", "numpydoc", "myst_nb"]  # myst_nb parses the .md pages too
root_doc = "index"
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "jupyter_execute"]
nb_execution_mode = "force"  # run the notebook at every build, whatever outputs it holds
nb_execution_timeout = 300  # seconds per cell
nb_execution_raise_on_error = True
nb_execution_show_tb = True
myst_heading_anchors = 3  # the pages link to their own sections (#integrity-...)
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
numpydoc_show_class_members = False  # autodoc lists the members
numpydoc_class_members_toctree = False
html_theme = "furo"
html_title = f"pipeline {release}"
html_static_path: list[str] = []

# Docstrings write absolute values and norms as |x| (plain text, read in the terminal too);
# in reST a bar starts a substitution. Escape bars outside literals and roles; leave grid
# table rows (| ... | or +--- lines) alone.
_LITERAL = re.compile(r"``.*?``|:[a-z:]+:`[^`]*`|`[^`]*`")


def _escape_bars(line: str) -> str:
    bare = line.strip()
    if "|" not in line or bare.startswith(("+-", "+=")) or (
            bare.startswith("|") and bare.endswith("|") and bare.count("|") > 2):
        return line
    out, pos = [], 0
    for m in _LITERAL.finditer(line):
        out.append(line[pos:m.start()].replace("|", r"\|"))
        out.append(m.group(0))
        pos = m.end()
    out.append(line[pos:].replace("|", r"\|"))
    return "".join(out)


def _docstring_bars(app: Any, what: str, name: str, obj: Any, options: Any,
                    lines: list[str]) -> None:
    lines[:] = [_escape_bars(x) for x in lines]


def setup(app: Any) -> None:
    app.connect("autodoc-process-docstring", _docstring_bars, priority=400)
