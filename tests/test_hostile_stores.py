"""Stores damaged or edited by hand: every kind of damage is found by ``verify`` (exit 1, a
line naming the variable) and by ``info`` (damaged, or refused with one line), and the
readers (``report``, ``summarize``, a resuming ``run``) refuse what they cannot trust.

Kinds of damage: one flipped byte in any chunk (plain and rare-event stores, every array), an
edited shape (an absurd one, 10^12: refused without reading it), an edited attribute, an
edited dtype, a chunk swapped in from another store of the same study with another seed
(sound in itself: found by the chunk checksums the ledger recorded), an edited consolidated
copy (what ``xr.open_zarr`` reads), a deleted ledger."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipeline import summarize
from pipeline.cli import EXIT_FAILED, EXIT_INVALID
from pipeline.study import StoreError, resolve_study, run_study, store_info, verify_store

KFKB = [{"kind": "distributed", "properties": ["k_f", "k_b"],
         "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}]


def _plain(study: Callable[..., dict[str, Any]], seed: int) -> dict[str, Any]:
    return study(name="hostile", realizations=8, seed=seed,
                 model={"preset": "LTB", "n_cars": 5}, disorder=KFKB,
                 analyses={"modal": {"n_modes": 3}, "critical_speed": {"u_max": 15.0}},
                 run={"block_size": 4})


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory, study: Callable[..., dict[str, Any]]
           ) -> dict[str, Path]:
    """Pristine stores: plain (seed 1 and seed 2, same study otherwise) and rare-event."""
    base = tmp_path_factory.mktemp("hostile")
    out = {}
    for key, seed in (("plain", 1), ("other", 2)):
        out[key] = base / f"{key}.zarr"
        run_study(resolve_study(_plain(study, seed)), out[key], workers=0, progress=False)
    rare = study(name="rare", seed=3, model={"preset": "LTB", "n_cars": 4}, disorder=KFKB,
                 analyses={"critical_speed": {"u_max": 15.0}},
                 rare_event={"below": 10.5, "samples_per_level": 20, "max_levels": 3,
                             "importance_samples": 100},
                 run={"block_size": 7})
    del rare["realizations"]
    out["rare"] = base / "rare.zarr"
    run_study(resolve_study(rare), out["rare"], workers=0, progress=False)
    return out


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _chunks(store: Path) -> list[Path]:
    """One chunk file of each data variable and coordinate (not the ledger): its last, so
    that a block array's is another block than its first."""
    last: dict[str, Path] = {}
    for p in sorted(store.rglob("*")):
        parts = p.relative_to(store).parts
        if p.is_file() and "c" in parts and parts[0] != "_ledger":
            last[parts[0]] = p
    return list(last.values())


def _variable(store: Path, chunk: Path) -> str:
    rel = chunk.relative_to(store).as_posix()
    return rel.split("/c")[0]


