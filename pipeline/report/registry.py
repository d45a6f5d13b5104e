"""How a report figure declares itself: :class:`ReportFigure` (key, title, caption, what it
needs from the store, where its data comes from, how it is drawn) and the
:class:`FigureContext` every declaration reads. One file per figure in
:mod:`pipeline.report.figures` holds one declaration; the package's ``REPORT_FIGURES`` lists
them in page order and :func:`pipeline.report.build_report` iterates it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeAlias, TypedDict

import pandas as pd
import xarray as xr

from pipeline import results
from pipeline.report._common import FigureArtists, need
from pipeline.results.dataset import Completion
from pipeline.results.points import Point


@dataclass(frozen=True)
class FigureContext:
    """What a report's figures are built from.

    Parameters
    ----------
    ds : xarray.Dataset
        The store (``pipeline.results.open_store``, lazy).
    summary : xarray.Dataset
        ``pipeline.results.summarize(ds)``, computed.
    point : Point
        The sweep point per-point figures show (``pipeline.results.default_point``).
    chain : bool
        Whether the infinite chain is run (``build_report(chain=False)`` leaves it out).
    """

    ds: xr.Dataset
    summary: xr.Dataset
    point: Point = field(default_factory=dict)
    chain: bool = True

    @property
    def points(self) -> list[Point]:
        """Every sweep point, C order ([{}] without a sweep): what per-point figures show."""
        return list(results.sweep_points(self.ds))

    @property
    def where(self) -> str:
        """The caption's sentence on the sweep points of a figure coloured by the first
        sweep dim, one panel per value of the others ('' without a sweep)."""
        dims = list(results.point_dims(self.ds))
        if not dims:
            return ""
        text = (f" Every sweep point: one colour per value of {dims[0]} "
                f"({results.sweep_label(self.ds, dims[0])})")
        if len(dims) > 1:
            text += ", one panel per value of " + " × ".join(dims[1:])
        return text + "."

    @property
    def grid_where(self) -> str:
        """The caption's sentence of a figure with one panel per sweep point ('' without a
        sweep)."""
        dims = list(results.point_dims(self.ds))
        if not dims:
            return ""
        if len(dims) == 1:
            return (f" One panel per sweep point, by {dims[0]} "
                    f"({results.sweep_label(self.ds, dims[0])}).")
        return (f" One panel per sweep point, a table by {dims[0]} and "
                + " × ".join(dims[1:]) + " (each panel titled with its point).")


Text = str | Callable[[FigureContext], str]


class RareCompletion(TypedDict):
    """How far a rare-event store got (:func:`pipeline.report.rare.rare_page`)."""

    complete: bool
    levels_done: int
    progress: str


#: How complete a store is: a plain study's :func:`pipeline.results.completion`, or a
#: rare-event study's levels.
StoreCompletion: TypeAlias = "Completion | RareCompletion"


@dataclass(frozen=True)
class Page:
    """A store kind's content of the report's page (:func:`pipeline.report.build_report`
    writes its tables, draws the figures of its ``kind`` and calls ``html``).

    Parameters
    ----------
    kind : str
        The figures' ``store_kind``: "study" or "rare_event".
    completion : Completion or RareCompletion
        How complete the store is (realization counts, or the ``progress`` text).
    tables : dict[str, pandas.DataFrame]
        name -> table, written to ``tables/<name>.csv``.
    context : FigureContext
        What the figures are built from.
    html : callable
        ``html(figure_blocks, notes)``: the whole page.
    """

    kind: str
    completion: StoreCompletion
    tables: dict[str, pd.DataFrame]
    context: FigureContext
    html: Callable[[list[str], list[str]], str]


def _always(ctx: FigureContext) -> bool:
    return True


@dataclass(frozen=True)
class ReportFigure:
    """One figure of the report.

    Parameters
    ----------
    key : str
        File stem under ``figures/`` and the HTML anchor.
    title, caption : str or callable
        Text, or a function of the :class:`FigureContext` giving it.
    data : callable
        ``data(ctx)``: the Dataset ``draw`` takes, from :mod:`pipeline.results` (the store
        itself for figures that only read it). Raises ``pipeline.results.DataUnavailable`` (or
        :class:`~pipeline.report.FigureUnavailable`) with the reason the figure is left out.
    draw : callable
        ``draw(data)``: draws on new axes, returns the dict of the axes and artists
        (:class:`~pipeline.report._common.FigureArtists`).
    needs : tuple of str
        Store variables the figure needs; without them it is left out with a note.
    applies : callable
        ``applies(ctx)``: False when the figure is not part of this store's report at all
        (no note; e.g. sweep maps of a store without a sweep).
    store_kind : str
        The stores whose report has the figure: "study" (plain studies) or "rare_event".
    """

    key: str
    title: Text
    caption: Text
    data: Callable[[FigureContext], xr.Dataset]
    draw: Callable[[xr.Dataset], FigureArtists]
    needs: tuple[str, ...] = ()
    applies: Callable[[FigureContext], bool] = _always
    store_kind: str = "study"

    def title_for(self, ctx: FigureContext) -> str:
        """The title in this report.

        Parameters
        ----------
        ctx : FigureContext
            The report's context.

        Returns
        -------
        str
            ``title``, or ``title(ctx)`` when it is a callable.
        """
        return self.title if isinstance(self.title, str) else self.title(ctx)

    def caption_for(self, ctx: FigureContext) -> str:
        """The caption in this report.

        Parameters
        ----------
        ctx : FigureContext
            The report's context.

        Returns
        -------
        str
            ``caption``, or ``caption(ctx)`` when it is a callable.
        """
        return self.caption if isinstance(self.caption, str) else self.caption(ctx)

    def render(self, ctx: FigureContext) -> FigureArtists:
        """Check the store, get the data, draw; returns what ``draw`` returns.

        Parameters
        ----------
        ctx : FigureContext
            The report's context.

        Returns
        -------
        FigureArtists
            The axes and artists ``draw`` returns.

        Raises
        ------
        FigureUnavailable
            If the store lacks a variable of ``needs`` (or the data function says so).
        pipeline.results.DataUnavailable
            If the data the figure needs cannot be derived from the store.
        """
        need(ctx.ds, *self.needs)
        return self.draw(self.data(ctx))


def has_flow(ctx: FigureContext) -> bool:
    """Whether the store's model has flow (figures of u > 0 apply only then).

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    bool
        ``has_flow`` of the store's model.
    """
    return results.store_model(ctx.ds).has_flow


def store_data(ctx: FigureContext) -> xr.Dataset:
    """The data of figures that draw straight from the store.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    xarray.Dataset
        ``ctx.ds``.
    """
    return ctx.ds


def summary_data(ctx: FigureContext) -> xr.Dataset:
    """The data of figures that draw the ensemble summary.

    Parameters
    ----------
    ctx : FigureContext
        The report's context.

    Returns
    -------
    xarray.Dataset
        ``ctx.summary``.
    """
    return ctx.summary


__all__ = ["Page", "FigureContext", "RareCompletion", "ReportFigure", "StoreCompletion",
           "has_flow", "store_data", "summary_data"]
