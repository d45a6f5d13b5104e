"""Bad input to ``pipeline run``: a clear one-line error naming the key (and the allowed range),
a non-zero exit status, and an existing store left exactly as it was (every file hashed).

Each case runs the real command line (``pipeline.cli.main``, a few also as a subprocess for the
process exit status) against a store computed once for the module.
"""

from __future__ import annotations

import copy
import hashlib
import shutil
import socket
import stat
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zarr
from _study_helpers import ROOT, pipeline_cmd, subprocess_env, toml_text

from pipeline.cli import EXIT_FAILED, EXIT_INVALID, main
from pipeline.study import SCHEMA_VERSION, resolve_study, run_study

#: 4-car LTB, k_f = k_b uniform +[0, 10] %, modes only: a store in well under a second.
BASE: dict[str, Any] = {
    "name": "tiny",
    "realizations": 4,
    "seed": 7,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 4}},
    "run": {"block_size": 2},
}
NAN = "__nan__"  # the test TOML writer has no NaN literal: replaced by TOML's nan


def digest(path: Path) -> str:
    """SHA-256 over every file's relative path, bytes and mode bits below ``path``."""
    h = hashlib.sha256()
    if path.is_file():
        h.update(path.read_bytes())
        return h.hexdigest()
    for f in sorted(path.rglob("*")):
        h.update(str(f.relative_to(path)).encode())
        h.update(str(stat.S_IMODE(f.stat().st_mode)).encode())
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


