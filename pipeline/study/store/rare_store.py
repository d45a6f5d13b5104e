"""The store of a rare-event study ([rare_event]): one subset simulation, level by level.

Layout (variables: :data:`pipeline.study.store.schema.RARE_VARIABLES`): per-level arrays with a
``level`` dim of length ``max_levels`` (chunked one level per chunk), the samples of each
level (``sample_z`` in the standard-normal space, their critical speeds, chains), and the
final estimate. A level is complete when its ``level_evaluations`` (written after every other
array of the level) is > 0; the final values are complete when ``model_evaluations`` (written
last) is > 0. A run killed while writing a level rewrites that level whole on resume, with the
same values (the sampler is deterministic), so the resumed store equals an uninterrupted one.
Root attrs: ``store_kind = "rare_event"``, the study (JSON), its hash and seed, the options,
``critical_speed_search`` (the search, as in a plain store; checked on resume).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr

import pipeline
from pipeline.study.definition.resolve import ResolvedStudy, canonical_json
from pipeline.study.errors import StoreError
from pipeline.study.running.kernel import search_mismatch, search_name
from pipeline.study.store.reader import open_root
from pipeline.study.store.schema import (
    RARE_COORD_ATTRS,
    RARE_STORE_KIND,
    RARE_VARIABLES,
    SCHEMA_VERSION,
)

#: The level arrays the sampler's checkpoint needs, store name -> its key in ARRAY_KEYS.
LEVEL_KEYS: dict[str, str] = {
    "sample_z": "z", "sample_chain": "chain", "sample_step": "step",
    "sample_parent": "parent", "level_threshold": "threshold", "level_n_below": "n_below",
    "level_acceptance": "acceptance", "level_scale": "scale",
    "level_evaluations": "evaluations",
}


#: The final variables the importance stage's estimate replaces when it is used.
_STAGE_REPLACES = frozenset({"event_probability", "event_probability_ci", "event_cov",
                             "event_cov_interval", "plain_mc_evaluations"})


def is_rare_store(path: str | Path) -> bool:
    """True if ``path`` is a store whose root attrs say it is a rare-event store.

    Parameters
    ----------
    path : str or pathlib.Path
        A store directory (or any path).

    Returns
    -------
    bool
        False also when ``path`` is no readable store.
    """
    try:
        _, attrs = open_root(Path(path))
    except StoreError:
        return False
    return attrs.get("store_kind") == RARE_STORE_KIND


def variables_layout(rs: ResolvedStudy) -> tuple[np.ndarray, np.ndarray]:
    """The standard-normal variables: (entry index, 1-based element) of each, in order.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.

    Returns
    -------
    entry : ndarray of int64, shape (d,)
        Index into ``study.disorder`` of each variable's (distributed) entry.
    element : ndarray of int64, shape (d,)
        The car (site) or coupler, 1-based, of each variable within its entry.
    """
    from pipeline.study.definition.config import DistributedDisorder
    from pipeline.study.definition.disorder import n_elements

    entry, element = [], []
    for i, e in enumerate(rs.study.disorder):
        if isinstance(e, DistributedDisorder):
            n = n_elements(e, rs.n_cars, rs.model)
            entry += [i] * n
            element += list(range(1, n + 1))
    return np.array(entry, dtype=np.int64), np.array(element, dtype=np.int64)


def template(rs: ResolvedStudy, threshold: float) -> xr.Dataset:
    """The empty store as a Dataset (fill values; coords and attrs complete).

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    threshold : float
        The event's threshold b* (dimensionless).

    Returns
    -------
    xarray.Dataset
    """
    re = rs.study.rare_event
    assert re is not None
    entry, element = variables_layout(rs)
    sizes = {"level": re.max_levels, "sample": re.samples_per_level, "variable": entry.size,
             "bound": 2, "mode": rs.n_dof, "importance_sample": re.importance_samples}
    data: dict[str, Any] = {}
    for name, spec in RARE_VARIABLES.items():
        if spec.needs == "importance" and not re.importance_samples:
            continue  # no stage: the store is what it was before the stage existed
        shape = tuple(sizes[d] for d in spec.dims)
        attrs = {"units": spec.units, "long_name": spec.long_name, **spec.attrs}
        if re.importance_samples and name in _STAGE_REPLACES:
            attrs["long_name"] += ("; the importance stage's instead when importance_used = 1 "
                                   "(subset simulation's own: subset_*)")
        data[name] = xr.Variable(spec.dims, spec.blank(shape), attrs)
    coords = {
        "level": ("level", np.arange(re.max_levels), RARE_COORD_ATTRS["level"]),
        "sample": ("sample", np.arange(re.samples_per_level), RARE_COORD_ATTRS["sample"]),
        "variable": ("variable", np.arange(entry.size), RARE_COORD_ATTRS["variable"]),
        "variable_entry": ("variable", entry, RARE_COORD_ATTRS["variable_entry"]),
        "variable_element": ("variable", element, RARE_COORD_ATTRS["variable_element"]),
        "bound": ("bound", np.arange(2), RARE_COORD_ATTRS["bound"]),
        "mode": ("mode", np.arange(1, rs.n_dof + 1), {"long_name": "mode number, rank by "
                                                       "frequency at u = 0", "units": "1"}),
    }
    if re.importance_samples:
        coords["importance_sample"] = ("importance_sample", np.arange(re.importance_samples),
                                       RARE_COORD_ATTRS["importance_sample"])
    attrs = {
        "store_kind": RARE_STORE_KIND, "study_name": rs.name, "study_hash": rs.study_hash,
        "study": canonical_json(rs.study.model_dump(mode="python", exclude={"run"})),
        "seed": rs.seed, "schema_version": SCHEMA_VERSION,
        "pipeline_version": pipeline.__version__, "threshold": float(threshold),
        "p0": re.p0, "samples_per_level": re.samples_per_level, "max_levels": re.max_levels,
        "proposal": re.proposal, "confidence": re.confidence,
        "target_cov": re.target_cov if re.target_cov is not None else "none",
        "critical_speed_search": search_name(rs.n_cars),
        **({"importance_samples": re.importance_samples} if re.importance_samples else {}),
        "title": f"rare-event study {rs.name}: P[u_cr < {threshold:g}] by subset simulation",
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_template(directory: Path, rs: ResolvedStudy, threshold: float) -> None:
    """Write the empty store into ``directory`` (level arrays chunked one level each).

    Parameters
    ----------
    directory : pathlib.Path
        Where the Zarr v3 store is written (overwritten).
    rs : ResolvedStudy
        A study with ``[rare_event]``.
    threshold : float
        The event's threshold b* (dimensionless).
    """
    ds = template(rs, threshold)
    enc: dict[str, dict[str, Any]] = {}
    for name, var in ds.data_vars.items():
        if "level" in var.dims:
            enc[str(name)] = {"chunks": tuple(1 if d == "level" else s for d, s in
                                              zip(var.dims, var.shape, strict=True))}
    ds.to_zarr(directory, mode="w", zarr_format=3, consolidated=False, encoding=enc)


def _arr(path: Path, name: str, mode: str = "r") -> zarr.Array:
    a = zarr.open_array(str(path / name), mode=mode)
    return a


def check_same_study(path: Path, rs: ResolvedStudy) -> dict[str, Any]:
    """The root attrs of an existing rare-event store of this very study, else StoreError.

    Parameters
    ----------
    path : pathlib.Path
        An existing store.
    rs : ResolvedStudy
        The study to resume into it.

    Returns
    -------
    dict[str, Any]
        The store's root attrs.

    Raises
    ------
    StoreError
        If the path is no readable store, holds a plain study's store or another study's
        (another study hash), or its critical speeds come from another search.
    """
    _, attrs = open_root(path)
    if attrs.get("store_kind") != RARE_STORE_KIND:
        raise StoreError(f"{path}: holds a plain study's store, not a rare-event one; give "
                         "another --store or --overwrite")
    if attrs.get("study_hash") != rs.study_hash:
        raise StoreError(f"{path}: holds another study ({attrs.get('study_name')}, hash "
                         f"{str(attrs.get('study_hash'))[:12]}); give another --store or "
                         "--overwrite")
    why = search_mismatch(attrs.get("critical_speed_search"), rs.n_cars)
    if why:
        raise StoreError(f"{path}: {why}")
    return attrs


def levels_done(path: Path) -> int:
    """Completed levels: the leading levels whose ``level_evaluations`` is written (> 0).

    Parameters
    ----------
    path : pathlib.Path
        A rare-event store.

    Returns
    -------
    int
        The number of leading complete levels.

    Raises
    ------
    StoreError
        If ``level_evaluations`` cannot be read.
    """
    try:
        ev = np.asarray(_arr(path, "level_evaluations")[:])
    except Exception as exc:  # a chunk torn by a kill: its level is recomputed
        raise StoreError(f"{path}: level_evaluations cannot be read ({exc}); recompute with "
                         "--overwrite") from None
    n = 0
    while n < ev.size and ev[n] > 0:
        n += 1
    return n


def final_done(path: Path) -> bool:
    """True when the final values are written (``model_evaluations`` > 0).

    Parameters
    ----------
    path : pathlib.Path
        A rare-event store.

    Returns
    -------
    bool
        False also when ``model_evaluations`` cannot be read.
    """
    try:
        return int(np.asarray(_arr(path, "model_evaluations")[...])) > 0
    except Exception:
        return False


def read_levels(path: Path, n_levels: int) -> dict[str, np.ndarray]:
    """The first ``n_levels`` levels as :meth:`SubsetSampler.from_arrays` wants them.

    ``y`` is the critical speed with NaN (stable up to u_max, or invalid) as +inf; ``aux``
    the instability mode and solver flag.

    Parameters
    ----------
    path : pathlib.Path
        A rare-event store.
    n_levels : int
        How many leading levels to read (e.g. :func:`levels_done`).

    Returns
    -------
    dict of str to ndarray
        The values of :data:`LEVEL_KEYS` (``z``, ``chain``, ...) plus ``y`` and ``aux`` as
        keys, each array with a leading level axis of length ``n_levels``.
    """
    out = {key: np.asarray(_arr(path, name)[:n_levels]) for name, key in LEVEL_KEYS.items()}
    u = np.asarray(_arr(path, "sample_critical_speed")[:n_levels], dtype=float)
    out["y"] = np.where(np.isnan(u), np.inf, u)
    mode = np.asarray(_arr(path, "sample_instability_mode")[:n_levels], dtype=float)
    flag = np.asarray(_arr(path, "sample_solver_flag")[:n_levels], dtype=float)
    out["aux"] = np.stack([mode, flag], axis=-1)
    return out


def write_level(path: Path, level: int, arrays: dict[str, np.ndarray]) -> None:
    """Write one completed level (``SubsetSampler.level_arrays``); the marker last.

    Parameters
    ----------
    path : pathlib.Path
        A rare-event store.
    level : int
        The level's index (0-based).
    arrays : dict of str to ndarray
        The level's arrays, keyed by the values of :data:`LEVEL_KEYS` plus ``y`` and ``aux``;
        optionally also ``level_probability``, ``level_cov`` and ``level_gamma``.
    """
    y = np.asarray(arrays["y"], dtype=float)
    values: dict[str, np.ndarray] = {
        "sample_critical_speed": np.where(np.isinf(y), np.nan, y),
        "sample_instability_mode": np.asarray(arrays["aux"][:, 0]).astype(np.int16),
        "sample_solver_flag": np.asarray(arrays["aux"][:, 1]).astype(np.int8),
    }
    for name, key in LEVEL_KEYS.items():
        values[name] = np.asarray(arrays[key])
    for name in ("level_probability", "level_cov", "level_gamma"):
        if name in arrays:
            values[name] = np.asarray(arrays[name])
    for name, v in values.items():
        if name != "level_evaluations":
            _arr(path, name, "r+")[level] = v
    _arr(path, "level_evaluations", "r+")[level] = values["level_evaluations"]


def write_final(path: Path, values: dict[str, np.ndarray]) -> None:
    """Write the final values; ``model_evaluations`` (the completion marker) last.

    Parameters
    ----------
    path : pathlib.Path
        A rare-event store.
    values : dict of str to ndarray
        Store variable name -> value (cast to the stored dtype); must include
        ``model_evaluations``.
    """
    for name, v in values.items():
        if name != "model_evaluations":
            a = _arr(path, name, "r+")
            a[...] = np.asarray(v, dtype=a.dtype)
    _arr(path, "model_evaluations", "r+")[...] = values["model_evaluations"]


def rare_info(path: str | Path) -> dict[str, Any]:
    """What ``pipeline info`` shows of a rare-event store: options, progress by level and
    the estimate.

    Parameters
    ----------
    path : str or pathlib.Path
        The store.

    Returns
    -------
    dict
        JSON-able summary.
    """
    path = Path(path)
    _, attrs = open_root(path)
    n = levels_done(path)
    ds = xr.open_zarr(path, consolidated=False)
    levels = [{"level": k, "threshold": float(ds.level_threshold[k]),
               "probability": float(ds.level_probability[k]),
               "acceptance": float(ds.level_acceptance[k]),
               "evaluations": int(ds.level_evaluations[k])} for k in range(n)]
    done = final_done(path)
    out: dict[str, Any] = {
        "path": str(path), "store_kind": RARE_STORE_KIND,
        "study_name": attrs.get("study_name"), "study_hash": attrs.get("study_hash"),
        "seed": attrs.get("seed"), "pipeline_version": attrs.get("pipeline_version"),
        "schema_version": attrs.get("schema_version"), "threshold": attrs.get("threshold"),
        "p0": attrs.get("p0"), "samples_per_level": attrs.get("samples_per_level"),
        "max_levels": attrs.get("max_levels"), "levels_done": n, "levels": levels,
        "complete": done, "study": json.loads(str(attrs.get("study", "{}"))),
        "variables": sorted(str(v) for v in ds.data_vars),
        "dims": {str(k): int(v) for k, v in ds.sizes.items()},
    }
    if done:
        out.update({
            "event_probability": float(ds.event_probability),
            "event_probability_ci": [float(x) for x in ds.event_probability_ci.values],
            "event_cov": float(ds.event_cov), "event_cov_interval": float(ds.event_cov_interval),
            "converged": bool(int(ds.event_converged)),
            "event_bound": float(ds.event_bound),
            "model_evaluations": int(ds.model_evaluations),
            "plain_mc_evaluations": float(ds.plain_mc_evaluations),
        })
        if "importance_used" in ds:
            out["importance"] = {k: float(ds[f"importance_{k}"]) for k in (
                "probability", "cov", "surrogate_probability")}
            out["importance"].update({k: int(ds[f"importance_{k}"]) for k in (
                "hits", "outside", "used")})
            out["importance"]["samples"] = int(ds.sizes["importance_sample"])
            out["subset_probability"] = float(ds.subset_probability)
    ds.close()
    return out


def format_rare_info(info: dict[str, Any]) -> str:
    """The text of ``pipeline info`` for a rare-event store.

    Parameters
    ----------
    info : dict[str, Any]
        :func:`rare_info` of the store, with ``running_pid`` (None unless a run holds the
        store's lock) added.

    Returns
    -------
    str
        Multi-line text: store, study, event, progress by level and, when complete, the
        estimate.
    """
    state = "complete" if info["complete"] else "incomplete (run the study again to resume)"
    if info.get("running_pid") is not None:
        state = f"being written by 'pipeline run' (pid {info['running_pid']})"
    lines = [
        f"store       {info['path']} (rare-event study)",
        f"study       {info['study_name']} (hash {str(info['study_hash'])[:12]}), seed "
        f"{info['seed']}, pipeline {info['pipeline_version']}, schema {info['schema_version']}",
        f"event       u_cr < {info['threshold']:g}; p0 = {info['p0']}, "
        f"{info['samples_per_level']} samples per level, at most {info['max_levels']} levels",
        f"progress    {info['levels_done']} levels done: {state}",
    ]
    for lv in info["levels"]:
        lines.append(f"  level {lv['level']}: threshold {lv['threshold']:.5g}, p = "
                     f"{lv['probability']:.4g}, acceptance {lv['acceptance']:.2f}, "
                     f"{lv['evaluations']} evaluations")
    if info["complete"]:
        lo, hi = info["event_probability_ci"]
        conv = "" if info["converged"] else (f" NOT CONVERGED (max_levels): bound "
                                             f"{info['event_bound']:.3g}")
        lines.append(f"estimate    P = {info['event_probability']:.4g} [{lo:.3g}, {hi:.3g}], "
                     f"CoV {info['event_cov']:.3f} (interval CoV "
                     f"{info['event_cov_interval']:.3f}), {info['model_evaluations']} "
                     f"evaluations (plain Monte Carlo: {info['plain_mc_evaluations']:.3g})"
                     f"{conv}")
        imp = info.get("importance")
        if imp:
            use = ("its estimate above" if imp["used"] else "not used (fewer than 10 samples "
                   "in the event): the estimate above is the subset one")
            lines.append(f"importance  {imp['samples']} samples after the levels, "
                         f"{imp['hits']:.0f} in the event ({imp['outside']:.0f} outside the "
                         f"surrogate's event, P~ = {imp['surrogate_probability']:.3g}): {use}; "
                         f"subset simulation alone: P = {info['subset_probability']:.4g}")
    return "\n".join(lines)


__all__ = ["LEVEL_KEYS", "check_same_study", "final_done", "format_rare_info",
           "is_rare_store", "levels_done", "rare_info", "read_levels", "template",
           "variables_layout", "write_final", "write_level", "write_template"]
