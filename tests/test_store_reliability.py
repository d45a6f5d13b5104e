"""One writer per store whatever the path, an overwrite that a kill at any moment leaves whole,
a template whose cost does not grow with the realizations, bounded workers, a scheduler
handshake that times out, and a full disk reported in one line (issue 13, items 1-8)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import dask.array as da
import numpy as np
import pytest
import xarray as xr
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec

from pipeline.cli import EXIT_FAILED, EXIT_INVALID, EXIT_OK, main
from pipeline.study import resolve_study, run_study
from pipeline.study.faults import ENV as FAULT_ENV
from pipeline.study.store.layout import (
    Layout,
    estimate_bytes,
    root_attrs,
    template_coords,
    variable_specs,
    write_template,
)
from pipeline.study.store.lock import lock_file, resolve_store, store_lock
from pipeline.study.store.replace import format_bytes, leftovers
from pipeline.study.verify.verify import verify_store

#: 4-car LTB, modes only, 3 blocks of 2: a store in a fraction of a second.
A: dict[str, Any] = {
    "name": "a",
    "realizations": 6,
    "seed": 1,
    "model": {"preset": "LTB", "n_cars": 4},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 3}},
    "run": {"block_size": 2},
}
B: dict[str, Any] = {**A, "name": "b", "seed": 2}  # shares A's (never changed) tables


def _exit_code(*argv: str) -> int:
    """``pipeline ARGV`` in this process: its exit code."""
    try:
        return main(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = _exit_code(*argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("pipeline: error: ") and "Traceback" not in err
    return lines[0]


def _beside(store: Path) -> list[str]:
    """Hidden names beside the store (lock, temporary, old or new store)."""
    return sorted(p.name for p in store.parent.iterdir() if p.name.startswith(f".{store.name}"))


def _study_of(store: Path) -> str:
    return str(zarr.open_group(store, mode="r", use_consolidated=False).attrs["study_name"])


# ------------------------------------------------------------------ the template
def _xarray_template(path: Path, data: dict[str, Any]) -> None:
    """What xarray writes for the store's Dataset (lazy data, never computed)."""
    rs = resolve_study(data)
    layout = Layout.of(rs, True)
    sizes = layout.sizes
    data_vars = {}
    for name, spec in variable_specs(rs, True).items():
        dims = rs.sweep_dims + spec.dims
        arr = da.full(tuple(sizes[d] for d in dims), spec.fill, dtype=np.dtype(spec.dtype),
                      chunks=layout.chunks_of(dims))
        data_vars[name] = xr.Variable(dims, arr, {"units": spec.units,
                                                  "long_name": spec.long_name, **spec.attrs})
    coords = {n: xr.Variable(d, np.arange(len(v)) if isinstance(v, range) else v, a)
              for n, (d, v, a) in template_coords(rs).items()}
    ds = xr.Dataset(data_vars, coords=coords, attrs=root_attrs(rs, True))
    codecs = (ZstdCodec(level=0, checksum=False), Crc32cCodec())
    ds.to_zarr(path, mode="w-", compute=False, consolidated=False, zarr_format=3,
               encoding={n: {"compressors": codecs} for n in ds.variables})


def _metadata(path: Path) -> dict[str, Any]:
    out = {}
    for f in sorted(path.rglob("zarr.json")):
        rel = str(f.relative_to(path))
        if not rel.startswith("_ledger"):
            meta = json.loads(f.read_text())
            meta.pop("consolidated_metadata", None)
            out[rel] = meta
    return out


#: changes to the light study: two sweep dims (one a pair of paths) and a stopping rule
SWEEP_STOP: dict[str, Any] = dict(
    realizations=3, analyses={"modal": {"n_modes": 2}}, run={"block_size": 2},
    sweep=[{"name": "k_alpha", "path": "model.dimensionless.k_alpha", "values": [20.0, 30.0]},
           {"name": "pair", "path": ["model.dimensionless.k_f", "model.dimensionless.k_b"],
            "values": [[1.0, 1.0], [1.5, 2.0]]}],
    stopping={"statistic": "frequency_mean", "mode": 1, "target": 0.1, "check_every": 2,
              "min_realizations": 2})


