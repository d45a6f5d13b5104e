"""``build_report``: one self-contained HTML page, every figure as PNG and SVG, tables as CSV,
for every store kind.

The builder is one: it opens the store (:func:`pipeline.results.open_store`, which checks every
chunk first), asks the store kind's page content for its tables and sections (a plain study's:
the summary, per-mode and first-instability tables, here; a rare-event study's: the estimate
and the levels, :mod:`pipeline.report.rare`), draws the figures of
:data:`pipeline.report.figures.REPORT_FIGURES` declared for that kind, in order, and writes the
page."""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd
import xarray as xr

from pipeline import results
from pipeline._version import __version__
from pipeline.report.figures import REPORT_FIGURES
from pipeline.report.page import (
    CSS,
    SVG_MAX_AXES,
    ReportResult,
    css_width,
    figure_of,
    make_out,
    save_png_svg,
)
from pipeline.report.rare import rare_page
from pipeline.report.registry import FigureContext, Page
from pipeline.report.tables import (
    STATISTIC_LABELS,
    format_value,
    instability_table,
    quantile_table,
    summary_table,
)
from pipeline.results.dataset import Completion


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


def _cell(est: Any, lo: Any, hi: Any) -> str:
    e, a, b = format_value(est), format_value(lo), format_value(hi)
    return f"{e} [{a}, {b}]" if e and (a or b) else e


def _short(est: Any, lo: Any, hi: Any, digits: int = 4) -> str:
    """'0.4338 ± 0.0017' for a symmetric interval, '0.996 [0.994, 0.997]' otherwise."""
    try:
        e, a, b = float(est), float(lo), float(hi)
    except (TypeError, ValueError):
        return format_value(est)
    if not np.isfinite(e):
        return format_value(est)
    if not (np.isfinite(a) and np.isfinite(b)):
        return format_value(e, digits)
    half = 0.5 * (b - a)
    if abs((b - e) - (e - a)) <= 1e-9 * max(abs(e), half, 1e-300):
        return f"{format_value(e, digits)} ± {half:.2g}"
    return f"{e:.3f} [{a:.3f}, {b:.3f}]"


#: The per-mode table's columns (statistic names of the summary table), in order.
PER_MODE_COLUMNS = ("localization_factor_mean", "gamma_n_mean", "participation_ratio_mean",
                    "mac_ordered_mean", "strong_probability", "weak_probability",
                    "frequency_mean")


def _point_key(row: pd.Series, dims: list[str]) -> tuple[str, ...]:
    return tuple(format_value(row[d]) for d in dims)


def _point_heads(dims: list[str], labels: dict[str, str]) -> str:
    """The table heads of the sweep dims: the dim's name, its description as the tooltip."""
    return "".join(f'<th title="{html.escape(labels.get(d, d))}">{html.escape(d)}</th>'
                   for d in dims)


def _point_cells(key: tuple[str, ...]) -> str:
    return "".join(f"<td>{html.escape(v)}</td>" for v in key)


def _ordered_points(table: pd.DataFrame, dims: list[str],
                    order: list[tuple[str, ...]] | None = None) -> list[tuple[str, ...]]:
    """The sweep points of a table as formatted keys, in ``order`` (the store's C order)
    where given, then any others in the table's order."""
    if not dims:
        return [()]
    have = list(dict.fromkeys(_point_key(r, dims) for _, r in table[dims].iterrows()))
    first = [k for k in (order or []) if k in set(have)]
    return first + [k for k in have if k not in set(first)]


