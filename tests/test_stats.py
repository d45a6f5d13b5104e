"""Ensemble statistics on synthetic stores of known distribution (pipeline.results)."""

from __future__ import annotations

from pathlib import Path

import dask
import numpy as np
import pytest
import xarray as xr
from scipy import stats as st

from pipeline.results import completed, completion, convergence, summarize
from pipeline.stats import CONVERGENCE_STATISTICS, StatisticError, wilson_interval

N_CARS = 10


def synthetic(n_real: int, n_trials: int | None = None, *, p_strong: tuple[float, ...] = (0.3, 0.8),
              u_mean: float = 9.0, u_sd: float = 0.3, p_stable: float = 0.0,
              seed: int = 0) -> xr.Dataset:
    """A store-shaped Dataset with independent draws of known law.

    gamma ~ N(0.5 + 0.1 mode, 0.1^2), PR ~ U(0, 1), MAC ~ U(0.5, 1), class 2 (strong) with
    probability p_strong[mode] else 0, u_cr ~ N(u_mean, u_sd^2) or NaN (stable) with
    probability p_stable. ``n_trials`` adds a sweep dim ``trial`` of independent repeats.
    """
    rng = np.random.default_rng(seed)
    n_modes = len(p_strong)
    lead: tuple[int, ...] = () if n_trials is None else (n_trials,)
    ldim: tuple[str, ...] = () if n_trials is None else ("trial",)
    rm = (*lead, n_real, n_modes)
    gamma = rng.normal(0.5 + 0.1 * np.arange(1, n_modes + 1), 0.1, rm)
    strong = rng.random(rm) < np.asarray(p_strong)
    u = rng.normal(u_mean, u_sd, (*lead, n_real))
    stable = rng.random(u.shape) < p_stable
    u[stable] = np.nan
    kind = np.where(stable, 0, rng.choice([1, 2], size=u.shape, p=[0.75, 0.25])).astype(np.int8)
    mode = np.where(stable, 0, rng.integers(1, n_modes + 1, u.shape)).astype(np.int16)
    d = (*ldim, "realization")
    dm = (*d, "mode")
    ds = xr.Dataset(
        {
            "frequency": (dm, np.broadcast_to(0.37 + 0.001 * np.arange(n_modes), rm).copy()),
            "localization_factor": (dm, gamma),
            "participation_ratio": (dm, rng.random(rm)),
            "mac_ordered": (dm, rng.uniform(0.5, 1.0, rm)),
            "localization_class": (dm, np.where(strong, 2, 0).astype(np.int8)),
            "critical_speed": (d, u),
            "instability_kind": (d, kind),
            "instability_mode": (d, mode),
            "ordered_critical_speed": ((), u_mean),
            "mode_shape": ((*dm, "car", "end"), np.zeros((*rm, N_CARS, 2))),
        },
        coords={"realization": np.arange(n_real), "mode": np.arange(1, n_modes + 1),
                "car": np.arange(1, N_CARS + 1)},
    )
    return ds


def test_strong_probability_exact_and_wilson_from_binomtest() -> None:
    ds = synthetic(10, p_strong=(0.5, 0.5))
    cls = np.zeros((10, 2), np.int8)
    cls[:, 0] = 2  # mode 1 always strong
    cls[:3, 1] = 2  # mode 2: 3 of 10
    ds["localization_class"] = (("realization", "mode"), cls)
    s = summarize(ds)
    np.testing.assert_allclose(s["strong_probability"].values, [1.0, 0.3])
    ci = st.binomtest(3, 10).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(s["strong_probability_ci"].sel(mode=2).values, [ci.low, ci.high])
    assert s["strong_probability_ci"].sel(mode=1, bound="upper") == 1.0
    np.testing.assert_allclose(s["class_probability"].sel(mode=2).values, [0.7, 0.0, 0.3])
    assert s["strong_probability"].attrs["units"] == "1"
    assert "strong" in s["strong_probability"].attrs["description"]


