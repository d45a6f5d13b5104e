"""``build_report``: one self-contained HTML page, every figure as PNG and SVG, tables as CSV."""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import xarray as xr
from matplotlib.figure import Figure

import pipeline
from pipeline import results
from pipeline.report._common import point_label
from pipeline.report.figures import REPORT_FIGURES
from pipeline.report.registry import FigureContext
from pipeline.report.tables import (
    format_value,
    instability_table,
    quantile_table,
    summary_table,
)
from pipeline.study.errors import UsageError


@dataclass
class ReportResult:
    """What :func:`build_report` wrote. ``ok`` is False when a figure failed with an error
    (figures the store cannot support are listed in ``notes`` and do not count)."""

    out_dir: Path
    html: Path
    figures: dict[str, Path] = field(default_factory=dict)
    tables: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    completion: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures

    def __str__(self) -> str:
        c = self.completion
        return (f"report written to {self.html} ({len(self.figures)} figures, "
                f"{len(self.tables)} tables; {c.get('realizations_done')}/"
                f"{c.get('realizations_planned')} realizations)"
                + (f"; {len(self.failures)} figure(s) failed" if self.failures else ""))


def _figure_of(result: dict[str, Any]) -> Figure:
    fig = result["axes"][0].figure
    assert isinstance(fig, Figure)
    return fig


def study_summary_text(ds: xr.Dataset) -> str:
    """The resolved study, pretty-printed JSON (for the report's reproducibility section).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (root attr ``study``).

    Returns
    -------
    str
        The study as indented JSON with sorted keys.
    """
    return json.dumps(results.study_attrs(ds), indent=2, sort_keys=True)


def _png_svg(fig: Figure, stem: Path) -> tuple[bytes, Path, Path]:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    png = buf.getvalue()
    png_path, svg_path = stem.with_suffix(".png"), stem.with_suffix(".svg")
    png_path.write_bytes(png)
    fig.set_layout_engine("none")  # keep the layout the PNG got; saves re-running it for SVG
    fig.savefig(svg_path, format="svg")
    return png, png_path, svg_path


def _cell(est: Any, lo: Any, hi: Any) -> str:
    e, a, b = format_value(est), format_value(lo), format_value(hi)
    return f"{e} [{a}, {b}]" if e and (a or b) else e


def _per_mode_html(table: pd.DataFrame) -> str:
    """Per-mode statistics: one row per statistic, one column per mode, 'estimate [CI]'."""
    per = table[table["mode"].notna()]
    if per.empty:
        return ""
    modes = sorted(int(m) for m in per["mode"].unique())
    head = "".join(f"<th>mode {m}</th>" for m in modes)
    rows = []
    for stat, grp in per.groupby("statistic", sort=False):
        by_mode = {int(r["mode"]): r for _, r in grp.iterrows()}
        cells = []
        for m in modes:
            r = by_mode.get(m)
            cells.append("" if r is None else _cell(r["estimate"], r["ci_lower"], r["ci_upper"]))
        units = _units(grp["units"].iloc[0])
        phys = grp["physical_units"].iloc[0]
        if isinstance(phys, str):
            for i, m in enumerate(modes):
                r = by_mode.get(m)
                if r is not None and cells[i]:
                    txt = _cell(r["physical_estimate"], r["physical_ci_lower"],
                                r["physical_ci_upper"])
                    cells[i] += f"<br><small>{html.escape(txt)} {html.escape(phys)}</small>"
        rows.append(f"<tr><td>{html.escape(str(stat))}</td><td>{html.escape(units)}</td>"
                    + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return (f"<table><thead><tr><th>statistic</th><th>units</th>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _train_html(table: pd.DataFrame, confidence: float) -> str:
    """Train-level statistics (critical speed): estimate [CI] and the km/h value."""
    glob = table[table["mode"].isna()]
    if glob.empty:
        return ""
    rows = []
    for _, r in glob.iterrows():
        phys = ""
        if isinstance(r["physical_units"], str):
            phys = (_cell(r["physical_estimate"], r["physical_ci_lower"], r["physical_ci_upper"])
                    + f" {r['physical_units']}")
        rows.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in (
            str(r["statistic"]), format_value(r["estimate"]),
            _ci_only(r), _units(r["units"]),
            phys)) + "</tr>")
    return (f"<table><thead><tr><th>statistic</th><th>estimate</th><th>{confidence:.0%} CI"
            "</th><th>units</th><th>train speed</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _units(u: Any) -> str:
    return "–" if str(u) == "1" else str(u)


def _ci_only(r: pd.Series) -> str:
    a, b = format_value(r["ci_lower"]), format_value(r["ci_upper"])
    return f"[{a}, {b}]" if a or b else ""


def _split_html(split: pd.DataFrame) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(str(r['instability_kind']))}</td><td>{int(r['onset_mode'])}</td>"
        f"<td>{int(r['count'])}</td><td>{float(r['fraction']):.3f}</td></tr>"
        for _, r in split.iterrows())
    return ("<table><thead><tr><th>first instability</th><th>onset mode</th>"
            "<th>realizations</th><th>fraction</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>")


