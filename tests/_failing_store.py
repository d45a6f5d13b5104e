"""A small study store in which one realization's critical-speed search really fails."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.dynamics import stability
from pipeline.dynamics.search import SearchOptions, as_arrays, search_parts
from pipeline.model import MatrixParts
from pipeline.study import resolve_study, run_study

#: 6 realizations of a 4-car LTB train, all fluttering below u_max (as in test_faults.py).
SMALL: dict[str, Any] = {
    "name": "failing",
    "realizations": 6,
    "seed": 99,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}, "critical_speed": {"u_max": 15.0}},
    "run": {"block_size": 6},
}
FAILED_MEMBER = 1


def fail_one_search(monkeypatch: pytest.MonkeyPatch) -> None:
    """Realization FAILED_MEMBER of every block is searched with a budget of 3 solves: a
    genuine failed search (SearchFlag.BRACKET), the others as usual."""
    real = stability.critical_speeds_batch

    def batch(parts: MatrixParts, u_max: float = 15.0, **kw: Any) -> dict[str, np.ndarray]:
        res = {k: np.array(v, copy=True) for k, v in real(parts, u_max, **kw).items()}
        i = FAILED_MEMBER
        if parts.M.shape[0] > i:  # not the ordered train
            one = MatrixParts(*(x[i:i + 1] for x in (parts.M, parts.C0, parts.C1, parts.K0,
                                                     parts.K2)))
            failed = as_arrays(search_parts(one, u_max, options=SearchOptions(max_solves=3)))
            for k in res:
                res[k][i] = failed[k][0]
        return res

    monkeypatch.setattr(stability, "critical_speeds_batch", batch)


def failing_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **changes: Any) -> Path:
    """Run SMALL (with ``changes``) in this process, one search failing; the store's path."""
    fail_one_search(monkeypatch)
    data = copy.deepcopy(SMALL)
    data.update(changes)
    store = tmp_path / "failing.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    return store
