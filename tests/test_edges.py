"""Issue 12, "answers that read as right but are not": each case of the issue, exactly.

6. the participation ratio of an all-zero mode is NaN without a warning.
"""

from __future__ import annotations

import warnings
from functools import cache
from typing import Any

import numpy as np
import pytest

from pipeline.localization.measures import participation_ratio
from pipeline.model import MatrixParts, TrainBatch, TrainParameters, solver_parts
from pipeline.study import resolve_study
from pipeline.study.disorder import member_parameters

U_LEB = 16.2066670  # the exact (rigid-joint) LEB train's flutter onset, mode 1
U_LTB = 9.0400527  # the paper's LTB train, mode 1

#: The study of issue 12, item 3 (120,000 realizations; only single ones are computed here).
ISSUE_STUDY: dict[str, Any] = {
    "name": "issue12_item3", "realizations": 120000, "seed": 777123,
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 2}, "critical_speed": {"u_max": 15.0}},
    "run": {"block_size": 2000},
}


@cache
def _issue_study() -> Any:
    return resolve_study(ISSUE_STUDY)


def _realization(r: int) -> TrainParameters:
    rs = _issue_study()
    p = rs.points[0]
    return member_parameters(p.study, p.base, rs.seed, p.index, r)


def _parts(p: TrainParameters | list[TrainParameters]) -> MatrixParts:
    batch = TrainBatch.stack(p) if isinstance(p, list) else TrainBatch.from_parameters(p)
    return solver_parts(batch)[0]


def _leb_penalty(k_eta: float | None = None) -> TrainParameters:
    p = TrainParameters.paper("LEB", rigid_joints=False)
    return p if k_eta is None else p.replace(k_eta=np.full_like(p.k_eta, k_eta))


# ---------------------------------------------------------------- 6. participation ratio
def test_participation_ratio_of_a_zero_mode_is_nan_without_a_warning() -> None:
    a = np.ones((3, 16))
    a[1] = 0.0
    a[2, 1:] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pr = participation_ratio(a)
        assert np.isnan(participation_ratio(np.zeros(16)))
        # PR does not depend on the amplitudes' scale, even where their squares underflow
        assert participation_ratio(np.full(16, 1e-200)) == 1.0
        assert participation_ratio(np.full(16, 1e200)) == 1.0
    assert pr[0] == 1.0 and np.isnan(pr[1]) and pr[2] == pytest.approx(1 / 16)