def _per_mode_html(table: pd.DataFrame, dims: list[str] | None = None,
                   labels: dict[str, str] | None = None,
                   order: list[tuple[str, ...]] | None = None) -> str:
    """Per-mode statistics: one row per (sweep point,) mode, one column per statistic,
    'estimate ± CI half-width' (means) or 'estimate [CI]' (probabilities); ω with its value
    in Hz. With a sweep the first columns hold the point's values."""
    dims = list(dims or [])
    per = table[table["mode"].notna()]
    if per.empty:
        return ""
    stats = [s for s in PER_MODE_COLUMNS if s in set(per["statistic"])]
    by = {(_point_key(r, dims), str(r["statistic"]), int(r["mode"])): r
          for _, r in per.iterrows()}
    heads = []
    for s in stats:
        units = str(per.loc[per["statistic"] == s, "units"].iloc[0])
        heads.append(f"<th>{html.escape(STATISTIC_LABELS[s])}"
                     + (f" ({html.escape(units)})" if units != "1" else "") + "</th>")
    head = _point_heads(dims, labels or {}) + "<th>mode</th>" + "".join(heads)
    rows = []
    modes = sorted(int(x) for x in per["mode"].unique())
    for key in _ordered_points(per, dims, order):
        for m in modes:
            cells = []
            for s in stats:
                r = by.get((key, s, m))
                if r is None:
                    cells.append("<td></td>")
                    continue
                txt = html.escape(_short(r["estimate"], r["ci_lower"], r["ci_upper"]))
                if isinstance(r["physical_units"], str) and np.isfinite(r["physical_estimate"]):
                    txt += (f" <small>({format_value(r['physical_estimate'])} "
                            f"{html.escape(r['physical_units'])})</small>")
                cells.append(f"<td>{txt}</td>")
            start = ' class="point-start"' if dims and m == modes[0] else ""
            rows.append(f"<tr{start}>{_point_cells(key)}<td>{m}</td>{''.join(cells)}</tr>")
    return (f'<table class="modes"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table>")


def _train_sweep_html(table: pd.DataFrame, dims: list[str], labels: dict[str, str],
                      order: list[tuple[str, ...]] | None = None) -> str:
    """Train-level statistics of a sweep: one row per sweep point, one column per statistic
    ('estimate ± half-width' or 'estimate [CI]', km/h beneath the speeds)."""
    glob = table[table["mode"].isna()]
    if glob.empty:
        return ""
    stats = list(dict.fromkeys(str(s) for s in glob["statistic"]))
    by = {(_point_key(r, dims), str(r["statistic"])): r for _, r in glob.iterrows()}
    heads = "".join(f"<th>{html.escape(STATISTIC_LABELS.get(s, s))}</th>" for s in stats)
    rows = []
    for key in _ordered_points(glob, dims, order):
        cells = []
        for s in stats:
            r = by.get((key, s))
            if r is None:
                cells.append("<td></td>")
                continue
            txt = html.escape(_short(r["estimate"], r["ci_lower"], r["ci_upper"]))
            if isinstance(r["physical_units"], str) and np.isfinite(r["physical_estimate"]):
                txt += (f" <small>({format_value(r['physical_estimate'], 3)} "
                        f"{html.escape(r['physical_units'])})</small>")
            cells.append(f"<td>{txt}</td>")
        rows.append(f"<tr>{_point_cells(key)}{''.join(cells)}</tr>")
    return (f'<table class="modes sweep"><thead><tr>{_point_heads(dims, labels)}{heads}</tr>'
            f"</thead><tbody>{''.join(rows)}</tbody></table>")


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
            str(r["label"]), format_value(r["estimate"]),
            _ci_only(r), _units(r["units"]),
            phys)) + "</tr>")
    return (f"<table><thead><tr><th>statistic</th><th>estimate</th><th>{confidence:.0%} CI"
            "</th><th>units</th><th>train speed</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _units(u: object) -> str:
    return "–" if str(u) == "1" else str(u)


def _ci_only(r: pd.Series) -> str:
    a, b = format_value(r["ci_lower"]), format_value(r["ci_upper"])
    return f"[{a}, {b}]" if a or b else ""


def _split_html(split: pd.DataFrame, dims: list[str] | None = None,
                labels: dict[str, str] | None = None,
                order: list[tuple[str, ...]] | None = None) -> str:
    """The first instability per kind and onset mode (one block of rows per sweep point)."""
    dims = list(dims or [])
    rank = {k: i for i, k in enumerate(_ordered_points(split, dims, order))}
    keyed = sorted(((rank[_point_key(r, dims)], i, r) for i, (_, r) in
                    enumerate(split.iterrows())), key=lambda t: (t[0], t[1]))
    rows = "".join(
        f"<tr>{_point_cells(_point_key(r, dims))}"
        f"<td>{html.escape(str(r['instability_kind']))}</td><td>{int(r['onset_mode'])}</td>"
        f"<td>{int(r['count'])}</td><td>{float(r['fraction']):.3f}</td></tr>"
        for _, _, r in keyed)
    return (f"<table><thead><tr>{_point_heads(dims, labels or {})}<th>first instability</th>"
            "<th>onset mode</th><th>realizations</th><th>fraction</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>")


def flag_text(flags: list[results.FlagCount]) -> str:
    """The banner's sentence on solver flags: the bits found, how many realizations carry
    each and which statistics leave them out (:func:`pipeline.results.flag_counts`).

    Parameters
    ----------
    flags : list of FlagCount
        The bits found.

    Returns
    -------
    str
        The sentence ("" without flags).
    """
    if not flags:
        return ""
    parts = []
    for f in flags:
        if f.excludes == ("all",):
            fate = "left out of every statistic and table"
        elif f.excludes:
            named = [_EXCLUDED.get(x, x) for x in f.excludes]
            fate = "left out of " + ", ".join(dict.fromkeys(named))
        else:
            fate = "left out of no statistic"
        parts.append(f"bit {int(f.bit)} {f.name} ({f.text}) in {f.count}: {fate}")
    kept = all(not f.excludes for f in flags)
    tail = (" They count in every statistic and in the first-instability table, with the "
            "onset mode as found." if kept else
            " A realization is left out only where bit 1 or 2 invalidates what a statistic "
            "reads (troubleshooting.md, numerical flags).")
    return " Solver flags: " + "; ".join(parts) + "." + tail


#: How the banner names the statistics a flag excludes.
_EXCLUDED = {
    "critical_speed_mean": "the u_cr statistics (mean, standard deviation, quantiles)",
    "unstable_probability": "P(unstable)",
    "below_ordered_probability": "P(u_cr < ordered)",
}


def _status_html(c: Completion, flags: list[results.FlagCount] | None = None,
                 ties: tuple[int, int] | None = None) -> str:
    done, planned = c["realizations_done"], c["realizations_planned"]
    frac = done / planned if planned else 0.0
    blocks = ""
    if c.get("blocks_planned") is not None and not c.get("stopping_points"):
        blocks = f", {c['blocks_done']} / {c['blocks_planned']} blocks done"
    flagged = flag_text(flags or [])
    if ties is not None and ties[1]:
        flagged += (f" Mode label: in {ties[0]} of the {ties[1]} flutter onsets the critical "
                    "branch and its nearest neighbour are tied at the onset (relative gap "
                    "below 1e-3, mode_ambiguous = 1): their instability_mode is ambiguous "
                    "(counted under the mode found; u_cr and the frequency stand).")
    if c.get("realizations_failed"):
        flagged += (f" {c['realizations_failed']} of them have no valid critical speed "
                    "(failed: the search failed or the guards rejected its result; "
                    "instability_kind 3): neither stable nor unstable in the statistics.")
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


#: A store up to this size is read into memory once for its report (larger: read lazily).
IN_MEMORY_BYTES = 1 << 30


def build_report(store_path: str | Path, out_dir: str | Path | None = None, *,
                 chain: bool = True) -> ReportResult:
    """Write the report of a store: ``index.html`` (self-contained: figures embedded as base64
    PNG), ``figures/*.png`` and ``*.svg`` (up to :data:`~pipeline.report.page.SVG_MAX_AXES`
    panels) and ``tables/*.csv``.

    Works on partly complete stores and says how complete the store is. The figures are those
    of :data:`pipeline.report.figures.REPORT_FIGURES` for the store's kind, in that order; one
    the store cannot support is left out with a note.

    Parameters
    ----------
    store_path : str or Path
        The Zarr store (of any study: plain, with a sweep or a stopping rule, or rare-event).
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
    if ds.nbytes <= IN_MEMORY_BYTES:
        # the figures select every sweep point many times over: from memory, not one Zarr
        # read (and one Dask graph) per selection
        ds = ds.load()
    make_out(out)
    page = (rare_page(ds) if results.store_kind(ds) == "rare_event"
            else _study_page(ds, ledger, chain))
    result = ReportResult(out, out / "index.html", completion=page.completion)
    for name, df in page.tables.items():
        if df.empty:
            continue
        path = out / "tables" / f"{name}.csv"
        df.to_csv(path, index=False)
        result.tables[name] = path
    blocks = _figures(page.context, page.kind, out, result)
    result.html.write_text(page.html(blocks, result.notes), encoding="utf-8")
    ds.close()
    return result


def _figures(ctx: FigureContext, kind: str, out: Path, result: ReportResult) -> list[str]:
    """Every figure of the store kind that applies, drawn and saved; their HTML blocks."""
    blocks: list[str] = []
    for spec in REPORT_FIGURES:
        if spec.store_kind != kind or not spec.applies(ctx):
            continue
        title = spec.title_for(ctx)
        try:
            drawn = spec.render(ctx)
            fig = figure_of(drawn)
        except results.DataUnavailable as exc:  # FigureUnavailable too
            result.notes.append(f"{title}: not shown, {exc}.")
            continue
        except Exception as exc:  # a broken figure must not cost the rest of the report
            result.failures.append(f"{spec.key}: {type(exc).__name__}: {exc}")
            result.notes.append(f"{title}: failed ({type(exc).__name__}: {exc}).")
            traceback.print_exc()
            continue
        png, png_path, svg_path = save_png_svg(fig, out / "figures" / spec.key)
        result.figures[spec.key] = png_path
        listed = cast(Mapping[str, Any], drawn).get("points") or []
        shown = [str(p) for p in listed if p]
        if shown:
            result.figure_points[spec.key] = shown
        points_attr = (f' data-points="{html.escape(" | ".join(shown))}"' if shown else "")
        b64 = base64.b64encode(png).decode("ascii")
        blocks.append(
            f'<figure id="{spec.key}"{points_attr}><h2>{html.escape(title)}</h2>'
            f'<img alt="{html.escape(title)}" style="width:{css_width(fig)}px" '
            f'src="data:image/png;base64,{b64}">'
            f"<figcaption>{html.escape(spec.caption_for(ctx))} Files: "
            f"figures/{png_path.name}"
            + (f", figures/{svg_path.name}" if svg_path else f" (no SVG above {SVG_MAX_AXES} "
               "panels)") + ".</figcaption></figure>")
    return blocks


def _study_page(ds: xr.Dataset, ledger: results.Ledger | None, chain: bool) -> Page:
    """The content of a plain study's page."""
    summary = labelled_summary(results.summarize(ds).compute(), ds)
    comp = results.completion(ds, None if ledger is None else ledger.block_writes)
    tables = {
        "summary": summary_table(summary, ds),
        "instability_split": instability_table(summary),
        "quantiles": quantile_table(summary),
    }
    sens = results.sensitivity_table(ds)
    if not sens.empty:
        tables["sensitivity"] = sens
    ctx = FigureContext(ds, summary, results.default_point(ds), chain=chain)
    flags = results.flag_counts(ds)

    def page_html(blocks: list[str], notes: list[str]) -> str:
        return _page(ds, summary, comp, ledger, tables, blocks, notes, flags)

    return Page("study", comp, tables, ctx, page_html)


def labelled_summary(summary: xr.Dataset, ds: xr.Dataset) -> xr.Dataset:
    """The summary with each sweep coordinate's ``long_name`` set to the sweep's axis label
    (:func:`pipeline.results.sweep_label`: the study's description and units, or words
    derived from the swept key), for the figures that draw from the summary alone.

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of ``ds``.
    ds : xarray.Dataset
        The store.

    Returns
    -------
    xarray.Dataset
        A shallow copy with the coordinates' attrs set.
    """
    out = summary.copy()
    for d in results.point_dims(ds):
        if d in out.coords:
            out[d].attrs = {**out[d].attrs, "long_name": results.sweep_label(ds, d)}
    return out


def _sensitivity_html(table: pd.DataFrame, ds: xr.Dataset) -> str:
    """The Sobol indices per output, elements by decreasing S_Ti."""
    study = json.loads(str(ds.attrs.get("study", "{}")))
    conf = float(study.get("analyses", {}).get("sensitivity", {}).get("confidence", 0.95))
    parts = [f"<h3>Global sensitivity: Sobol indices</h3><p>First-order S_i and total S_Ti "
             f"of each output per element, with {conf:.0%} bootstrap intervals, by "
             "decreasing S_Ti. File: tables/sensitivity.csv.</p>"]
    for output, rows in table.groupby("output", sort=False):
        body = "".join(
            f"<tr><td>{int(r['rank'])}</td><td>{html.escape(str(r['element']))}</td>"
            f"<td>{_short(r['first'], r['first_lower'], r['first_upper'], 3)}</td>"
            f"<td>{_short(r['total'], r['total_lower'], r['total_upper'], 3)}</td></tr>"
            for _, r in rows.sort_values("rank").iterrows())
        parts.append(f"<h4>{html.escape(str(output))}</h4><table><thead><tr><th>rank</th>"
                     "<th>element</th><th>S_i</th><th>S_Ti</th></tr></thead>"
                     f"<tbody>{body}</tbody></table>")
    return "".join(parts)


def _sweep_html(ds: xr.Dataset, dims: list[str]) -> str:
    """The sweep's axes: name, what it is (description, units) and its values."""
    rows = []
    for d in dims:
        vals = ds[d].values if d in ds.coords else np.arange(ds.sizes[d])
        words = html.escape(results.sweep_label(ds, d))
        values = html.escape(", ".join(format_value(v) for v in vals))
        rows.append(f'<tr><td>{html.escape(d)}</td><td class="words">{words}</td>'
                    f"<td>{values}</td></tr>")
    n = len(results.sweep_points(ds))
    return ("<h2>Sweep</h2><p>" + f"{n} sweep point{'s' if n != 1 else ''}: the tables have "
            "a row for every point (per mode: a row for every point and mode) and the "
            "per-point figures a panel or a colour for each; tables/summary.csv holds every "
            "statistic of every point.</p><table><thead><tr><th>sweep dim</th><th>what it is"
            f"</th><th>values</th></tr></thead><tbody>{''.join(rows)}</tbody></table>")


def _page(ds: xr.Dataset, summary: xr.Dataset, comp: Completion,
          ledger: results.Ledger | None,
          tables: dict[str, pd.DataFrame], figures: list[str], notes: list[str],
          flags: list[results.FlagCount]) -> str:
    a = ds.attrs
    name = str(a.get("study_name", "study"))
    desc = str(a.get("study_description", "") or "")
    dims = list(results.point_dims(ds))
    labels = {d: results.sweep_label(ds, d) for d in dims}
    order = [tuple(format_value(p[d]) for d in dims) for p in results.sweep_points(ds)]
    table = tables["summary"]
    conf = float(summary.attrs["confidence"])
    summary_html = ("<h3>Per mode</h3>" + _per_mode_html(table, dims, labels, order)
                    if not table.empty else "<p>No statistics.</p>")
    train_html = ((_train_sweep_html(table, dims, labels, order) if dims
                   else _train_html(table, conf)) if not table.empty else "")
    if train_html:
        summary_html += "<h3>Critical speed</h3>" + train_html
    split = tables["instability_split"]
    split_html = ("<h3>First instability: kind and mode</h3>"
                  + _split_html(split, dims, labels, order)) if not split.empty else ""
    if "sensitivity" in tables:
        split_html += _sensitivity_html(tables["sensitivity"], ds)
    notes_html = ("<h2>Notes</h2><ul class=\"notes\">"
                  + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
                  ) if notes else ""
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    where = _sweep_html(ds, dims) if dims else ""
    footer = (
        f"Study <b>{html.escape(name)}</b> "
        f"(hash {html.escape(str(a.get('study_hash', ''))[:12])}), "
        f"seed {html.escape(str(a.get('seed', '')))}, pipeline "
        f"{html.escape(str(a.get('pipeline_version', a.get('package_version', ''))))} "
        f"(report by {__version__}), store schema "
        f"{html.escape(str(a.get('schema_version', '')))}; "
        f"{comp['realizations_done']} / {comp['realizations_planned']} realizations done"
        + (f", {comp['blocks_done']} / {comp['blocks_planned']} blocks" if ledger else "")
        + f"; report generated {now}. Mean intervals: {summary.attrs['mean_ci_method']}; "
        f"proportions: {summary.attrs['proportion_ci_method']}.")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>Report: {html.escape(name)}</title><style>{CSS}</style></head>
<body>
<h1>Mode localization and flutter: {html.escape(name)}</h1>
<p>{html.escape(desc)}</p>
{_status_html(comp, flags, results.mode_ties(ds))}
{where}
<h2>Summary</h2>
<p>Estimates with their {conf:.0%} confidence intervals: means as estimate ± half-width,
probabilities and other intervals in brackets. Speeds are dimensionless
(u = U √(m0/(k0 a))) with the train speed in km/h beside them; frequencies ω are dimensionless
with Hz beside them; u_cr statistics are over realizations that lost stability below u_max.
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


__all__ = ["PER_MODE_COLUMNS", "ReportResult", "build_report", "flag_text", "labelled_summary",
           "study_summary_text"]
