"""Resolve a validated :class:`Study` into grid points with their ordered trains.

Resolution does every check that needs the assembled model: SI/dimensionless parameters
(through the model's parameter dataclass, whose ``ParameterError`` is re-raised as
:class:`StudyError` under the study key), disorder that could make a property negative,
disorder on a property that is zero (or unused), indices and mode counts in range. The sweep is
expanded in C order (the last sweep axis varies fastest); each grid point is a full study
validated on its own.
The study's identity (canonical JSON and its SHA-256) leaves out ``name``, ``description``
and ``run`` (block size), so renaming a study or changing its block size keeps its identity.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import itertools
import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np

from pipeline.codes import FloatArray
from pipeline.model import Model, ParameterError, Parameters
from pipeline.study.definition.checks import check_analyses, check_disorder
from pipeline.study.definition.config import (
    ModelSpec,
    Study,
    StudyError,
    SweepValue,
    parse_study,
    read_study_file,
)

RESERVED_DIMS = ("realization", "mode", "car", "coupler", "end", "u", "branch",
                 "loci_realization", "block", "point")
#: Most grid points a sweep may make (each is resolved and checked on its own, about 1 ms).
MAX_GRID_POINTS = 100_000
_SWEEPABLE = re.compile(r"^(model\.n_cars|model\.(dimensionless|si)\.[A-Za-z_]\w*(\[\d+\])?"
                        r"|disorder\[\d+\](\.[A-Za-z_]\w*(\[\d+\])?)+)$")


#: one sweep axis's value at a grid point: a value, or a tuple of values (several paths)
SweepPoint: TypeAlias = SweepValue | tuple[SweepValue, ...]


@dataclass(frozen=True)
class StudyPoint:
    """One point of the sweep grid: its study (sweep applied) and its ordered model."""

    index: int  # flat index (C order); part of the seed key of every draw
    position: tuple[int, ...]  # index along each sweep dimension
    study: Study
    base: Parameters


@dataclass(frozen=True)
class ResolvedStudy:
    """A study ready to run: validated, sweep expanded, identity fixed."""

    study: Study
    points: tuple[StudyPoint, ...]
    sweep_dims: tuple[str, ...]
    #: per dimension: one value (or, for an axis of several paths, tuple) per index
    sweep_values: tuple[tuple[SweepPoint, ...], ...]
    study_hash: str
    block_size: int

    @property
    def identity_json(self) -> str:
        """The canonical JSON text whose SHA-256 is :attr:`study_hash` (built on each call:
        for a long ``model.n_cars`` sweep it is hundreds of MB)."""
        return "".join(identity_parts(self.study, [p.base for p in self.points]))

    @property
    def name(self) -> str:
        """The study's name (the file stem unless the file sets ``name``)."""
        return self.study.name

    @property
    def realizations(self) -> int:
        """Realizations per grid point (the cap under a stopping rule)."""
        return self.study.realizations

    @property
    def seed(self) -> int:
        """The study's seed (with the point and realization, the key of every draw)."""
        return self.study.seed

    @property
    def sweep_shape(self) -> tuple[int, ...]:
        """Grid size along each sweep dimension; () without a sweep."""
        return tuple(len(v) for v in self.sweep_values)

    @property
    def n_blocks(self) -> int:
        """Blocks per grid point: ceil(realizations / block_size)."""
        return math.ceil(self.realizations / self.block_size)

    @property
    def model(self) -> Model[Any]:
        """The study's model (:data:`pipeline.model.MODELS` of its preset)."""
        return self.study.model.model

    @property
    def n_cars(self) -> int:
        """Sites of the model (cars of a train): the largest over the grid, the size of the
        store's ``car`` dim (a ``model.n_cars`` sweep pads the shorter trains)."""
        return max(p.base.n_sites for p in self.points)

    @property
    def n_dof(self) -> int:
        """Degrees of freedom the solvers see (a train: N + 1 with rigid joints, else 2N),
        the largest over the grid."""
        return max(self.model.n_dof(p.base) for p in self.points)

    @property
    def varying_length(self) -> bool:
        """Whether the grid points differ in their number of sites (a ``model.n_cars``
        sweep): the store's car, coupler and branch dims are then padded."""
        return len({p.base.n_sites for p in self.points}) > 1

    def padded_sizes(self, point: StudyPoint | None = None) -> dict[str, int]:
        """Sizes of the padded dims (:data:`pipeline.study.store.schema.PADDED_DIMS`): the store's
        (the largest train of the grid), or one grid point's own.

        Parameters
        ----------
        point : StudyPoint or None
            The grid point; None: the store's sizes.

        Returns
        -------
        dict
            ``car``, ``coupler`` and ``branch`` sizes.
        """
        if point is None:
            n, dof = self.n_cars, self.n_dof
        else:
            n, dof = point.base.n_sites, self.model.n_dof(point.base)
        return {"car": n, "coupler": n - 1, "branch": 2 * dof}

    @property
    def n_loci(self) -> int:
        """Realizations whose eigenvalue loci are stored (0 without ``[analyses.loci]``)."""
        loci = self.study.analyses.loci
        return 0 if loci is None else min(loci.realizations, self.realizations)

    @property
    def factor_fields(self) -> tuple[str, ...]:
        """Model fields that carry a disorder factor at some point of the grid."""
        return disorder_fields((p.study for p in self.points), self.model)

    def with_block_size(self, block_size: int) -> ResolvedStudy:
        """A copy with another ``block_size`` (the identity and hash unchanged).

        Parameters
        ----------
        block_size : int
            Realizations per block, in [1, 1000000].

        Returns
        -------
        ResolvedStudy
            The copy.

        Raises
        ------
        StudyError
            If ``block_size`` is outside [1, 1000000].
        """
        if not 1 <= int(block_size) <= 1_000_000:
            raise StudyError(f"run.block_size: {block_size} outside the allowed range "
                             "[1, 1000000]")
        return dataclasses.replace(self, block_size=int(block_size))

    def block_range(self, block: int) -> tuple[int, int]:
        """The realizations of one block, as a half-open range.

        Parameters
        ----------
        block : int
            The block index, 0 .. ``n_blocks`` - 1.

        Returns
        -------
        tuple[int, int]
            (start, stop): realizations start .. stop - 1; the last block may be short.
        """
        start = block * self.block_size
        return start, min(start + self.block_size, self.realizations)


