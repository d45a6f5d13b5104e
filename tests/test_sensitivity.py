"""Global sensitivity (``[analyses.sensitivity]``: Sobol indices of a Saltelli design run
through the engine) and the tied mode label at the onset (``mode_ambiguous``)."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
import zarr
from SALib.analyze import sobol as salib_analyze
from SALib.sample import sobol as salib_sample

from pipeline.codes import InstabilityKind
from pipeline.dynamics.stability import TIE_GAP, onset_gaps
from pipeline.dynamics.tracking import state_eig
from pipeline.model import solver_parts
from pipeline.model.base import MatrixParts, TrainBatch
from pipeline.report import build_report
from pipeline.stats.sobol import saltelli_uniforms, sobol_indices
from pipeline.streams import stream
from pipeline.study import load_study, resolve_study, run_study, verify_store
from pipeline.study.definition.config import StudyError
from pipeline.study.definition.disorder import SOBOL_KEY, disordered_member
from pipeline.study.running.kernel import BlockTask, compute_block

D_CARS = 12
N_BASE = 8

SENS: dict[str, Any] = {
    "name": "sens_small",
    "realizations": N_BASE * (D_CARS + 2),
    "seed": 424242,
    "model": {"preset": "LTB", "n_cars": D_CARS},
    "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                  "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
    "analyses": {"modal": {"n_modes": 2}, "critical_speed": {"u_max": 15.0},
                 "sensitivity": {"base_samples": N_BASE,
                                 "outputs": ["critical_speed", "localization_factor"],
                                 "confidence": 0.9, "resamples": 200}},
    "run": {"block_size": 32},
}


def _load(path: Path) -> xr.Dataset:
    with xr.open_zarr(path) as ds:
        out = ds.load()
    out.attrs.pop("block_size", None)
    return out


@pytest.fixture(scope="module")
def sens_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sens") / "sens.zarr"
    run_study(resolve_study(SENS), path, workers=0, progress=False)
    return path


# ------------------------------------------------------------------ the estimator
def test_ishigami_indices_analytic() -> None:
    """First-order and total indices of the Ishigami function (a = 7, b = 0.1), whose values
    are known in closed form, from the design and estimator the studies use; the intervals
    cover them."""
    a, b, n = 7.0, 0.1, 2048
    x = -np.pi + 2 * np.pi * saltelli_uniforms(3, n, stream(5, (0, SOBOL_KEY, 0)))
    y = np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])
    r = sobol_indices(y, 3, n, 0.99, 300, stream(5, (0, SOBOL_KEY, 1)))
    v = a ** 2 / 8 + b * np.pi ** 4 / 5 + b ** 2 * np.pi ** 8 / 18 + 0.5
    v1, v2, v13 = 0.5 * (1 + b * np.pi ** 4 / 5) ** 2, a ** 2 / 8, \
        b ** 2 * np.pi ** 8 * (1 / 18 - 1 / 50)
    first = np.array([v1, v2, 0.0]) / v
    total = np.array([v1 + v13, v2, v13]) / v
    np.testing.assert_allclose(r.first, first, atol=0.03)
    np.testing.assert_allclose(r.total, total, atol=0.03)
    assert np.all((r.first_ci[:, 0] <= first) & (first <= r.first_ci[:, 1]))
    assert np.all((r.total_ci[:, 0] <= total) & (total <= r.total_ci[:, 1]))
    assert r.ranking() == [0, 1, 2]


def test_linear_indices_and_nonfinite() -> None:
    """A linear response of uniforms: S_i = S_Ti = a_i^2 / sum a^2; a NaN row voids them."""
    coef = np.array([4.0, 2.0, 1.0, 0.0])
    x = saltelli_uniforms(4, 1024, stream(9, (0, SOBOL_KEY, 0)))
    y = x @ coef
    r = sobol_indices(y, 4, 1024, 0.95, 200, stream(9, (0, SOBOL_KEY, 1)))
    want = coef ** 2 / np.sum(coef ** 2)
    np.testing.assert_allclose(r.first, want, atol=0.02)
    np.testing.assert_allclose(r.total, want, atol=0.02)
    y[7] = np.nan
    bad = sobol_indices(y, 4, 1024, 0.95, 200, stream(9, (0, SOBOL_KEY, 1)))
    assert bad.nonfinite == 1 and np.all(np.isnan(bad.first)) and np.all(np.isnan(bad.total))


# ------------------------------------------------------------------ the study
def test_study_rows_and_indices_are_salib_s(sens_store: Path) -> None:
    """The stored draws are the rows of SALib's own Saltelli sample (scrambled by the study's
    stream), in order; the stored indices are SALib's analysis of the stored outputs."""
    ds = _load(sens_store)
    problem = {"num_vars": D_CARS, "names": [f"c{i}" for i in range(D_CARS)],
               "bounds": [[0.0, 1.0]] * D_CARS}
    x = salib_sample.sample(problem, N_BASE, calc_second_order=False,
                            seed=stream(SENS["seed"], (0, SOBOL_KEY, 0)))
    np.testing.assert_allclose(ds["factor_k_f"].values, 1.0 + 0.1 * x, rtol=0, atol=1e-15)
    assert np.array_equal(ds["factor_k_f"].values, ds["factor_k_b"].values)
    assert list(ds["sobol_output"].values) == ["critical_speed", "localization_factor"]
    for k, (y, conf) in enumerate(((ds["critical_speed"].values, 0.9),
                                   (ds["localization_factor"].values[:, 0], 0.9))):
        assert np.all(np.isfinite(y))
        s = salib_analyze.analyze(problem, y, calc_second_order=False, num_resamples=200,
                                  conf_level=conf,
                                  seed=stream(SENS["seed"], (0, SOBOL_KEY, 1, k)))
        np.testing.assert_array_equal(ds["sobol_first"].values[k], s["S1"])
        np.testing.assert_array_equal(ds["sobol_total"].values[k], s["ST"])
        np.testing.assert_allclose(ds["sobol_total_ci"].values[k, :, 1] -
                                   ds["sobol_total"].values[k], s["ST_conf"], rtol=1e-12)
        np.testing.assert_allclose(ds["sobol_first"].values[k] -
                                   ds["sobol_first_ci"].values[k, :, 0], s["S1_conf"],
                                   rtol=1e-12)
        assert int(ds["sobol_nonfinite"].values[k]) == 0
    assert ds["sobol_first"].dims == ("sobol_output", "variable")
    assert list(ds["variable_element"].values) == list(range(1, D_CARS + 1))


