"""Mode shapes with flow (the paper's Figs 14, 16, 18): the modes tracked from u = 0 to just
below the ordered train's critical speed, recomputed from the stored disorder draws."""

from __future__ import annotations

from pipeline import results
from pipeline.report.figures.mode_shapes import fig_mode_shapes, shapes_data
from pipeline.report.registry import FigureContext, ReportFigure, has_flow


def _title(ctx: FigureContext) -> str:
    if ctx.point:
        return "Mode shapes with flow"
    return f"Mode shapes at u = {results.flow_speed(ctx.ds, ctx.point):g}"


def _caption(ctx: FigureContext) -> str:
    if ctx.point:
        return ("The same modes with flow, at each point's u just below its ordered train's "
                "critical speed (rounded down; the point's title gives it), recomputed from "
                "the stored disorder draws and tracked from u = 0 (the real part of the "
                "complex shape, cf. the paper's Figs 14, 16, 18); ordered dashed, a "
                "disordered realization solid." + ctx.grid_where)
    u = results.flow_speed(ctx.ds, ctx.point)
    return (f"The same modes with flow, at u = {u:g} "
            f"({u * results.kmh_per_u(ctx.ds):.0f} km/h; the ordered train's critical "
            "speed rounded down), recomputed from the stored disorder draws and tracked "
            "from u = 0 (crosses: disordered; open circles: ordered; the real part of "
            "the complex shape, cf. the paper's Figs 14, 16, 18)." + ctx.where)


FIGURE = ReportFigure(
    key="mode_shapes_flow",
    title=_title,
    caption=_caption,
    needs=("mode_shape", "ordered_mode_shape"),
    data=lambda ctx: shapes_data(ctx, None),
    draw=fig_mode_shapes,
    applies=has_flow,  # a model without flow: nothing to show
)

__all__ = ["FIGURE"]
