"""Study files: one validated path in, errors that name the key and the allowed range."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipeline.model.parameters import ParameterError
from pipeline.study import StudyError, load_study, resolve_study
from pipeline.study.definition.config import DistributedDisorder, LocalDisorder, Study

ROOT = Path(__file__).resolve().parents[1]
STUDIES = sorted((ROOT / "studies").glob("*.toml"))


def _error(data: dict) -> str:
    with pytest.raises(StudyError) as info:
        resolve_study(data)
    assert isinstance(info.value, ValueError)
    return str(info.value)


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_shipped_studies_validate(path: Path) -> None:
    rs = load_study(path)
    assert rs.name == path.stem
    assert isinstance(rs.study, Study)
    with pytest.raises(ValueError):  # frozen (pydantic ValidationError)
        rs.study.realizations = 5  # type: ignore[misc]
    random = any(isinstance(d, DistributedDisorder) for d in rs.study.disorder)
    if random:
        # demo and the length sweep (N up to 512) are sized to run in minutes
        assert rs.realizations >= 1000 or path.stem in ("demo", "leb_length_sweep")
    if rs.study.model.preset == "LEB" and rs.study.analyses.critical_speed is not None:
        assert rs.study.analyses.critical_speed.u_max > 15  # LEB flutters above u = 15


def test_paper_cases_are_all_shipped() -> None:
    names = {p.stem for p in STUDIES}
    for model in ("ltb", "leb"):
        for case in ("ordered", "local_kf_kb_car5", "local_kf_kb_car16", "local_mass_car5",
                     "distributed_mass", "distributed_kf_kb", "distributed_k_alpha"):
            assert f"{model}_{case}" in names
    assert "ltb_distributed_k_eta" in names
    kfkb = load_study(ROOT / "studies" / "ltb_distributed_kf_kb.toml").study
    assert kfkb.realizations >= 2000
    (entry,) = kfkb.disorder
    assert isinstance(entry, DistributedDisorder)
    assert entry.properties == ("k_f", "k_b")  # one shared draw
    assert (entry.distribution.low, entry.distribution.high) == (0.0, 0.1)  # type: ignore[union-attr]
    car16 = load_study(ROOT / "studies" / "ltb_local_kf_kb_car16.toml").study
    (local,) = car16.disorder
    assert isinstance(local, LocalDisorder)
    assert (local.car, local.factor, local.properties) == (16, 0.0, ("k_f", "k_b"))


def test_demo_study() -> None:
    rs = load_study(ROOT / "studies" / "demo.toml")
    an = rs.study.analyses
    assert rs.study.model.preset == "LTB"
    assert an.modal is not None and an.critical_speed is not None and an.loci is not None
    assert 0 < rs.n_loci <= 5
    assert rs.study.disorder[0].properties == ("k_f", "k_b")
    # weak (3 %) and strong (10 %) localization side by side, about the old 10 000 in all
    assert rs.sweep_dims == ("width",)
    assert [p.study.disorder[0].distribution.high  # type: ignore[union-attr]
            for p in rs.points] == [0.03, 0.1]
    assert len(rs.points) * rs.realizations == 10_000


def test_unknown_key_is_named_with_the_allowed_keys(study: Callable[..., dict[str, Any]]) -> None:
    msg = _error(study(analyses={"modal": {"n_modes": 4, "n_mode": 3}}))
    assert msg.startswith("analyses.modal.n_mode: unknown key")
    assert "n_modes" in msg
    bad = study()
    bad["disorder"][0]["distribution"]["hihg"] = 0.2
    msg = _error(bad)
    assert msg.startswith("disorder[0].distribution.hihg: unknown key")
    assert "high" in msg
    assert _error(study(colour="red")).startswith("colour: unknown key")


def test_range_errors_name_key_and_range(study: Callable[..., dict[str, Any]]) -> None:
    bad = study()
    bad["disorder"][0]["distribution"] = {"type": "uniform", "low": 0.2, "high": 0.1}
    assert _error(bad).startswith("disorder[0].distribution.high: must be >= low = 0.2")
    bad["disorder"][0]["distribution"] = {"type": "uniform", "low": -1.5, "high": 0.1}
    msg = _error(bad)
    assert msg.startswith("disorder[0].distribution.low: -1.5 can make k_f negative")
    assert "[-1, high]" in msg
    msg = _error(study(realizations=0))
    assert msg.startswith("realizations:") and "greater than or equal to 1" in msg
    msg = _error(study(analyses={"modal": {"n_modes": 40}}))
    assert msg.startswith("analyses.modal.n_modes: 40 outside the allowed range [1, 32]")
    msg = _error(study(analyses={"critical_speed": {"u_max": -1}}))
    assert msg.startswith("analyses.critical_speed.u_max:") and "greater than 0" in msg
    assert _error(study(seed=-3)).startswith("seed:")


def test_unbounded_or_negative_disorder_is_rejected_unless_truncated(
        study: Callable[..., dict[str, Any]]) -> None:
    bad = study()
    bad["disorder"][1]["distribution"] = {"type": "normal", "sigma": 0.05}
    msg = _error(bad)
    assert msg.startswith("disorder[1].distribution.type: 'normal' is unbounded and can make "
                          "mass negative")
    bad["disorder"][1]["distribution"] = {"type": "truncated_normal", "sigma": 0.05,
                                          "low": -1.0, "high": 1.0}
    assert _error(bad).startswith("disorder[1].distribution.low: -1 can make mass negative")
    bad["disorder"][1]["distribution"]["low"] = -0.5
    resolve_study(bad)  # explicit truncation above -1: accepted
    bad["disorder"][1]["distribution"] = {"type": "lognormal", "sigma": 0.1}
    resolve_study(bad)
    bad["disorder"][1]["distribution"] = {"type": "gauss", "sigma": 0.1}
    assert _error(bad).startswith("disorder[1].distribution.type: 'gauss' is not one of")


def test_local_disorder_checks(study: Callable[..., dict[str, Any]]) -> None:
    local = {"kind": "local", "properties": ["k_f", "k_b"], "car": 17, "factor": 0.0}
    assert _error(study(disorder=[local])).startswith(
        "disorder[0].car: 17 outside the allowed range [1, 16]")
    local = {"kind": "local", "properties": ["mass"], "car": 5, "factor": 0.0}
    msg = _error(study(disorder=[local]))
    assert msg.startswith("disorder[0].factor: mass needs a factor > 0")
    local = {"kind": "local", "properties": ["k_f"], "car": 5}
    assert _error(study(disorder=[local])).startswith("disorder[0].factor: give exactly one")
    local = {"kind": "local", "properties": ["k_f", "k_alpha"], "car": 5, "factor": 2.0}
    assert _error(study(disorder=[local])).startswith("disorder[0].properties: ['k_f', "
                                                      "'k_alpha'] mixes per-car")
    local = {"kind": "local", "properties": ["k_alpha"], "car": 5, "factor": 2.0}
    assert _error(study(disorder=[local])).startswith("disorder[0].coupler:")
    local = {"kind": "local", "properties": ["c_f"], "car": 5, "value": 0.1}
    assert _error(study(disorder=[local])).startswith(
        "disorder[0].value: c_f is 0 on car 5 of the ordered train")


def test_disorder_on_zero_or_unused_property_is_rejected(
        study: Callable[..., dict[str, Any]]) -> None:
    dampers = study(disorder=[{"kind": "distributed", "properties": ["c_f"],
                               "distribution": {"type": "uniform", "low": 0, "high": 0.1}}])
    assert _error(dampers).startswith("disorder[0].properties: c_f is 0 everywhere")
    dampers["model"] = {"preset": "LTB", "dimensionless": {"c_f": 0.01}}
    resolve_study(dampers)
    leb = study(model={"preset": "LEB"},
                disorder=[{"kind": "distributed", "properties": ["k_eta"],
                           "distribution": {"type": "uniform", "low": 0, "high": 0.1}}])
    assert _error(leb).startswith("disorder[0].properties: k_eta is not used with rigid joints")


def test_parameter_errors_are_study_errors_under_the_model_key(
        study: Callable[..., dict[str, Any]]) -> None:
    msg = _error(study(model={"preset": "LTB", "dimensionless": {"k_f": [1.0, 2.0]}}))
    assert msg.startswith("model.dimensionless.k_f: expected length 16")
    msg = _error(study(model={"preset": "LTB", "dimensionless": {"beta": 2.0}}))
    assert msg.startswith("model.dimensionless.beta:") and "[0, 1]" in msg
    msg = _error(study(model={"preset": "LTB", "si": {"tunnel_radius": 1.0}}))
    assert msg.startswith("model.si: tunnel_radius: must exceed car_radius")
    assert issubclass(StudyError, ValueError) and issubclass(ParameterError, ValueError)


def test_model_keys_are_the_models(study: Callable[..., dict[str, Any]]) -> None:
    msg = _error(study(model={"preset": "LTB", "dimensionless": {"k_z": 1.0}}))
    assert msg.startswith("model.dimensionless.k_z: unknown key (allowed: half_length, mass")
    msg = _error(study(model={"preset": "LEB", "si": {"car_lenght": 20.0}}))
    assert msg.startswith("model.si.car_lenght: unknown key (allowed: car_length")
    bad = study()
    bad["disorder"][0]["properties"] = ["k_z"]
    assert _error(bad).startswith("disorder[0].properties: 'k_z' is not a property of the LTB "
                                  "model (allowed: mass, inertia, k_f, k_b, c_f, c_b, k_eta")


def test_si_parameters_match_the_dimensionless_preset(study: Callable[..., dict[str, Any]]) -> None:
    si = resolve_study(study(model={"preset": "LTB", "si": {"k_eta": 9800.0,
                                                              "k_alpha": 3.0e7}}))
    dimless = resolve_study(study())
    assert si.points[0].base.as_dict() == dimless.points[0].base.as_dict()
    stiff = resolve_study(study(model={"preset": "LTB", "si": {"k_eta": 19600.0}}))
    assert stiff.points[0].base.k_eta[0] == pytest.approx(2 * 0.027762, rel=1e-4)


def test_identity_ignores_name_description_and_block_size(
        study: Callable[..., dict[str, Any]]) -> None:
    a = resolve_study(study())
    b = resolve_study(study(name="other", description="renamed", run={"block_size": 7}))
    assert a.study_hash == b.study_hash
    assert resolve_study(study(seed=1)).study_hash != a.study_hash
    assert resolve_study(study(realizations=199)).study_hash != a.study_hash


def test_sweep_expansion_and_point_validation(study: Callable[..., dict[str, Any]]) -> None:
    data = study(sweep=[
        {"name": "strength", "path": "disorder[0].distribution.high", "values": [0.05, 0.2]},
        {"name": "k_eta", "path": "model.dimensionless.k_eta", "values": [0.01, 0.1, 1.0]},
    ])
    rs = resolve_study(data)
    assert rs.sweep_dims == ("strength", "k_eta") and rs.sweep_shape == (2, 3)
    assert [p.position for p in rs.points][:4] == [(0, 0), (0, 1), (0, 2), (1, 0)]
    p = rs.points[4]
    assert p.study.disorder[0].distribution.high == 0.2  # type: ignore[union-attr]
    assert p.base.k_eta[0] == 0.1
    bad = study(sweep=[{"name": "strength", "path": "disorder[0].distribution.high",
                        "values": [0.1, -0.5]}])
    msg = _error(bad)
    assert msg.startswith("disorder[0].distribution.high: must be >= low = 0")
    assert "at sweep point strength=-0.5" in msg
    msg = _error(study(sweep=[{"name": "n", "path": "realizations", "values": [1, 2]}]))
    assert msg.startswith("sweep[0].path: 'realizations' cannot be swept")
    msg = _error(study(sweep=[{"name": "car", "path": "disorder[0].car", "values": [1]}]))
    assert msg.startswith("sweep[0].name: 'car' is reserved")


def test_toml_errors(tmp_path: Path, study: Callable[..., dict[str, Any]],
                     write_study: Callable[..., Path]) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("realizations = [\n")
    with pytest.raises(StudyError, match="not valid TOML"):
        load_study(path)
    with pytest.raises(StudyError, match="study file not found"):
        load_study(tmp_path / "missing.toml")
    good = write_study(study())
    assert tomllib.loads(good.read_text())["realizations"] == 200
    assert load_study(good).realizations == 200