@pytest.mark.parametrize("changes", [{}, SWEEP_STOP], ids=["light", "sweep_stopping"])
def test_template_metadata_is_what_xarray_writes(tmp_path: Path, changes: dict[str, Any],
                                                 study: Callable[..., dict[str, Any]]) -> None:
    """zarr-direct creation: every zarr.json (attrs, _FillValue, coordinates, dims, chunks,
    codecs) equals xarray's for the same Dataset."""
    data = study(**changes)
    _xarray_template(tmp_path / "xr.zarr", data)
    write_template(tmp_path / "new.zarr", Layout.of(resolve_study(data), True))
    ref, new = _metadata(tmp_path / "xr.zarr"), _metadata(tmp_path / "new.zarr")
    assert sorted(ref) == sorted(new)
    for key in ref:
        assert new[key] == ref[key], key
    ledger = zarr.open_group(tmp_path / "new.zarr" / "_ledger", mode="r")
    assert set(ledger.attrs) == {"block_size", "n_blocks", "created_unix", "description",
                                 "root_attrs_sha256"}
    for name, arr in zarr.open_group(tmp_path / "new.zarr", mode="r").arrays():
        assert any(isinstance(c, Crc32cCodec) for c in arr.metadata.codecs), name


_RSS = """
import resource, sys, time
from pipeline.study import resolve_study
from pipeline.study.store.prepare import prepare_store
rs = resolve_study({data!r})
t0 = time.perf_counter()
prepare_store(rs, __import__("pathlib").Path({path!r}), overwrite=False, measures=True)
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _creation(tmp: Path, n: int, study: Callable[..., dict[str, Any]],
              env: dict[str, str]) -> tuple[float, int]:
    code = _RSS.format(data=study(realizations=n, run={"block_size": 500}),
                       path=str(tmp / f"r{n}.zarr"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    seconds, rss = proc.stdout.split()
    return float(seconds), int(rss)


def test_creation_cost_does_not_grow_with_the_realizations(
        tmp_path: Path, study: Callable[..., dict[str, Any]],
        subprocess_env: dict[str, str]) -> None:
    """1e6 realizations: peak RSS within 1.5x of 1e3, created in seconds (was 70 s, 2.5 GB)."""
    t_small, rss_small = _creation(tmp_path, 1000, study, subprocess_env)
    t_big, rss_big = _creation(tmp_path, 1_000_000, study, subprocess_env)
    assert rss_big <= 1.5 * rss_small, (rss_small, rss_big)
    assert t_big < 10.0, t_big
    assert verify_store(tmp_path / "r1000000.zarr", sample=0).ok


def test_1e8_realizations_are_refused_up_front_with_the_size(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], study: Callable[..., dict[str, Any]],
        write_study: Callable[..., Path]) -> None:
    data = study(realizations=100_000_000, analyses={"modal": {"n_modes": 16}},
                 run={"block_size": 500})
    path = write_study(data)
    store = tmp_path / "out" / "huge.zarr"
    t0 = time.perf_counter()
    code, _, err = _cli(capsys, "run", str(path), "--store", str(store), "--workers", "0",
                        "--no-progress")
    assert time.perf_counter() - t0 < 30
    needed = estimate_bytes(Layout.of(resolve_study(data), True))
    if shutil.disk_usage(tmp_path).free > needed:  # pragma: no cover - a machine that fits it
        pytest.skip("this machine has the space")
    assert code == EXIT_INVALID
    line = _one_line(err)
    assert f"the store needs up to {format_bytes(needed)} (uncompressed)" in line
    assert "are free on that file system" in line
    assert not (tmp_path / "out").exists()  # nothing created, not even the parent


# ------------------------------------------------------------------ the lock
def test_two_paths_to_one_store_share_one_lock(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               write_study: Callable[..., Path]) -> None:
    """alias.zarr -> real/t.zarr: a run through either path is refused while the other holds
    the store (a second study could otherwise mix its blocks into it)."""
    (tmp_path / "real").mkdir()
    real = tmp_path / "real" / "t.zarr"
    alias = tmp_path / "alias.zarr"
    alias.symlink_to(real)
    fa, fb = write_study(A, "a.toml"), write_study(B, "b.toml")
    assert resolve_store(alias) == resolve_store(real)
    with store_lock(resolve_store(alias)):
        code, _, err = _cli(capsys, "run", str(fb), "--store", str(real), "--overwrite",
                            "--workers", "0", "--no-progress")
        assert code == EXIT_INVALID
        assert "another 'pipeline run' (pid " in _one_line(err)
        code, _, err = _cli(capsys, "run", str(fa), "--store", str(alias), "--workers", "0",
                            "--no-progress")
        assert code == EXIT_INVALID and "another 'pipeline run'" in _one_line(err)
    assert not real.exists()
    assert _cli(capsys, "run", str(fa), "--store", str(alias), "--workers", "0",
                "--no-progress")[0] == EXIT_OK
    assert _beside(real) == [] and _beside(alias) == []  # the lock file went with the run
    # --overwrite through the symlink replaces the store it names, the link stays
    assert _cli(capsys, "run", str(fb), "--store", str(alias), "--overwrite", "--workers", "0",
                "--no-progress")[0] == EXIT_OK
    assert alias.is_symlink() and _study_of(real) == "b"
    assert verify_store(real, sample=6).ok and _beside(real) == []


def test_concurrent_runs_through_two_paths(tmp_path: Path, write_study: Callable[..., Path],
                                           run_cli: Callable[..., subprocess.CompletedProcess[str]],
                                           start_cli: Callable[..., subprocess.Popen[str]]) -> None:
    """A real second process: the first is stopped after its first block (holding the lock),
    the second, through another path, is refused; the first then completes."""
    (tmp_path / "real").mkdir()
    real, alias = tmp_path / "real" / "t.zarr", tmp_path / "alias.zarr"
    alias.symlink_to(real)
    fa, fb = write_study(A, "a.toml"), write_study(B, "b.toml")
    first = start_cli("run", str(fa), "--store", str(alias), "--workers", "0", "--no-progress",
                      env={FAULT_ENV: "stop:run:block@1"}, stdout=subprocess.PIPE,
                      stderr=subprocess.PIPE)
    try:
        _wait_stopped(first.pid)
        second = run_cli("run", str(fb), "--store", str(real), "--overwrite", "--workers", "0",
                         "--no-progress", timeout=120)
        assert second.returncode == EXIT_INVALID
        assert f"another 'pipeline run' (pid {first.pid})" in _one_line(second.stderr)
    finally:
        os.kill(first.pid, signal.SIGCONT)
    out, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    assert _study_of(real) == "a" and verify_store(real, sample=6).ok
    assert _beside(real) == []


def _wait_stopped(pid: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/stat") as fh:
            if fh.read().rsplit(")", 1)[1].split()[0] == "T":
                return
        time.sleep(0.02)
    raise AssertionError("the process did not reach its stop point")


def test_lock_released_on_sigkill_and_removed_by_the_next_run(
        tmp_path: Path, write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    fa = write_study(A, "a.toml")
    store = tmp_path / "k.zarr"
    killed = run_cli("run", str(fa), "--store", str(store), "--workers", "0", "--no-progress",
                     env={FAULT_ENV: "kill:run:block@1"}, timeout=120)
    assert killed.returncode == -signal.SIGKILL
    assert lock_file(store).exists()  # left behind by SIGKILL, but not locked
    summary = run_study(resolve_study(A), store, workers=0, progress=False)
    assert summary.complete and summary.blocks_skipped == 1
    assert _beside(store) == []


def test_a_run_waiting_for_the_lock_takes_the_new_file(tmp_path: Path) -> None:
    """The holder unlinks the lock file while still holding it; a run retrying meanwhile must
    lock the file the path names afterwards, not the unlinked one."""
    store = tmp_path / "w.zarr"
    held = threading.Event()
    release = threading.Event()

    def holder() -> None:
        with store_lock(store):
            held.set()
            release.wait(5)

    t = threading.Thread(target=holder)
    t.start()
    held.wait(5)
    threading.Timer(0.1, release.set).start()
    with store_lock(store):  # retries within its window, then gets the lock
        assert lock_file(store).exists()
        fd = os.open(lock_file(store), os.O_RDONLY)
        try:
            assert os.pread(fd, 32, 0).decode() == str(os.getpid())
        finally:
            os.close(fd)
    t.join(5)
    assert not lock_file(store).exists()


def test_a_store_inside_a_store_is_refused(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str],
                                           write_study: Callable[..., Path]) -> None:
    fa = write_study(A, "a.toml")
    outer = tmp_path / "outer.zarr"
    assert _cli(capsys, "run", str(fa), "--store", str(outer), "--workers", "0",
                "--no-progress")[0] == EXIT_OK
    inner = outer / "frequency" / "c" / "inner.zarr"
    code, _, err = _cli(capsys, "run", str(fa), "--store", str(inner), "--workers", "0",
                        "--no-progress")
    assert code == EXIT_INVALID and f"is inside the Zarr store {outer}" in _one_line(err)
    assert not inner.exists() and not (outer / "frequency" / "c" / ".inner.zarr.lock").exists()
    # a store some older version let in is not deleted by an overwrite of the outer one
    shutil.copytree(outer, tmp_path / "elsewhere.zarr")
    shutil.move(tmp_path / "elsewhere.zarr", inner)
    code, _, err = _cli(capsys, "run", str(fa), "--store", str(outer), "--overwrite",
                        "--workers", "0", "--no-progress")
    assert code == EXIT_INVALID and "holds another store" in _one_line(err)
    assert (inner / "zarr.json").is_file()


# ------------------------------------------------------------------ overwrite, killed
#: kill points of `run --overwrite` (B over a complete store of A), the default suite's few
FEW = ["create:array@3", "create:done", "overwrite:built", "overwrite:aside",
       "overwrite:delete@3"]


def _all_points(old: Path) -> list[str]:
    """Every named moment of an overwrite of A by B (>= 30): each array's metadata, each
    coordinate chunk, the swap's steps, each entry of the old store deleted, the first block."""
    arrays = sum(1 for f in old.rglob("zarr.json") if '"array"' in f.read_text())
    entries = len(list(old.iterdir()))
    points = [f"create:array@{k}" for k in range(1, arrays + 1, 2)]
    points += ["create:coords@1", "create:coords@4", "create:done", "overwrite:built",
               "overwrite:aside", "overwrite:swapped"]
    points += [f"overwrite:delete@{k}" for k in range(1, entries + 1, 3)]
    points += ["run:block@1", "run:block@2"]
    return points