def write_toml(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(toml_text(data).replace(f'"{NAN}"', "nan"))
    return path


@pytest.fixture(scope="module")
def base_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bad_input")
    store = root / "tiny.zarr"
    summary = run_study(resolve_study(BASE), store, workers=0, progress=False)
    assert summary.complete
    return store


# ------------------------------------------------------------------ the cases
def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Mutation that sets a dotted key (``a.b[0].c``) of the study dict."""
    def apply(data: dict[str, Any]) -> None:
        cur: Any = data
        parts = path.replace("]", "").replace("[", ".").split(".")
        for part in parts[:-1]:
            cur = cur[int(part)] if part.isdigit() else cur.setdefault(part, {})
        last = parts[-1]
        if last.isdigit():
            cur[int(last)] = value
        else:
            cur[last] = value
    return apply


def _local(**entry: Any) -> Callable[[dict[str, Any]], None]:
    return _set("disorder", [{"kind": "local", **entry}])


def _dist(props: list[str], **dist: Any) -> Callable[[dict[str, Any]], None]:
    return _set("disorder", [{"kind": "distributed", "properties": props,
                              "distribution": dist}])


@dataclass(frozen=True)
class Case:
    id: str
    expect: tuple[str, ...]  # substrings of the one-line error, key first
    mutate: Callable[[dict[str, Any]], None] | None = None
    store: str = "base"  # base | file | other_study | newer_schema | plain_dir | read_only |
    #                      parent_read_only
    args: tuple[str, ...] = ()
    overwrite: bool = True  # also pass --overwrite: validation must come before any write
    code: int = EXIT_INVALID
    subprocess: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


CASES = [
    # unknown keys: named, with the keys allowed at that level
    Case("unknown_top_level_key", ("realisations: unknown key", "allowed:", "realizations"),
         _set("realisations", 4), subprocess=True),
    Case("unknown_nested_key", ("analyses.modal.n_mode: unknown key", "(allowed: n_modes)"),
         _set("analyses.modal.n_mode", 3)),
    Case("unknown_distribution_key", ("disorder[0].distribution.hihg: unknown key", "high"),
         _set("disorder[0].distribution.hihg", 0.2)),
    # wrong types
    Case("wrong_type_realizations", ("realizations:", "valid integer", "'ten'"),
         _set("realizations", "ten")),
    Case("wrong_type_n_cars", ("model.n_cars:", "valid integer", "2.5"),
         _set("model.n_cars", 2.5)),
    # the allowed presets are the registry's (pipeline.model.MODELS), LTB and LEB among them
    Case("wrong_type_preset", ("model.preset:", "'XTB' is not a model preset", "'LTB'", "'LEB'"),
         _set("model.preset", "XTB")),
    Case("wrong_type_parameter", ("model.dimensionless.k_alpha:",),
         _set("model.dimensionless.k_alpha", "stiff")),
    # negative / NaN / infinite parameters
    Case("negative_parameter", ("model.dimensionless.k_alpha:", "-1", "allowed range [0, inf)"),
         _set("model.dimensionless.k_alpha", -1.0)),
    Case("negative_parameter_per_car", ("model.dimensionless.mass:", "allowed range (0, inf)"),
         _set("model.dimensionless.mass", [14.1, -2.0, 14.1, 14.1])),
    Case("nan_parameter", ("model.dimensionless.mu:", "finite", "allowed range [0, inf)"),
         _set("model.dimensionless.mu", NAN)),
    Case("infinite_parameter", ("model.dimensionless.beta:", "finite", "allowed range [0, 1]"),
         _set("model.dimensionless.beta", float("inf"))),
    Case("nan_si_parameter", ("model.si", "car_radius", "> 0"),
         _set("model.si.car_radius", NAN)),
    # disorder that can make a mass or stiffness negative
    Case("uniform_below_minus_one", ("disorder[0].distribution.low:", "-1.5",
                                     "can make k_f negative", "allowed range [-1, high]"),
         _dist(["k_f", "k_b"], type="uniform", low=-1.5, high=0.1)),
    Case("mass_factor_can_reach_zero", ("disorder[0].distribution.low:", "can make mass "
                                        "negative", "allowed range (-1, high]"),
         _dist(["mass"], type="uniform", low=-1.0, high=0.1)),
    Case("unbounded_normal", ("disorder[0].distribution.type:", "'normal' is unbounded",
                              "truncated_normal", "low >= -1"),
         _dist(["k_f"], type="normal", sigma=0.1)),
    Case("truncated_normal_below_minus_one", ("disorder[0].distribution.low:", "-2",
                                              "allowed range [-1, high]"),
         _dist(["k_alpha"], type="truncated_normal", sigma=0.1, low=-2.0, high=1.0)),
    Case("nan_disorder_bound", ("disorder[0].distribution.", "nan"),
         _dist(["k_f"], type="uniform", low=NAN, high=0.1)),
    Case("negative_local_factor", ("disorder[0].factor:", "greater than or equal to 0"),
         _local(properties=["k_f", "k_b"], car=2, factor=-0.5)),
    Case("massless_car", ("disorder[0].factor:", "mass needs a factor > 0",
                          "allowed range (0, inf)"),
         _local(properties=["mass"], car=2, factor=0.0)),
    # sizes and ranges of the analyses
    Case("one_car", ("model.n_cars:", "greater than or equal to 2"), _set("model.n_cars", 1),
         subprocess=True),
    Case("u_max_zero", ("analyses.critical_speed.u_max:", "greater than 0"),
         _set("analyses.critical_speed", {"u_max": 0.0})),
    Case("u_max_negative_loci", ("analyses.loci.u_max:", "greater than 0"),
         _set("analyses.loci", {"u_max": -2.0, "n_u": 5, "realizations": 1})),
    Case("zero_realizations", ("realizations:", "greater than or equal to 1"),
         _set("realizations", 0)),
    Case("negative_realizations", ("realizations:", "greater than or equal to 1"),
         _set("realizations", -3)),
    Case("too_many_modes", ("analyses.modal.n_modes:", "9 outside the allowed range [1, 8]"),
         _set("analyses.modal.n_modes", 9)),
    Case("negative_seed", ("seed:", "greater than or equal to 0"), _set("seed", -1)),
    # car / coupler indices
    Case("car_index_too_large", ("disorder[0].car:", "5 outside the allowed range [1, 4]"),
         _local(properties=["k_f", "k_b"], car=5, factor=0.0)),
    Case("car_index_zero", ("disorder[0].car:", "greater than or equal to 1"),
         _local(properties=["k_f", "k_b"], car=0, factor=0.0)),
    Case("coupler_index_too_large", ("disorder[0].coupler:",
                                     "4 outside the allowed range [1, 3]"),
         _local(properties=["k_alpha"], coupler=4, factor=2.0)),
    Case("sweep_reaches_a_bad_car", ("disorder[0].car:", "outside the allowed range [1, 4]",
                                     "at sweep point"),
         lambda d: (_local(properties=["k_f"], car=1, factor=0.0)(d),
                    _set("sweep", [{"name": "bad_car", "path": "disorder[0].car",
                                    "values": [1, 5]}])(d))),
    # the command line itself
    Case("block_size_zero", ("--block-size", "must be >= 1"), args=("--block-size", "0"),
         subprocess=True),
    Case("negative_workers", ("--workers", "must be >= 0"), args=("--workers", "-1"),
         subprocess=True),
    # the store
    Case("store_is_a_file", ("exists and is a file",), store="file", subprocess=True),
    Case("store_is_a_file_overwrite", ("exists and is a file",), store="file"),
    Case("store_of_another_study", ("holds a different study", "'tiny'", "--overwrite"),
         _set("seed", 8), store="base", overwrite=False),
    Case("store_other_block_size", ("block_size 2", "this run uses 3"),
         args=("--block-size", "3"), overwrite=False),
    Case("store_of_a_newer_schema", (f"schema_version {SCHEMA_VERSION + 1}", "newer pipeline"),
         store="newer_schema", overwrite=False, subprocess=True),
    Case("store_dir_not_a_store", ("no zarr.json",), store="plain_dir", overwrite=False),
    Case("store_dir_not_a_store_overwrite", ("not a pipeline store", "refusing"),
         store="plain_dir"),
    Case("store_read_only", ("read-only", "chmod -R u+w"), store="read_only", overwrite=False),
    Case("store_read_only_overwrite", ("read-only",), store="read_only"),
    Case("store_parent_read_only", ("cannot create the store", "not a writable directory"),
         store="parent_read_only"),
    # the study file
    Case("study_file_missing", ("study file not found",), extra={"no_file": True}),
    Case("study_file_not_toml", ("not valid TOML",), extra={"text": "name = [unclosed\n"}),
    # the stopping rule ([stopping]): statistic, mode, target, ranges, needed analyses
    Case("stopping_unknown_statistic", ("stopping.statistic:", "'p_strong' is not one of",
                                        "strong_probability"),
         _set("stopping", {"statistic": "p_strong", "target": 0.01}), subprocess=True),
    Case("stopping_mode_missing", ("stopping.mode:", "per-mode statistic", "give 'mode'"),
         _set("stopping", {"statistic": "strong_probability", "target": 0.01})),
    Case("stopping_mode_out_of_range", ("stopping.mode: 5", "allowed range [1, 4]",
                                        "analyses.modal.n_modes"),
         _set("stopping", {"statistic": "strong_probability", "mode": 5, "target": 0.01})),
    Case("stopping_needs_critical_speed", ("stopping.statistic: critical_speed_mean needs",
                                           "[analyses.critical_speed]"),
         _set("stopping", {"statistic": "critical_speed_mean", "target": 0.01})),
    Case("stopping_target_not_positive", ("stopping.target:", "greater than 0"),
         _set("stopping", {"statistic": "frequency_mean", "mode": 1, "target": 0.0})),
    Case("stopping_confidence_range", ("stopping.confidence:", "less than 1", "1.5"),
         _set("stopping", {"statistic": "frequency_mean", "mode": 1, "target": 0.1,
                           "confidence": 1.5})),
    Case("stopping_check_every_zero", ("stopping.check_every:", "greater than or equal to 1"),
         _set("stopping", {"statistic": "frequency_mean", "mode": 1, "target": 0.1,
                           "check_every": 0})),
    Case("stopping_min_above_maximum", ("stopping.min_realizations: 10",
                                        "allowed range [1, 4] (realizations)"),
         _set("stopping", {"statistic": "frequency_mean", "mode": 1, "target": 0.1,
                           "min_realizations": 10})),
    Case("stopping_unknown_key", ("stopping.tolerance: unknown key", "target"),
         _set("stopping", {"statistic": "frequency_mean", "mode": 1, "tolerance": 0.1})),
]




def _make_store(kind: str, base: Path, tmp: Path) -> tuple[Path, Path]:
    """(path given to --store, path whose files must not change)."""
    if kind == "base":
        return base, base
    if kind == "file":
        path = tmp / "results.zarr"
        path.write_text("my notes, not a store\n")
        return path, path
    if kind == "plain_dir":
        path = tmp / "notes"
        path.mkdir()
        (path / "keep.txt").write_text("precious\n")
        return path, path
    if kind == "parent_read_only":
        locked = tmp / "locked"
        locked.mkdir()
        (locked / "keep.txt").write_text("precious\n")
        locked.chmod(0o555)
        return locked / "new.zarr", locked
    path = tmp / "copy.zarr"
    shutil.copytree(base, path)
    if kind == "newer_schema":
        root = zarr.open_group(path, mode="r+", use_consolidated=False)
        root.attrs["schema_version"] = SCHEMA_VERSION + 1
    elif kind == "read_only":
        for f in [path, *path.rglob("*")]:
            f.chmod(f.stat().st_mode & ~0o222)
    else:
        raise AssertionError(kind)
    return path, path


def _unlock(tmp: Path) -> None:
    for f in [tmp, *tmp.rglob("*")]:
        if not f.is_symlink():
            f.chmod(f.stat().st_mode | 0o200)


def _run(argv: list[str], via_subprocess: bool, capsys: pytest.CaptureFixture[str]
         ) -> tuple[int, str]:
    if via_subprocess:
        proc = subprocess.run(pipeline_cmd(*argv), capture_output=True, text=True,
                              env=subprocess_env(), cwd=ROOT, timeout=120)
        return proc.returncode, proc.stderr
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_and_the_store_untouched(
        case: Case, base_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = copy.deepcopy(BASE)
    if case.mutate is not None:
        case.mutate(data)
    study_file = tmp_path / "study.toml"
    if "text" in case.extra:
        study_file.write_text(case.extra["text"])
    elif not case.extra.get("no_file"):
        write_toml(study_file, data)
    store, guarded = _make_store(case.store, base_store, tmp_path)
    before = digest(guarded)
    argv = ["run", str(study_file), "--store", str(store), "--workers", "0", "--no-progress",
            *case.args]
    if case.overwrite:
        argv.append("--overwrite")
    try:
        code, err = _run(argv, case.subprocess, capsys)
        after = digest(guarded)
    finally:
        _unlock(tmp_path)
    assert code == case.code, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no error message"
    message = lines[-1]
    assert "Traceback" not in err
    for text in case.expect:
        assert text in message, f"{text!r} not in {message!r}"
    assert after == before, "the store was modified"
    if case.store == "parent_read_only":
        assert not store.exists()


def test_study_keys_are_named_first(base_store: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """The one-line error starts with the dotted key, so a user finds the typo at once."""
    data = copy.deepcopy(BASE)
    _set("analyses.modal.n_modes", 0)(data)
    code, err = _run(["run", str(write_toml(tmp_path / "s.toml", data)), "--store",
                      str(base_store)], False, capsys)
    assert code == EXIT_INVALID
    assert err.startswith("pipeline: error: analyses.modal.n_modes: ")


def test_truncated_disorder_is_accepted_where_the_study_says_so() -> None:
    """Disorder that could go negative is fine once the study truncates it above -1."""
    for dist in ({"type": "truncated_normal", "sigma": 0.3, "low": -0.9, "high": 0.9},
                 {"type": "truncated_normal", "sigma": 0.3, "low": -1.0, "high": 1.0},
                 {"type": "lognormal", "sigma": 0.5},
                 {"type": "uniform", "low": -1.0, "high": 0.0}):
        data = copy.deepcopy(BASE)
        _dist(["k_f", "k_b"], **dist)(data)
        resolve_study(data)
    data = copy.deepcopy(BASE)
    _dist(["mass"], type="truncated_normal", sigma=0.3, low=-0.9, high=0.9)(data)
    resolve_study(data)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_scheduler_fails_fast_naming_the_address(
        base_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    study_file = write_toml(tmp_path / "s.toml", BASE)
    # resuming a complete store needs no scheduler: leave one block to compute
    partial = tmp_path / "partial.zarr"
    shutil.copytree(base_store, partial)
    ledger = zarr.open_group(partial / "_ledger", mode="r+", use_consolidated=False)
    bw = ledger["block_writes"]
    assert isinstance(bw, zarr.Array)
    bw[0, 1] = 0
    before = digest(partial)
    t0 = time.perf_counter()
    code, err = _run(["run", str(study_file), "--store", str(partial), "--scheduler", address,
                      "--no-progress"], False, capsys)
    elapsed = time.perf_counter() - t0
    assert code == EXIT_FAILED, err
    assert elapsed < 30, f"took {elapsed:.1f} s"
    assert f"cannot reach the Dask scheduler at {address}" in err
    assert "Traceback" not in err
    assert digest(partial) == before
