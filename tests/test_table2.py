"""Table 2 of the paper (mode localization at u = 0) from the localization criterion.

A cell is "ML" when, in at least half of its realizations, at least one of the lowest three
modes is strongly localized (:func:`pipeline.localization.localization_class`: gamma N >= 8 or
PR <= 0.15); "no" otherwise. Distributed cells: 200 realizations, delta uniform on [0, 0.1]
per car (per coupler), k_f and k_b of a car sharing one draw, mass disorder scaling J. Local
cells: k_f = k_b = 0 on car 5 or on car 16; mass doubled (with J) on car 5 or on car 16.
LEB: ``TrainParameters.paper("LEB")`` (exact rigid joints; k_eta plays no part).

Fractions found (seed 2010, 200 realizations): LTB m and k_f,k_b distributed 1.00; LTB
k_alpha / k_eta distributed 0.00; LEB m and k_f,k_b distributed ~0.01 (with weakly localized
modes in ~95 %); LEB k_alpha 0.00; every local cell 1 (mode 1 has gamma N 15-23).
"""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from pipeline.dynamics import modal_analysis
from pipeline.localization import STRONG, WEAK, mode_measures
from pipeline.model import TrainBatch, TrainParameters, assemble

N_REALIZATIONS = 200


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


def _batch(model: str, case: str, n: int, rng: np.random.Generator) -> TrainBatch:
    base = TrainParameters.paper(model)
    N = base.n_cars
    a = {k: np.repeat(np.asarray(getattr(base, k), dtype=float)[None], n, axis=0)
         for k in TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS}
    kind, _, where = case.partition("@")
    if kind == "m_local":
        car = int(where) - 1
        a["mass"][:, car] *= 2.0
        a["inertia"][:, car] *= 2.0
    elif kind == "k_local":
        car = int(where) - 1
        a["k_f"][:, car] = 0.0
        a["k_b"][:, car] = 0.0
    elif kind == "m_distr":
        d = 1 + rng.uniform(0.0, 0.1, (n, N))
        a["mass"] *= d
        a["inertia"] *= d
    elif kind == "k_distr":
        d = 1 + rng.uniform(0.0, 0.1, (n, N))
        a["k_f"] *= d
        a["k_b"] *= d
    elif kind in ("ka_distr", "ke_distr"):
        name = "k_alpha" if kind == "ka_distr" else "k_eta"
        a[name] *= 1 + rng.uniform(0.0, 0.1, (n, N - 1))
    else:
        raise ValueError(case)
    return TrainBatch(base, a)


def table2_fractions(model: str, case: str, n: int = N_REALIZATIONS, seed: int = 2010
                     ) -> dict[str, np.ndarray]:
    """Per realization: any of the lowest three modes strong / weak, and the measures."""
    rng = np.random.default_rng(seed)
    local = "local" in case
    batch = _batch(model, case, 1 if local else n, rng)
    ref = modal_analysis(TrainParameters.paper(model), 3)
    res = modal_analysis(batch, 3)
    out = mode_measures(res.end_displacements, res.shapes, assemble(batch).M, ref.shapes)
    cls = out["localization_class"]
    out["any_strong"] = np.any(cls == STRONG, axis=-1)
    out["any_weak_only"] = np.any(cls == WEAK, axis=-1) & ~out["any_strong"]
    return out


TABLE2 = [
    # (model, case, paper's cell)
    ("LTB", "m_local@5", "ML"),
    ("LTB", "m_local@16", "ML"),
    ("LTB", "m_distr", "ML"),
    ("LTB", "k_local@5", "ML"),
    ("LTB", "k_local@16", "ML"),
    ("LTB", "k_distr", "ML"),
    ("LTB", "ka_distr", "no"),
    ("LTB", "ke_distr", "no"),
    ("LEB", "m_local@5", "ML"),
    ("LEB", "m_local@16", "ML"),
    ("LEB", "m_distr", "no"),
    ("LEB", "k_local@5", "ML"),
    ("LEB", "k_local@16", "ML"),
    ("LEB", "k_distr", "no"),
    ("LEB", "ka_distr", "no"),
]


@pytest.mark.parametrize(("model", "case", "paper"), TABLE2)
def test_table2_cell(model: str, case: str, paper: str) -> None:
    out = table2_fractions(model, case)
    p_strong = float(np.mean(out["any_strong"]))
    ours = "ML" if p_strong >= 0.5 else "no"
    assert ours == paper, f"{model} {case}: P(strong in modes 1-3) = {p_strong:.3f}"
    # the criterion is not borderline: every cell is far from the 50 % line
    assert p_strong >= 0.95 if paper == "ML" else p_strong <= 0.05
    if "local" in case:
        # the local defect traps mode 1 at (or next to) the defective car
        car = int(case.partition("@")[2])
        assert abs(int(out["peak_car"][0, 0]) - car) <= 1
        assert out["gamma_n"][0, 0] >= 15
    elif model == "LEB" and case in ("m_distr", "k_distr"):
        # the paper's "weak only": reshaped (MAC < 0.9) but extended modes in most trains
        assert float(np.mean(out["any_weak_only"])) >= 0.9
    elif case in ("ka_distr", "ke_distr"):
        # coupler disorder leaves the modes as they were: extended and MAC ~ 1
        assert np.all(out["mac"] > 0.99)
        assert np.all(out["gamma_n"] < 0.1)
