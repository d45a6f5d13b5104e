"""The store's template: every variable's metadata, the coordinates and the root attrs.

The template is created with zarr directly, array by array (metadata only: no chunk of a data
variable is written), so its cost does not depend on the number of realizations; only the
coordinate values are written, in chunks of at most :data:`COORD_CHUNK` elements. Every array
carries the ``crc32c`` codec after ``zstd``: each chunk ends with a checksum of its bytes, so a
damaged chunk is found without recomputing it (:mod:`pipeline.study.store.integrity`). The metadata
is what ``xarray.Dataset.to_zarr`` writes for the store's Dataset (same attrs, ``_FillValue``,
``coordinates``, dimension names; ``tests/test_store_template.py`` compares them). The ledger's
attrs record a SHA-256 of every root attribute. ``realization`` is chunked by the block size,
sweep dims by 1, so no two blocks share a chunk. The variables come from
:data:`pipeline.study.store.schema.VARIABLES` (and one ``factor_<field>`` per disordered field).
Creating, publishing and replacing the store's directory is :mod:`pipeline.study.store.replace`.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BytesCodec, Crc32cCodec, ZstdCodec

from pipeline._version import __version__
from pipeline.study.definition.resolve import ResolvedStudy, canonical_json, sweep_paths
from pipeline.study.running.faults import checkpoint
from pipeline.study.running.kernel import branch_labels, search_name
from pipeline.study.store.schema import (
    COORD_ATTRS,
    END_LABELS,
    PADDED_DIMS,
    SCHEMA_VERSION,
    VARIABLES,
    VarSpec,
    factor_name,
    factor_spec,
)

#: The subgroup of the completion ledger (``block_writes``, ``point_writes``, block timings).
LEDGER = "_ledger"
#: Ledger attr: SHA-256 of each root attribute's canonical JSON (edits are found and named).
ATTRS_HASH = "root_attrs_sha256"
#: Longest chunk of a coordinate (elements): a longer coordinate is written chunk by chunk.
COORD_CHUNK = 1 << 20
#: fs block a chunk file occupies at least (for the size estimate)
FILE_BLOCK = 4096
_LEDGER_DESCRIPTION = ("block_writes[point, block]: times the block's data were written "
                       "(set after the data); point_writes[point]: the same for the grid "
                       "point's reference task (ordered train, loci)")
_TIMING = ("block_started_unix", "block_finished_unix", "block_cpu_seconds")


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
        name -> :class:`~pipeline.study.store.schema.VarSpec`, the ``factor_*`` variables first.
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


Coord = tuple[tuple[str, ...], "np.ndarray | range", dict[str, Any]]


def template_coords(rs: ResolvedStudy) -> dict[str, Coord]:
    """The store's coordinates: name -> (dims, values, attrs).

    ``realization`` is a ``range`` (written chunk by chunk, never held whole); string values
    are object arrays, as xarray holds them.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.

    Returns
    -------
    dict
        The coordinates, in the order they are written.
    """
    an = rs.study.analyses
    coords: dict[str, Coord] = {}
    paths = sweep_paths(rs.study)
    for axis, name, values, ps in zip(rs.study.sweep, rs.sweep_dims, rs.sweep_values, paths,
                                      strict=True):
        attrs = {"long_name": axis.description or f"sweep over {', '.join(ps)}",
                 "study_path": list(ps)}
        if len(ps) == 1:
            arr = np.array(values, dtype=object if isinstance(values[0], str) else None)
            coords[name] = ((name,), arr, attrs)
        else:
            coords[name] = ((name,), np.arange(len(values)), attrs)
            for j, p in enumerate(ps):
                col = [v[j] for v in values]
                arr = np.array(col, dtype=object if isinstance(col[0], str) else None)
                coords[f"{name}_{j}"] = ((name,), arr, {"study_path": p})
    coords["realization"] = (("realization",), range(rs.realizations), {})
    coords["car"] = (("car",), np.arange(1, rs.n_cars + 1), {})
    coords["coupler"] = (("coupler",), np.arange(1, rs.n_cars), {})
    coords["end"] = (("end",), np.array(END_LABELS, dtype=object), {})
    if an.modal is not None:
        coords["mode"] = (("mode",), np.arange(1, an.modal.n_modes + 1), {})
    if an.loci is not None:
        coords["u"] = (("u",), np.linspace(0.0, an.loci.u_max, an.loci.n_u), {})
        bm, bs = branch_labels(rs.n_dof)
        coords["branch"] = (("branch",), np.arange(2 * rs.n_dof), {})
        coords["branch_mode"] = (("branch",), bm, {})
        coords["branch_sign"] = (("branch",), bs, {})
        if rs.n_loci:
            coords["loci_realization"] = (("loci_realization",), np.arange(rs.n_loci), {})
    for name, (_, _, attrs) in coords.items():
        attrs.update(COORD_ATTRS.get(name, {}))
        if name in rs.model.store_attrs:  # the model's own wording (a train's is the schema's)
            attrs["long_name"] = rs.model.store_attrs[name]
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
        "pipeline_version": __version__,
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
        "critical_speed_search": search_name(rs.n_cars),
        "ordered_trains": canonical_json([p.base.as_dict() for p in rs.points]),
        "disorder_model": "p_j = p_ordered_j * factor_j; factor_<p> stores the factor "
                          "(mass disorder multiplies the inertia factor too)",
    }




# ------------------------------------------------------------------ metadata, with zarr
def _compressors() -> tuple[Any, ...]:
    return (ZstdCodec(level=0, checksum=False), Crc32cCodec())


def _fill_attr(dtype: np.dtype[Any], fill: Any) -> dict[str, Any]:
    """xarray's ``_FillValue`` attr: base64 of the fill value's bytes, for floats only."""
    if dtype.kind not in "fc":
        return {}
    raw = np.array(fill, dtype=dtype.newbyteorder("<")).tobytes()
    return {"_FillValue": base64.standard_b64encode(raw).decode("ascii")}


def _non_dim_coords(coords: dict[str, Coord]) -> dict[str, tuple[str, ...]]:
    return {n: dims for n, (dims, _, _) in coords.items() if dims != (n,)}


def _coordinates_attr(name: str, dims: tuple[str, ...], coords: dict[str, Coord]
                      ) -> dict[str, Any]:
    """The CF ``coordinates`` attr xarray writes: the non-dimension coordinates whose dims
    all belong to the variable (``branch_mode branch_sign`` on the loci, ``<dim>_<j>`` on
    every variable of a sweep that moves several keys)."""
    non_dim = _non_dim_coords(coords)
    if name in non_dim or name in dims:
        return {}
    names = sorted(n for n, cdims in non_dim.items() if set(cdims) <= set(dims))
    return {"coordinates": " ".join(names)} if names else {}


def _create_array(group: zarr.Group, name: str, shape: tuple[int, ...],
                  chunks: tuple[int, ...], dtype: Any, fill: Any, attrs: dict[str, Any],
                  dims: tuple[str, ...] | None) -> zarr.Array:
    arr = group.create_array(
        name, shape=shape, chunks=chunks, dtype=dtype, fill_value=fill,
        serializer="auto" if dtype is str else BytesCodec(endian="little"),
        compressors=_compressors(), attributes=attrs, dimension_names=dims)
    checkpoint("create:array")
    return arr


def _write_coord(group: zarr.Group, name: str, coord: Coord, coords: dict[str, Coord]
                 ) -> None:
    dims, values, attrs = coord
    n = len(values)
    string = isinstance(values, np.ndarray) and values.dtype == object
    dtype: Any = str if string else (np.dtype("int64") if isinstance(values, range)
                                     else values.dtype)
    fill: Any = "" if string else np.dtype(dtype).type(0) if np.dtype(dtype).kind != "f" \
        else np.nan
    chunk = n if n <= COORD_CHUNK else COORD_CHUNK
    full_attrs = {**attrs, **_coordinates_attr(name, dims, coords)}
    if not string:
        full_attrs.update(_fill_attr(np.dtype(dtype), fill))
    arr = _create_array(group, name, (n,), (max(chunk, 1),), dtype, fill, full_attrs, dims)
    arr = arr.with_config({"write_empty_chunks": True})  # every chunk on disk, all-0 ones too
    for start in range(0, n, max(chunk, 1)):
        stop = min(start + chunk, n)
        part = (np.arange(start, stop, dtype=np.int64) if isinstance(values, range)
                else values[start:stop])
        arr[start:stop] = part
        checkpoint("create:coords")


def _chunks(rs: ResolvedStudy, dims: tuple[str, ...], sizes: dict[str, int]
            ) -> tuple[int, ...]:
    return tuple(1 if d in rs.sweep_dims else rs.block_size if d == "realization"
                 else sizes[d] for d in dims)


def attrs_hashes(attrs: dict[str, Any]) -> dict[str, str]:
    """SHA-256 of each attribute's canonical JSON (sorted keys), by attribute name.

    Parameters
    ----------
    attrs : dict
        Root attributes, as read back from the store.

    Returns
    -------
    dict
        name -> hex digest.
    """
    return {k: hashlib.sha256(json.dumps(v, sort_keys=True, separators=(",", ":"),
                                         allow_nan=True).encode()).hexdigest()
            for k, v in attrs.items()}


def write_template(directory: Path, rs: ResolvedStudy, measures: bool) -> None:
    """Write the store's template into an empty (or absent) directory.

    Metadata of every variable (no data chunk), the coordinates, the empty ledger with the
    hashes of the root attributes, and the consolidated metadata, as the store always had.

    Parameters
    ----------
    directory : pathlib.Path
        Where (a temporary directory that :mod:`pipeline.study.store.replace` moves into place).
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored.
    """
    sizes = _sizes(rs)
    coords = template_coords(rs)
    attrs = root_attrs(rs, measures)
    root = zarr.create_group(store=str(directory), zarr_format=3, attributes=attrs)
    checkpoint("create:begin")
    for name, spec in variable_specs(rs, measures).items():
        dims = rs.sweep_dims + spec.dims
        dtype = np.dtype(spec.dtype)
        var_attrs = {"units": spec.units, "long_name": spec.long_name, **spec.attrs,
                     **_coordinates_attr(name, dims, coords), **_fill_attr(dtype, spec.fill)}
        padded = [d for d in spec.dims if d in PADDED_DIMS]
        if rs.varying_length and padded:
            var_attrs["padding"] = (f"{', '.join(padded)} positions past a grid point's own "
                                    f"train (model.n_cars) hold {spec.fill!r}")
        fill = dtype.type(spec.fill)
        _create_array(root, name, tuple(sizes[d] for d in dims), _chunks(rs, dims, sizes),
                      dtype, fill, var_attrs, dims or None)
    for name, coord in coords.items():
        _write_coord(root, name, coord, coords)
    P = len(rs.points)
    stored = dict(zarr.open_group(str(directory), mode="r", use_consolidated=False).attrs)
    ledger = root.create_group(LEDGER, attributes={
        "block_size": int(rs.block_size), "n_blocks": rs.n_blocks,
        "created_unix": time.time(), "description": _LEDGER_DESCRIPTION,
        ATTRS_HASH: attrs_hashes(stored)})
    _create_array(ledger, "block_writes", (P, rs.n_blocks), (1, 1), "int32", 0, {}, None)
    for name in _TIMING:
        # timing of the task that computed the block (worker clock, wall and CPU seconds)
        _create_array(ledger, name, (P, rs.n_blocks), (1, 1), "float64", np.nan, {}, None)
    _create_array(ledger, "point_writes", (P,), (1,), "int32", 0, {}, None)
    consolidate(directory)
    checkpoint("create:done")


def consolidate(directory: Path) -> None:
    """Rewrite the store's consolidated metadata (what ``xarray.open_zarr`` reads first).

    Parameters
    ----------
    directory : pathlib.Path
        The store.
    """
    with warnings.catch_warnings():  # zarr: consolidated metadata is not in the v3 spec yet
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(str(directory))


# ------------------------------------------------------------------ size
def estimate_bytes(rs: ResolvedStudy, measures: bool, blocks: int | None = None) -> int:
    """Disk the store needs: every chunk uncompressed (an upper bound: zstd only shrinks
    them), each file at least one file-system block, the ledger included.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored.
    blocks : int, optional
        Blocks (over all grid points) still to write (default: all of them).

    Returns
    -------
    int
        Bytes.
    """
    sizes = _sizes(rs)
    P = len(rs.points)
    n_blocks = P * rs.n_blocks if blocks is None else int(blocks)
    total = 0
    for spec in variable_specs(rs, measures).values():
        inner = int(np.prod([sizes[d] for d in spec.dims if d != "realization"], dtype=np.int64))
        item = np.dtype(spec.dtype).itemsize
        if spec.group == "block":
            chunk = rs.block_size * inner * item
            total += n_blocks * (-(-(chunk + 4) // FILE_BLOCK) * FILE_BLOCK)
        else:
            total += P * (-(-(inner * item + 4) // FILE_BLOCK) * FILE_BLOCK)
    total += n_blocks * (len(_TIMING) + 1) * FILE_BLOCK  # ledger entries: one file each
    if blocks is None:
        total += 8 * rs.realizations + 64 * FILE_BLOCK  # coordinates and metadata
    return int(total)


__all__ = ["ATTRS_HASH", "COORD_CHUNK", "LEDGER", "attrs_hashes", "consolidate", "estimate_bytes",
           "root_attrs", "template_coords", "variable_specs", "write_template"]
