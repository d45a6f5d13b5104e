"""Pierre's mono-coupled chain as a model plug-in (pipeline.model.chain): its matrices, modes and
transfer cell, the study machinery running it, and its two shipped studies against the
closed forms of the mono-coupled chain (R = k_c / k, Omega^2 = omega^2 m / k,
2 cos(theta) = (1 + 2R - Omega^2) / R; delta_j of mean 0 and standard deviation sigma):

- weak disorder: gamma ~ sigma^2 / (8 R^2 sin^2 theta) away from the band centre and edges
  (0.1142 sigma^2 / R^2 at theta = 90 deg);
- strong disorder, delta uniform on [-sqrt(3) sigma, sqrt(3) sigma], a = sqrt(3) sigma / R,
  lambda = 2 cos(theta): gamma ~ [(a + lambda) ln|a + lambda| + (a - lambda) ln|a - lambda|]
  / (2 a) - 1.

The finite chain's localization_factor is the envelope fit of pipeline.localization; it
measures gamma when xi = 1 / gamma lies well below N (weak study: xi ~ N / 4; its bias is
+5 to +10 % there, growing as xi approaches N).
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from pipeline import results
from pipeline.cli import EXIT_INVALID, main
from pipeline.dynamics import modal_analysis
from pipeline.localization import (
    cell_matrices,
    infinite_chain_gamma,
    lyapunov_exponents,
    mono_coupled_theta_to_omega2,
    mono_coupled_transfer,
    ordered_exponents,
)
from pipeline.model import (
    MODELS,
    ParameterError,
    TrainBatch,
    assemble,
    model_of,
    parameters_from_dict,
    system_matrices,
)
from pipeline.model.chain import CHAIN, ChainParameters, band_theta
from pipeline.model.distributions import Uniform
from pipeline.study import StudyError, load_study, resolve_study, run_study

ROOT = Path(__file__).resolve().parents[1]
WEAK = ROOT / "studies" / "chain_weak_disorder.toml"
STRONG = ROOT / "studies" / "chain_strong_disorder.toml"


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


def _study(path: Path, **changes: Any) -> dict[str, Any]:
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    data.setdefault("name", path.stem)
    data.update(changes)
    return data


def _disorder(path: Path) -> tuple[float, float, int]:
    """(sigma, R, N) of a shipped chain study: uniform delta on [-sqrt(3) sigma, sqrt(3) sigma]."""
    rs = load_study(path)
    (entry,) = rs.study.disorder
    dist = entry.distribution
    assert entry.properties == ("k",) and dist.type == "uniform"  # type: ignore[union-attr]
    assert dist.low == -dist.high  # type: ignore[union-attr]
    sigma = float(dist.high) / math.sqrt(3.0)  # type: ignore[union-attr]
    base = rs.points[0].base
    assert np.all(base.mass == 1.0) and np.all(base.k == 1.0)
    return sigma, float(base.k_c[0]), base.n_sites


# ------------------------------------------------------------------ the model
def test_registered_preset_and_parameters() -> None:
    assert MODELS["chain"] is CHAIN
    p = ChainParameters.uniform(5, coupling=0.5)
    assert model_of(p) is CHAIN and p.n_sites == 5 and CHAIN.n_dof(p) == 5
    assert not CHAIN.has_flow
    assert parameters_from_dict(p.as_dict()) == p
    assert p.replace(k=np.full(5, 2.0)).k.tolist() == [2.0] * 5
    with pytest.raises(ParameterError, match=r"mass: .* allowed range \(0, inf\)"):
        p.replace(mass=np.array([1.0, 0.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ParameterError, match="k_c: expected length 4"):
        p.replace(k_c=np.ones(5))
    with pytest.raises(ParameterError, match="k: must be finite"):
        p.replace(k=np.full(5, np.nan))


def test_matrices_are_the_mono_coupled_chain() -> None:
    m = np.array([1.0, 2.0, 1.5, 1.0])
    k = np.array([1.0, 0.5, 2.0, 1.2])
    kc = np.array([0.3, 0.7, 0.4])
    p = ChainParameters(mass=m, k=k, k_c=kc)
    M, C, K = system_matrices(p, u=3.0)
    K_hand = np.array([[1.3, -0.3, 0, 0], [-0.3, 1.5, -0.7, 0], [0, -0.7, 3.1, -0.4],
                       [0, 0, -0.4, 1.6]])
    np.testing.assert_allclose(K, K_hand, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(M, np.diag(m))
    np.testing.assert_array_equal(C, 0.0)  # no flow, no damping: u changes nothing
    parts = assemble(TrainBatch.stack([p, p.replace(k=2 * k)]))
    np.testing.assert_array_equal(parts.K2, 0.0)
    np.testing.assert_allclose(parts.K0[1] - parts.K0[0], np.diag(k), atol=1e-15)


def test_ordered_modes_closed_form_and_site_values() -> None:
    N, R = 12, 0.4
    res = modal_analysis(ChainParameters.uniform(N, R))
    n = np.arange(N)
    np.testing.assert_allclose(res.omega**2, 1 + 2 * R * (1 - np.cos(n * np.pi / N)), rtol=1e-12)
    # one value per site, stored under both ends; mass-normalised; largest component positive
    np.testing.assert_array_equal(res.end_displacements[..., 0], res.end_displacements[..., 1])
    np.testing.assert_array_equal(res.end_displacements[..., 0], res.shapes.T)
    np.testing.assert_allclose(np.sum(res.shapes**2, axis=0), 1.0, rtol=1e-12)
    peak = np.take_along_axis(res.shapes, np.argmax(np.abs(res.shapes), axis=0)[None], axis=0)
    assert np.all(peak > 0)
    # inside the pass band the wave number is n pi / N
    np.testing.assert_allclose(band_theta(res.omega[1:]**2, R), n[1:] * np.pi / N, rtol=1e-9)


def test_transfer_cell_is_the_mono_coupled_transfer_matrix() -> None:
    R = 0.8
    p = ChainParameters.uniform(4, R)
    rng = np.random.default_rng(1)
    delta = rng.uniform(-0.3, 0.3, 50)
    omega = np.array([1.1, 1.45])
    T = cell_matrices(p, omega, {"k": 1 + delta})  # (2, 50, 2, 2)
    ref = mono_coupled_transfer(omega[:, None] ** 2, R, delta)
    np.testing.assert_allclose(np.linalg.det(T), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.trace(T, axis1=-2, axis2=-1),
                               np.trace(ref, axis1=-2, axis2=-1), rtol=1e-12)
    # same product of a chain, same exponents (a change of basis per cell)
    np.testing.assert_allclose(lyapunov_exponents(T), lyapunov_exponents(ref), atol=0.02)
    # the ordered chain: 0 inside the pass band, acosh(|t| / 2) outside
    below = math.sqrt(0.9)  # Omega^2 < 1
    ex = ordered_exponents(p, np.array([1.3, below]))
    assert abs(ex[0, 0]) < 1e-9
    assert ex[1, 0] == pytest.approx(math.acosh((1 + 2 * R - 0.9) / (2 * R)), rel=1e-12)


@pytest.mark.parametrize("theta", [60.0, 90.0])
def test_infinite_chain_matches_the_weak_disorder_closed_forms(theta: float) -> None:
    sigma, R = 0.2, 1.0
    half = math.sqrt(3.0) * sigma
    w = math.sqrt(float(mono_coupled_theta_to_omega2(math.radians(theta), R)))
    res = infinite_chain_gamma(ChainParameters.uniform(4, R), [w],
                               {"k": Uniform(low=-half, high=half)}, n_cells=200_000,
                               n_chains=16, burn_in=2_000, seed=int(theta))
    expected = (0.1142 * sigma**2 / R**2 if theta == 90.0
                else sigma**2 / (8 * R**2 * math.sin(math.radians(theta)) ** 2))
    assert res.gamma_err[0] < 0.02 * res.gamma[0]
    assert res.gamma[0] == pytest.approx(expected, rel=0.05)
    np.testing.assert_allclose(res.exponents.sum(axis=-1), 0.0, atol=1e-12)  # det T = 1


# ------------------------------------------------------------------ studies
def test_no_flow_analyses_are_refused_naming_the_key() -> None:
    base = _study(STRONG, realizations=10)
    for key, spec in (("critical_speed", {"u_max": 10.0}),
                      ("loci", {"u_max": 1.0, "n_u": 5, "realizations": 1})):
        data = copy.deepcopy(base)
        data["analyses"] = {**data["analyses"], key: spec}
        with pytest.raises(StudyError) as info:
            resolve_study(data)
        msg = str(info.value)
        assert msg.startswith(f"analyses.{key}: the chain model") and "has no flow" in msg
        assert "\n" not in msg
    for model, start in (({"preset": "chain", "rigid_joints": True}, "model.rigid_joints:"),
                         ({"preset": "chain", "si": {"k_f": 1.0}},
                          "model.si.k_f: unknown key"),
                         ({"preset": "chain", "dimensionless": {"beta": 0.5}},
                          "model.dimensionless.beta: unknown key (allowed: mass, k, k_c)")):
        with pytest.raises(StudyError, match=f"^{start}".replace("(", r"\(").replace(")", r"\)")):
            resolve_study({**base, "model": model})
    bad = copy.deepcopy(base)
    bad["disorder"][0]["properties"] = ["k_f"]
    with pytest.raises(StudyError, match=r"^disorder\[0\]\.properties: 'k_f' is not a property "
                                         "of the chain model"):
        resolve_study(bad)


def test_command_line_refuses_a_critical_speed_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = STRONG.read_text() + "\n[analyses.critical_speed]\nu_max = 10.0\n"
    study = tmp_path / "chain_speed.toml"
    study.write_text(text)
    code = main(["run", str(study), "--store", str(tmp_path / "s.zarr"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_INVALID
    assert err == ["pipeline: error: analyses.critical_speed: the chain model (Pierre's "
                   "mono-coupled chain of masses on grounded springs) has no flow, so no "
                   "critical speed; remove [analyses.critical_speed]"]
    assert not (tmp_path / "s.zarr").exists()


def test_shipped_chain_studies() -> None:
    sigma, R, N = _disorder(WEAK)
    assert N >= 200 and sigma / R <= 0.35
    xi = 8 * R**2 / sigma**2  # weak-disorder localization length near the band centre
    assert N / 6 < xi < N / 3  # well below N, above N / 8
    rs = load_study(WEAK)
    assert rs.study.analyses.modal is not None
    assert rs.study.analyses.modal.n_modes >= N // 2  # reaches the band centre
    sigma, R, N = _disorder(STRONG)
    assert sigma / R >= 5
    assert 1 - math.sqrt(3) * sigma > 0  # the ground springs stay positive


def _run(path: Path, tmp: Path, realizations: int) -> Any:
    data = _study(path, realizations=realizations, run={"block_size": 20})
    data.pop("stopping", None)
    store = tmp / f"{path.stem}.zarr"
    run_study(resolve_study(data), store, workers=0, progress=False)
    ds, _ = results.open_store(store)
    return ds


def test_weak_disorder_band_centre_gamma_matches_the_closed_form(tmp_path: Path) -> None:
    """Modes with theta in [80, 90] deg (the band centre) of 60 realizations: the mean
    localization_factor is sigma^2 / (8 R^2 sin^2 theta) within 15 % (measured: +5.5 %; over
    500 realizations +6 %), the infinite chain's gamma at their frequencies within 15 %, and
    the modes are weakly localized by the pipeline's classes (most not strong: gamma N ~ 4 < 8,
    PR > 0.15; all reshaped, MAC < 0.9)."""
    sigma, R, N = _disorder(WEAK)
    ds = _run(WEAK, tmp_path, 60)
    done = results.completed(ds).values
    assert done.all()
    w = ds["frequency"].values
    g = ds["localization_factor"].values
    theta = np.degrees(band_theta(w**2, R))
    near = (theta >= 80) & (theta <= 90)
    assert near.sum() >= 60 * 12
    closed = sigma**2 / (8 * R**2 * np.sin(np.radians(theta[near])) ** 2)
    measured = g[near].mean()
    assert measured == pytest.approx(closed.mean(), rel=0.15)
    assert 1 / measured < N / 3  # the fit sees xi well below N
    grid = np.linspace(w[near].min(), w[near].max(), 6)
    chain = infinite_chain_gamma(results.ordered_parameters(ds, {}), grid,
                                 {"k": Uniform(low=-math.sqrt(3) * sigma,
                                               high=math.sqrt(3) * sigma)},
                                 n_cells=40_000, n_chains=4, seed=1)
    assert measured == pytest.approx(np.interp(w[near], grid, chain.gamma).mean(), rel=0.15)
    cls = ds["localization_class"].values[near]
    assert np.mean(cls == 1) > 0.7  # weak
    assert np.all(ds["mac_ordered"].values[near] < 0.9)
    summary = results.summarize(ds).compute()
    centre = [int(m) for m in ds["mode"].values if 112 <= m <= 125]
    weak = summary["class_probability"].sel(mode=centre, localization_class="weak").values
    assert np.all(weak > 0.5)
    strong_low = summary["strong_probability"].sel(mode=[1, 2, 3]).values
    assert np.all(strong_low == 1.0)  # the band edge: gamma grows, strongly localized


def test_strong_disorder_matches_the_uniform_asymptote_and_is_strong(tmp_path: Path) -> None:
    """Every stored mode (60 of 100) of 100 realizations: the mean localization_factor of the
    modes with |lambda| <= a / 2 is the strong-disorder closed form within 15 % (measured:
    -1 %), and every mode is strongly localized (gamma N >= 8)."""
    sigma, R, N = _disorder(STRONG)
    ds = _run(STRONG, tmp_path, 100)
    w = ds["frequency"].values
    g = ds["localization_factor"].values
    a = math.sqrt(3) * sigma / R
    lam = (1 + 2 * R - w**2) / R
    inner = np.abs(lam) <= a / 2
    assert inner.sum() >= 100 * 20
    expected = ((a + lam) * np.log(np.abs(a + lam)) + (a - lam) * np.log(np.abs(a - lam))) / (
        2 * a) - 1
    assert g[inner].mean() == pytest.approx(expected[inner].mean(), rel=0.15)
    assert np.all(g * N >= 8)
    summary = results.summarize(ds).compute()
    assert np.all(summary["strong_probability"].values == 1.0)