def _kill_overwrite_at(tmp: Path, point: str, old: Path, write_study: Callable[..., Path],
                       run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    store = tmp / point.replace(":", "-").replace("@", "-") / "s.zarr"
    store.parent.mkdir()
    shutil.copytree(old, store)
    fb = write_study(B, "b.toml", directory=store.parent)
    args = ("run", str(fb), "--store", str(store), "--overwrite", "--workers", "0",
            "--no-progress")
    killed = run_cli(*args, env={FAULT_ENV: f"kill:{point}"}, timeout=120)
    assert killed.returncode == -signal.SIGKILL, (point, killed.stderr)
    if (store / "zarr.json").exists():  # the old store, whole, or the new one, whole
        assert _study_of(store) in ("a", "b"), point
        report = verify_store(store, sample=2)
        assert report.ok, (point, str(report))
    else:  # between the two renames: both whole beside the path
        assert point == "overwrite:aside", point
    # the resume in this process: only the kill needs a process of its own
    assert _exit_code(*args) == EXIT_OK, point
    assert _study_of(store) == "b"
    assert verify_store(store, sample=6).ok, point
    assert _beside(store) == [] and leftovers(store) == [], (point, _beside(store))


@pytest.fixture(scope="module")
def old_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("old") / "a.zarr"
    run_study(resolve_study(A), path, workers=0, progress=False)
    return path


@pytest.mark.parametrize("point", FEW)
def test_overwrite_killed_leaves_a_whole_store(
        tmp_path: Path, old_store: Path, point: str, write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    _kill_overwrite_at(tmp_path, point, old_store, write_study, run_cli)


@pytest.mark.slow
@pytest.mark.parametrize("part", range(4))  # every 4th point each: the four share the cores
def test_overwrite_killed_at_every_phase(
        tmp_path: Path, old_store: Path, write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]], part: int) -> None:
    points = _all_points(old_store)
    assert len(points) >= 30, len(points)
    for point in points[part::4]:
        _kill_overwrite_at(tmp_path, point, old_store, write_study, run_cli)


