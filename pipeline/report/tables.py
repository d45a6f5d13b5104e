"""Summary tables of a store (pandas DataFrames, written as CSV and shown in the HTML)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from pipeline import results

# (statistic: summary variable[@quantile or @class], CI variable or None, label, units,
# physical conversion). ``statistic`` in the CSV is the first field with "@q" written "_q<%>"
# and "@class" as "<class>_probability": a machine-readable name beside the label.
_PER_MODE = (
    ("localization_factor_mean", "localization_factor_mean_ci", "mean γ", "1/car", None),
    ("gamma_n_mean", "gamma_n_mean_ci", "mean γN", "1", None),
    ("participation_ratio_mean", "participation_ratio_mean_ci", "mean PR", "1", None),
    ("mac_ordered_mean", "mac_ordered_mean_ci", "mean MAC with the ordered mode", "1", None),
    ("strong_probability", "strong_probability_ci", "P(strong localization)", "1", None),
    ("class_probability@weak", "class_probability_ci", "P(weak localization)", "1", None),
    ("class_probability@extended", "class_probability_ci", "P(extended)", "1", None),
    ("frequency_mean", "frequency_mean_ci", "mean ω at u = 0", "1", "hz"),
)
_GLOBAL = (
    ("critical_speed_mean", "critical_speed_mean_ci", "mean u_cr (unstable realizations)", "1",
     "kmh"),
    ("critical_speed_std", None, "standard deviation of u_cr", "1", "kmh"),
    ("critical_speed_quantile@0.05", None, "5 % quantile of u_cr", "1", "kmh"),
    ("critical_speed_quantile@0.5", None, "median u_cr", "1", "kmh"),
    ("critical_speed_quantile@0.95", None, "95 % quantile of u_cr", "1", "kmh"),
    ("unstable_probability", "unstable_probability_ci", "P(unstable below u_max)", "1", None),
    ("below_ordered_probability", "below_ordered_probability_ci",
     "P(u_cr < ordered train's u_cr)", "1", None),
    ("ordered_critical_speed", None, "ordered train's u_cr", "1", "kmh"),
    ("critical_speed_n_valid", None, "realizations in the u_cr statistics", "1", None),
)


def statistic_name(key: str) -> str:
    """The CSV's machine-readable name of a table entry: ``critical_speed_quantile@0.05`` ->
    ``critical_speed_q5``, ``class_probability@weak`` -> ``weak_probability``, others as
    they are (the names of :data:`pipeline.stats.STATISTICS` and of ``summarize``).

    Parameters
    ----------
    key : str
        An entry of the table's declarations.

    Returns
    -------
    str
        The name.
    """
    name, _, sel = key.partition("@")
    if not sel:
        return name
    if name == "class_probability":
        return f"{sel}_probability"
    return f"{name.removesuffix('_quantile')}_q{float(sel) * 100:g}"


#: Every statistic of the summary table: machine-readable name -> label (the HTML's words).
STATISTIC_LABELS: dict[str, str] = {statistic_name(k): lab for k, _, lab, _, _ in
                                    _PER_MODE + _GLOBAL}


def _frame(da: xr.DataArray, name: str) -> pd.DataFrame:
    if da.ndim == 0:
        return pd.DataFrame({name: [float(da)]})
    return da.to_dataframe(name=name).reset_index()


def _pick(summary: xr.Dataset, key: str) -> xr.DataArray | None:
    name, _, q = key.partition("@")
    if name not in summary:
        return None
    da = summary[name]
    if q and "localization_class" in da.dims:
        if q not in da["localization_class"].values:
            return None
        return da.sel(localization_class=q, drop=True)
    if q:
        if "quantile" not in da.dims or float(q) not in da["quantile"].values:
            return None
        da = da.sel(quantile=float(q), drop=True)
    return da


def summary_table(summary: xr.Dataset, ds: xr.Dataset) -> pd.DataFrame:
    """One row per (sweep point, statistic, mode): the statistic's machine-readable name
    (:data:`STATISTIC_LABELS`) and its label, estimate, CI, units and the physical value (u in
    km/h, omega in Hz) where one exists. Modes are blank for train-level statistics.

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the store, computed.
    ds : xarray.Dataset
        The store (its SI scales and sweep dims).

    Returns
    -------
    pandas.DataFrame
        Columns: the sweep dims, ``statistic`` (the machine-readable name), ``label`` (its
        words), ``mode`` (blank for train-level statistics), ``estimate``, ``ci_lower``,
        ``ci_upper``, ``units``, ``physical_estimate``, ``physical_ci_lower``,
        ``physical_ci_upper``, ``physical_units`` (NaN where there is none); empty if the
        summary holds none of the statistics.
    """
    scales = results.store_scales(ds)
    conv = {"kmh": (lambda v: scales.u_to_kmh(v), "km/h"),
            "hz": (lambda v: scales.omega_to_hz(v), "Hz")}
    sweep = list(results.sweep_dims(ds))
    frames = []
    for key, ci_key, label, units, phys in _PER_MODE + _GLOBAL:
        da = _pick(summary, key)
        if da is None:
            continue
        df = _frame(da.drop_vars([c for c in da.coords if c not in da.dims]), "estimate")
        if ci_key and ci_key in summary:
            ci = summary[ci_key]
            if "localization_class" in ci.dims:
                ci = ci.sel(localization_class=key.partition("@")[2], drop=True)
            df["ci_lower"] = _frame(ci.sel(bound="lower", drop=True), "x")["x"].to_numpy()
            df["ci_upper"] = _frame(ci.sel(bound="upper", drop=True), "x")["x"].to_numpy()
        else:
            df["ci_lower"] = np.nan
            df["ci_upper"] = np.nan
        df["statistic"] = statistic_name(key)
        df["label"] = label
        df["units"] = units
        if phys:
            fn, punits = conv[phys]
            for col in ("estimate", "ci_lower", "ci_upper"):
                df[f"physical_{col}"] = fn(df[col].to_numpy(dtype=float))
            df["physical_units"] = punits
        frames.append(df)
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True)
    if "mode" not in out:
        out["mode"] = np.nan
    cols = [*sweep, "statistic", "label", "mode", "estimate", "ci_lower", "ci_upper", "units",
            "physical_estimate", "physical_ci_lower", "physical_ci_upper", "physical_units"]
    for c in cols:
        if c not in out:
            out[c] = np.nan
    out["mode"] = out["mode"].astype("Int64")
    return out[cols]


def instability_table(summary: xr.Dataset) -> pd.DataFrame:
    """Counts and fractions of the first instability per kind and onset mode (non-zero rows).

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the store.

    Returns
    -------
    pandas.DataFrame
        Columns: the sweep dims, ``instability_kind``, ``onset_mode``, ``count``, ``fraction``;
        empty without ``instability_count`` in the summary.
    """
    if "instability_count" not in summary:
        return pd.DataFrame()
    c = summary["instability_count"].to_dataframe(name="count").reset_index()
    f = summary["instability_fraction"].to_dataframe(name="fraction").reset_index()
    c["fraction"] = f["fraction"].to_numpy()
    return c[c["count"] > 0].reset_index(drop=True)


def quantile_table(summary: xr.Dataset) -> pd.DataFrame:
    """Quantiles of every per-mode measure, one column per quantile level.

    Parameters
    ----------
    summary : xarray.Dataset
        :func:`pipeline.results.summarize` of the store.

    Returns
    -------
    pandas.DataFrame
        One row per (sweep point, mode, measure), one column ``q<percent>`` per quantile level
        (e.g. ``q5``, ``q50``); empty if the summary has no ``<measure>_quantile``.
    """
    frames = []
    for name in results.MEASURES:
        key = f"{name}_quantile"
        if key not in summary:
            continue
        df = summary[key].to_dataframe(name="value").reset_index()
        df["measure"] = name
        frames.append(df)
    if not frames:
        return pd.DataFrame()
    long = pd.concat(frames, ignore_index=True)
    index = [c for c in long.columns if c not in ("quantile", "value")]
    wide = long.pivot_table(index=index, columns="quantile", values="value", dropna=False)
    wide.columns = [f"q{float(q) * 100:g}" for q in wide.columns]
    return wide.reset_index()


def format_value(v: Any, digits: int = 4) -> str:
    """Short text for a number in the HTML table.

    Parameters
    ----------
    v : Any
        A number (or anything else, shown with ``str``).
    digits : int, default 4
        Significant digits of a non-integer.

    Returns
    -------
    str
        "" for None, NA or NaN; "> u_max" for +inf (no onset in the range), "-inf"; integers
        below 10^6 without decimals.
    """
    if v is None or v is pd.NA:
        return ""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)
    if np.isnan(x):
        return ""
    if np.isinf(x):
        return "> u_max" if x > 0 else "-inf"
    if x == int(x) and abs(x) < 1e6:
        return f"{int(x)}"
    return f"{x:.{digits}g}"


__all__ = ["STATISTIC_LABELS", "format_value", "instability_table", "quantile_table",
           "statistic_name", "summary_table"]