def test_wilson_vectorised_matches_binomtest() -> None:
    for k, n in [(0, 5), (3, 10), (10, 10), (17, 40), (1, 1)]:
        ci = st.binomtest(k, n).proportion_ci(confidence_level=0.9, method="wilson")
        lo, hi = wilson_interval(k, n, 0.9)
        np.testing.assert_allclose([lo, hi], [ci.low, ci.high], atol=1e-12)
    lo, hi = wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)


def test_ci_coverage_over_independent_trials() -> None:
    """Over 1000 independent ensembles of 40 realizations the 95 % intervals cover the true
    mean of gamma, of u_cr and the true P(strong) about 95 % of the time."""
    p = (0.3, 0.8)
    ds = synthetic(40, n_trials=1000, p_strong=p, seed=1)
    s = summarize(ds)
    assert s["localization_factor_mean"].dims == ("trial", "mode")
    true_gamma = xr.DataArray([0.6, 0.7], dims="mode", coords={"mode": [1, 2]})
    ci = s["localization_factor_mean_ci"]
    cover = ((ci.sel(bound="lower") <= true_gamma) & (true_gamma <= ci.sel(bound="upper")))
    assert 0.93 <= float(cover.mean()) <= 0.97
    ci = s["critical_speed_mean_ci"]
    cover_u = (ci.sel(bound="lower") <= 9.0) & (9.0 <= ci.sel(bound="upper"))
    assert 0.93 <= float(cover_u.mean()) <= 0.97
    ci = s["strong_probability_ci"]
    true_p = xr.DataArray(list(p), dims="mode", coords={"mode": [1, 2]})
    cover_p = (ci.sel(bound="lower") <= true_p) & (true_p <= ci.sel(bound="upper"))
    assert 0.92 <= float(cover_p.mean()) <= 0.98
    # P(u_cr < ordered) = 1/2 for a normal centred on the ordered value
    ci = s["below_ordered_probability_ci"]
    cover_b = (ci.sel(bound="lower") <= 0.5) & (0.5 <= ci.sel(bound="upper"))
    assert 0.92 <= float(cover_b.mean()) <= 0.98


def test_normal_critical_speed_estimates() -> None:
    ds = synthetic(4000, u_mean=9.2, u_sd=0.25, p_stable=0.0, seed=2)
    s = summarize(ds)
    u = ds["critical_speed"].values
    assert s["critical_speed_mean"] == pytest.approx(9.2, abs=4 * 0.25 / np.sqrt(4000))
    assert s["critical_speed_std"] == pytest.approx(np.std(u, ddof=1), rel=1e-12)
    assert s["critical_speed_std"] == pytest.approx(0.25, rel=0.05)
    q = s["critical_speed_quantile"].values
    np.testing.assert_allclose(q, np.quantile(u, [0.05, 0.25, 0.5, 0.75, 0.95]), rtol=1e-12)
    np.testing.assert_allclose(q, st.norm.ppf([0.05, 0.25, 0.5, 0.75, 0.95], 9.2, 0.25),
                               atol=0.03)
    hw = st.t.ppf(0.975, 3999) * np.std(u, ddof=1) / np.sqrt(4000)
    np.testing.assert_allclose(s["critical_speed_mean_ci"].values,
                               [u.mean() - hw, u.mean() + hw], rtol=1e-12)
    assert s["below_ordered_probability"] == pytest.approx(np.mean(u < 9.2))
    assert s["critical_speed_mean"].attrs["units"] == "1"
    assert s.attrs["mean_ci_method"].startswith("Student t")