def test_study_verify_and_report(sens_store: Path, tmp_path: Path) -> None:
    report = verify_store(sens_store, sample=3, workers=0)
    assert report.ok, str(report)
    assert "Sobol indices recomputed from the stored outputs bit for bit" in str(report)
    out = build_report(sens_store, tmp_path / "report")
    assert (tmp_path / "report" / "figures" / "sensitivity.png").is_file()
    table = (tmp_path / "report" / "tables" / "sensitivity.csv").read_text()
    assert table.count("critical_speed") == D_CARS and "car 1" in table
    page = (tmp_path / "report" / "index.html").read_text()
    assert "Global sensitivity: Sobol indices" in page and "Mode label: in" in page
    assert out.figures


def test_verify_finds_tampered_indices(sens_store: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.zarr"
    shutil.copytree(sens_store, copy)
    arr = zarr.open_array(str(copy / "sobol_output_mean"), mode="r+")
    arr[0] = arr[0] + 1e-9  # rewritten whole: a sound chunk with another value
    report = verify_store(copy, sample=0, workers=0)
    assert not report.ok
    assert any(p.variable == "sobol_output_mean" for p in report.problems), str(report)


def test_kill_resume_and_block_size_give_the_same_store(
        sens_store: Path, tmp_path: Path, write_study: Callable[..., Path],
        subprocess_env: dict[str, str], pipeline_cmd: Callable[..., list[str]]) -> None:
    """Killed after its second block, with another block size, and resumed: the store is the
    uninterrupted one's, indices included."""
    study_file = write_study(SENS)
    killed = tmp_path / "killed.zarr"
    cmd = pipeline_cmd("run", str(study_file), "--store", str(killed), "--workers", "0",
                       "--no-progress", "--block-size", "16")
    proc = subprocess.run(cmd, env={**subprocess_env, "PIPELINE_FAULT": "kill:run:block@2"},
                          capture_output=True, timeout=600)
    assert proc.returncode == -9, proc.stderr.decode()
    partial = _load(killed)
    assert np.all(np.isnan(partial["sobol_total"].values))  # not written before every block
    proc = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Sobol critical_speed: largest S_T car" in proc.stdout
    a, b = _load(sens_store), _load(killed)
    xr.testing.assert_identical(a, b)
    for name in a.data_vars:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name


def test_study_file_checks(study: Callable[..., dict[str, Any]]) -> None:
    bad = {**SENS, "realizations": 100}
    with pytest.raises(StudyError, match=r"realizations: 100.*= 112"):
        resolve_study(bad)
    swept = {**SENS, "sweep": [{"name": "w", "path": "seed", "values": [1, 2]}]}
    with pytest.raises(StudyError, match="remove \\[sweep\\]"):
        resolve_study(swept)
    three = {**SENS, "analyses": {**SENS["analyses"], "sensitivity": {
        **SENS["analyses"]["sensitivity"], "base_samples": 12}}}
    with pytest.raises(StudyError, match="not a power of two"):
        resolve_study(three)
    no_modes = {**SENS, "analyses": {"critical_speed": {"u_max": 15.0},
                                     "sensitivity": SENS["analyses"]["sensitivity"]}}
    with pytest.raises(StudyError, match="'localization_factor' needs \\[analyses.modal\\]"):
        resolve_study(no_modes)


def test_shipped_study_resolves() -> None:
    root = Path(__file__).resolve().parents[1]
    rs = load_study(root / "studies" / "ltb_sensitivity_kf_kb.toml")
    sens = rs.study.analyses.sensitivity
    assert sens is not None and rs.n_cars == 16
    assert rs.realizations == sens.base_samples * (16 + 2)


# ------------------------------------------------------------------ the tied mode label
def _two_oscillators(eps: float, sigma: float) -> tuple[MatrixParts, float, float, float]:
    """Two uncoupled oscillators: the first (omega 1) loses its damping at u = 2, the second
    (frequency 1 + eps) is damped by sigma more there. Returns the parts, the onset, its
    frequency and the exact relative gap of the two eigenvalues at the onset."""
    c1 = -0.01
    k = np.array([1.0, (1.0 + eps) ** 2])
    c0 = np.array([0.02, 0.02 + 2 * sigma])
    eye = np.eye(2)[None]
    parts = MatrixParts(eye.copy(), np.diag(c0)[None], np.diag([c1, c1])[None],
                        np.diag(k)[None], np.zeros((1, 2, 2)))
    u = 2.0
    c = c0 + u * c1
    lam = (-c + np.sqrt((c ** 2 - 4 * k).astype(complex))) / 2  # the Im > 0 roots
    lam = np.where(lam.imag < 0, lam.conj(), lam)
    return parts, u, float(lam[0].imag), float(abs(lam[1] - lam[0]) / abs(lam[0]))


@pytest.mark.parametrize("eps, sigma", [(1e-5, 0.0), (6e-5, 8e-5), (3e-4, 2e-4),
                                        (9.0e-4, 3e-4), (1.1e-3, 0.0), (1.5e-3, 1e-3),
                                        (1e-2, 1e-3), (0.3, 0.01)])
def test_onset_gap_of_constructed_ties(eps: float, sigma: float) -> None:
    parts, u, w, exact = _two_oscillators(eps, sigma)
    gap = onset_gaps(parts, np.array([u]), np.array([w]), np.array([True]))
    np.testing.assert_allclose(gap, [exact], rtol=1e-6)
    assert bool(gap[0] < TIE_GAP) == (exact < TIE_GAP)
    # no flutter onset: no gap
    none = onset_gaps(parts, np.array([np.nan]), np.array([np.nan]), np.array([False]))
    assert np.isnan(none[0])


def test_mode_ambiguous_in_the_kernel(study: Callable[..., dict[str, Any]]) -> None:
    """A 16-car LTB block (k_f = k_b +U[0, 10] %, where the two lowest branches often nearly
    meet at the onset): every realization's gap, recomputed from its own train's A(u_cr), is
    the stored one; mode_ambiguous is set exactly where it is below 1e-3, with cases on both
    sides."""
    spec = {"name": "ties", "realizations": 40, "seed": 20100005,
            "model": {"preset": "LTB", "n_cars": 16},
            "disorder": [{"kind": "distributed", "properties": ["k_f", "k_b"],
                          "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}}],
            "analyses": {"critical_speed": {"u_max": 15.0}}}
    rs = resolve_study(spec)
    out = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, 40, rs.factor_fields, False))
    kind, u = out["instability_kind"], out["critical_speed"]
    tied = out["mode_ambiguous"].astype(bool)
    gap = out["onset_mode_gap"]
    flutter = kind == InstabilityKind.FLUTTER
    assert np.all(np.isfinite(gap[flutter])) and np.all(np.isnan(gap[~flutter]))
    assert np.array_equal(tied, flutter & (gap < TIE_GAP))
    assert 0 < int(tied.sum()) < int(flutter.sum())  # both sides of the threshold
    for r in range(40):
        if not flutter[r]:
            continue
        p = disordered_member(rs.points[0].base, {"k_f": out["factor_k_f"][r],
                                                  "k_b": out["factor_k_b"][r]})
        parts = solver_parts(TrainBatch.from_parameters(p))[0]
        lam = state_eig(parts, float(u[r]), vectors=False)[0][0]
        c = int(np.argmin(np.abs(lam - 1j * out["onset_frequency"][r])))
        others = np.delete(lam, c)
        others = others[others.imag >= 0]
        want = float(np.min(np.abs(others - lam[c])) / abs(lam[c]))
        assert gap[r] == pytest.approx(want, rel=1e-6)
        assert bool(tied[r]) == (want < TIE_GAP)