def disorder_fields(studies: Iterable[Study], model: Model[Any]) -> tuple[str, ...]:
    """The fields with disorder factors in any of ``studies``, in the model's field order.

    Parameters
    ----------
    studies : iterable of Study
        The grid points' studies.
    model : Model
        Their model; a property's ``linked_factors`` (a train's mass scales the yaw inertia)
        carry factors too.

    Returns
    -------
    tuple of str
        Per-site fields first, then per-coupler ones.
    """
    fields: set[str] = set()
    for st in studies:
        for entry in st.disorder:
            fields.update(entry.properties)
            for prop in entry.properties:
                fields.update(model.linked_factors.get(prop, ()))
    order = model.site_fields + model.coupler_fields
    return tuple(f for f in order if f in fields)


# ------------------------------------------------------------------ ordered train
def build_base(spec: ModelSpec) -> Parameters:
    """The ordered model of a model spec (ParameterError re-raised under ``model.*``).

    Parameters
    ----------
    spec : ModelSpec
        The study's ``[model]``.

    Returns
    -------
    Parameters
        The preset (or its SI form, :meth:`pipeline.model.Model.build`) with the dimensionless
        overrides applied.
    """
    si = {k: v for k, v in (spec.si or {}).items() if v is not None}
    dimless = {k: v for k, v in (spec.dimensionless or {}).items() if v is not None}
    try:
        kwargs: dict[str, float | FloatArray] = {
            k: np.asarray(v, dtype=float) if isinstance(v, tuple) else v for k, v in si.items()}
        base = spec.model.build(spec.n_cars, si=kwargs, rigid_joints=spec.rigid_joints)
    except ParameterError as exc:
        raise StudyError(f"model.si: {exc}" if si else f"model: {exc}") from None
    if dimless:
        try:
            base = base.replace(**{k: np.asarray(v, dtype=float) for k, v in dimless.items()})
        except ParameterError as exc:
            field = str(exc).split(":", 1)[0]
            key = f"model.dimensionless.{field}" if field in dimless else "model.dimensionless"
            raise StudyError(f"{key}: {str(exc).split(':', 1)[-1].strip()}") from None
    return base


# ------------------------------------------------------------------ sweep
_TOKEN = re.compile(r"([A-Za-z_]\w*)|\[(\d+)\]")


def _tokens(path: str) -> list[str | int]:
    out: list[str | int] = []
    for m in _TOKEN.finditer(path):
        out.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
    return out


