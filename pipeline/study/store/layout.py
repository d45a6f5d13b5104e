"""The one store kind: a study's layout (variables, dims, coordinates, root attrs, ledger) and
its template on disk.

Every study, whatever its sampling algorithm, is stored the same way: one xarray Dataset in a
Zarr v3 group, its variables declared in :data:`pipeline.study.store.schema.VARIABLES`, and a
subgroup ``_ledger`` that records which units of work are written. A variable's *group* says
when it is written, and each group is one kind of ledger entry, ``_ledger/<group>_writes``:

=========  ====================  ==============================  =========================
group      unit (ledger dims)    written by                      the unit's chunks
=========  ====================  ==============================  =========================
block      (point, block)        plain Monte Carlo, stopping     one block of realizations
point      (point,)              every algorithm                 the ordered train's values
level      (level,)              subset simulation               one subset level
final      ()                    subset simulation               the estimate
stop       (none: self-marking)  the stopping rule               one grid point's decision
=========  ====================  ==============================  =========================

An entry counts the times its unit was written and is set after the unit's data, so a kill
between the two leaves a unit the ledger does not count (it is written again on resume). The
template is created with zarr directly, array by array (metadata only: no data chunk), so its
cost does not depend on the number of realizations; coordinate values are written in chunks of
at most :data:`COORD_CHUNK` elements. Every array carries the ``crc32c`` codec after ``zstd``
(:mod:`pipeline.study.store.integrity` finds a damaged chunk without recomputing it), the
metadata is what ``xarray.Dataset.to_zarr`` writes (attrs, ``_FillValue``, ``coordinates``,
dimension names, on the ledger's arrays too, so that ``xarray.open_datatree`` reads the store),
and the consolidated metadata is written last. The ledger's attrs record a SHA-256 of every
root attribute. Chunks: ``realization`` by the block size, ``level`` by 1, the sweep dims by 1,
every other dim whole, so that no two units share a chunk.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BytesCodec, Crc32cCodec, ZstdCodec

from pipeline._version import __version__
from pipeline.codes import JSON
from pipeline.dynamics.critical.windowed import DENSE_MAX_CARS
from pipeline.study.definition.disorder import n_elements
from pipeline.study.definition.rare import event_threshold
from pipeline.study.definition.resolve import (
    ResolvedStudy,
    canonical_json,
    parameters_json,
    sweep_paths,
)
from pipeline.study.faults import checkpoint
from pipeline.study.store.schema import (
    COORD_ATTRS,
    END_LABELS,
    PADDED_DIMS,
    RARE_STORE_KIND,
    SCHEMA_VERSION,
    VARIABLES,
    VarSpec,
    branch_labels,
    factor_name,
    factor_spec,
    names_attr,
)

#: Runs compute the localization measures with the modes (root attr ``localization_measures``;
#: the tasks' ``measures`` option). A store started otherwise is not resumed.
LOCALIZATION_MEASURES = True

#: The subgroup of the completion ledger.
LEDGER = "_ledger"
#: Ledger attr: SHA-256 of each root attribute's canonical JSON (edits are found and named).
ATTRS_HASH = "root_attrs_sha256"
#: Longest chunk of a coordinate (elements): a longer coordinate is written chunk by chunk.
COORD_CHUNK = 1 << 20
#: fs block a chunk file occupies at least (for the size estimate)
FILE_BLOCK = 4096
#: the worker timings of each block, in the ledger beside ``block_writes``
TIMING = ("block_started_unix", "block_finished_unix", "block_cpu_seconds")
#: the groups of each sampling algorithm's store (plain Monte Carlo and the stopping rule;
#: subset simulation)
PLAIN_GROUPS = ("block", "point", "stop", "final")  # final: a sensitivity study's indices
RARE_GROUPS = ("point", "level", "final")

#: The critical-speed search, as stored in the root attr ``critical_speed_search`` and checked
#: on resume: a label of the algorithm (the batched dense search, no warm start; now
#: ``pipeline.dynamics.critical_speed`` with ``method="auto"``), kept when the code moves.
SEARCH_NAME = "pipeline.stability.critical_speeds_batch"
#: ... and for a study with trains longer than DENSE_MAX_CARS (a model.n_cars sweep; the
#: windowed method above)
LONG_SEARCH_NAME = (f"{SEARCH_NAME} up to N = {DENSE_MAX_CARS} cars; "
                    "pipeline.dynamics.long_search.critical_speeds_auto above")

Coord = tuple[tuple[str, ...], "np.ndarray | range", dict[str, JSON]]
#: a fill value (a number's, or a string coordinate's "")
Scalar = float | int | str | np.generic


def search_name(n_cars: int) -> str:
    """The root attr ``critical_speed_search`` of a study whose longest train has ``n_cars``.

    Parameters
    ----------
    n_cars : int
        The longest train of the grid.

    Returns
    -------
    str
        :data:`SEARCH_NAME` up to :data:`DENSE_MAX_CARS` cars, :data:`LONG_SEARCH_NAME` above.
    """
    return SEARCH_NAME if n_cars <= DENSE_MAX_CARS else LONG_SEARCH_NAME


def search_mismatch(stored: object, n_cars: int) -> str | None:
    """Why a store's critical speeds cannot be resumed with this pipeline's search, or None.

    Parameters
    ----------
    stored : object
        The store's root attr ``critical_speed_search`` (None: absent, written before the
        attr existed, i.e. :data:`SEARCH_NAME`).
    n_cars : int
        The study's longest train.

    Returns
    -------
    str or None
        The reason (for a StoreError after the store's path), None if the searches agree.
    """
    search = search_name(n_cars)
    have = SEARCH_NAME if stored is None else stored
    if have == search:
        return None
    return (f"its critical speeds come from {have}, this pipeline now uses {search}; results "
            "would mix algorithms, use --overwrite")


@dataclass(frozen=True)
class Unit:
    """One kind of ledger entry: ``_ledger/<group>_writes`` of this shape and these dims."""

    group: str
    shape: tuple[int, ...]
    dims: tuple[str, ...]

    @property
    def name(self) -> str:
        """The ledger array's name."""
        return f"{self.group}_writes"


@dataclass(frozen=True)
class Layout:
    """Everything a study's store holds, before anything is written.

    ``specs``: the data variables (name -> declaration); ``sizes``: every dim's length;
    ``lead``: the sweep dims every variable has in front; ``coords``: name -> (dims, values,
    attrs); ``attrs``: the root attrs; ``units``: the ledger entries by group; ``chunked``:
    dims not stored whole -> their chunk length; ``ledger_attrs``: the ledger group's attrs;
    ``padded``: a ``model.n_cars`` sweep, whose car, coupler and branch dims are padded to the
    longest train.
    """

    specs: dict[str, VarSpec]
    sizes: dict[str, int]
    lead: tuple[str, ...]
    coords: dict[str, Coord]
    attrs: dict[str, JSON]
    units: dict[str, Unit]
    chunked: dict[str, int]
    ledger_attrs: dict[str, JSON]
    padded: bool = False

    @classmethod
    def of(cls, rs: ResolvedStudy, measures: bool) -> Layout:
        """The layout of a study's store (a plain one, or a rare-event one with
        ``[rare_event]``).

        Parameters
        ----------
        rs : ResolvedStudy
            The study.
        measures : bool
            Whether the localization measures are stored with the modes.

        Returns
        -------
        Layout
        """
        if rs.study.rare_event is not None:
            return _rare_layout(rs)
        return _plain_layout(rs, measures)

    def dims_of(self, name: str) -> tuple[str, ...]:
        """All dims of a data variable (the sweep dims first)."""
        return self.lead + self.specs[name].dims

    def chunks_of(self, dims: tuple[str, ...]) -> tuple[int, ...]:
        """The chunk shape of an array with these dims."""
        return tuple(1 if d in self.lead else self.chunked.get(d, self.sizes[d]) for d in dims)

    def crc_arrays(self) -> dict[str, tuple[str, ...]]:
        """Group -> the arrays whose chunk checksums its ledger records per unit (sorted):
        each unit (a block, a grid point's reference values, a subset level, the final
        estimate) has one chunk in each data variable of its group."""
        out: dict[str, list[str]] = {}
        for name, spec in self.specs.items():
            if spec.group in self.units:
                out.setdefault(spec.group, []).append(name)
        return {g: tuple(sorted(v)) for g, v in out.items()}


def variable_specs(rs: ResolvedStudy, measures: bool) -> dict[str, VarSpec]:
    """The variables this study's store holds (:attr:`Layout.specs`).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored with the modes.

    Returns
    -------
    dict
        name -> :class:`~pipeline.study.store.schema.VarSpec`, the ``factor_*`` variables first
        (a plain study's).
    """
    an, re = rs.study.analyses, rs.study.rare_event
    groups = RARE_GROUPS if re is not None else PLAIN_GROUPS
    have = {
        "always": True,
        "modal": an.modal is not None,
        "measures": an.modal is not None and measures,
        "critical_speed": an.critical_speed is not None,
        "loci": an.loci is not None,
        "disorder": True,
        "stopping": rs.study.stopping is not None,
        "subset": re is not None and not re.active,
        "rare": re is not None,
        "active_learning": re is not None and re.active,
        "importance": re is not None and bool(re.importance_samples),
        "sensitivity": an.sensitivity is not None,
    }
    model = rs.model
    specs: dict[str, VarSpec] = {}
    if re is None:
        for f in rs.factor_fields:
            element = "coupler" if f in model.coupler_fields else "car"
            specs[factor_name(f)] = factor_spec(f, element, model.descriptions.get(f, f))
    for name, spec in VARIABLES.items():
        if spec.group not in groups or not have[spec.needs]:
            continue
        if "loci_realization" in spec.dims and rs.n_loci == 0:
            continue
        if name in model.store_attrs:  # the model's own wording (a train's is the schema's)
            spec = dataclasses.replace(spec, long_name=model.store_attrs[name])
        specs[name] = spec
    return specs


# ------------------------------------------------------------------ plain studies
def _plain_sizes(rs: ResolvedStudy) -> dict[str, int]:
    an = rs.study.analyses
    sizes = {name: len(v) for name, v in zip(rs.sweep_dims, rs.sweep_values, strict=True)}
    sizes.update(realization=rs.realizations, car=rs.n_cars, coupler=rs.n_cars - 1, end=2,
                 branch=2 * rs.n_dof, loci_realization=rs.n_loci)
    if an.modal is not None:
        sizes["mode"] = an.modal.n_modes
    if an.loci is not None:
        sizes["u"] = an.loci.n_u
    if an.sensitivity is not None:
        sizes.update(sobol_output=len(an.sensitivity.outputs),
                     variable=variables_layout(rs)[0].size, bound=2)
    return sizes


def _sweep_coords(rs: ResolvedStudy) -> dict[str, Coord]:
    coords: dict[str, Coord] = {}
    for axis, name, values, ps in zip(rs.study.sweep, rs.sweep_dims, rs.sweep_values,
                                      sweep_paths(rs.study), strict=True):
        attrs: dict[str, JSON] = {"long_name": axis.description or f"sweep over "
                                  f"{', '.join(ps)}", "study_path": names_attr(ps)}
        if axis.units:
            attrs["units"] = axis.units
        if len(ps) == 1:
            arr = np.array(values, dtype=object if isinstance(values[0], str) else None)
            coords[name] = ((name,), arr, attrs)
        else:
            coords[name] = ((name,), np.arange(len(values)), attrs)
            for j, p in enumerate(ps):
                col = [v[j] for v in values if isinstance(v, tuple)]
                arr = np.array(col, dtype=object if isinstance(col[0], str) else None)
                coords[f"{name}_{j}"] = ((name,), arr, {"study_path": p})
    return coords


def template_coords(rs: ResolvedStudy) -> dict[str, Coord]:
    """A plain study's coordinates: name -> (dims, values, attrs).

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
    coords = _sweep_coords(rs)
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
    if an.sensitivity is not None:
        entry, element = variables_layout(rs)
        coords["sobol_output"] = (("sobol_output",),
                                  np.array(an.sensitivity.outputs, dtype=object), {})
        coords["variable"] = (("variable",), np.arange(entry.size), {})
        coords["variable_entry"] = (("variable",), entry, {})
        coords["variable_element"] = (("variable",), element, {})
        coords["bound"] = (("bound",), np.arange(2), {})
    return _coord_attrs(rs, coords)


def _coord_attrs(rs: ResolvedStudy, coords: dict[str, Coord]) -> dict[str, Coord]:
    for name, (_, _, attrs) in coords.items():
        attrs.update(COORD_ATTRS.get(name, {}))
        if name in rs.model.store_attrs:  # the model's own wording (a train's is the schema's)
            attrs["long_name"] = rs.model.store_attrs[name]
    return coords


def _common_attrs(rs: ResolvedStudy) -> dict[str, JSON]:
    st = rs.study
    return {
        "study_name": st.name,
        "study_hash": rs.study_hash,
        "study": canonical_json(st.model_dump(mode="python", exclude={"run"})),
        "seed": int(st.seed),
        "schema_version": SCHEMA_VERSION,
        "pipeline_version": __version__,
        "critical_speed_search": search_name(rs.n_cars),
        "ordered_trains": "[" + ",".join(parameters_json(p.base) for p in rs.points) + "]",
    }


def root_attrs(rs: ResolvedStudy, measures: bool) -> dict[str, JSON]:
    """A plain study's root attrs (the study, its hash, seeds, block size, search, ...).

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
    common = _common_attrs(rs)
    return {
        "title": f"pipeline study {st.name}",
        "Conventions": "CF-1.10",
        "schema_version": common["schema_version"],
        "pipeline_version": common["pipeline_version"],
        "study_name": st.name,
        "study_description": st.description,
        "study": common["study"],
        "study_hash": rs.study_hash,
        "seed": int(st.seed),
        "seed_scheme": "numpy SeedSequence(seed, spawn_key=(point, realization)); point = flat "
                       "index of the sweep grid point (C order), 0 without a sweep",
        "n_realizations": int(st.realizations),
        "block_size": int(rs.block_size),
        "sweep_dims": names_attr(rs.sweep_dims),
        "n_points": len(rs.points),
        "localization_measures": bool(measures),
        "critical_speed_search": common["critical_speed_search"],
        "ordered_trains": common["ordered_trains"],
        "disorder_model": "p_j = p_ordered_j * factor_j; factor_<p> stores the factor "
                          "(mass disorder multiplies the inertia factor too)",
    }


def _plain_layout(rs: ResolvedStudy, measures: bool, metadata: bool = True) -> Layout:
    P = len(rs.points)
    units = {"block": Unit("block", (P, rs.n_blocks), ("point", "block")),
             "point": Unit("point", (P,), ("point",))}
    if rs.study.analyses.sensitivity is not None:  # the indices, once all blocks are in
        units["final"] = Unit("final", (), ())
    ledger: dict[str, JSON] = {
        "block_size": int(rs.block_size), "n_blocks": rs.n_blocks,
        "description": "block_writes[point, block]: times the block's data were written "
                             "(set after the data); point_writes[point]: the same for the grid "
                             "point's reference task (ordered train, loci)"}
    return Layout(variable_specs(rs, measures), _plain_sizes(rs), tuple(rs.sweep_dims),
                  template_coords(rs) if metadata else {},
                  root_attrs(rs, measures) if metadata else {}, units,
                  {"realization": rs.block_size}, ledger, rs.varying_length)


# ------------------------------------------------------------------ rare-event studies
def variables_layout(rs: ResolvedStudy) -> tuple[np.ndarray, np.ndarray]:
    """A rare-event study's standard-normal variables: (entry index, 1-based element) of each.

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
    entry, element = [], []
    for i, e in enumerate(rs.study.disorder):
        if e.kind == "distributed":
            n = n_elements(e, rs.n_cars, rs.model)
            entry += [i] * n
            element += list(range(1, n + 1))
    return np.array(entry, dtype=np.int64), np.array(element, dtype=np.int64)


#: the final variables the importance stage's estimate replaces when it is used
STAGE_REPLACES = frozenset({"event_probability", "event_probability_ci", "event_cov",
                            "event_cov_interval", "plain_mc_evaluations"})


#: what the shared rare-event variables hold in an active-learning store
ACTIVE_LONG_NAMES: dict[str, str] = {
    "sample_z": "standard-normal coordinates z of the round's sample; its disorder is "
                "x = F^-1(Phi(z))",
    "sample_critical_speed": "critical speed u_cr of the round's sample (a true search); nan "
                             "if stable up to u_max (or invalid: sample_solver_flag)",
    "event_probability": "estimated P[u_cr < threshold]: with a correction stage "
                         "(correction_samples > 0) P_eps x alpha, the surrogate's P_eps "
                         "corrected by true searches on its failure density; without, subset "
                         "simulation on the final surrogate",
    "event_probability_ci": "its interval: with a correction stage the lognormal one of "
                            "event_cov; without, that of event_cov_sampling widened by the "
                            "misclassified probability (event_misclassified)",
    "event_cov": "sqrt(event_cov_sampling^2 + event_cov_classification^2)",
    "event_cov_interval": "the same as event_cov (sampling and classification)",
    "event_converged": "1: event_cov <= target_cov after the correction stage (without one: "
                       "the learning's stopping rule held, classification error <= "
                       "target_cov / 2 in two rounds in a row); 0: max_evaluations ended "
                       "the run",
    "event_cov_target_met": "1: event_cov <= rare_event.target_cov (default 0.1)",
    "model_evaluations": "critical-speed searches of the run (the true model)",
    "plain_mc_evaluations": "plain Monte Carlo realizations for the same CoV: "
                            "(1 - P) / (P event_cov^2)",
    "event_disorder_mean": "mean disorder factor 1 + delta given the event (the surrogate's "
                           "failing population)",
    "event_disorder_std": "standard deviation of the disorder factor given the event",
    "event_disorder_se": "standard error of event_disorder_mean (clustered by lineage)",
    "disorder_mean": "unconditional mean disorder factor (the initial design)",
    "event_mode_fraction": "fraction of the evaluated failing samples whose first unstable "
                           "mode is this one",
}


def _rare_layout(rs: ResolvedStudy) -> Layout:
    re = rs.study.rare_event
    assert re is not None
    threshold = event_threshold(rs)
    entry, element = variables_layout(rs)
    sizes = {"level": re.max_levels, "sample": re.samples_per_level, "variable": entry.size,
             "bound": 2, "mode": rs.n_dof, "importance_sample": re.importance_samples}
    specs = variable_specs(rs, False)
    if re.active:
        sizes.update({"level": re.max_rounds, "sample": re.learning_batch,
                      "hyperparameter": entry.size + 1})
        specs = {n: dataclasses.replace(s, long_name=ACTIVE_LONG_NAMES[n])
                 if n in ACTIVE_LONG_NAMES else s for n, s in specs.items()}
    if re.importance_samples:
        specs = {n: dataclasses.replace(s, long_name=s.long_name + (
            "; the importance stage's instead when importance_used = 1 (subset simulation's "
            "own: subset_*)")) if n in STAGE_REPLACES else s for n, s in specs.items()}
    coords: dict[str, Coord] = {
        "level": (("level",), np.arange(sizes["level"]), {}),
        "sample": (("sample",), np.arange(sizes["sample"]), {}),
        "variable": (("variable",), np.arange(entry.size), {}),
        "variable_entry": (("variable",), entry, {}),
        "variable_element": (("variable",), element, {}),
        "bound": (("bound",), np.arange(2), {}),
        "mode": (("mode",), np.arange(1, rs.n_dof + 1), {}),
    }
    if re.importance_samples:
        coords["importance_sample"] = (("importance_sample",),
                                       np.arange(re.importance_samples), {})
    if re.active:
        coords["hyperparameter"] = (("hyperparameter",), np.arange(entry.size + 1), {})
    common = _common_attrs(rs)
    attrs = {
        "store_kind": RARE_STORE_KIND, "study_name": rs.name, "study_hash": rs.study_hash,
        "study": common["study"], "seed": rs.seed, "schema_version": SCHEMA_VERSION,
        "pipeline_version": __version__, "threshold": float(threshold),
        "p0": re.p0, "samples_per_level": re.samples_per_level, "max_levels": re.max_levels,
        "proposal": re.proposal, "confidence": re.confidence,
        "target_cov": re.target_cov if re.target_cov is not None else "none",
        "critical_speed_search": common["critical_speed_search"],
        **({"importance_samples": re.importance_samples} if re.importance_samples else {}),
        "title": f"rare-event study {rs.name}: P[u_cr < {threshold:g}] by subset simulation",
        "sweep_dims": "", "ordered_trains": common["ordered_trains"],
    }
    if re.active:
        attrs.update({
            "method": re.method, "max_evaluations": re.max_evaluations,
            "learning_batch": re.learning_batch, "initial_samples": re.initial_samples,
            "surrogate_space": re.surrogate_space, "target_cov": re.cov_goal,
            "title": f"rare-event study {rs.name}: P[u_cr < {threshold:g}] by active learning "
                     "(Gaussian-process surrogate, subset simulation on it)"})
    units = {"point": Unit("point", (1,), ("point",)),
             "level": Unit("level", (sizes["level"],), ("level",)),
             "final": Unit("final", (), ())}
    ledger: dict[str, JSON] = {
        "block_size": int(rs.block_size), "n_blocks": 0,
        "description": "level_writes[level]: times the level's samples and values were "
                             "written (set after them); final_writes: the same for the "
                             "estimate; point_writes[0]: for the ordered train's values"}
    return Layout(specs, sizes, (), _coord_attrs(rs, coords), attrs, units, {"level": 1},
                  ledger)


# ------------------------------------------------------------------ metadata, with zarr
def _compressors() -> tuple[ZstdCodec | Crc32cCodec, ...]:
    return (ZstdCodec(level=0, checksum=False), Crc32cCodec())


def _fill_attr(dtype: np.dtype[np.generic], fill: Scalar) -> dict[str, JSON]:
    """xarray's ``_FillValue`` attr: base64 of the fill value's bytes, for floats only."""
    if dtype.kind not in "fc":
        return {}
    raw = np.array(fill, dtype=dtype.newbyteorder("<")).tobytes()
    return {"_FillValue": base64.standard_b64encode(raw).decode("ascii")}


def _coordinates_attr(name: str, dims: tuple[str, ...], coords: dict[str, Coord]
                      ) -> dict[str, JSON]:
    """The CF ``coordinates`` attr xarray writes: the non-dimension coordinates whose dims
    all belong to the variable (``branch_mode branch_sign`` on the loci, ``<dim>_<j>`` on
    every variable of a sweep that moves several keys)."""
    non_dim = {n: d for n, (d, _, _) in coords.items() if d != (n,)}
    if name in non_dim or name in dims:
        return {}
    names = sorted(n for n, cdims in non_dim.items() if set(cdims) <= set(dims))
    return {"coordinates": " ".join(names)} if names else {}


def _create_array(group: zarr.Group, name: str, shape: tuple[int, ...],
                  chunks: tuple[int, ...], dtype: np.dtype[np.generic] | type[str], fill: Scalar,
                  attrs: dict[str, JSON],
                  dims: tuple[str, ...] | None) -> zarr.Array:
    arr = group.create_array(
        name, shape=shape, chunks=chunks, dtype=dtype, fill_value=fill,
        serializer="auto" if dtype is str else BytesCodec(endian="little"),
        compressors=_compressors(), attributes=attrs, dimension_names=dims)
    checkpoint("create:array")
    return arr


@dataclass(frozen=True)
class ArrayMeta:
    """What one array of a store is created with (and `pipeline verify` checks it against):
    shape, chunk shape, dtype (``str`` for a string coordinate), fill value, attributes and
    dimension names."""

    shape: tuple[int, ...]
    chunks: tuple[int, ...]
    dtype: np.dtype[np.generic] | type[str]
    fill: Scalar
    attrs: dict[str, JSON]
    dims: tuple[str, ...] | None


def _coord_meta(name: str, coord: Coord, coords: dict[str, Coord]) -> ArrayMeta:
    dims, values, attrs = coord
    n = len(values)
    string = isinstance(values, np.ndarray) and values.dtype == object
    dtype: np.dtype[np.generic] | type[str] = str if string else (
        np.dtype("int64") if isinstance(values, range) else values.dtype)
    fill: Scalar = "" if string else np.dtype(dtype).type(0) if np.dtype(dtype).kind != "f" \
        else np.nan
    chunk = n if n <= COORD_CHUNK else COORD_CHUNK
    full_attrs = {**attrs, **_coordinates_attr(name, dims, coords)}
    if not string:
        full_attrs.update(_fill_attr(np.dtype(dtype), fill))
    return ArrayMeta((n,), (max(chunk, 1),), dtype, fill, full_attrs, dims)


def unit_chunk(group: str, dims: tuple[str, ...], lead: int, position: tuple[int, ...],
                unit: tuple[int, ...]) -> tuple[int, ...]:
    """The chunk of an array (dims, ``lead`` sweep dims first) that holds one unit."""
    rest = dims[lead:]
    if group == "block":
        return position + tuple(unit[1] if d == "realization" else 0 for d in rest)
    if group == "level":
        return tuple(unit[0] if d == "level" else 0 for d in dims)
    if group == "final":
        return (0,) * len(dims)
    return position + (0,) * len(rest)  # point, stop


def crc_name(group: str) -> str:
    """The ledger array of a group's chunk checksums (`Layout.crc_arrays`)."""
    return f"{group}_crc"


def array_metas(layout: Layout) -> dict[str, ArrayMeta]:
    """Every array of the layout's store, by path: the data variables, the coordinates, and
    the ledger's arrays (``_ledger/<group>_writes``, ``_ledger/<group>_crc``, the timings).

    Parameters
    ----------
    layout : Layout
        The store's layout.

    Returns
    -------
    dict[str, ArrayMeta]
        Array path -> what it is created with; `write_template` creates exactly these.
    """
    coords = layout.coords
    out: dict[str, ArrayMeta] = {}
    for name, spec in layout.specs.items():
        dims = layout.dims_of(name)
        dtype = np.dtype(spec.dtype)
        assert spec.fill is not None  # (set by VarSpec)
        var_attrs: dict[str, JSON] = {
            "units": spec.units, "long_name": spec.long_name, **spec.attrs,
            **_coordinates_attr(name, dims, coords), **_fill_attr(dtype, spec.fill)}
        padded = [d for d in spec.dims if d in PADDED_DIMS]
        if layout.padded and padded:
            var_attrs["padding"] = (f"{', '.join(padded)} positions past a grid point's own "
                                    f"train (model.n_cars) hold {spec.fill!r}")
        out[name] = ArrayMeta(tuple(layout.sizes[d] for d in dims), layout.chunks_of(dims),
                              dtype, dtype.type(spec.fill), var_attrs, dims or None)
    for name, coord in coords.items():
        out[name] = _coord_meta(name, coord, coords)
    crcs = layout.crc_arrays()
    for unit in layout.units.values():
        chunks = (1,) * len(unit.shape)
        out[f"{LEDGER}/{unit.name}"] = ArrayMeta(unit.shape, chunks, np.dtype("int32"), 0, {},
                                                 unit.dims)
        if unit.group == "block":
            for t in TIMING:
                # timing of the task that computed the block (worker clock, wall and CPU s)
                out[f"{LEDGER}/{t}"] = ArrayMeta(unit.shape, chunks, np.dtype("float64"),
                                                 np.nan, {}, unit.dims)
        names = crcs.get(unit.group)
        if names:
            out[f"{LEDGER}/{crc_name(unit.group)}"] = ArrayMeta(
                unit.shape + (len(names),), chunks + (len(names),), np.dtype("int64"), -1,
                {"arrays": names_attr(names),
                 "comment": "CRC-32C (the chunk file's last 4 bytes) of the chunk of each "
                            "array that holds the unit, recorded when the unit was written; "
                            "-1: not recorded"},
                (*unit.dims, f"{unit.group}_array"))
    return out


def _write_coord(group: zarr.Group, name: str, meta: ArrayMeta, values: np.ndarray | range
                 ) -> None:
    n, chunk = meta.shape[0], meta.chunks[0]
    arr = _create_array(group, name, meta.shape, meta.chunks, meta.dtype, meta.fill,
                        meta.attrs, meta.dims)
    arr = arr.with_config({"write_empty_chunks": True})  # every chunk on disk, all-0 ones too
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        part = (np.arange(start, stop, dtype=np.int64) if isinstance(values, range)
                else values[start:stop])
        arr[start:stop] = part
        checkpoint("create:coords")


def attrs_hashes(attrs: Mapping[str, JSON]) -> dict[str, str]:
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


def write_template(directory: Path, layout: Layout) -> None:
    """Write a store's template into an empty (or absent) directory.

    Metadata of every variable (no data chunk), the coordinates, the empty ledger with the
    hashes of the root attributes, and the consolidated metadata.

    Parameters
    ----------
    directory : pathlib.Path
        Where (a temporary directory that :mod:`pipeline.study.store.replace` moves into place).
    layout : Layout
        What the store holds.
    """
    metas = array_metas(layout)
    root = zarr.create_group(store=str(directory), zarr_format=3, attributes=layout.attrs)
    checkpoint("create:begin")
    for name in layout.specs:
        m = metas[name]
        _create_array(root, name, m.shape, m.chunks, m.dtype, m.fill, m.attrs, m.dims)
    for name, coord in layout.coords.items():
        _write_coord(root, name, metas[name], coord[1])
    stored = dict(zarr.open_group(str(directory), mode="r", use_consolidated=False).attrs)
    ledger = root.create_group(LEDGER, attributes={
        **layout.ledger_attrs, "created_unix": time.time(), ATTRS_HASH: attrs_hashes(stored)})
    prefix = f"{LEDGER}/"
    for path, m in metas.items():
        if path.startswith(prefix):
            _create_array(ledger, path[len(prefix):], m.shape, m.chunks, m.dtype, m.fill,
                          m.attrs, m.dims)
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
def estimate_bytes(layout: Layout, todo: dict[str, int] | None = None) -> int:
    """Disk the store needs: every chunk uncompressed (an upper bound: zstd only shrinks
    them), each file at least one file-system block, the ledger included.

    Parameters
    ----------
    layout : Layout
        The store.
    todo : dict, optional
        Units still to write per group (default: all of them, and the template).

    Returns
    -------
    int
        Bytes.
    """
    total = 0
    for name, spec in layout.specs.items():
        dims = layout.dims_of(name)
        chunks = layout.chunks_of(dims)
        item = np.dtype(spec.dtype).itemsize
        per_chunk = int(np.prod(chunks, dtype=np.int64)) * item
        n_chunks = int(np.prod([-(-layout.sizes[d] // c) for d, c in zip(dims, chunks,
                                                                          strict=True)],
                               dtype=np.int64))
        unit = layout.units.get(spec.group)
        if todo is not None:
            units = int(np.prod(unit.shape, dtype=np.int64)) if unit is not None else 1
            n_chunks = n_chunks * todo.get(spec.group, 0) // max(units, 1)
        total += n_chunks * (-(-(per_chunk + 4) // FILE_BLOCK) * FILE_BLOCK)
    for unit in layout.units.values():
        units = int(np.prod(unit.shape, dtype=np.int64))
        n = units if todo is None else todo.get(unit.group, 0)
        # its writes, its chunk checksums (`crc_arrays`) and, for a block, its timings
        total += n * (2 + (len(TIMING) if unit.group == "block" else 0)) * FILE_BLOCK
    if todo is None:
        total += 8 * layout.sizes.get("realization", 0) + 64 * FILE_BLOCK  # coords, metadata
    return int(total)


def store_bytes(rs: ResolvedStudy, measures: bool) -> int:
    """:func:`estimate_bytes` of a study's whole store, without building its coordinates and
    root attrs (for ``pipeline validate``: a long sweep's attrs hold every ordered train).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored with the modes.

    Returns
    -------
    int
        Bytes (every chunk uncompressed; the metadata counted as 64 file-system blocks).
    """
    if rs.study.rare_event is not None:
        return estimate_bytes(Layout.of(rs, measures))
    return estimate_bytes(_plain_layout(rs, measures, metadata=False))


def realization_bytes(rs: ResolvedStudy, measures: bool) -> int:
    """Bytes of one realization's block variables (a block in memory holds block_size x
    this).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    measures : bool
        Whether the localization measures are stored with the modes.

    Returns
    -------
    int
        Bytes, uncompressed, at the store's (largest) sizes.
    """
    sizes = _plain_sizes(rs) if rs.study.rare_event is None else {}
    total = 0
    for spec in variable_specs(rs, measures).values():
        if spec.group != "block":
            continue
        shape = [sizes.get(d, 1) for d in spec.dims if d != "realization"]
        total += int(np.prod(shape, dtype=np.int64)) * np.dtype(spec.dtype).itemsize
    return total


__all__ = ["ATTRS_HASH", "COORD_CHUNK", "LEDGER", "LOCALIZATION_MEASURES", "LONG_SEARCH_NAME",
           "PLAIN_GROUPS",
           "RARE_GROUPS", "SEARCH_NAME", "STAGE_REPLACES", "TIMING", "array_metas", "ArrayMeta",
           "attrs_hashes", "consolidate", "Coord", "crc_name", "estimate_bytes", "Layout",
           "realization_bytes", "root_attrs", "search_mismatch", "search_name", "store_bytes",
           "template_coords", "Unit", "unit_chunk", "variable_specs", "variables_layout",
           "write_template"]
