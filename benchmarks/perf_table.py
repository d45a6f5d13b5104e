"""The README's performance table, rendered from the benchmarks' recorded output.

Run: ``python benchmarks/perf_table.py`` rewrites the table between the two markers of
``README.md`` from ``benchmarks/data/latest.json`` (what :mod:`record` keeps of each
benchmark's last full-size run); ``--check`` only says whether the README holds exactly that
rendering (``tests/test_docs.py`` runs the same check). A row whose benchmark has not been
recorded says so instead of showing a number.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import LATEST, load  # noqa: E402

README = ROOT / "README.md"
BEGIN = "<!-- performance table: python benchmarks/perf_table.py writes it -->"
END = "<!-- end of the performance table -->"

Values = dict[str, Any]
#: (key in latest.json, what is measured (and by which benchmark), the figure, the
#: criterion, whether it is met)
ROWS: tuple[tuple[str, str, Callable[[Values], str], str, Callable[[Values], bool]], ...] = (
    ("end_to_end", "study / public `critical_speed`, per realization (`bench_search` a)",
     lambda v: f"{v['ratio_wall']:.2f}× wall, {v['ratio_cpu']:.2f}× CPU", "≤ 1.3×",
     lambda v: v["ratio_wall"] <= 1.3),
    ("search_eigvals", "search, in `eigvals` of the state matrix, N = 16 (b)",
     lambda v: f"{v['eigvals_equivalents']:.2f}", "≤ 10",
     lambda v: v["eigvals_equivalents"] <= 10),
    ("search_agreement", "search against the stored reference (c)",
     lambda v: f"max \\|Δu\\| {v['max_du']:.1e}, {v['changed']} changed", "≤ 1e-9, 0",
     lambda v: v["max_du"] <= 1e-9 and v["changed"] == 0),
    ("scale_out", "2 workers / 1 (`bench_scale_out`)",
     lambda v: f"{v['speedup']:.2f}× (ceiling {v['ceiling']:.2f}×)", "≥ 1.85×",
     lambda v: v["speedup"] >= 1.85),
    ("million", "10⁶ realizations, 2 workers (`bench_million`)",
     lambda v: f"{v['seconds'] / 60:.0f} min, client {v['peak_rss_gb']:.2f} GB",
     "≤ 1.5 GB", lambda v: v["peak_rss_gb"] <= 1.5),
    ("summarize", "`summarize` of that store", lambda v: f"{v['seconds']:.1f} s", "≤ 10 s",
     lambda v: v["seconds"] <= 10),
    ("verify", "`verify --sample K` / run, per realization (`bench_verify`)",
     lambda v: f"{v['ratio']:.2f} (K = {v['sample']} of {v['realizations']})", "≥ 1",
     lambda v: v["ratio"] >= 1),
    ("suite", "`python3 dev.py test`, fresh clone (`bench_suite`)",
     lambda v: f"{v['seconds'] / 60:.1f} min", "≤ 10 min", lambda v: v["seconds"] <= 600),
)


def render(data: dict[str, dict[str, Any]]) -> str:
    """The table (markdown, between the markers) from recorded benchmark output."""
    lines = [BEGIN, "| target | measured | criterion | run (load) |", "|---|---|---|---|"]
    for key, what, figure, criterion, met in ROWS:
        rec = data.get(key)
        if rec is None:
            lines.append(f"| {what} | not recorded | {criterion} | |")
            continue
        v = rec["values"]
        mark = "" if met(v) else " ✗"
        lines.append(f"| {what} | {figure(v)}{mark} | {criterion} | {rec['date']} "
                     f"({rec['load']:.1f}) |")
    lines.append(END)
    return "\n".join(lines)


def current(text: str) -> str | None:
    """The table now in the README text (None without the markers)."""
    if BEGIN not in text or END not in text:
        return None
    i = text.index(BEGIN)
    return text[i:text.index(END, i) + len(END)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="only check that README.md holds the rendering (exit 1 if not)")
    args = ap.parse_args(argv)
    text = README.read_text(encoding="utf-8")
    old = current(text)
    if old is None:
        print(f"README.md: the markers are missing ({BEGIN!r} ... {END!r})")
        return 1
    new = render(load(LATEST))
    if args.check:
        ok = old == new
        print("README.md: the performance table is "
              + ("the rendering of benchmarks/data/latest.json" if ok else
                 "not what benchmarks/data/latest.json gives: run "
                 "python benchmarks/perf_table.py"))
        return 0 if ok else 1
    README.write_text(text.replace(old, new), encoding="utf-8")
    print(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