def _set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set ``path`` of ``data``; the dicts and lists on the way are replaced by copies, so a
    grid point's data (a shallow copy of the study's) shares nothing it changes."""
    toks = _tokens(path)
    cur: Any = data
    for tok, nxt in zip(toks[:-1], toks[1:], strict=True):
        if isinstance(tok, int):
            if not isinstance(cur, list) or tok >= len(cur):
                raise StudyError(f"{path}: index [{tok}] does not exist in the study")
        elif not isinstance(cur, dict):
            raise StudyError(f"{path}: '{tok}' does not exist in the study")
        child = cur[tok] if isinstance(tok, int) else cur.get(tok)
        if child is None:
            child = {} if isinstance(nxt, str) else []
        elif isinstance(child, dict | list):
            child = copy.copy(child)
        cur[tok] = child
        cur = child
    last = toks[-1]
    if isinstance(last, int):
        if not isinstance(cur, list) or last >= len(cur):
            raise StudyError(f"{path}: index [{last}] does not exist in the study")
    elif not isinstance(cur, dict):
        raise StudyError(f"{path}: '{last}' does not exist in the study")
    cur[last] = value


def _as_lists(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _as_lists(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_as_lists(v) for v in obj]
    return obj


_Axis = tuple[str, tuple[str, ...], tuple[tuple[SweepValue, ...], ...]]


def _axes(study: Study) -> list[_Axis]:
    axes = []
    seen: set[str] = set()
    for i, ax in enumerate(study.sweep):
        key = f"sweep[{i}]"
        if ax.name in RESERVED_DIMS or ax.name in seen:
            raise StudyError(f"{key}.name: {ax.name!r} is reserved or already used "
                             f"(reserved: {', '.join(RESERVED_DIMS)})")
        seen.add(ax.name)
        paths = (ax.path,) if isinstance(ax.path, str) else tuple(ax.path)
        if not paths:
            raise StudyError(f"{key}.path: give at least one study key")
        for path in paths:
            if not _SWEEPABLE.match(path):
                raise StudyError(f"{key}.path: {path!r} cannot be swept (allowed: "
                                 "model.n_cars, model.dimensionless.<field>, model.si.<field>, "
                                 "disorder[<k>].<key>)")
        values = []
        for j, v in enumerate(ax.values):
            vv = v if isinstance(v, tuple) else (v,)
            if len(vv) != len(paths):
                raise StudyError(f"{key}.values[{j}]: expected {len(paths)} value(s), one per "
                                 f"path, got {len(vv)}")
            values.append(vv)
        if len(set(values)) != len(values):
            raise StudyError(f"{key}.values: the values must be distinct")
        axes.append((ax.name, paths, tuple(values)))
    return axes


def canonical_json(obj: object) -> str:
    """Canonical JSON text of ``obj``: tuples as lists, keys sorted, no spaces.

    The text the study hash is taken of, so equal content gives the same hash.

    Parameters
    ----------
    obj : object
        JSON-able values (dicts, lists, tuples, numbers, strings, None); NaN and inf are written
        as ``NaN`` / ``Infinity``.

    Returns
    -------
    str
        The JSON text.
    """
    return json.dumps(_as_lists(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def _array_json(a: np.ndarray) -> str:
    """``canonical_json(a.tolist())``, without the list for a 1-D float array (a uniform one,
    an ordered train's per-car field, is one repeated text)."""
    if a.ndim == 1 and a.dtype.kind == "f" and a.size:
        first = float(a[0])
        negative_zero = math.copysign(1.0, first) < 0
        if math.isfinite(first) and bool((a == first).all()) and (
                first != 0 or bool((np.signbit(a) == negative_zero).all())):
            r = repr(first)
            return "[" + (r + ",") * (a.size - 1) + r + "]"
        if bool(np.isfinite(a).all()):
            return "[" + ",".join(map(repr, a.tolist())) + "]"
    return canonical_json(a.tolist())


def parameters_json(base: Parameters) -> str:
    """``canonical_json(base.as_dict())`` of a model's parameter dataclass, built from its
    arrays directly (a study's identity holds every grid point's ordered train: a long
    ``model.n_cars`` sweep has millions of per-car values, whose lists and generic JSON
    encoding took tens of seconds).

    Parameters
    ----------
    base : Parameters
        An ordered train (any model's parameter dataclass: fields, arrays as lists, nested
        dataclasses such as the scales as dicts, which is what ``as_dict`` gives).

    Returns
    -------
    str
        The same text as ``canonical_json(base.as_dict())`` (tested for every preset).
    """
    parts = []
    for name, key in _json_keys(type(base)):
        v = getattr(base, name)
        if isinstance(v, np.ndarray):
            text = _array_json(v)
        elif type(v) is float and math.isfinite(v):
            text = repr(v)  # what json writes for a float
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            text = canonical_json(dataclasses.asdict(v))
        else:
            text = canonical_json(v)
        parts.append(key + text)
    return "{" + ",".join(parts) + "}"


@functools.cache
def _json_keys(cls: type) -> tuple[tuple[str, str], ...]:
    """(field name, its JSON key and colon) of a dataclass, in sorted order."""
    names = sorted(f.name for f in dataclasses.fields(cls))
    return tuple((n, json.dumps(n) + ":") for n in names)


def identity_parts(study: Study, bases: Iterable[Parameters]) -> Iterable[str]:
    """The pieces of a study's identity text, in order: their concatenation is
    ``canonical_json({"study": <the study without name, description, run>,
    "ordered_trains": [<each point's ordered train>]})``.

    Parameters
    ----------
    study : Study
        The study.
    bases : iterable of Parameters
        The grid points' ordered trains, in grid order.

    Yields
    ------
    str
        Pieces of the text (one per train), for hashing without holding it whole.
    """
    yield '{"ordered_trains":['
    for i, base in enumerate(bases):
        yield ("," if i else "") + parameters_json(base)
    yield '],"study":'
    yield canonical_json(study.model_dump(mode="python", exclude={"name", "description", "run"}))
    yield "}"


def resolve(study: Study) -> ResolvedStudy:
    """Expand the sweep, build and check every grid point, fix the identity hash.

    Parameters
    ----------
    study : Study
        A validated study.

    Returns
    -------
    ResolvedStudy
        Its grid points (C order over the sweep dimensions), sweep dimensions and values, identity
        JSON (the study without ``name``, ``description`` and ``run``, plus every point's ordered
        model) and its SHA-256 ``study_hash``.

    Raises
    ------
    StudyError
        If a grid point is invalid (the message names the sweep point), or the sweep makes
        more than MAX_GRID_POINTS grid points.
    """
    axes = _axes(study)
    shape = tuple(len(a[2]) for a in axes)
    if math.prod(shape) > MAX_GRID_POINTS:
        raise StudyError(f"sweep: {' x '.join(map(str, shape))} = {math.prod(shape)} grid "
                         f"points outside the allowed range [1, {MAX_GRID_POINTS}]")
    raw = _as_lists(study.model_dump(mode="python", exclude={"sweep"}))
    points: list[StudyPoint] = []
    for flat, position in enumerate(itertools.product(*(range(s) for s in shape))):
        data = dict(raw)  # _set_path copies what it changes
        label = []
        for (name, paths, values), k in zip(axes, position, strict=True):
            for path, v in zip(paths, values[k], strict=True):
                _set_path(data, path, v)
            label.append(f"{name}={values[k][0] if len(paths) == 1 else list(values[k])}")
        where = f" (at sweep point {', '.join(label)})" if label else ""
        try:
            point_study = parse_study(data)
            base = build_base(point_study.model)
            check_disorder(point_study, base)
            check_analyses(point_study, base)
        except StudyError as exc:
            raise StudyError(f"{exc}{where}") from None
        points.append(StudyPoint(flat, tuple(position), point_study, base))
    digest = hashlib.sha256()
    for part in identity_parts(study, (p.base for p in points)):
        digest.update(part.encode())
    grid: list[tuple[SweepPoint, ...]] = []
    for a in axes:  # one value per index, or (several paths) its tuple of values
        points_of_axis: list[SweepPoint] = [v[0] if len(a[1]) == 1 else v for v in a[2]]
        grid.append(tuple(points_of_axis))
    return ResolvedStudy(
        study=study,
        points=tuple(points),
        sweep_dims=tuple(a[0] for a in axes),
        sweep_values=tuple(grid),
        study_hash=digest.hexdigest(),
        block_size=study.run.block_size,
    )


def resolve_study(data: Mapping[str, object] | Study) -> ResolvedStudy:
    """Validate and resolve a study given as a mapping (TOML content) or a :class:`Study`.

    Parameters
    ----------
    data : Mapping[str, object] or Study
        The study file's content, or a study already validated.

    Returns
    -------
    ResolvedStudy
        As from `resolve`.

    Raises
    ------
    StudyError
        For an invalid study or grid point.
    """
    study = data if isinstance(data, Study) else parse_study(data)
    return resolve(study)


def load_study(path: str | Path) -> ResolvedStudy:
    """Read, validate and resolve a study file (TOML).

    Parameters
    ----------
    path : str or pathlib.Path
        The study file.

    Returns
    -------
    ResolvedStudy
        As from `resolve`.

    Raises
    ------
    StudyError
        If the file is missing, unreadable or not valid TOML, or the study is invalid.
    """
    return resolve_study(read_study_file(path))


def sweep_paths(study: Study) -> tuple[tuple[str, ...], ...]:
    """The dotted study paths each sweep axis sets (one, or several for a zipped axis).

    Parameters
    ----------
    study : Study
        The study.

    Returns
    -------
    tuple[tuple[str, ...], ...]
        One tuple of paths per sweep axis, in the sweep's order.
    """
    return tuple((ax.path,) if isinstance(ax.path, str) else tuple(ax.path)
                 for ax in study.sweep)


__all__ = [
    "MAX_GRID_POINTS",
    "RESERVED_DIMS",
    "ResolvedStudy",
    "StudyPoint",
    "build_base",
    "canonical_json",
    "check_disorder",
    "disorder_fields",
    "identity_parts",
    "load_study",
    "parameters_json",
    "resolve",
    "resolve_study",
    "sweep_paths",
]