@pytest.mark.parametrize("kind", ["plain", "rare"])
def test_a_flipped_byte_in_any_chunk_is_found(kind: str, stores: dict[str, Path],
                                              tmp_path: Path) -> None:
    """Every chunk of every array, one at a time: verify names the variable, info says
    damaged (a coordinate: refused)."""
    path = _copy(stores[kind], tmp_path)
    chunks = _chunks(path)
    assert len(chunks) > 20
    names = set()
    for chunk in chunks:
        raw = chunk.read_bytes()
        flipped = bytearray(raw)
        flipped[len(raw) // 2] ^= 0x01
        chunk.write_bytes(bytes(flipped))
        try:
            name = _variable(path, chunk)
            report = verify_store(path, sample=0)
            assert not report.ok and any(p.variable == name for p in report.problems), \
                (chunk, str(report))
            try:
                info = store_info(path)
                assert info["damage"] and name in info["damage"] or not info.get(
                    "complete", True) or info["damage"], (chunk, info["damage"])
            except StoreError as exc:  # a coordinate: not recomputable, refused
                assert name in str(exc) or "coordinate" in str(exc), str(exc)
            names.add(name)
        finally:
            chunk.write_bytes(raw)
    assert verify_store(path, sample=0).ok
    if kind == "rare":
        assert "importance_critical_speed" in names and "sample_critical_speed" in names
    else:
        assert {"critical_speed", "mode_shape", "realization"} <= names


def _edit_json(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _shape(meta: dict[str, Any]) -> None:
    meta["shape"] = [10**12]


def _units(meta: dict[str, Any]) -> None:
    meta["attributes"]["units"] = "furlongs"


def _dtype(meta: dict[str, Any]) -> None:
    meta["data_type"] = "float32"


@pytest.mark.parametrize(("what", "edit", "words"), [
    ("shape", _shape, "shape (1000000000000,) is not the study's (8,)"),
    ("attribute", _units, "attribute(s) units differ"),
    ("dtype", _dtype, "dtype float32"),
])
def test_edited_array_metadata_is_refused_everywhere(
        what: str, edit: Callable[[dict[str, Any]], None], words: str,
        stores: dict[str, Path], tmp_path: Path, cli: Callable[..., tuple[int, str, str]],
        study: Callable[..., dict[str, Any]], write_study: Callable[..., Path]) -> None:
    """The array's own metadata edited (and its consolidated copy, as a careful editor
    would): verify exit 1 naming critical_speed; info, report, summarize and a resume refuse
    with one line naming it; nothing of the absurd shape is read."""
    path = _copy(stores["plain"], tmp_path)
    name = "critical_speed" if what != "shape" else "critical_speed"
    _edit_json(path / name / "zarr.json", edit)

    def consolidated(meta: dict[str, Any]) -> None:
        edit(meta["consolidated_metadata"]["metadata"][name])

    _edit_json(path / "zarr.json", consolidated)
    code, out, _ = cli("verify", str(path), "--sample", "0")
    assert code == EXIT_FAILED
    lines = [ln for ln in out.splitlines() if "PROBLEM" in ln]
    assert lines and all(name in ln for ln in lines) and any(words in ln for ln in lines), out
    for argv in (["info", str(path)], ["report", str(path), "--out", str(tmp_path / "r")]):
        code, _, err = cli(*argv)
        line = _one_line(err)
        assert code == EXIT_INVALID and name in line and words in line, (argv, line)
    with pytest.raises(StoreError, match=name):
        summarize(path)
    f = write_study(_plain(study, 1), "hostile.toml")
    code, _, err = cli("run", str(f), "--store", str(path), "--workers", "0",
                        "--no-progress")
    assert code == EXIT_INVALID and name in _one_line(err)


def test_an_edited_consolidated_copy_is_found(stores: dict[str, Path], tmp_path: Path,
                                              cli: Callable[..., tuple[int, str, str]]) -> None:
    """Only the consolidated metadata edited (the array's own is right): xr.open_zarr would
    read the wrong shape; verify and info say so."""
    path = _copy(stores["plain"], tmp_path)

    def consolidated(meta: dict[str, Any]) -> None:
        meta["consolidated_metadata"]["metadata"]["frequency"]["attributes"]["units"] = "Hz"

    _edit_json(path / "zarr.json", consolidated)
    report = verify_store(path, sample=0)
    assert not report.ok and any(p.variable == "frequency" and "consolidated" in p.message
                                 for p in report.problems), str(report)
    code, _, err = cli("info", str(path))
    assert code == EXIT_INVALID and "frequency" in _one_line(err)


def test_a_chunk_swapped_from_another_store_is_found(stores: dict[str, Path],
                                                    tmp_path: Path,
                                                    cli: Callable[..., tuple[int, str, str]]
                                                    ) -> None:
    """The same study with another seed: the other store's chunk is sound in itself (its own
    checksum passes) but is not the one this store wrote."""
    path = _copy(stores["plain"], tmp_path)
    for name in ("critical_speed", "factor_k_f"):
        key = "c/1" if name == "critical_speed" else "c/1/0"
        mine, theirs = path / name / key, stores["other"] / name / key
        assert mine.read_bytes() != theirs.read_bytes()
        raw = mine.read_bytes()
        mine.write_bytes(theirs.read_bytes())
        report = verify_store(path, sample=0)  # the block is recomputed: its values named
        assert not report.ok and any(p.variable == name and p.realization in (4, 5, 6, 7)
                                     for p in report.problems), str(report)
        info = store_info(path)
        assert not info["complete"] and name in str(info["damage"]) or info["damage"], info
        code, out, _ = cli("info", str(path))
        assert "DAMAGED" in out
        mine.write_bytes(raw)
    assert verify_store(path, sample=0).ok


def test_a_missing_ledger_is_refused_with_one_line(
        stores: dict[str, Path], tmp_path: Path,
        cli: Callable[..., tuple[int, str, str]]) -> None:
    path = _copy(stores["plain"], tmp_path)
    shutil.rmtree(path / "_ledger")
    for argv in (["info", str(path)], ["verify", str(path)],
                 ["report", str(path), "--out", str(tmp_path / "r")]):
        code, _, err = cli(*argv)
        assert code == EXIT_INVALID and "ledger" in _one_line(err), (argv, err)
    with pytest.raises(StoreError, match="ledger"):
        summarize(path)