def test_censored_critical_speeds() -> None:
    ds = synthetic(2000, p_stable=0.4, seed=3)
    s = summarize(ds)
    u = ds["critical_speed"].values
    assert s["unstable_probability"] == pytest.approx(np.mean(~np.isnan(u)))
    assert s["unstable_probability"] == pytest.approx(0.6, abs=0.04)
    assert s["critical_speed_mean"] == pytest.approx(np.nanmean(u))
    q = s["critical_speed_quantile"]
    assert np.isinf(q.sel(quantile=0.95)) and np.isinf(q.sel(quantile=0.75))
    censored = np.where(np.isnan(u), np.inf, u)
    assert q.sel(quantile=0.25) == pytest.approx(np.quantile(censored, 0.25))
    # below the ordered value only counts unstable realizations
    assert s["below_ordered_probability"] == pytest.approx(np.mean(np.nan_to_num(u, nan=99) < 9))


def test_instability_split_counts() -> None:
    ds = synthetic(500, p_stable=0.2, seed=4)
    s = summarize(ds)
    kind, mode = ds["instability_kind"].values, ds["instability_mode"].values
    c = s["instability_count"]
    for k, name in enumerate(["none", "flutter", "divergence"]):
        for m in range(3):
            assert c.sel(instability_kind=name, onset_mode=m) == np.sum((kind == k) & (mode == m))
    assert int(c.sum()) == 500
    assert float(s["instability_fraction"].sum()) == pytest.approx(1.0)


def test_quantiles_density_and_bins() -> None:
    ds = synthetic(3000, seed=5)
    s = summarize(ds, quantiles=(0.1, 0.5, 0.9))
    pr = ds["participation_ratio"].values
    np.testing.assert_allclose(s["participation_ratio_quantile"].values,
                               np.quantile(pr, [0.1, 0.5, 0.9], axis=0).T, rtol=1e-12)
    dens = s["participation_ratio_density"]
    width = np.diff(dens.attrs["bin_edges"])
    np.testing.assert_allclose((dens * width).sum("participation_ratio_bin"), 1.0)
    np.testing.assert_allclose(dens.mean("participation_ratio_bin"), 1.0, atol=0.15)  # U(0, 1)
    # MAC ~ U(0.5, 1): no mass below 0.5
    mac = s["mac_ordered_density"]
    assert float(mac.where(mac["mac_ordered_bin"] < 0.5).sum()) == 0.0
    g = summarize(ds, bins={"localization_factor": [0.0, 0.6, 1.0]})
    frac_in = (g["localization_factor_density"] * [0.6, 0.4]).sum("localization_factor_bin")
    np.testing.assert_allclose(frac_in + g["localization_factor_fraction_outside"], 1.0)


def test_partial_store_uses_only_completed_realizations(tmp_path: Path) -> None:
    ds = synthetic(30, seed=6)
    part = ds.copy(deep=True)
    undone = [3, 7, 8, 20, 29]
    for name in ("frequency", "localization_factor", "participation_ratio", "mac_ordered",
                 "critical_speed"):
        part[name][{"realization": undone}] = np.nan
    part["localization_class"][{"realization": undone}] = 2  # junk in unfinished slots
    keep = [i for i in range(30) if i not in undone]
    s_part = summarize(part)
    s_ref = summarize(ds.isel(realization=keep))
    assert int(s_part["n_completed"]) == 25
    assert completion(part)["realizations_done"] == 25
    for v in ("localization_factor_mean", "strong_probability", "critical_speed_mean",
              "critical_speed_quantile", "participation_ratio_density",
              "below_ordered_probability_ci", "instability_count"):
        xr.testing.assert_allclose(s_part[v], s_ref[v])


def test_lazy_on_open_zarr(tmp_path: Path) -> None:
    ds = synthetic(24, n_trials=3, seed=7)
    half = ds.copy(deep=True)
    half["frequency"][{"realization": slice(16, None)}] = np.nan
    path = tmp_path / "s.zarr"
    half.to_zarr(path, zarr_format=3, consolidated=False)
    z = xr.open_zarr(path, consolidated=False).chunk({"realization": 8})
    with dask.config.set(scheduler="synchronous"):
        lazy = summarize(z)
        assert isinstance(lazy["localization_factor_quantile"].data, dask.array.Array)
        assert isinstance(lazy["strong_probability_ci"].data, dask.array.Array)
        got = lazy.compute()
    ref = summarize(half)
    xr.testing.assert_allclose(got, ref)
    assert got["n_completed"].values.tolist() == [16, 16, 16]
    assert completed(z).sum().compute() == 48


