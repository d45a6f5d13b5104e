"""The per-block kernel against direct calls of the solvers, and the paper's ordered train."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from pipeline.codes import InstabilityKind
from pipeline.dynamics import critical_speed, modal_analysis
from pipeline.dynamics.stability import eigenvalue_loci
from pipeline.model import TrainParameters
from pipeline.study import BlockTask, PointTask, compute_block, compute_point, resolve_study
from pipeline.study.definition.disorder import member_parameters
from pipeline.study.store.schema import branch_labels


def test_block_matches_direct_solves(study: Callable[..., dict[str, Any]]) -> None:
    data = study(realizations=12)
    rs = resolve_study(data)
    p = rs.points[0]
    measures = True
    out = compute_block(BlockTask(p, rs.seed, 1, 5, 9, rs.factor_fields, measures))
    assert out["frequency"].shape == (4, 6)
    assert out["mode_shape"].shape == (4, 6, 16, 2)
    assert out["solver_flag"].tolist() == [0, 0, 0, 0]
    for b, r in enumerate(range(5, 9)):
        member = member_parameters(p.study, p.base, rs.seed, 0, r)
        modal = modal_analysis(member, 6)
        np.testing.assert_allclose(out["frequency"][b], modal.omega, rtol=1e-12)
        np.testing.assert_allclose(out["mode_shape"][b], modal.end_displacements, atol=1e-10)
        cs = critical_speed(member, 8.8)
        assert out["instability_kind"][b] == InstabilityKind[cs.kind.upper()]
        assert out["instability_mode"][b] == cs.mode
        assert out["n_solves"][b] > 0  # the batched search may spend other solves
        if cs.kind == "none":
            assert math.isnan(out["critical_speed"][b])
        else:
            assert out["critical_speed"][b] == pytest.approx(cs.u, abs=1e-8)
            kmh = member.u_to_kmh(cs.u)
            assert out["critical_speed_kmh"][b] == pytest.approx(float(kmh))
    if measures:
        pr = out["participation_ratio"]
        assert pr.shape == (4, 6) and np.all((pr > 0) & (pr <= 1))
        assert set(np.unique(out["localization_class"])) <= {0, 1, 2}


def test_ordered_ltb_reference_reproduces_the_paper(study: Callable[..., dict[str, Any]]) -> None:
    data = study(disorder=[], realizations=1,
                 analyses={"modal": {"n_modes": 3},
                           "critical_speed": {"u_max": 9.2},
                           "loci": {"u_max": 1.0, "n_u": 5, "realizations": 1}})
    rs = resolve_study(data)
    out = compute_point(PointTask(rs.points[0], rs.seed, (), 1, False))
    # docs/model.md / the paper: lowest frequencies cluster at 0.374; flutter in mode 1 at u = 9.04
    np.testing.assert_allclose(out["ordered_frequency"], [0.37403, 0.37411, 0.37435],
                               atol=2e-5)
    assert out["ordered_critical_speed"] == pytest.approx(9.04, abs=0.005)
    assert out["ordered_instability_kind"] == 1 and out["ordered_instability_mode"] == 1
    assert out["ordered_onset_frequency"] == pytest.approx(0.370, abs=0.002)
    re_, im = out["ordered_loci_eigenvalue_real"], out["ordered_loci_eigenvalue_imag"]
    assert re_.shape == (5, 64)
    br = eigenvalue_loci(TrainParameters.paper("LTB", 16), np.linspace(0, 1.0, 5))
    mode, sign = branch_labels(32)
    for col in (0, 1, 5, 63):
        src = np.flatnonzero((br.mode == mode[col]) & (br.sign == sign[col]))[0]
        np.testing.assert_array_equal(re_[:, col] + 1j * im[:, col], br.eigenvalues[:, src])
    assert np.all(im[0, 0::2] >= 0) and np.all(im[0, 1::2] <= 0)
    # no disorder: the only realization equals the ordered train
    np.testing.assert_array_equal(out["loci_eigenvalue_real"][0], re_)


def test_leb_uses_rigid_joints(study: Callable[..., dict[str, Any]]) -> None:
    data = study(model={"preset": "LEB"}, disorder=[], realizations=1,
                 analyses={"modal": {"n_modes": 17}})
    rs = resolve_study(data)
    assert rs.n_dof == 17
    out = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, 1, (), False))
    ref = modal_analysis(TrainParameters.paper("LEB", 16), 17)
    np.testing.assert_allclose(out["frequency"][0], ref.omega, rtol=1e-12)
