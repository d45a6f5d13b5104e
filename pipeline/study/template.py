"""The store's template: every variable's metadata, the coordinates and the root attrs.

The template (lazy data, never computed) is written with an empty completion ledger in a
sibling temporary directory and renamed into place, so a store at the path is always complete
and valid. ``realization`` is chunked by the block size, sweep dims by 1, so no two blocks
share a chunk. The variables come from :data:`pipeline.study.schema.VARIABLES` (and one
``factor_<field>`` per disordered field).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import dask.array as da
import numpy as np
import xarray as xr
import zarr

import pipeline
from pipeline.study.kernel import SEARCH_NAME, branch_labels
from pipeline.study.resolve import ResolvedStudy, canonical_json, sweep_paths
from pipeline.study.schema import (
    COORD_ATTRS,
    END_LABELS,
    SCHEMA_VERSION,
    VARIABLES,
    VarSpec,
    factor_name,
    factor_spec,
)

#: The subgroup of the completion ledger (``block_writes``, ``point_writes``, block timings).
LEDGER = "_ledger"


def variable_specs(rs: ResolvedStudy, measures: bool) -> dict[str, VarSpec]:
    """The variables this study's store holds.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored with the modes.

    Returns
    -------
    dict
        name -> :class:`~pipeline.study.schema.VarSpec`, the ``factor_*`` variables first.
    """
    an = rs.study.analyses
    have = {
        "always": True,
        "modal": an.modal is not None,
        "measures": an.modal is not None and measures,
        "critical_speed": an.critical_speed is not None,
        "loci": an.loci is not None,
        "disorder": True,
        "stopping": rs.study.stopping is not None,
    }
    model = rs.model
    specs: dict[str, VarSpec] = {}
    for f in rs.factor_fields:
        element = "coupler" if f in model.coupler_fields else "car"
        specs[factor_name(f)] = factor_spec(f, element, model.descriptions.get(f, f))
    for name, spec in VARIABLES.items():
        if not have[spec.needs]:
            continue
        if "loci_realization" in spec.dims and rs.n_loci == 0:
            continue
        if name in model.store_attrs:  # the model's own wording (a train's is the schema's)
            spec = dataclasses.replace(spec, long_name=model.store_attrs[name])
        specs[name] = spec
    return specs


def _sizes(rs: ResolvedStudy) -> dict[str, int]:
    an = rs.study.analyses
    sizes = {name: len(v) for name, v in zip(rs.sweep_dims, rs.sweep_values, strict=True)}
    sizes.update(realization=rs.realizations, car=rs.n_cars, coupler=rs.n_cars - 1, end=2,
                 branch=2 * rs.n_dof, loci_realization=rs.n_loci)
    if an.modal is not None:
        sizes["mode"] = an.modal.n_modes
    if an.loci is not None:
        sizes["u"] = an.loci.n_u
    return sizes


def _coords(rs: ResolvedStudy) -> dict[str, Any]:
    an = rs.study.analyses
    coords: dict[str, Any] = {}
    paths = sweep_paths(rs.study)
    for axis, name, values, ps in zip(rs.study.sweep, rs.sweep_dims, rs.sweep_values, paths,
                                      strict=True):
        attrs = {"long_name": axis.description or f"sweep over {', '.join(ps)}",
                 "study_path": list(ps)}
        if len(ps) == 1:
            arr = np.array(values, dtype=object if isinstance(values[0], str) else None)
            coords[name] = xr.Variable((name,), arr, attrs)
        else:
            coords[name] = xr.Variable((name,), np.arange(len(values)), attrs)
            for j, p in enumerate(ps):
                col = [v[j] for v in values]
                arr = np.array(col, dtype=object if isinstance(col[0], str) else None)
                coords[f"{name}_{j}"] = xr.Variable((name,), arr, {"study_path": p})
    coords["realization"] = np.arange(rs.realizations)
    coords["car"] = np.arange(1, rs.n_cars + 1)
    coords["coupler"] = np.arange(1, rs.n_cars)
    coords["end"] = np.array(END_LABELS, dtype=object)
    if an.modal is not None:
        coords["mode"] = np.arange(1, an.modal.n_modes + 1)
    if an.loci is not None:
        coords["u"] = np.linspace(0.0, an.loci.u_max, an.loci.n_u)
        bm, bs = branch_labels(rs.n_dof)
        coords["branch"] = np.arange(2 * rs.n_dof)
        coords["branch_mode"] = ("branch", bm)
        coords["branch_sign"] = ("branch", bs)
        if rs.n_loci:
            coords["loci_realization"] = np.arange(rs.n_loci)
    return coords


def root_attrs(rs: ResolvedStudy, measures: bool) -> dict[str, Any]:
    """The store's root attrs (the study, its hash, seeds, block size, search, ...).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored (attr ``localization_measures``).

    Returns
    -------
    dict
        The attrs.
    """
    st = rs.study
    return {
        "title": f"pipeline study {st.name}",
        "Conventions": "CF-1.10",
        "schema_version": SCHEMA_VERSION,
        "pipeline_version": pipeline.__version__,
        "study_name": st.name,
        "study_description": st.description,
        "study": canonical_json(st.model_dump(mode="python", exclude={"run"})),
        "study_hash": rs.study_hash,
        "seed": int(st.seed),
        "seed_scheme": "numpy SeedSequence(seed, spawn_key=(point, realization)); point = flat "
                       "index of the sweep grid point (C order), 0 without a sweep",
        "n_realizations": int(st.realizations),
        "block_size": int(rs.block_size),
        "sweep_dims": list(rs.sweep_dims),
        "n_points": len(rs.points),
        "localization_measures": bool(measures),
        "critical_speed_search": SEARCH_NAME,
        "ordered_trains": canonical_json([p.base.as_dict() for p in rs.points]),
        "disorder_model": "p_j = p_ordered_j * factor_j; factor_<p> stores the factor "
                          "(mass disorder multiplies the inertia factor too)",
    }


def build_template(rs: ResolvedStudy, measures: bool) -> xr.Dataset:
    """The Dataset of the store with lazy (never computed) data: metadata only.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored.

    Returns
    -------
    xarray.Dataset
        Every variable filled (lazily) with its fill value, the coordinates and the attrs.
    """
    sizes = _sizes(rs)
    sweep = rs.sweep_dims
    data_vars = {}
    for name, spec in variable_specs(rs, measures).items():
        dims = sweep + spec.dims
        shape = tuple(sizes[d] for d in dims)
        chunks = tuple(1 if d in sweep else rs.block_size if d == "realization" else sizes[d]
                       for d in dims)
        arr = da.full(shape, spec.fill, dtype=np.dtype(spec.dtype), chunks=chunks)
        attrs = {"units": spec.units, "long_name": spec.long_name, **spec.attrs}
        data_vars[name] = xr.Variable(dims, arr, attrs)
    ds = xr.Dataset(data_vars, coords=_coords(rs), attrs=root_attrs(rs, measures))
    for name, attrs in COORD_ATTRS.items():
        if name in ds.coords:
            ds[name].attrs.update(attrs)
            if name in rs.model.store_attrs:
                ds[name].attrs["long_name"] = rs.model.store_attrs[name]
    return ds


def create_store(path: Path, rs: ResolvedStudy, measures: bool, *, overwrite: bool) -> None:
    """Write the template and an empty ledger next to ``path``, then move it into place.

    Parameters
    ----------
    path : pathlib.Path
        The store.
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored.
    overwrite : bool
        Replace an existing store at ``path`` (the caller has checked that it is one).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    for stale in path.parent.glob(f".{path.name}.tmp-*"):  # a killed creation (run holds the lock)
        shutil.rmtree(stale, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    template = build_template(rs, measures)
    template.to_zarr(tmp, mode="w-", compute=False, consolidated=False, zarr_format=3)
    root = zarr.open_group(tmp, mode="r+")
    ledger = root.create_group(LEDGER, attributes={
        "block_size": int(rs.block_size), "n_blocks": rs.n_blocks,
        "created_unix": time.time(),
        "description": "block_writes[point, block]: times the block's data were written "
                       "(set after the data); point_writes[point]: the same for the "
                       "grid point's reference task (ordered train, loci)"})
    P = len(rs.points)
    ledger.create_array("block_writes", shape=(P, rs.n_blocks), chunks=(1, 1), dtype="int32",
                        fill_value=0)
    for name in ("block_started_unix", "block_finished_unix", "block_cpu_seconds"):
        # timing of the task that computed the block (worker clock, wall and CPU seconds)
        ledger.create_array(name, shape=(P, rs.n_blocks), chunks=(1, 1), dtype="float64",
                            fill_value=np.nan)
    ledger.create_array("point_writes", shape=(P,), chunks=(1,), dtype="int32", fill_value=0)
    with warnings.catch_warnings():  # zarr: consolidated metadata is not in the v3 spec yet
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(tmp)
    if overwrite and path.exists():
        shutil.rmtree(path)
    os.rename(tmp, path)


__all__ = ["LEDGER", "build_template", "create_store", "root_attrs", "variable_specs"]