def test_bootstrap_ci_close_to_t_for_normal_data() -> None:
    ds = synthetic(200, seed=8)
    t = summarize(ds)["localization_factor_mean_ci"]
    b = summarize(ds, ci_method="bootstrap")["localization_factor_mean_ci"]
    np.testing.assert_allclose(b, t, atol=0.004)
    assert summarize(ds, ci_method="bootstrap").attrs["mean_ci_method"].startswith("scipy")


def test_convergence_running_estimates() -> None:
    ds = synthetic(50, seed=9)
    s = summarize(ds)
    c = convergence(ds, "localization_factor_mean")
    assert c["estimate"].dims == ("mode", "n") and c["n"].values[-1] == 50
    xr.testing.assert_allclose(c["estimate"].isel(n=-1, drop=True),
                               s["localization_factor_mean"])
    xr.testing.assert_allclose(c["ci"].isel(n=-1, drop=True), s["localization_factor_mean_ci"])
    g = ds["localization_factor"].values
    np.testing.assert_allclose(c["estimate"].sel(n=10).values, g[:10].mean(axis=0))
    assert np.isnan(c["ci"].sel(n=1)).all()  # no interval from one value
    p = convergence(ds, "strong_probability")
    xr.testing.assert_allclose(p["estimate"].isel(n=-1, drop=True), s["strong_probability"])
    xr.testing.assert_allclose(p["ci"].isel(n=-1, drop=True), s["strong_probability_ci"])
    width = (p["ci"].sel(bound="upper") - p["ci"].sel(bound="lower")).sel(mode=1)
    assert width.sel(n=50) < width.sel(n=5)
    for name in CONVERGENCE_STATISTICS:
        out = convergence(ds, name)
        assert out["estimate"].sizes["n"] == 50 and "units" in out["estimate"].attrs


def test_convergence_on_partial_store_and_sweeps() -> None:
    ds = synthetic(20, n_trials=2, seed=10)
    ds["frequency"][{"trial": 0, "realization": slice(12, None)}] = np.nan
    c = convergence(ds, "critical_speed_mean")
    assert c["estimate"].dims == ("trial", "n")
    assert np.isnan(c["estimate"].sel(trial=0, n=13)) and np.isfinite(c["estimate"].sel(trial=0,
                                                                                        n=12))
    u = ds["critical_speed"].values[0, :12]
    assert float(c["estimate"].sel(trial=0, n=12)) == pytest.approx(u.mean())
    assert np.isfinite(c["estimate"].sel(trial=1, n=20))


def test_errors_name_the_choices() -> None:
    ds = synthetic(5)
    with pytest.raises(StatisticError, match="strong_probability"):
        convergence(ds, "median_gamma")
    with pytest.raises(StatisticError, match="ci_method"):
        summarize(ds, ci_method="jackknife")  # type: ignore[arg-type]
    with pytest.raises(StatisticError, match="confidence"):
        summarize(ds, confidence=95)


def test_solver_flags_leave_realizations_out_of_speed_statistics() -> None:
    ds = synthetic(20, seed=11)
    flag = np.zeros(20, np.int8)
    flag[[2, 5]] = 2  # stability search failed: its u_cr (NaN) is not "stable"
    ds["solver_flag"] = ("realization", flag)
    ds["critical_speed"][{"realization": [2, 5]}] = np.nan
    s = summarize(ds)
    assert int(s["critical_speed_n_valid"]) == 18 and int(s["n_completed"]) == 20
    assert s["unstable_probability"] == pytest.approx(1.0)  # the two failures are not stable
    assert completion(ds)["realizations_flagged"] == 2
