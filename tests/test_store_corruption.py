"""A damaged store is never taken as sound (issue 13, items 9-14): the corruption matrix
(a chunk deleted, truncated or with one byte flipped, edited root attrs, a damaged or deleted
ledger, a deleted variable, garbage attrs, an invalid zarr.json) x (info, verify, report,
run), every single flipped byte found by the default verify, and the one-line failure paths
of every command (#14 scope 3)."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import xarray as xr
import zarr

from pipeline.cli import EXIT_FAILED, EXIT_INVALID, EXIT_OK, main
from pipeline.report import build_report
from pipeline.study import resolve_study, run_study
from pipeline.study.verify.verify import verify_store

#: 4-car LTB with modes and a critical speed up to u = 14 (some realizations stable), 3
#: blocks of 2, loci of one realization.
S: dict[str, Any] = {
    "name": "c",
    "realizations": 6,
    "seed": 3,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}, "critical_speed": {"u_max": 14.0},
                 "loci": {"u_max": 1.0, "n_u": 3, "realizations": 1}},
    "run": {"block_size": 2},
}


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("clean") / "c.zarr"
    run_study(resolve_study(S), path, workers=0, progress=False)
    return path


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("pipeline: error: ") and "Traceback" not in err
    return lines[0]


def _is_chunk(store: Path, f: Path) -> bool:
    return "c" in f.relative_to(store).parts  # chunk keys: <array>/c/<i>/..., or <array>/c


# ------------------------------------------------------------------ the damage
CHUNK = Path("frequency") / "c" / "1" / "0"  # block 1 of the modal frequencies


def _delete(store: Path) -> None:
    (store / CHUNK).unlink()


def _truncate(store: Path) -> None:
    data = (store / CHUNK).read_bytes()
    (store / CHUNK).write_bytes(data[: len(data) // 2])


def _flip(store: Path) -> None:
    data = bytearray((store / CHUNK).read_bytes())
    data[len(data) // 3] ^= 0x01
    (store / CHUNK).write_bytes(bytes(data))


def _attrs(store: Path) -> None:
    root = zarr.open_group(store, mode="r+", use_consolidated=False)
    root.attrs["n_realizations"] = 1500
    root.attrs["seed"] = 4


def _ledger_entry(store: Path) -> None:
    f = store / "_ledger" / "block_writes" / "c" / "0" / "1"
    data = bytearray(f.read_bytes())
    data[0] ^= 0xFF
    f.write_bytes(bytes(data))


def _ledger_deleted(store: Path) -> None:
    shutil.rmtree(store / "_ledger")


def _variable_deleted(store: Path) -> None:
    shutil.rmtree(store / "mode_shape")


#: damage -> (info: exit code and text, verify: text of its problem, run: exit code and text)
MATRIX: dict[str, tuple[Callable[[Path], None], int, str, str, int, str]] = {
    "chunk_deleted": (_delete, EXIT_OK, "DAMAGED", "frequency/c/1/0 (block 1, realizations "
                      "2-3) is missing", EXIT_OK, "this run: 1 block"),
    "chunk_truncated": (_truncate, EXIT_OK, "DAMAGED", "frequency/c/1/0 (block 1, "
                        "realizations 2-3) fails its checksum", EXIT_OK, "this run: 1 block"),
    "byte_flipped": (_flip, EXIT_OK, "DAMAGED", "frequency/c/1/0 (block 1, realizations 2-3) "
                     "fails its checksum", EXIT_OK, "this run: 1 block"),
    "attrs_edited": (_attrs, EXIT_INVALID, "root attributes n_realizations, seed differ",
                     "n_realizations: the root attribute differs from the hash",
                     EXIT_INVALID, "recompute it with --overwrite"),
    "ledger_entry": (_ledger_entry, EXIT_OK, "DAMAGED", "_ledger/block_writes/c/0/1 is damaged",
                     EXIT_OK, "this run: 1 block"),
    "ledger_deleted": (_ledger_deleted, EXIT_INVALID, "its ledger (_ledger) is missing", "",
                       EXIT_INVALID, "its ledger (_ledger) is missing"),
    "variable_deleted": (_variable_deleted, EXIT_OK, "DAMAGED", "mode_shape: variable missing",
                         EXIT_INVALID, "mode_shape missing"),
}


@pytest.mark.parametrize("damage", list(MATRIX), ids=list(MATRIX))
def test_corruption_matrix(damage: str, clean: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str], write_study: Callable[..., Path],
                           science: Callable[[Path], xr.Dataset]) -> None:
    apply, info_code, info_text, verify_text, run_code, run_text = MATRIX[damage]
    store = tmp_path / "c.zarr"
    shutil.copytree(clean, store)
    apply(store)
    study_file = write_study(S, "c.toml")

    # info: never "complete"; a damaged block is not counted as done
    code, out, err = _cli(capsys, "info", str(store))
    assert code == info_code, err
    if code == EXIT_OK:
        assert info_text in out and ": complete" not in out
        assert "3/3 blocks" not in out
    else:
        assert info_text in _one_line(err)

    # verify (default options): the damage named in one line, exit 1 (2: not usable at all)
    code, out, err = _cli(capsys, "verify", str(store))
    if verify_text:
        assert code == EXIT_FAILED, out + err
        problems = [ln for ln in out.splitlines() if "PROBLEM" in ln]
        assert any(verify_text in ln for ln in problems), out
    else:
        assert code == EXIT_INVALID and "ledger" in _one_line(err)

    # report: refuses in one line, creates nothing
    out_dir = tmp_path / "rep"
    code, out, err = _cli(capsys, "report", str(store), "--out", str(out_dir))
    assert code == EXIT_INVALID, out + err
    _one_line(err)
    assert not out_dir.exists()

    # run: recomputes what it can (then the store is the clean one), refuses the rest
    code, out, err = _cli(capsys, "run", str(study_file), "--store", str(store), "--workers",
                          "0", "--no-progress")
    assert code == run_code, out + err
    if code == EXIT_OK:
        assert run_text in out
        assert verify_store(store, sample=6).ok
        xr.testing.assert_identical(science(store), science(clean))
    else:
        assert run_text in _one_line(err)
        code, out, err = _cli(capsys, "run", str(study_file), "--store", str(store),
                              "--overwrite", "--workers", "0", "--no-progress")
        assert code == EXIT_OK, err  # --overwrite always recovers a damaged pipeline store
        assert verify_store(store, sample=6).ok


def test_every_flipped_byte_is_found_by_the_default_verify(clean: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    """Any chunk of the store (data, coordinates, ledger), one byte flipped: verify with its
    default options fails and names that chunk in one line."""
    store = tmp_path / "c.zarr"
    shutil.copytree(clean, store)
    chunks = sorted(p for p in store.rglob("*") if p.is_file() and _is_chunk(store, p))
    assert len(chunks) > 60
    for i, f in enumerate(chunks):
        data = f.read_bytes()
        bad = bytearray(data)
        bad[(7 * i) % len(bad)] ^= 1 << (i % 8)
        f.write_bytes(bytes(bad))
        try:
            code, out, err = _cli(capsys, "verify", str(store))
        finally:
            f.write_bytes(data)
        key = str(f.relative_to(store))
        problems = [ln for ln in out.splitlines() if "PROBLEM" in ln]
        assert code == EXIT_FAILED, (key, out + err)
        assert any(key in ln for ln in problems), (key, out)
    assert verify_store(store).ok


def test_garbage_attrs_and_invalid_metadata_are_one_line(clean: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str],
                                                         write_study: Callable[..., Path]
                                                         ) -> None:
    store = tmp_path / "g.zarr"
    shutil.copytree(clean, store)
    zarr.open_group(store, mode="r+", use_consolidated=False).attrs["study"] = "{not json"
    for cmd in ("info", "report", "verify"):
        code, _, err = _cli(capsys, cmd, str(store), *(["--out", str(tmp_path / "r")]
                                                       if cmd == "report" else []))
        assert code == EXIT_INVALID, (cmd, err)
        _one_line(err)
    assert not (tmp_path / "r").exists()
    bad = tmp_path / "j.zarr"
    shutil.copytree(clean, bad)
    (bad / "zarr.json").write_text("{ this is not json")
    for cmd in ("info", "report", "verify"):
        code, _, err = _cli(capsys, cmd, str(bad), *(["--out", str(tmp_path / "r")]
                                                     if cmd == "report" else []))
        assert code == EXIT_INVALID, (cmd, err)
        assert "zarr.json cannot be read" in _one_line(err)
    study_file = write_study(S, "c.toml")
    assert _cli(capsys, "run", str(study_file), "--store", str(bad), "--overwrite",
                "--workers", "0", "--no-progress")[0] == EXIT_OK  # still ours: the ledger says


# ------------------------------------------------------------------ one line, exit 2
def test_bad_paths_of_every_command(clean: Path, tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "plain").mkdir()
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine\n")
    before = sorted(os.listdir(tmp_path))
    cases = [
        (("report", "/no/such.zarr"), "no such store"),
        (("info", str(tmp_path / "plain")), "no zarr.json"),
        (("verify", str(a_file)), "is a file, not a store directory"),
        (("report", str(clean), "--out", str(a_file)), "exists and is not a directory"),
        (("report", str(clean), "--out", "/proc/x"), "cannot create the report directory"),
        (("regime-map", "/no/such.zarr"), "no such store"),
        (("verify", str(clean), "--workers", "1000"), "--workers 1000: at most"),
    ]
    for argv, text in cases:
        code, _, err = _cli(capsys, *argv)
        assert code == EXIT_INVALID, (argv, err)
        assert text in _one_line(err), argv
    assert sorted(os.listdir(tmp_path)) == before  # nothing created (no reports/ folder)
    assert a_file.read_text() == "mine\n"


def test_a_binary_study_file_is_one_line(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_bytes(b"name = \"x\"\n\xff\xfe\x00binary")
    for cmd in (("validate", str(f)), ("run", str(f), "--store", str(tmp_path / "s.zarr"))):
        code, _, err = _cli(capsys, *cmd)
        assert code == EXIT_INVALID and "not a text study file" in _one_line(err)
    assert not (tmp_path / "s.zarr").exists()


def test_old_schema_store_is_still_read(clean: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str],
                                        write_study: Callable[..., Path]) -> None:
    """A schema-1 store (no checksums, no attrs hashes): info, report and verify read it and
    say it has no checksums; a lost chunk is still found; a run refuses to resume it."""
    old = tmp_path / "old.zarr"
    shutil.copytree(clean, old)
    root = zarr.open_group(old, mode="r+", use_consolidated=False)
    root.attrs["schema_version"] = 1
    ledger = zarr.open_group(old / "_ledger", mode="r+", use_consolidated=False)
    del ledger.attrs["root_attrs_sha256"]
    for meta in old.rglob("zarr.json"):  # strip the crc32c codec, as schema 1 stores lack it
        data = json.loads(meta.read_text())
        nodes = [data, *data.get("consolidated_metadata", {}).get("metadata", {}).values()]
        for node in nodes:
            if node.get("node_type") == "array":
                node["codecs"] = [c for c in node["codecs"] if c["name"] != "crc32c"]
        meta.write_text(json.dumps(data))
    for f in old.rglob("*"):
        if f.is_file() and _is_chunk(old, f):
            f.write_bytes(f.read_bytes()[:-4])
    code, out, _ = _cli(capsys, "info", str(old))
    assert code == EXIT_OK and "carry no checksums" in out and ": complete" in out
    code, out, _ = _cli(capsys, "verify", str(old))
    assert code == EXIT_OK and "no checksums in this store" in out, out
    assert build_report(old, tmp_path / "rep").ok
    (old / CHUNK).unlink()
    code, out, _ = _cli(capsys, "verify", str(old), "--sample", "0")
    assert code == EXIT_FAILED and "frequency/c/1/0" in out
    study_file = write_study(S, "c.toml")
    code, _, err = _cli(capsys, "run", str(study_file), "--store", str(old), "--workers", "0")
    assert code == EXIT_INVALID and "schema_version 1 differs" in _one_line(err)


def test_report_where_nothing_loses_stability(tmp_path: Path) -> None:
    stable = dict(name="stable", realizations=4, seed=3,
                  model={"preset": "LEB", "n_cars": 4},
                  disorder=[{"kind": "distributed", "properties": ["k_f", "k_b"],
                             "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
                  analyses={"modal": {"n_modes": 3}, "critical_speed": {"u_max": 5.0},
                            "loci": {"u_max": 5.0, "n_u": 5, "realizations": 1}},
                  run={"block_size": 2})
    store = tmp_path / "stable.zarr"
    run_study(resolve_study(stable), store, workers=0, progress=False)
    kind = zarr.open_array(store / "instability_kind", mode="r")[...]
    assert not kind.any()  # nothing loses stability below u_max
    result = build_report(store, tmp_path / "rep")
    assert result.ok, result.failures
    assert any("loses stability below u_max" in n for n in result.notes)


def test_verify_recomputes_on_the_run_workers(clean: Path) -> None:
    """--sample of every realization through a local cluster, as `run` computes them."""
    report = verify_store(clean, sample=6, workers=1)
    assert report.ok, str(report)
    assert report.workers == 1 and len(report.sampled) == 6
