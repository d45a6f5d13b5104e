"""The store schema declares every variable once: the kernel's results, the guards' groups,
the measures registry and the stored CF attrs all agree with it."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.codes import InstabilityKind, SolverFlag
from pipeline.localization import MEASURES
from pipeline.study import BlockTask, PointTask, compute_block, compute_point, resolve_study
from pipeline.study.running import guards
from pipeline.study.running.kernel import TIMING_KEYS, run_task
from pipeline.study.store.layout import SEARCH_NAME, variable_specs
from pipeline.study.store.schema import (
    INVALIDATED,
    KIND_ATTRS,
    MEASURE_KEYS,
    SOLVER_FLAG_ATTRS,
    VARIABLES,
    Nan,
    measure_spec,
)

#: 4-car LTB, every analysis: modes, measures, critical speed and the loci of one realization.
STUDY = {
    "name": "schema",
    "realizations": 3,
    "seed": 2,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}},
                 {"kind": "distributed", "properties": ["k_alpha"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}, "critical_speed": {"u_max": 14.0},
                 "loci": {"u_max": 1.0, "n_u": 3, "realizations": 1}},
    "stopping": {"statistic": "frequency_mean", "mode": 1, "target": 0.1, "check_every": 3},
    "run": {"block_size": 3},
}
#: block variables of the critical-speed analysis that no flag invalidates, and why
KEPT_WHEN_INVALID = {"n_solves": "the solves were spent whatever their outcome"}


@pytest.fixture(scope="module")
def results() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    rs = resolve_study(STUDY)
    p = rs.points[0]
    block = run_task(BlockTask(p, rs.seed, 0, 0, 3, rs.factor_fields, True))
    point = compute_point(PointTask(p, rs.seed, rs.factor_fields, rs.n_loci, True))
    return block, point, variable_specs(rs, True)


def test_every_variable_a_task_returns_has_a_spec(results) -> None:
    block, point, specs = results
    returned = set(block) - set(TIMING_KEYS)
    assert returned == {n for n, s in specs.items() if s.group == "block"}
    assert set(point) == {n for n, s in specs.items() if s.group == "point"}
    for name in returned:
        spec = specs[name]
        assert block[name].shape == (3,) + tuple(
            {"mode": 3, "car": 4, "coupler": 3, "end": 2}[d] for d in spec.dims[1:]), name
        assert np.can_cast(block[name].dtype, spec.dtype, "same_kind"), name


def test_guard_groups_cover_every_modal_and_stability_variable() -> None:
    for name, spec in VARIABLES.items():
        if spec.group != "block":
            continue
        if spec.needs in ("modal", "measures"):
            assert spec.invalidated_by is SolverFlag.MODAL_INVALID, name
            assert name in guards.MODAL_VARIABLES, name
        elif spec.needs == "critical_speed" and name not in KEPT_WHEN_INVALID:
            assert spec.invalidated_by is SolverFlag.STABILITY_INVALID, name
            assert name in guards.STABILITY_VARIABLES, name
        else:
            assert spec.invalidated_by is None, name
    grouped = [n for names in INVALIDATED.values() for n in names]
    assert len(grouped) == len(set(grouped))  # one group per variable
    assert set(guards.MODAL_VARIABLES) | set(guards.STABILITY_VARIABLES) == set(grouped)


def test_stored_measures_come_from_the_registry() -> None:
    stored = [m for m in MEASURES.values() if m.stored]
    assert list(MEASURE_KEYS) == [m.name for m in stored]
    for m in stored:
        assert VARIABLES[m.name] == measure_spec(m)
        assert m.name in guards.MODAL_VARIABLES
    assert "gamma_n" in MEASURES and "gamma_n" not in VARIABLES  # derived, not stored
    assert VARIABLES["localization_length"].nan is Nan.FLAT
    for name in ("critical_speed", "critical_speed_kmh", "onset_frequency"):
        assert VARIABLES[name].nan is Nan.STABLE


def test_invalidated_values_are_the_fill_values(results) -> None:
    block, _, specs = results
    flag = np.array([SolverFlag.MODAL_INVALID, SolverFlag.STABILITY_INVALID, 0], np.int8)
    out = guards.invalidate(dict(block), flag)
    for bit, names in INVALIDATED.items():
        for name in names:
            rows = (flag & bit) != 0
            if name == "instability_kind":  # issue 12: invalid is "failed" (3), not "none"
                assert np.all(out[name][rows] == InstabilityKind.FAILED)
            else:
                assert specs[name].is_blank(out[name][rows]), name
            np.testing.assert_array_equal(out[name][~rows], block[name][~rows])


def test_stored_code_attrs() -> None:
    # issue 12: a failed (or invalidated) critical speed has its own code, never "none"
    assert KIND_ATTRS == {"flag_values": [0, 1, 2, 3],
                          "flag_meanings": "none flutter divergence failed"}
    kind = VARIABLES["instability_kind"]
    assert kind.invalid == InstabilityKind.FAILED and kind.fill == 0  # 0: not written
    assert VARIABLES["localization_class"].attrs == {
        "flag_values": [0, 1, 2], "flag_meanings": "extended weak strong"}
    assert SOLVER_FLAG_ATTRS["flag_masks"] == [1, 2, 4, 8, 16, 32, 64]
    assert SOLVER_FLAG_ATTRS["flag_meanings"] == (
        "modal_invalid stability_invalid modal_residual ill_conditioned onset_inconsistent "
        "search_failed mode_ambiguous")
    assert list(SOLVER_FLAG_ATTRS) == ["flag_masks", "flag_meanings", "comment"]


def test_a_block_with_every_analysis_is_clean(results) -> None:
    block, _, _ = results
    assert block["solver_flag"].tolist() == [0, 0, 0]
    rs = resolve_study(STUDY)
    again = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, 3, rs.factor_fields, True))
    for name, arr in again.items():  # run_task adds only the timing
        np.testing.assert_array_equal(arr, block[name])


def test_the_stored_search_label_is_kept() -> None:
    """Stores written before the solvers moved to pipeline.dynamics say this; resume compares."""
    assert SEARCH_NAME == "pipeline.stability.critical_speeds_batch"