# ------------------------------------------------------------------ resources
def test_workers_are_bounded_by_the_cores(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          write_study: Callable[..., Path]) -> None:
    fa = write_study(A, "a.toml")
    store = tmp_path / "w.zarr"
    t0 = time.perf_counter()
    code, _, err = _cli(capsys, "run", str(fa), "--store", str(store), "--workers", "1000",
                        "--no-progress")
    assert code == EXIT_INVALID and time.perf_counter() - t0 < 5
    cores = len(os.sched_getaffinity(0))
    assert f"--workers 1000: at most {cores}" in _one_line(err)
    assert not store.exists() and _beside(store) == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_scheduler_handshake_times_out_on_a_non_dask_listener(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        write_study: Callable[..., Path]) -> None:
    port = _free_port()
    http = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind",
                             "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        fa = write_study(A, "a.toml")
        store = tmp_path / "h.zarr"
        t0 = time.perf_counter()
        code, _, err = _cli(capsys, "run", str(fa), "--store", str(store), "--scheduler",
                            f"tcp://127.0.0.1:{port}", "--no-progress")
        elapsed = time.perf_counter() - t0
    finally:
        http.terminate()
        http.wait(10)
    assert code == EXIT_FAILED and elapsed < 30, elapsed
    assert f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in _one_line(err)
    assert _beside(store) == []  # the lock was released


