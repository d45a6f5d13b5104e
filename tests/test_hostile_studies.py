"""Hostile study files (issue 26) and the warnings that save a day (issue 23).

Any byte string given to ``pipeline validate`` ends in exit status 2 and one line on stderr,
or in the valid line (exit 0, warnings one line each): property-based tests (hypothesis, a
fixed seed) feed it arbitrary bytes, generated TOML and mutations of every shipped study, in
this process for speed; a few subprocesses check the exit status and the single line. A
2000-point ``model.n_cars`` sweep validates in well under 2 s with its size, store bytes and
run time; ``run`` refuses a study beyond ``[run] max_realizations`` without ``--yes``; a
``u_max`` below the ordered train's first onset is named with the onset.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.cli import EXIT_INVALID, EXIT_OK, main
from pipeline.model import MODELS
from pipeline.study import load_study, resolve_study
from pipeline.study.definition.resolve import canonical_json, parameters_json
from pipeline.study.running import preflight

ROOT = Path(__file__).resolve().parents[1]
#: the onset check's budget as shipped (the property tests lower it)
BUDGET = preflight.ONSET_BUDGET_SECONDS
SHIPPED = sorted((ROOT / "studies").glob("*.toml")) + sorted(
    (ROOT / "studies" / "table2").glob("*.toml"))
def hostile(examples: int) -> settings:
    """Hypothesis settings: a fixed seed (derandomize, no example database), no deadline."""
    return settings(max_examples=examples, derandomize=True, database=None, deadline=None,
                    print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


# ------------------------------------------------------------------ helpers
def _validate(path: Path) -> tuple[int, str, str]:
    """``pipeline validate PATH`` in this process: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["validate", str(path)])
    return code, out.getvalue(), err.getvalue()


