"""What every report page shares: the result record, the style sheet, the output directory and
turning a figure function's result into its Figure."""

from __future__ import annotations

import io
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.figure import Figure

from pipeline.report._common import DPI, FigureArtists
from pipeline.study.errors import UsageError

__all__ = ["CSS", "SVG_MAX_AXES", "ReportResult", "css_width", "figure_of", "make_out",
           "save_png_svg"]


@dataclass
class ReportResult:
    """What :func:`build_report` wrote. ``ok`` is False when a figure failed with an error
    (figures the store cannot support are listed in ``notes`` and do not count);
    ``completion`` is the page's (:class:`~pipeline.report.registry.Page`): a plain study's
    realization counts or a rare-event study's ``progress``; ``figure_points`` {figure key:
    the sweep points it shows, a panel or a colour each} for the per-point figures of a
    sweep."""

    out_dir: Path
    html: Path
    figures: dict[str, Path] = field(default_factory=dict)
    tables: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    completion: Mapping[str, object] = field(default_factory=dict)
    figure_points: dict[str, list[str]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures

    def __str__(self) -> str:
        c = self.completion
        done = (c["progress"] if "progress" in c else f"{c.get('realizations_done')}/"
                f"{c.get('realizations_planned')} realizations")
        return (f"report written to {self.html} ({len(self.figures)} figures, "
                f"{len(self.tables)} tables; {done})"
                + (f"; {len(self.failures)} figure(s) failed" if self.failures else ""))


def figure_of(result: FigureArtists) -> Figure:
    """The Figure a figure function drew on: the one of its first axes.

    Parameters
    ----------
    result : FigureArtists
        What a figure function returns (``ReportFigure.render``); ``result["axes"]`` is the
        sequence of its Axes.

    Returns
    -------
    matplotlib.figure.Figure
        The Figure of ``result["axes"][0]``.
    """
    fig = result["axes"][0].figure
    assert isinstance(fig, Figure)
    return fig


CSS = """
body{font-family:"Liberation Sans",Arial,sans-serif;max-width:1180px;margin:1.5em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.6em;
border-bottom:1px solid #ccc}
.status{padding:.6em 1em;border-radius:4px;margin:1em 0;font-weight:bold}
.complete{background:#e6f4ea;border:1px solid #8bc79b}
.partial{background:#fff4e0;border:1px solid #e0b060}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right}
table.modes td{white-space:nowrap}table.modes th{font-weight:normal;font-size:.95em}
th{background:#f2f2f2}td:first-child,th:first-child{text-align:left}td.words{text-align:left}
tr.point-start td{border-top:2px solid #999}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.9em;color:#444}
.notes li{color:#7a4b00}footer{margin-top:2.5em;font-size:.85em;color:#555;
border-top:1px solid #ccc;padding-top:.6em}pre{font-size:.8em;background:#f7f7f7;
padding:.6em;overflow-x:auto}
"""


def make_out(out: Path) -> None:
    """Create the report's directories; UsageError (nothing created) if ``out`` cannot be one.

    Parameters
    ----------
    out : pathlib.Path
        The report directory; it and its ``figures/`` and ``tables/`` subdirectories are
        created if missing (with any missing parents).

    Raises
    ------
    UsageError
        If ``out`` exists and is not a directory, or cannot be created (the directories this
        call made are removed again).
    """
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


def css_width(fig: Figure) -> int:
    """CSS width of a figure on the page: 100 px per inch (the PNG has DPI per inch).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A drawn figure.

    Returns
    -------
    int
        Its width in CSS pixels, 100 per inch of figure width, rounded.
    """
    return int(round(fig.get_size_inches()[0] * 100))


#: Figures with more panels than this are saved as PNG only (e.g. 99 panels of a regime map).
SVG_MAX_AXES = 30


def save_png_svg(fig: Figure, stem: Path) -> tuple[bytes, Path, Path | None]:
    """Save a figure as ``stem.png`` (at DPI) and ``stem.svg`` with the PNG's layout (the
    SVG only up to :data:`SVG_MAX_AXES` panels: a grid of one panel per point of a large
    sweep would be a many-megabyte SVG, slow to write and to open).

    The figure's layout engine is switched off after the PNG is saved, so the SVG keeps the
    layout the PNG got.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A drawn figure.
    stem : pathlib.Path
        The files' path without suffix (e.g. ``out / "figures" / key``); its directory exists.

    Returns
    -------
    png : bytes
        The PNG file's content (for embedding in the page).
    png_path, svg_path : pathlib.Path (svg_path: or None)
        The files written (no SVG above :data:`SVG_MAX_AXES` panels).
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    png = buf.getvalue()
    png_path, svg_path = stem.with_suffix(".png"), stem.with_suffix(".svg")
    png_path.write_bytes(png)
    if sum(a.axison for a in fig.axes) > SVG_MAX_AXES:
        svg_path.unlink(missing_ok=True)  # not a stale one from an earlier report
        return png, png_path, None
    fig.set_layout_engine("none")  # keep the layout the PNG got; saves re-running it for SVG
    fig.savefig(svg_path, format="svg", dpi=DPI)  # dpi: of the rasterized (dense) layers
    return png, png_path, svg_path