# ------------------------------------------------------------------ a full disk
_IN_NAMESPACE = r"""
import json, os, signal, subprocess, sys, time
mnt, study_file, cmd = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
env = dict(os.environ)
def stopped(pid):
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[0] == "T"
def fill():
    try:
        with open(os.path.join(mnt, "filler"), "wb") as fh:
            while True:
                fh.write(b"x" * 4096); fh.flush()
    except OSError:
        pass
out = {}
for phase in ("create:array@5", "run:block@1"):
    if os.path.exists(os.path.join(mnt, "filler")):
        os.remove(os.path.join(mnt, "filler"))
    store = os.path.join(mnt, "s.zarr")
    env["PIPELINE_FAULT"] = "stop:" + phase
    p = subprocess.Popen(cmd + ["run", study_file, "--store", store, "--workers", "0",
                                "--no-progress"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    while not stopped(p.pid):
        time.sleep(0.02)
    fill()
    os.kill(p.pid, signal.SIGCONT)
    so, se = p.communicate(timeout=120)
    os.remove(os.path.join(mnt, "filler"))
    out[phase] = {"code": p.returncode, "stderr": se, "listing": sorted(os.listdir(mnt))}
    if phase.startswith("run"):
        env.pop("PIPELINE_FAULT")
        r = subprocess.run(cmd + ["run", study_file, "--store", store, "--workers", "0",
                                  "--no-progress"], env=env, capture_output=True, text=True)
        out["resume"] = {"code": r.returncode, "stdout": r.stdout, "stderr": r.stderr}
        import shutil; shutil.copytree(store, sys.argv[4])
print(json.dumps(out))
"""