def _check_outcome(code: int, out: str, err: str) -> None:
    """Exit 2 with exactly one error line, or the valid line with warnings of one line."""
    lines = err.splitlines()
    if code == EXIT_INVALID:
        assert len(lines) == 1 and lines[0].startswith("pipeline: error: "), err
        assert out == ""
        return
    assert code == EXIT_OK, (code, err)
    assert ": valid" in out.splitlines()[0]
    assert all(line.startswith("pipeline: warning: ") for line in lines), err


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _toml_doc(data: dict[str, Any]) -> str:
    """TOML of a dict, every table inline (any value the strategies make)."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in data.items())


#: the keys of the study schema, so that generated tables reach the deeper checks
KEYS = ["name", "description", "model", "preset", "n_cars", "rigid_joints", "si",
        "dimensionless", "disorder", "kind", "properties", "distribution", "type", "low",
        "high", "mean", "std", "car", "coupler", "factor", "value", "realizations", "seed",
        "analyses", "modal", "n_modes", "critical_speed", "u_max", "loci", "n_u", "sweep",
        "path", "values", "stopping", "statistic", "target", "mode", "rare_event",
        "threshold", "samples_per_level", "max_levels", "run", "block_size",
        "max_realizations", "k_f", "k_b", "mass", "k_alpha", "k_eta", "mu", "beta"]
SCALARS = st.one_of(
    st.sampled_from([math.inf, -math.inf, math.nan, 0, -1, 2**64, 1e-300]),
    st.booleans(),
    st.integers(min_value=-2**70, max_value=2**70),
    st.sampled_from([0, 1, 2, 3, 4, 16, 96, 97, 512, 10_000, 10_001, 2**63, -1]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 0.1, -1.0, 1e308, 15.0, 1000.0]),
    st.text(max_size=12),
    st.sampled_from(["LTB", "LEB", "chain", "uniform", "normal", "truncated_normal",
                     "distributed", "local", "model.n_cars", "disorder[0].distribution.high",
                     "critical_speed_mean", "k_f", "mass"]),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)),
    max_leaves=20)


def _paths(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _get(data: Any, path: tuple[Any, ...]) -> Any:
    for part in path:
        data = data[part]
    return data


def _mutate(data: dict[str, Any], path: tuple[Any, ...], how: str, value: Any) -> None:
    parent: Any = data
    for part in path[:-1]:
        parent = parent[part]
    last = path[-1]
    if how == "delete":
        del parent[last]
    elif how == "wrap":
        parent[last] = [parent[last]]
    elif how == "add" and isinstance(parent[last], dict):
        parent[last]["max_realizations" if value is None else "extra_key"] = value
    else:
        parent[last] = value


@pytest.fixture(scope="module")
def shipped_data() -> list[tuple[str, str, dict[str, Any]]]:
    return [(p.stem, p.read_text(), tomllib.loads(p.read_text())) for p in SHIPPED]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hostile")


@pytest.fixture(autouse=True)
def _quick_onset_check() -> Any:
    """The property tests run thousands of validations: the onset check examines only the
    cheapest ordered trains (its own tests below use the shipped budget)."""
    with mock.patch.object(preflight, "ONSET_BUDGET_SECONDS", 0.02):
        yield


# ------------------------------------------------------------------ property-based
@hostile(150)
@given(st.binary(max_size=400))
def test_any_bytes_are_one_line(scratch: Path, blob: bytes) -> None:
    path = scratch / "bytes.toml"
    path.write_bytes(blob)
    _check_outcome(*_validate(path))


@hostile(150)
@given(st.dictionaries(st.sampled_from(KEYS), VALUES, max_size=8))
def test_generated_toml_is_one_line(scratch: Path, data: dict[str, Any]) -> None:
    path = scratch / "generated.toml"
    path.write_text(_toml_doc(data), encoding="utf-8", errors="surrogatepass")
    _check_outcome(*_validate(path))


@hostile(500)
@given(st.data())
def test_mutated_shipped_studies_are_one_line(
        scratch: Path, shipped_data: list[tuple[str, str, dict[str, Any]]],
        data: st.DataObject) -> None:
    """500 mutations of the shipped studies: a key set to a hostile value, deleted, wrapped in
    a list or given a sibling; or the text edited byte by byte."""
    name, text, parsed = data.draw(st.sampled_from(shipped_data), label="study")
    path = scratch / f"{name}.toml"
    if data.draw(st.booleans(), label="text edit"):
        raw = bytearray(text.encode())
        for _ in range(data.draw(st.integers(1, 4), label="edits")):
            at = data.draw(st.integers(0, len(raw)), label="at")
            cut = data.draw(st.integers(0, 8), label="cut")
            put = data.draw(st.binary(max_size=6) | st.sampled_from(
                [b"[", b"]", b"{", b"}", b"=", b",", b'"', b"\n", b"[[", b"0", b"-", b"e9"]),
                label="insert")
            raw[at:at + cut] = put
        path.write_bytes(bytes(raw))
    else:
        study = copy.deepcopy(parsed)
        for _ in range(data.draw(st.integers(1, 3), label="mutations")):
            paths = _paths(study)
            if not paths:
                break
            leaves = [p for p in paths if not isinstance(_get(study, p), dict | list)]
            where = data.draw(st.sampled_from(leaves or paths) if data.draw(
                st.booleans(), label="leaf") else st.sampled_from(paths), label="key")
            how = data.draw(st.sampled_from(["set", "set", "set", "delete", "wrap", "add"]),
                            label="how")
            _mutate(study, where, how, data.draw(SCALARS | VALUES, label="value"))
        path.write_text(_toml_doc(study), encoding="utf-8", errors="surrogatepass")
    _check_outcome(*_validate(path))


#: what every key of the shipped studies is set to in turn
HOSTILE = [math.inf, -math.inf, math.nan, -1, 2**64, "x", [], {}, [[1.0]]]


def test_every_key_of_the_shipped_studies_takes_hostile_values(scratch: Path) -> None:
    """Each distinct key of the shipped studies (list indices folded), set to each hostile
    value: exhaustive where the random mutations are sparse (``rare_event.samples_per_level
    = inf`` made ``int(inf)`` raise OverflowError)."""
    first: dict[tuple[Any, ...], tuple[dict[str, Any], tuple[Any, ...]]] = {}
    for path in SHIPPED:
        parsed = tomllib.loads(path.read_text())
        for where in _paths(parsed):
            if not isinstance(_get(parsed, where), dict | list):
                key = tuple("#" if isinstance(x, int) else x for x in where)
                first.setdefault(key, (parsed, where))
    assert len(first) > 30
    target = scratch / "every_key.toml"
    for parsed, where in first.values():
        for value in HOSTILE:
            study = copy.deepcopy(parsed)
            _mutate(study, where, "set", value)
            target.write_text(_toml_doc(study))
            _check_outcome(*_validate(target))


# ------------------------------------------------------------------ nesting, subprocesses
def _subprocess_validate(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", "validate", str(path)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize("opening, closing", [("[", "]"), ("{a = ", "}")])
def test_deeply_nested_values_are_one_line(tmp_path: Path, opening: str, closing: str) -> None:
    """Arrays (or inline tables) nested 5000 deep made tomllib raise RecursionError."""
    src = (ROOT / "studies" / "demo.toml").read_text()
    path = tmp_path / "nested.toml"
    path.write_text(src.replace("realizations = 5000", "realizations = "
                                + opening * 5000 + "1" + closing * 5000))
    code, out, err = _validate(path)
    _check_outcome(code, out, err)
    assert code == EXIT_INVALID and "nested about 5000 levels deep" in err
    proc = _subprocess_validate(path)
    assert proc.returncode == EXIT_INVALID and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr


def test_hostile_files_exit_2_with_one_line_in_a_subprocess(tmp_path: Path) -> None:
    cases = {
        "binary.toml": b"\x00\xff\xfe" * 50,
        "half.toml": (ROOT / "studies" / "demo.toml").read_bytes()[:700],
        "types.toml": b'realizations = "many"\nseed = -1\nanalyses = 3\n',
    }
    for name, blob in cases.items():
        path = tmp_path / name
        path.write_bytes(blob)
        proc = _subprocess_validate(path)
        assert proc.returncode == EXIT_INVALID, (name, proc.stderr)
        assert len(proc.stderr.splitlines()) == 1 and proc.stderr.startswith(
            "pipeline: error: "), (name, proc.stderr)


def test_a_sweep_of_too_many_grid_points_is_refused(
        tmp_path: Path, write_study: Callable[..., Path]) -> None:
    data = tomllib.loads((ROOT / "studies" / "demo.toml").read_text())
    data["sweep"] = [{"name": "a", "path": "disorder[0].distribution.high",
                      "values": [0.01 * (1 + i) for i in range(400)]},
                     {"name": "b", "path": "model.dimensionless.k_alpha",
                      "values": [1.0 + i for i in range(400)]}]
    code, out, err = _validate(write_study(data))
    _check_outcome(code, out, err)
    assert "sweep: 400 x 400 = 160000 grid points outside the allowed range [1, 100000]" in err


# ------------------------------------------------------------------ the study's identity
@pytest.mark.parametrize("preset", sorted(MODELS))
def test_parameters_json_is_the_canonical_json_of_as_dict(preset: str) -> None:
    model = MODELS[preset]
    base = model.build(6, si={})
    fields = list(model.site_fields)[:2]
    rng = np.random.default_rng(3)
    varied = base.replace(**{f: np.asarray(getattr(base, f)) * (1 + rng.random(6))
                             for f in fields})
    for train in (base, varied):
        assert parameters_json(train) == canonical_json(train.as_dict())


def test_the_study_hash_did_not_change() -> None:
    """The hash is the SHA-256 of the same canonical text as before the fast encoding (the
    values of 0.5), so existing stores resume."""
    demo = load_study(ROOT / "studies" / "demo.toml")
    assert demo.study_hash == ("2ac0f3ce88e1dda40828e104a646344912e3a34198085cf3c8e88f17ce"
                               "4055b9")
    sweep = load_study(ROOT / "studies" / "leb_length_sweep.toml")
    assert sweep.study_hash.startswith("707bc23ccf79")
    import hashlib

    assert hashlib.sha256(sweep.identity_json.encode()).hexdigest() == sweep.study_hash
    assert '"rare_event"' not in demo.identity_json


def test_sweep_points_share_nothing_they_change() -> None:
    """Each grid point's data is a shallow copy whose swept path is copied: the points get
    their own values and the study its own."""
    rs = load_study(ROOT / "studies" / "demo.toml")
    highs = [p.study.disorder[0].distribution.high for p in rs.points]  # type: ignore[union-attr]
    assert highs == [0.03, 0.1]
    assert rs.study.disorder[0].distribution.high == 0.1  # type: ignore[union-attr]
    sweep = load_study(ROOT / "studies" / "ltb_defect_sweep.toml")
    defects = {(p.study.disorder[0].car, p.study.disorder[0].factor)  # type: ignore[union-attr]
               for p in sweep.points}
    assert len(defects) == len(sweep.points) == 48


# ------------------------------------------------------------------ the estimate
def _long_sweep(points: int = 2000) -> dict[str, Any]:
    """demo.toml with a sweep of n_cars = 8 ... 2007: 20 million realizations."""
    data = tomllib.loads((ROOT / "studies" / "demo.toml").read_text())
    data["realizations"] = 10_000
    data["analyses"]["modal"]["n_modes"] = 8
    data["sweep"] = [{"name": "n_cars", "path": "model.n_cars",
                      "values": list(range(8, 8 + points))}]
    return data


def test_a_2000_point_sweep_validates_in_2_s_with_its_estimate(
        write_study: Callable[..., Path]) -> None:
    path = write_study(_long_sweep(), "long_sweep.toml")
    times = []
    with mock.patch.object(preflight, "ONSET_BUDGET_SECONDS", BUDGET):
        for _ in range(2):  # the best of two: the shared machine's load only adds time
            wall, cpu = time.perf_counter(), time.process_time()
            code, out, err = _validate(path)
            times.append((time.process_time() - cpu, time.perf_counter() - wall))
    cpu, wall = min(times)
    assert code == EXIT_OK, err
    line = out.splitlines()[0]
    assert "10000 realizations x 2000 grid points (sweep: n_cars[2000])" in line
    assert "20,000,000 realizations in all, store about" in line and "TB" in line
    assert "run time about" in line and "years on" in line
    # CPU time: the shared test machine's load only adds waiting (was 43 s)
    assert cpu <= 2.0, (cpu, wall)
    assert "the run would take about" in err and "sweep n_cars (2000 values)" in err


def test_estimate_scales_with_realizations_and_length() -> None:
    small = _long_sweep(2)
    small["analyses"].pop("loci")
    a = preflight.estimate(resolve_study(small), workers=2)
    small["realizations"] = 20_000
    b = preflight.estimate(resolve_study(small), workers=2)
    assert b.realizations == 2 * a.realizations == 40_000
    assert 1.9 < b.cpu_seconds / a.cpu_seconds < 2.01
    assert b.wall_seconds == pytest.approx(b.cpu_seconds / 2)
    assert b.store_bytes > 1.5 * a.store_bytes
    longer = copy.deepcopy(small)
    longer["sweep"][0]["values"] = [100, 101]
    assert preflight.estimate(resolve_study(longer), 2).cpu_seconds > 10 * b.cpu_seconds


def test_disk_memory_and_time_warnings_name_the_keys(write_study: Callable[..., Path]) -> None:
    rs = resolve_study(_long_sweep(3))
    est = preflight.estimate(rs, workers=2)
    with mock.patch.object(preflight, "_free_bytes", return_value=1000), \
            mock.patch.object(preflight, "_memory_bytes", return_value=1000):
        notes = preflight.advice(rs, est)
    text = "\n".join(notes)
    assert "the store needs about" in text and "1 kB free" in text
    assert "run.block_size = 500 holds about" in text and "analyses.modal.n_modes = 8" in text
    assert not any("the run would take" in n for n in notes)  # 30 000 short trains


# ------------------------------------------------------------------ the ceiling
TINY: dict[str, Any] = {
    "name": "tiny", "realizations": 20, "seed": 7,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}},
    "run": {"block_size": 10, "max_realizations": 10},
}


def test_run_beyond_max_realizations_needs_yes(tmp_path: Path,
                                               write_study: Callable[..., Path]) -> None:
    path = write_study(TINY)
    store = tmp_path / "big.zarr"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(path), "--store",
                           str(store), "--workers", "0", "--no-progress"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == EXIT_INVALID and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("pipeline: error: run.max_realizations: 20 realizations "
                                  "(20 x 1 grid points) exceed the ceiling of 10")
    assert "--yes" in proc.stderr and "nothing was written" in proc.stderr
    assert not store.exists()
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["run", str(path), "--store", str(store), "--workers", "0",
                     "--no-progress", "--yes"]) == EXIT_OK
    assert "20/20 realizations" in out.getvalue()


# ------------------------------------------------------------------ the onset warning
def _leb_ordered(u_max: float) -> dict[str, Any]:
    data = tomllib.loads((ROOT / "studies" / "leb_ordered.toml").read_text())
    data["analyses"]["critical_speed"]["u_max"] = u_max
    data["analyses"].pop("loci", None)
    return data


def test_u_max_below_the_ordered_leb_onset_is_named(write_study: Callable[..., Path]) -> None:
    with mock.patch.object(preflight, "ONSET_BUDGET_SECONDS", BUDGET):
        code, out, err = _validate(write_study(_leb_ordered(15.0), "leb15.toml"))
        assert code == EXIT_OK
        assert err.splitlines() == [
            "pipeline: warning: analyses.critical_speed.u_max = 15 is below the ordered LEB "
            "train's first onset u = 16.21 (flutter, mode 1): every realization would read "
            "'stable' unless its disorder lowers the onset below 15; raise u_max above 16.21"]
        code, out, err = _validate(write_study(_leb_ordered(20.0), "leb20.toml"))
        assert code == EXIT_OK and err == ""


def test_the_onset_check_of_a_sweep_says_what_it_checked() -> None:
    data = _long_sweep(40)
    data["analyses"].pop("loci")
    rs = resolve_study(data)
    with mock.patch.object(preflight, "ONSET_BUDGET_SECONDS", BUDGET):
        note = preflight._onset_warning(rs)
    assert note is not None and note.startswith("analyses.critical_speed.u_max = 15 is below "
                                                "the first onset of ")
    assert "distinct ordered LTB trains (" in note and "of 40 checked, the shortest first" in note
    assert "(divergence, mode 1, at n_cars=8)" in note


def test_a_warning_does_not_make_run_fail(tmp_path: Path,
                                          write_study: Callable[..., Path]) -> None:
    data = _leb_ordered(1.0)
    data["model"]["n_cars"] = 4
    data["analyses"]["modal"]["n_modes"] = 2
    path = write_study(data, "leb_low.toml")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["run", str(path), "--store", str(tmp_path / "s.zarr"), "--workers", "0",
                     "--no-progress"])
    assert code == EXIT_OK
    assert err.getvalue() == (
        "pipeline: warning: analyses.critical_speed.u_max = 1 is below the ordered LEB train's "
        "first onset (none up to u = 4): every realization would read 'stable' unless its "
        "disorder lowers the onset below 1; the ordered train is stable up to 4\n")
    assert "complete" in out.getvalue()


def test_the_shipped_studies_validate_without_warnings() -> None:
    with mock.patch.object(preflight, "ONSET_BUDGET_SECONDS", BUDGET):
        for path in SHIPPED:
            code, out, err = _validate(path)
            assert code == EXIT_OK and err == "", (path.name, err)
            assert "realization" in out and "store about" in out and "run time about" in out