_CSS = """
body{font-family:"Liberation Sans",Arial,sans-serif;max-width:1180px;margin:1.5em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.6em;
border-bottom:1px solid #ccc}
.status{padding:.6em 1em;border-radius:4px;margin:1em 0;font-weight:bold}
.complete{background:#e6f4ea;border:1px solid #8bc79b}
.partial{background:#fff4e0;border:1px solid #e0b060}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right}
th{background:#f2f2f2}td:first-child,th:first-child{text-align:left}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.9em;color:#444}
.notes li{color:#7a4b00}footer{margin-top:2.5em;font-size:.85em;color:#555;
border-top:1px solid #ccc;padding-top:.6em}pre{font-size:.8em;background:#f7f7f7;
padding:.6em;overflow-x:auto}
"""


def _status_html(c: dict[str, Any]) -> str:
    done, planned = c["realizations_done"], c["realizations_planned"]
    frac = done / planned if planned else 0.0
    blocks = ""
    if c.get("blocks_planned") is not None and not c.get("stopping_points"):
        blocks = f", {c['blocks_done']} / {c['blocks_planned']} blocks done"
    flagged = ""
    if c.get("realizations_flagged"):
        flagged = (f" {c['realizations_flagged']} realization(s) carry a solver flag "
                   "(solver_flag) and are left out of the statistics they affect.")
    if c.get("stopping_points"):
        flagged += (f" Stopping rule: {c['stopping_stopped_early']} of {c['stopping_points']} "
                    f"grid point(s) stopped before the study's maximum, the target was met at "
                    f"{c['stopping_target_met']}; planned counts the realizations each point "
                    "uses (stopping_realizations).")
    if done >= planned:
        return (f'<div class="status complete">Complete: {done} / {planned} realizations '
                f"done{blocks}.{flagged}</div>")
    return (f'<div class="status partial">Partly complete: {done} / {planned} realizations '
            f"done ({frac:.0%}){blocks}. All statistics and figures use the completed "
            f"realizations only.{flagged}</div>")