def test_disk_full_is_one_line_and_leaves_a_consistent_store(
        tmp_path: Path, study: Callable[..., dict[str, Any]], write_study: Callable[..., Path],
        science: Callable[[Path], xr.Dataset], pipeline_cmd: Callable[..., list[str]],
        subprocess_env: dict[str, str]) -> None:
    if not shutil.which("unshare"):
        pytest.skip("needs unshare (util-linux) for a small tmpfs")
    probe = subprocess.run(["unshare", "-Urm", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("user namespaces are not available here")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    fa = write_study(study(A, realizations=40, run={"block_size": 4}), "a.toml")
    script = tmp_path / "inside.py"
    script.write_text(_IN_NAMESPACE)
    copy = tmp_path / "resumed.zarr"
    sh = (f"mount -t tmpfs -o size=8m none {mnt} && {sys.executable} {script} {mnt} {fa} "
          f"'{json.dumps(pipeline_cmd())}' {copy}")
    proc = subprocess.run(["unshare", "-Urm", "sh", "-c", sh], capture_output=True, text=True,
                          env=subprocess_env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    create = out["create:array@5"]
    assert create["code"] == EXIT_INVALID, create
    assert "no space left on the device while creating the store" in _one_line(create["stderr"])
    assert create["listing"] == ["filler"] or create["listing"] == [], create  # no temp dir
    run = out["run:block@1"]
    assert run["code"] == EXIT_FAILED, run
    line = _one_line(run["stderr"])
    assert "the disk is full" in line and "run again to resume" in line
    assert out["resume"]["code"] == 0, out["resume"]
    reference = tmp_path / "reference.zarr"
    run_study(resolve_study(study(A, realizations=40, run={"block_size": 4})), reference,
              workers=0, progress=False)
    xr.testing.assert_identical(science(copy), science(reference))


def test_root_dir_and_empty_store_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str],
                                        write_study: Callable[..., Path]) -> None:
    fa = write_study(A, "a.toml")
    monkeypatch.chdir(tmp_path)
    before = sorted(os.listdir(tmp_path))
    code, _, err = _cli(capsys, "run", str(fa), "--store", "", "--workers", "0")
    assert code == EXIT_INVALID and "--store: the path is empty" in _one_line(err)
    code, _, err = _cli(capsys, "run", str(fa), "--store", "/", "--workers", "0")
    line = _one_line(err)
    assert code == EXIT_INVALID and "file system root" in line and "chmod" not in line
    long = "x" * 250 + ".zarr"
    code, _, err = _cli(capsys, "run", str(fa), "--store", long, "--workers", "0")
    assert code == EXIT_INVALID and "the store's name is 255 bytes long" in _one_line(err)
    assert sorted(os.listdir(tmp_path)) == before
    assert not (tmp_path.parent / f".{tmp_path.name}.lock").exists()


def test_dangling_symlink_store(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                write_study: Callable[..., Path]) -> None:
    fa = write_study(A, "a.toml")
    link = tmp_path / "link.zarr"
    link.symlink_to(tmp_path / "target.zarr")
    code, _, err = _cli(capsys, "info", str(link))
    assert code == EXIT_INVALID and "which does not exist" in _one_line(err)
    assert _cli(capsys, "run", str(fa), "--store", str(link), "--workers", "0",
                "--no-progress")[0] == EXIT_OK  # the store is made where the link points
    assert (tmp_path / "target.zarr" / "zarr.json").is_file() and link.is_symlink()


def test_run_summary_and_validate_use_plurals(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str],
                                              study: Callable[..., dict[str, Any]],
                                              write_study: Callable[..., Path]) -> None:
    one = study(A, realizations=2, run={"block_size": 2})
    f = write_study(one, "one.toml")
    code, out, _ = _cli(capsys, "validate", str(f))
    assert code == EXIT_OK and "2 realizations x 1 grid point (" in out
    code, out, _ = _cli(capsys, "run", str(f), "--store", str(tmp_path / "o.zarr"),
                        "--workers", "0", "--no-progress")
    assert code == EXIT_OK and "this run: 1 block, 2 realizations" in out
    assert "0 blocks already done" in out
    code, out, _ = _cli(capsys, "run", str(f), "--store", str(tmp_path / "o.zarr"),
                        "--workers", "0", "--no-progress")
    assert "nothing to compute (1 block already done)" in out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    import pipeline

    code, out, _ = _cli(capsys, "--version")
    assert code == 0 and out.strip() == f"pipeline {pipeline.__version__}"


def test_ctrl_c_prints_one_line(tmp_path: Path, study: Callable[..., dict[str, Any]],
                                write_study: Callable[..., Path],
                                start_cli: Callable[..., subprocess.Popen[str]]) -> None:
    """SIGINT to the whole process group, as a terminal sends it: one line, exit 130, no
    worker tracebacks."""
    slow = study(name="slow", realizations=400, run={"block_size": 20},
                 analyses={"modal": {"n_modes": 16},
                           "critical_speed": {"u_max": 15.0}})  # (above the onset: no warning)
    f = write_study(slow, "slow.toml")
    store = tmp_path / "slow.zarr"
    proc = start_cli("run", str(f), "--store", str(store), "--workers", "1", "--no-progress",
                     start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        bw = store / "_ledger" / "block_writes" / "c" / "0" / "0"
        while not bw.exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    line = _one_line(err)
    assert "interrupted; completed blocks are kept" in line
    assert _beside(store) == []
