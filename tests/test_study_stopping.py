"""The study's Monte Carlo stopping rule ([stopping]): where it stops, and that the store is
the same for every block size, worker count and interruption."""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr

from pipeline import results, stats
from pipeline.report import build_report, fig_convergence
from pipeline.study import resolve_study, run_study, store_info
from pipeline.study.definition.config import STOPPING_STATISTICS
from pipeline.study.sampling.stopping import StoppingMonteCarlo
from pipeline.study.store.layout import consolidate
from pipeline.study.verify.verify import verify_store


@pytest.fixture(scope="module")
def modal_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """Modes and measures only (fast): stop on the mean localization factor of mode 1."""
    return study(
        realizations=600, analyses={"modal": {"n_modes": 6}},
        stopping={"statistic": "localization_factor_mean", "mode": 1, "target": 0.03,
                  "check_every": 30})


@pytest.fixture(scope="module")
def speed_study(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """With critical speeds: stop on P(u_cr < ordered u_cr), which needs the reference task
    too."""
    return study(
        realizations=240, analyses={"modal": {"n_modes": 6}, "critical_speed": {"u_max": 15.0}},
        stopping={"statistic": "below_ordered_probability", "target": 0.08, "check_every": 20,
                  "min_realizations": 60})


def _without_rule(data: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(data)
    out.pop("stopping")
    return out


def _uncut(path: Path) -> None:
    """Give a stopped store back the ``realization`` length of the study (as it is before
    the run's last step cuts it, e.g. when a run is killed between a decision and its trim)."""
    root = zarr.open_group(path, mode="r+", use_consolidated=False)
    R = int(root.attrs["n_realizations"])  # type: ignore[arg-type]
    for _, arr in root.arrays():
        dims = tuple(arr.metadata.dimension_names or ())  # type: ignore[union-attr]
        if "realization" in dims:
            shape = list(arr.shape)
            shape[dims.index("realization")] = R
            arr.resize(tuple(shape))
    root["realization"][:] = np.arange(R)  # type: ignore[index]
    consolidate(path)


def _expected_stop(full: xr.Dataset, rule: dict[str, Any]) -> tuple[int, float]:
    """The first checkpoint whose CI half-width meets the target, from ``convergence`` of a
    run of all realizations without the rule."""
    cv = results.convergence(full, rule["statistic"])
    if "mode" in cv.dims:
        cv = cv.sel(mode=rule["mode"])
    half = (cv.ci.sel(bound="upper") - cv.ci.sel(bound="lower")) / 2
    done = results.completed(full).values
    R = full.sizes["realization"]
    minimum = rule.get("min_realizations", 0)
    for c in sorted({*range(rule["check_every"], R + 1, rule["check_every"]), R}):
        h = float(half.sel(n=int(done[:c].sum())))
        if c >= minimum and h <= rule["target"]:
            return c, h
    return R, float("nan")


@pytest.fixture(scope="module")
def modal_runs(tmp_path_factory: pytest.TempPathFactory, study: Callable[..., dict[str, Any]],
               modal_study: dict[str, Any]) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("stopping")
    out = {}
    for name, data, workers in (("b50", study(modal_study, run={"block_size": 50}), 0),
                                ("b7", study(modal_study, run={"block_size": 7}), 0),
                                ("b64w2", study(modal_study, run={"block_size": 64}), 2),
                                ("full", _without_rule(study(modal_study,
                                                             run={"block_size": 100})), 0)):
        out[name] = root / f"{name}.zarr"
        run_study(resolve_study(data), out[name], workers=workers, progress=False)
    return out


def test_rule_statistics_are_the_convergence_statistics() -> None:
    assert set(STOPPING_STATISTICS) == set(stats.CONVERGENCE_STATISTICS)


def test_stop_is_the_first_checkpoint_meeting_the_target(modal_runs: dict[str, Path],
                                                         modal_study: dict[str, Any]) -> None:
    with xr.open_zarr(modal_runs["full"]) as full, xr.open_zarr(modal_runs["b50"]) as ds:
        c, h = _expected_stop(full, modal_study["stopping"])
        n = int(ds.stopping_realizations)
        assert 30 < n == c < modal_study["realizations"]  # stops early, not at the first check
        assert int(ds.stopping_target_met) == 1
        assert float(ds.stopping_halfwidth) == h <= 0.03  # the same bits as convergence
        # the used realizations equal those of the run without the rule, bit for bit
        for name in ("frequency", "localization_factor", "mode_shape", "factor_k_f"):
            xr.testing.assert_identical(ds[name].isel(realization=slice(0, n)).load(),
                                        full[name].isel(realization=slice(0, n)).load())
        # nothing past the stop: fill values only
        tail = ds.isel(realization=slice(n, None))
        assert bool(tail.frequency.isnull().all()) and bool(tail.factor_k_f.isnull().all())
        assert not tail.localization_class.any()
        s = results.summarize(ds)
        assert int(s.n_completed) == n


def test_stop_does_not_depend_on_block_size_or_workers(
        modal_runs: dict[str, Path], science: Callable[[Path], xr.Dataset]) -> None:
    ref = science(modal_runs["b50"])
    assert int(ref.stopping_realizations) % 7 != 0 and int(ref.stopping_realizations) % 64
    for other in ("b7", "b64w2"):
        xr.testing.assert_identical(ref, science(modal_runs[other]))


@pytest.mark.slow
def test_stopped_store_reads_as_complete(modal_runs: dict[str, Path], tmp_path: Path) -> None:
    path = modal_runs["b7"]
    info = store_info(path)
    n = int(info["stopping"][0]["realizations"])
    assert info["complete"] and info["realizations"] == info["realizations_done"] == n
    rep = verify_store(path, sample=4, seed=3)
    assert rep.ok, [p.message for p in rep.problems]
    assert all(r < n for _, r in rep.sampled)
    result = build_report(path, tmp_path / "report")
    assert result.completion["realizations_planned"] == n
    assert result.completion["stopping_stopped_early"] == 1
    assert "Stopping rule: 1 of 1 grid point(s) stopped" in result.html.read_text()
    with xr.open_zarr(path) as ds:
        fig = fig_convergence(results.convergence_panels(ds))
    assert "localization_factor_mean[1]" == next(iter(fig["lines"]))  # the rule's statistic first
    half = fig["axes"][len(fig["lines"])]  # the extra panel: CI half-width against n
    labels = [ln.get_label() for ln in half.get_lines()]
    assert "target 0.03" in labels and "CI half-width" in labels
    target = next(ln for ln in half.get_lines() if ln.get_label() == "target 0.03")
    assert target.get_ydata()[0] == 0.03


def test_verify_flags_values_past_the_stop(modal_runs: dict[str, Path], tmp_path: Path
                                           ) -> None:
    import shutil

    path = tmp_path / "tampered.zarr"
    shutil.copytree(modal_runs["b7"], path)
    _uncut(path)  # a store killed before its cut: the rows past the stop are there, blank
    with xr.open_zarr(path) as ds:
        n = int(ds.stopping_realizations)
    assert verify_store(path, sample=0).ok  # blank past the stop: sound
    root = zarr.open_group(path, mode="r+", use_consolidated=False)
    freq = root["frequency"]
    assert isinstance(freq, zarr.Array)
    freq[n + 1] = np.ones(6)  # inside the block that straddles the stop (blocks of 7)
    rep = verify_store(path, sample=0)
    assert not rep.ok and any(p.kind == "past_stop" for p in rep.problems)


def test_unmet_target_runs_every_realization(tmp_path: Path, study: Callable[..., dict[str, Any]],
                                             science: Callable[[Path], xr.Dataset],
                                             modal_study: dict[str, Any]) -> None:
    data = study(modal_study, realizations=90, run={"block_size": 40})
    data["stopping"] = {**modal_study["stopping"], "target": 1e-6}
    s = run_study(resolve_study(data), tmp_path / "a.zarr", workers=0, progress=False)
    assert s.complete and s.realizations_done == 90 and "without meeting" in s.line()
    run_study(resolve_study(_without_rule(data)), tmp_path / "b.zarr", workers=0,
              progress=False)
    a, b = science(tmp_path / "a.zarr"), science(tmp_path / "b.zarr")
    assert int(a.stopping_realizations) == 90 and int(a.stopping_target_met) == 0
    xr.testing.assert_identical(a.drop_vars([v for v in a.data_vars if str(v).startswith(
        "stopping_")]), b.drop_vars([]).assign_attrs(a.attrs))


class _Interrupt(Exception):
    pass


def test_interrupted_and_resumed_runs_stop_at_the_same_place(
        modal_runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        study: Callable[..., dict[str, Any]], science: Callable[[Path], xr.Dataset],
        modal_study: dict[str, Any]) -> None:
    ref = science(modal_runs["b50"])
    data = study(modal_study, run={"block_size": 50})
    path = tmp_path / "resumed.zarr"
    original = StoppingMonteCarlo.receive
    seen = [0]

    def receive_some(self: StoppingMonteCarlo, task: Any, arrays: Any) -> None:
        if seen[0] == 2:  # the reference task and block 0 are written
            raise _Interrupt
        seen[0] += 1
        original(self, task, arrays)

    monkeypatch.setattr(StoppingMonteCarlo, "receive", receive_some)
    with pytest.raises(_Interrupt):
        run_study(resolve_study(data), path, workers=0, progress=False)
    monkeypatch.setattr(StoppingMonteCarlo, "receive", original)
    with xr.open_zarr(path) as ds:
        assert int(ds.stopping_realizations) == 0  # not decided when interrupted
    run_study(resolve_study(data), path, workers=0, progress=False)
    xr.testing.assert_identical(ref, science(path))


def test_a_run_killed_between_decision_and_trim_is_trimmed_on_resume(
        modal_runs: dict[str, Path], tmp_path: Path, study: Callable[..., dict[str, Any]],
        science: Callable[[Path], xr.Dataset], modal_study: dict[str, Any]) -> None:
    """The decision is written first; data past it are blanked after. Put data back past the
    stop (as a kill before the trim leaves them) and resume: the store ends up the same."""
    import shutil

    path = tmp_path / "untrimmed.zarr"
    shutil.copytree(modal_runs["b50"], path)
    _uncut(path)  # killed before the trim: not cut either
    with xr.open_zarr(modal_runs["full"]) as full, xr.open_zarr(path) as ds:
        n = int(ds.stopping_realizations)
        full_freq = full.frequency.values
    root = zarr.open_group(path, mode="r+", use_consolidated=False)
    freq, ledger = root["frequency"], root["_ledger/block_writes"]
    assert isinstance(freq, zarr.Array) and isinstance(ledger, zarr.Array)
    freq[n:] = full_freq[n:]
    assert freq.shape[0] == full_freq.shape[0] > n
    ledger[0, :] = 1
    # as the run's writer had sealed them: the chunk checksums of the blocks it wrote
    crc = root["_ledger/block_crc"]
    assert isinstance(crc, zarr.Array)
    j = str(crc.attrs["arrays"]).split().index("frequency")
    for b in range(crc.shape[1]):
        chunk = (path / "frequency" / "c" / str(b) / "0").read_bytes()
        crc[0, b, j] = int.from_bytes(chunk[-4:], "little")
    s = run_study(resolve_study(study(modal_study, run={"block_size": 50})), path, workers=0,
                  progress=False)
    assert s.blocks_computed == 0
    xr.testing.assert_identical(science(modal_runs["b50"]), science(path))


@pytest.mark.slow
def test_the_ordered_reference_feeds_a_below_ordered_rule(tmp_path: Path,
                                                          study: Callable[..., dict[str, Any]],
                                                          science: Callable[[Path], xr.Dataset],
                                                          speed_study: dict[str, Any]) -> None:
    """P(u_cr < ordered u_cr) needs the grid point's reference task; two workers and one
    give the stop of the convergence of a full run."""
    a = run_study(resolve_study(study(speed_study, run={"block_size": 32})), tmp_path / "a.zarr",
                  workers=2, progress=False)
    run_study(resolve_study(study(speed_study, run={"block_size": 50})), tmp_path / "b.zarr",
              workers=0, progress=False)
    run_study(resolve_study(_without_rule(study(speed_study, run={"block_size": 80}))),
              tmp_path / "full.zarr", workers=0, progress=False)
    assert a.complete and "stopped at" in a.line()
    xr.testing.assert_identical(science(tmp_path / "a.zarr"), science(tmp_path / "b.zarr"))
    with xr.open_zarr(tmp_path / "full.zarr") as full, xr.open_zarr(tmp_path / "a.zarr") as ds:
        c, h = _expected_stop(full, speed_study["stopping"])
        assert int(ds.stopping_realizations) == c < speed_study["realizations"]
        assert float(ds.stopping_halfwidth) == h
        assert c >= 60  # min_realizations holds


def test_running_estimate_equals_convergence_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    R = 501
    x = rng.normal(size=R)
    x[rng.random(R) < 0.1] = np.nan
    done = rng.random(R) < 0.9
    ds = xr.Dataset({"critical_speed": ("realization", x),
                     "n_solves": ("realization", np.where(done, 5, 0))})
    for statistic in ("critical_speed_mean", "unstable_probability"):
        cv = results.convergence(ds, statistic)
        est = stats.RunningEstimate(statistic)
        values = x if statistic.endswith("_mean") else (~np.isnan(x)).astype(float)
        pos = 0
        for seg in (1, 10, 100, 3, 387):
            est.extend(values[pos:pos + seg], done[pos:pos + seg])
            pos += seg
            value, lo, hi, n = est.value()
            assert n == int(done[:pos].sum())
            np.testing.assert_array_equal(  # bitwise (NaN = NaN: no CI from one value)
                [value, lo, hi], [float(cv.estimate.sel(n=n)),
                                  float(cv.ci.sel(n=n, bound="lower")),
                                  float(cv.ci.sel(n=n, bound="upper"))])


@pytest.mark.slow
def test_each_sweep_point_stops_on_its_own(tmp_path: Path, study: Callable[..., dict[str, Any]],
                                           science: Callable[[Path], xr.Dataset],
                                           modal_study: dict[str, Any]) -> None:
    data = study(modal_study, realizations=300, sweep=[{
        "name": "width", "path": "disorder[0].distribution.high", "values": [0.05, 0.4]}])
    data["stopping"] = {**modal_study["stopping"], "target": 0.04}
    for name, bs, workers in (("a", 50, 0), ("b", 13, 2)):
        run_study(resolve_study(study(data, run={"block_size": bs})), tmp_path / f"{name}.zarr",
                  workers=workers, progress=False)
    run_study(resolve_study(_without_rule(study(data, run={"block_size": 100}))),
              tmp_path / "full.zarr", workers=0, progress=False)
    a = science(tmp_path / "a.zarr")
    xr.testing.assert_identical(a, science(tmp_path / "b.zarr"))
    with xr.open_zarr(tmp_path / "full.zarr") as full:
        for k in range(2):
            c, h = _expected_stop(full.isel(width=k), data["stopping"])
            n = int(a.stopping_realizations.isel(width=k))
            assert n == c and float(a.stopping_halfwidth.isel(width=k)) == h
            assert bool(a.frequency.isel(width=k, realization=slice(n, None)).isnull().all())
    assert len(set(a.stopping_realizations.values.tolist())) == 2  # different stops
    # every point stopped: the dimension is cut to the larger stop, the smaller one padded
    assert a.sizes["realization"] == int(a.stopping_realizations.max()) < 300


def test_bar_runs_to_the_next_checkpoint_with_the_half_width(
        tmp_path: Path, study: Callable[..., dict[str, Any]],
        modal_study: dict[str, Any]) -> None:
    import io

    from pipeline.study.sampling.stopping import PointMonitor

    rs = resolve_study(study(modal_study, run={"block_size": 30}))
    mon = PointMonitor(rs.study.stopping, rs.realizations, rs.block_size, rs.n_cars)
    assert mon.horizon == 30 < rs.realizations  # the first checkpoint, not the maximum
    out = io.StringIO()
    run_study(rs, tmp_path / "bar.zarr", workers=0, progress=True, stream=out)
    text = out.getvalue()
    with xr.open_zarr(tmp_path / "bar.zarr") as ds:
        n = int(ds.stopping_realizations)
    assert n < rs.realizations
    assert f"/{rs.realizations}" not in text  # never shown against the maximum
    assert f"{n}/{n}" in text and "1/1 stopped" in text
    assert re.search(r"half-width [0-9.e-]+ \(target 0\.03\)", text)


def test_the_store_is_cut_once_every_point_stopped(
        modal_runs: dict[str, Path], modal_study: dict[str, Any], tmp_path: Path,
        study: Callable[..., dict[str, Any]], science: Callable[[Path], xr.Dataset],
        write_study: Callable[..., Path],
        run_cli: Callable[..., Any]) -> None:
    """The ``realization`` dimension ends at the stop (not at the study's maximum), for
    xarray with and without the consolidated metadata; no chunk file lies past it; a resumed
    run computes nothing and leaves it as it is; a run killed in the middle of the cut is
    cut by the next one, to the same store."""
    import shutil

    path = modal_runs["b50"]
    with xr.open_zarr(path) as ds, xr.open_zarr(path, consolidated=False) as raw:
        n = int(ds.stopping_realizations)
        assert ds.sizes["realization"] == raw.sizes["realization"] == n
        assert ds.attrs["n_realizations"] == modal_study["realizations"] > n
        assert int(ds.realization[-1]) == n - 1
    chunks = sorted(p.name for p in (path / "frequency" / "c").iterdir())
    assert chunks == [str(b) for b in range(-(-n // 50))]  # blocks of 50 up to the stop
    info = store_info(path)
    assert info["complete"] and info["realizations"] == n
    assert verify_store(path, sample=3, seed=1).ok
    data = study(modal_study, run={"block_size": 50})
    again = tmp_path / "again.zarr"
    shutil.copytree(path, again)
    s = run_study(resolve_study(data), again, workers=0, progress=False)
    assert s.blocks_computed == 0 and s.realizations_done == n
    xr.testing.assert_identical(science(path), science(again))

    killed = tmp_path / "killed.zarr"
    study_file = write_study(data)
    r = run_cli("run", str(study_file), "--store", str(killed), "--workers", "0",
                "--no-progress", env={"PIPELINE_FAULT": "kill:cut:array@3"})
    assert r.returncode == -9, r.stderr  # killed with some arrays cut, others not
    root = zarr.open_group(killed, mode="r", use_consolidated=False)
    lengths = {a.shape[0] for name, a in root.arrays() if name in ("frequency", "realization",
                                                                   "mode_shape", "factor_k_f")}
    assert lengths == {n, modal_study["realizations"]}
    r = run_cli("run", str(study_file), "--store", str(killed), "--workers", "0",
                "--no-progress")
    assert r.returncode == 0, r.stderr
    blocks = -(-n // 50)
    assert (f"nothing to compute ({blocks} blocks already done, "
            f"{modal_study['realizations'] // 50 - blocks} past the stop)") in r.stdout
    xr.testing.assert_identical(science(path), science(killed))
    assert verify_store(killed, sample=2, seed=2).ok
