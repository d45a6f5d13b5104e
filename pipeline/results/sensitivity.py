"""The Sobol indices of a sensitivity study's store, and the mode-label ties of any store."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import xarray as xr

from pipeline.codes import InstabilityKind
from pipeline.results.derived import DataUnavailable


def sensitivity_data(ds: xr.Dataset) -> xr.Dataset:
    """The indices of a sensitivity store (``[analyses.sensitivity]``), labelled per element.

    Parameters
    ----------
    ds : xarray.Dataset
        The store.

    Returns
    -------
    xarray.Dataset
        ``first``, ``total`` (sobol_output, variable) and their intervals ``first_ci``,
        ``total_ci`` (sobol_output, variable, bound), ``nonfinite``, ``capped``
        (sobol_output,) and a coordinate ``label`` (``car j``) on ``variable``; attrs
        ``confidence``, ``base_samples``.

    Raises
    ------
    DataUnavailable
        If the store has no Sobol indices (not a sensitivity study), or they are not
        written yet (the study is not complete).
    """
    if "sobol_total" not in ds:
        raise DataUnavailable("the store has no Sobol indices (not a sensitivity study)")
    total = ds["sobol_total"].load()
    if bool(np.all(np.isnan(ds["sobol_output_mean"].values))) and \
            int(ds["sobol_nonfinite"].sum()) == 0:
        raise DataUnavailable("the Sobol indices are not written yet (the study is not "
                              "complete)")
    study = json.loads(str(ds.attrs.get("study", "{}")))
    sens = study.get("analyses", {}).get("sensitivity", {})
    element = ds["variable_element"].values
    label = [f"car {int(j)}" for j in element]
    out = xr.Dataset({
        "first": ds["sobol_first"].load(), "first_ci": ds["sobol_first_ci"].load(),
        "total": total, "total_ci": ds["sobol_total_ci"].load(),
        "nonfinite": ds["sobol_nonfinite"].load(), "capped": ds["sobol_capped"].load(),
        "mean": ds["sobol_output_mean"].load(), "variance": ds["sobol_output_variance"].load(),
    })
    out = out.assign_coords(label=("variable", label))
    out.attrs.update(confidence=float(sens.get("confidence", 0.95)),
                     base_samples=int(sens.get("base_samples", 0)))
    return out


def sensitivity_table(ds: xr.Dataset) -> pd.DataFrame:
    """One row per output and element: S_i and S_Ti with their intervals, and the rank by
    S_Ti within the output (1: the largest).

    Parameters
    ----------
    ds : xarray.Dataset
        A sensitivity store.

    Returns
    -------
    pandas.DataFrame
        Columns output, element, first, first_lower, first_upper, total, total_lower,
        total_upper, rank (empty without indices).
    """
    try:
        s = sensitivity_data(ds)
    except DataUnavailable:
        return pd.DataFrame()
    rows = []
    for k, output in enumerate(s["sobol_output"].values.tolist()):
        t = s["total"].values[k]
        order = np.argsort(-np.where(np.isfinite(t), t, -np.inf), kind="stable")
        rank = np.empty(t.size, dtype=int)
        rank[order] = np.arange(1, t.size + 1)
        for i, label in enumerate(s["label"].values.tolist()):
            rows.append({
                "output": str(output), "element": label,
                "first": float(s["first"].values[k, i]),
                "first_lower": float(s["first_ci"].values[k, i, 0]),
                "first_upper": float(s["first_ci"].values[k, i, 1]),
                "total": float(t[i]),
                "total_lower": float(s["total_ci"].values[k, i, 0]),
                "total_upper": float(s["total_ci"].values[k, i, 1]),
                "rank": int(rank[i])})
    return pd.DataFrame(rows)


def mode_ties(ds: xr.Dataset) -> tuple[int, int]:
    """How many written flutter onsets have their mode label tied (``mode_ambiguous``).

    Parameters
    ----------
    ds : xarray.Dataset
        A store (``realization_done`` from its ledger when opened with
        :func:`~pipeline.results.open_store`).

    Returns
    -------
    (int, int)
        Realizations with ``mode_ambiguous`` = 1, and written realizations whose first
        instability is flutter; (0, 0) for a store without the variable.
    """
    if "mode_ambiguous" not in ds or "instability_kind" not in ds:
        return 0, 0
    tied = np.asarray(ds["mode_ambiguous"].values) == 1
    flutter = np.asarray(ds["instability_kind"].values) == int(InstabilityKind.FLUTTER)
    if "realization_done" in ds:
        done = np.asarray(ds["realization_done"].values, dtype=bool)
        done = np.broadcast_to(done, tied.shape) if done.shape != tied.shape else done
        tied, flutter = tied & done, flutter & done
    return int(np.count_nonzero(tied)), int(np.count_nonzero(flutter))


__all__ = ["mode_ties", "sensitivity_data", "sensitivity_table"]
