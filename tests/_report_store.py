"""Small real study stores for the report tests, run through the engine (pipeline.study)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from pipeline.study import (
    BlockTask,
    PointTask,
    compute_block,
    compute_point,
    resolve_study,
    run_study,
)
from pipeline.study.engine import prepare_store

#: 12 cars (the ordered 12-car LTB train flutters at u = 10.6 in mode 1), k_f = k_b disorder
#: uniform on [0, 0.1] per car (the paper's distributed imperfection), 4 modes.
SMALL: dict[str, Any] = {
    "name": "report-small",
    "description": "k_f, k_b uniform [0, 0.1], 12-car LTB (report tests)",
    "realizations": 8,
    "seed": 11,
    "model": {"preset": "LTB", "n_cars": 12},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4},
                 "critical_speed": {"u_max": 12.0},
                 "loci": {"u_max": 12.0, "n_u": 49, "realizations": 2}},
    "run": {"block_size": 2},
}

#: Two sweep dims (disorder width x coupler shear stiffness), modes only: the regime map.
SWEEP: dict[str, Any] = {
    "name": "report-sweep",
    "realizations": 6,
    "seed": 5,
    "model": {"preset": "LTB", "n_cars": 10},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}},
    "sweep": [
        {"name": "width", "path": "disorder[0].distribution.high", "values": [0.01, 0.1, 0.3],
         "description": "upper bound of the k_f, k_b imperfection"},
        {"name": "k_eta", "path": "model.dimensionless.k_eta", "values": [0.01, 0.03, 0.3],
         "description": "coupler shear stiffness k_eta / k0"},
    ],
    "run": {"block_size": 3},
}


def study(base: dict[str, Any], **changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(base)
    out.update(changes)
    return out


def run_store(spec: dict[str, Any], path: Path) -> Path:
    """Run the whole study in this process (no Dask) into ``path``."""
    run_study(resolve_study(spec), path, workers=0, overwrite=True, progress=False)
    return path


def partial_store(spec: dict[str, Any], path: Path, blocks: int) -> Path:
    """A store as an interrupted run leaves it: reference tasks and only the first ``blocks``
    blocks of every grid point written (the rest still the template's fill values)."""
    rs = resolve_study(spec)
    measures = True
    writer = prepare_store(rs, path, overwrite=True, measures=measures)
    fields = rs.factor_fields
    for p in rs.points:
        writer.write_point(p, compute_point(PointTask(p, rs.seed, fields, rs.n_loci, measures)))
        for b in range(blocks):
            start, stop = rs.block_range(b)
            writer.write_block(p, b, compute_block(
                BlockTask(p, rs.seed, b, start, stop, fields, measures)))
    return path