def _make_out(out: Path) -> None:
    """Create the report's directories; UsageError (nothing created) if ``out`` cannot be one."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory; give a directory "
                         "(it is created if missing)")
    made = [p for p in reversed((out, *out.parents)) if not p.exists()]
    try:
        for sub in ("figures", "tables"):
            (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        for p in reversed(made):
            try:
                p.rmdir()
            except OSError:
                pass
        raise UsageError(f"--out {out}: cannot create the report directory "
                         f"({exc.strerror or exc})") from None


def build_report(store_path: str | Path, out_dir: str | Path | None = None, *,
                 chain: bool = True) -> ReportResult:
    """Write the report of a store: ``index.html`` (self-contained: figures embedded as base64
    PNG), ``figures/*.png`` and ``*.svg`` and ``tables/*.csv``.

    Works on partly complete stores and says how complete the store is. The figures are those
    of :data:`pipeline.report.figures.REPORT_FIGURES`, in that order; one the store cannot
    support is left out with a note.

    Parameters
    ----------
    store_path : str or Path
        The Zarr store.
    out_dir : str or Path or None
        Output directory (default ``reports/<store name>``).
    chain : bool
        False: leave out the infinite-chain figure (no chain is run).

    Returns
    -------
    ReportResult
        What was written, the notes, and the figures that failed.
    """
    store_path = Path(store_path)
    out = Path(out_dir) if out_dir is not None else Path("reports") / store_path.stem
    ds, ledger = results.open_store(store_path)  # StoreError before anything is created
    _make_out(out)
    summary = results.summarize(ds).compute()
    comp = results.completion(ds, None if ledger is None else ledger.block_writes)
    result = ReportResult(out, out / "index.html", completion=comp)

    tables = {
        "summary": summary_table(summary, ds),
        "instability_split": instability_table(summary),
        "quantiles": quantile_table(summary),
    }
    for name, df in tables.items():
        if df.empty:
            continue
        path = out / "tables" / f"{name}.csv"
        df.to_csv(path, index=False)
        result.tables[name] = path

    ctx = FigureContext(ds, summary, results.default_point(ds), chain=chain)
    blocks: list[str] = []
    for spec in REPORT_FIGURES:
        if not spec.applies(ctx):
            continue
        title = spec.title_for(ctx)
        try:
            fig = _figure_of(spec.render(ctx))
        except results.DataUnavailable as exc:  # FigureUnavailable too
            result.notes.append(f"{title}: not shown, {exc}.")
            continue
        except Exception as exc:  # a broken figure must not cost the rest of the report
            result.failures.append(f"{spec.key}: {type(exc).__name__}: {exc}")
            result.notes.append(f"{title}: failed ({type(exc).__name__}: {exc}).")
            traceback.print_exc()
            continue
        png, png_path, svg_path = _png_svg(fig, out / "figures" / spec.key)
        result.figures[spec.key] = png_path
        b64 = base64.b64encode(png).decode("ascii")
        blocks.append(
            f'<figure id="{spec.key}"><h2>{html.escape(title)}</h2>'
            f'<img alt="{html.escape(title)}" src="data:image/png;base64,{b64}">'
            f"<figcaption>{html.escape(spec.caption_for(ctx))} Files: "
            f"figures/{png_path.name}, figures/{svg_path.name}.</figcaption></figure>")

    result.html.write_text(_page(ds, summary, comp, ledger, tables, blocks, result.notes),
                           encoding="utf-8")
    return result


def _page(ds: xr.Dataset, summary: xr.Dataset, comp: dict[str, Any],
          ledger: results.Ledger | None,
          tables: dict[str, pd.DataFrame], figures: list[str], notes: list[str]) -> str:
    a = ds.attrs
    name = str(a.get("study_name", "study"))
    desc = str(a.get("study_description", "") or "")
    pt = results.default_point(ds)
    table = tables["summary"]
    if pt and not table.empty:
        for k, v in pt.items():
            table = table[table[k] == v]
    conf = float(summary.attrs["confidence"])
    summary_html = (
        "<h3>Per mode</h3>" + _per_mode_html(table) if not table.empty else "<p>No statistics.</p>")
    train_html = _train_html(table, conf) if not table.empty else ""
    if train_html:
        summary_html += "<h3>Critical speed</h3>" + train_html
    split = tables["instability_split"]
    if pt and not split.empty:
        for k, v in pt.items():
            split = split[split[k] == v]
    split_html = ("<h3>First instability: kind and mode</h3>" + _split_html(split)
                  ) if not split.empty else ""
    notes_html = ("<h2>Notes</h2><ul class=\"notes\">"
                  + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
                  ) if notes else ""
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    where = (f"<p>Per-point tables and figures show the sweep point {html.escape(point_label(pt))}"
             "; tables/summary.csv holds every point.</p>") if pt else ""
    footer = (
        f"Study <b>{html.escape(name)}</b> "
        f"(hash {html.escape(str(a.get('study_hash', ''))[:12])}), "
        f"seed {html.escape(str(a.get('seed', '')))}, pipeline "
        f"{html.escape(str(a.get('pipeline_version', a.get('package_version', ''))))} "
        f"(report by {pipeline.__version__}), store schema "
        f"{html.escape(str(a.get('schema_version', '')))}; "
        f"{comp['realizations_done']} / {comp['realizations_planned']} realizations done"
        + (f", {comp['blocks_done']} / {comp['blocks_planned']} blocks" if ledger else "")
        + f"; report generated {now}. Mean intervals: {summary.attrs['mean_ci_method']}; "
        f"proportions: {summary.attrs['proportion_ci_method']}.")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>Report: {html.escape(name)}</title><style>{_CSS}</style></head>
<body>
<h1>Mode localization and flutter: {html.escape(name)}</h1>
<p>{html.escape(desc)}</p>
{_status_html(comp)}
{where}
<h2>Summary</h2>
<p>Estimates with their {conf:.0%} confidence intervals in brackets. Speeds are dimensionless
(u = U √(m0/(k0 a))) with the train speed in km/h beside them; frequencies ω are dimensionless
with Hz beneath; u_cr statistics are over realizations that lost stability below u_max.
Units "–": dimensionless. Files: tables/summary.csv, tables/instability_split.csv,
tables/quantiles.csv.</p>
{summary_html}
{split_html}
{notes_html}
{''.join(figures)}
<footer>{footer}
<details><summary>Resolved study</summary><pre>{html.escape(study_summary_text(ds))}</pre>
</details></footer>
</body></html>
"""


__all__ = ["ReportResult", "build_report", "study_summary_text"]
