"""Study files: the TOML schema, validated into frozen pydantic models (one path in).

A study file is parsed with :mod:`tomllib` and validated by :class:`Study` (pydantic v2, every
model ``extra="forbid"`` and frozen). Every problem is raised as :class:`StudyError`, a
``ValueError`` whose message starts with the dotted key (``disorder[0].distribution.high``)
and states the allowed range. The checks that need the study's model (the keys of
``[model.si]`` and ``[model.dimensionless]``, the disorder properties, analyses that need flow)
ask it (:data:`pipeline.model.MODELS`, :func:`check_model`). Checks that need the assembled
model (per-car list lengths, disorder that would make a property negative, a disordered
property that is zero) live in :mod:`pipeline.study.definition.resolve`, which expands the sweep
into grid
points.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from pipeline.model import DEFAULT_PRESET, MODELS, Model, preset_names
from pipeline.model.distributions import DISTRIBUTIONS, AnyDistribution
from pipeline.stats import STATISTICS
from pipeline.study.definition.messages import dotted, error_text
from pipeline.study.definition.rare import RareEvent, rare_event_problem, rare_sample_slots
from pipeline.study.errors import StudyError

_CONFIG = ConfigDict(extra="forbid", frozen=True)


class _Frozen(BaseModel):
    model_config = _CONFIG


# ------------------------------------------------------------------ model
_ArrayLike = float | tuple[float, ...]
#: Values of ``[model.si]`` / ``[model.dimensionless]``: scalar, or one per car (coupler);
#: None (a stored study's unset key) means not given.
_Values = dict[str, _ArrayLike | None]


class ModelSpec(_Frozen):
    """The ordered model: a preset of :data:`pipeline.model.MODELS` (the paper's trains by
    default), optionally rebuilt from SI values and overridden field by field.

    The keys ``si`` and ``dimensionless`` take are the model's (:attr:`Model.si_keys`,
    :attr:`Model.fields`), checked by :func:`check_model`; every key of the model is kept
    (None when not given), so a study's identity lists them all.
    """

    preset: str = DEFAULT_PRESET
    n_cars: int = Field(default=16, ge=2, le=10_000)
    rigid_joints: bool | None = None  # default: exact rigid joints for LEB, none for LTB
    si: _Values | None = None
    dimensionless: _Values | None = None

    @field_validator("preset")
    @classmethod
    def _registered(cls, value: str) -> str:
        if value not in MODELS:
            raise ValueError(f"{value!r} is not a model preset; allowed: {preset_names()}")
        return value

    @field_validator("si", "dimensionless")
    @classmethod
    def _every_key(cls, value: _Values | None, info: ValidationInfo) -> _Values | None:
        preset = str(info.data.get("preset"))
        if value is None or preset not in MODELS:
            return value
        model = MODELS[preset]
        keys = model.si_keys if info.field_name == "si" else model.fields
        return {**dict.fromkeys(keys), **value}

    @property
    def model(self) -> Model[Any]:
        """The model of the preset."""
        return MODELS[self.preset]


# ------------------------------------------------------------------ disorder
def _distinct(props: tuple[str, ...]) -> None:
    if len(set(props)) != len(props):
        raise ValueError(f"properties: a property is listed twice in {list(props)}")


class DistributedDisorder(_Frozen):
    """Independent draws per car (or coupler); the listed properties share one draw.

    The properties are fields of the study's model (its ``site_properties`` or
    ``coupler_properties``, checked by :func:`check_model`).
    """

    kind: Literal["distributed"]
    properties: tuple[str, ...] = Field(min_length=1)
    distribution: AnyDistribution

    @model_validator(mode="after")
    def _check(self) -> DistributedDisorder:
        _distinct(self.properties)
        return self


class LocalDisorder(_Frozen):
    """One car (or coupler), 1-based, set to a new dimensionless value or scaled by a factor."""

    kind: Literal["local"]
    properties: tuple[str, ...] = Field(min_length=1)
    car: int | None = Field(default=None, ge=1)
    coupler: int | None = Field(default=None, ge=1)
    factor: float | None = Field(default=None, ge=0, allow_inf_nan=False)
    value: float | None = Field(default=None, ge=0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _check(self) -> LocalDisorder:
        _distinct(self.properties)
        if (self.factor is None) == (self.value is None):
            raise ValueError("factor: give exactly one of 'factor' (>= 0) or 'value' (>= 0)")
        if (self.car is None) == (self.coupler is None):
            raise ValueError("car: give exactly one of 'car' or 'coupler' (1-based)")
        return self

    @property
    def index(self) -> int:
        """0-based element index."""
        return int(self.car if self.car is not None else self.coupler) - 1  # type: ignore[arg-type]


Disorder = Annotated[DistributedDisorder | LocalDisorder, Field(discriminator="kind")]


# ------------------------------------------------------------------ analyses, sweep, run
class ModalAnalysis(_Frozen):
    """Undamped modes at u = 0."""

    n_modes: int = Field(ge=1, le=100_000)


class CriticalSpeedAnalysis(_Frozen):
    """Lowest onset of flutter or divergence in [0, u_max] (the adaptive search: no step to set)."""

    u_max: float = Field(gt=0, le=1000)


class LociAnalysis(_Frozen):
    """Tracked eigenvalues on linspace(0, u_max, n_u) for the first `realizations`."""

    u_max: float = Field(gt=0, le=1000)
    n_u: int = Field(default=301, ge=2, le=100_000)
    realizations: int = Field(default=3, ge=0, le=1000)


#: the responses a global sensitivity analysis can apportion: name -> (the store variable it
#: reads, the analysis it needs); ``localization_factor`` is mode 1's
SENSITIVITY_OUTPUTS: dict[str, tuple[str, str]] = {
    "critical_speed": ("critical_speed", "critical_speed"),
    "localization_factor": ("localization_factor", "modal"),
}


class SensitivityAnalysis(_Frozen):
    """First-order and total Sobol indices of responses with respect to every disordered
    element (``pipeline.stats.sobol``).

    The realizations are the rows of a Saltelli design of ``base_samples`` base samples in the
    uniforms of the distributed disorder (``realizations`` must be ``base_samples`` x (d + 2),
    d the disordered elements); ``outputs``: the responses (:data:`SENSITIVITY_OUTPUTS`);
    ``confidence``: the level of the bootstrap intervals; ``resamples``: bootstrap resamples.
    The design's scramble and the bootstrap's resampling come from the study's seed.
    """

    base_samples: int = Field(ge=2, le=1 << 20)
    outputs: tuple[str, ...] = ("critical_speed",)
    confidence: float = Field(default=0.95, gt=0, lt=1)
    resamples: int = Field(default=1000, ge=10, le=100_000)

    @field_validator("outputs")
    @classmethod
    def _outputs(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v:
            raise ValueError("give at least one output")
        for name in v:
            if name not in SENSITIVITY_OUTPUTS:
                raise ValueError(f"{name!r} is not one of {sorted(SENSITIVITY_OUTPUTS)}")
        if len(set(v)) != len(v):
            raise ValueError(f"an output is listed twice: {list(v)}")
        return v

    @field_validator("base_samples")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if v & (v - 1):
            raise ValueError(f"{v} is not a power of two (the Sobol sequence's balance needs "
                             f"one: {1 << (v.bit_length() - 1)} or {1 << v.bit_length()})")
        return v


class Analyses(_Frozen):
    modal: ModalAnalysis | None = None
    critical_speed: CriticalSpeedAnalysis | None = None
    loci: LociAnalysis | None = None
    sensitivity: SensitivityAnalysis | None = None

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # without [analyses.sensitivity] the dump (the study's identity) is what it was
        out: dict[str, Any] = handler(self)
        if self.sensitivity is None:
            out.pop("sensitivity", None)
        return out

    @model_validator(mode="after")
    def _some(self) -> Analyses:
        if self.modal is None and self.critical_speed is None and self.loci is None:
            raise ValueError("give at least one of [analyses.modal], [analyses.critical_speed], "
                             "[analyses.loci]")
        return self


SweepValue = bool | int | float | str


class SweepAxis(_Frozen):
    """One sweep dimension: the study key(s) at `path` take each of `values` in turn.

    ``description`` and ``units`` are the words the report labels the sweep's axes with
    ("description (units)"); without them it derives both from the swept key
    (:func:`pipeline.results.sweep_axis_words`).
    """

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=64)
    path: str | tuple[str, ...]
    values: tuple[SweepValue | tuple[SweepValue, ...], ...] = Field(min_length=1)
    description: str = ""
    units: str = Field(default="", max_length=64)

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # without units the dump (part of the study's identity and of the stored study) is
        # what it was before the field existed
        out: dict[str, Any] = handler(self)
        if not self.units:
            out.pop("units", None)
        return out


#: The batch systems ``[run.cluster]`` (and ``pipeline run --cluster``) start workers on.
CLUSTER_SYSTEMS = ("slurm", "pbs")

#: A walltime as the batch systems take it: minutes, MM:SS, HH:MM:SS or D-HH:MM:SS.
_WALLTIME = re.compile(r"^(\d+-)?\d+(:[0-5]\d){0,2}$")


class ClusterOptions(_Frozen):
    """``[run.cluster]``: the workers are batch jobs of a SLURM or PBS queue (dask-jobqueue).

    Each of the ``jobs`` jobs asks for ``cores`` cores and ``memory`` and runs one
    single-threaded worker process per core. A key left out is taken from the dask-jobqueue
    profile (``jobqueue.<system>.*`` in Dask's configuration, e.g.
    ``~/.config/dask/jobqueue.yaml``); ``cores`` and ``memory`` must come from one of the two.
    """

    system: Literal["slurm", "pbs"]
    jobs: int = Field(default=1, ge=1, le=10_000)
    cores: int | None = Field(default=None, ge=1, le=4096)
    memory: str | None = None
    walltime: str | None = None
    queue: str | None = Field(default=None, min_length=1)
    account: str | None = Field(default=None, min_length=1)
    interface: str | None = Field(default=None, min_length=1)
    directives: tuple[str, ...] = ()
    prologue: tuple[str, ...] = ()
    tls: bool = True
    shared_directory: str | None = Field(default=None, min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _system_given(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "system" not in data:
            raise ValueError("system: required key is missing (allowed: "
                             f"{', '.join(repr(s) for s in CLUSTER_SYSTEMS)})")
        return data

    @field_validator("memory")
    @classmethod
    def _size(cls, value: str | None) -> str | None:
        if value is None:
            return value
        from dask.utils import parse_bytes

        try:
            size = parse_bytes(value)
        except ValueError:
            size = 0
        if size <= 0:
            raise ValueError(f"{value!r} is not an amount of memory per job (e.g. \"64GB\", "
                             "\"4GiB\")")
        return value

    @field_validator("walltime")
    @classmethod
    def _walltime(cls, value: str | None) -> str | None:
        if value is not None and not _WALLTIME.match(value):
            raise ValueError(f"{value!r} is not a walltime (minutes, \"MM:SS\", \"HH:MM:SS\" or "
                             "\"D-HH:MM:SS\", e.g. \"04:00:00\")")
        return value

    @field_validator("directives", "prologue")
    @classmethod
    def _lines(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for line in value:
            if not line.strip() or "\n" in line:
                raise ValueError(f"{line!r}: each entry is one non-empty line")
        return value


#: ``[run] max_realizations`` by default (realizations x grid points; ``pipeline run`` asks
#: for ``--yes`` beyond it).
DEFAULT_MAX_REALIZATIONS = 10_000_000


class RunOptions(_Frozen):
    """How the study is run; not part of what makes two studies different.

    ``max_realizations``: the ceiling on realizations x grid points (the cap under a stopping
    rule; a rare-event study's samples) beyond which ``pipeline run`` stops before writing
    anything unless given ``--yes``.
    """

    block_size: int = Field(default=200, ge=1, le=1_000_000)
    cluster: ClusterOptions | None = None
    max_realizations: int = Field(default=DEFAULT_MAX_REALIZATIONS, ge=1, le=10**15)


#: Statistics a stopping rule can follow: name -> (needs, per mode), a view of
#: :data:`pipeline.stats.STATISTICS`.
STOPPING_STATISTICS: dict[str, tuple[str, bool]] = {
    s.name: (s.needs, s.per_mode) for s in STATISTICS.values()}


class StoppingRule(_Frozen):
    """Stop a grid point's realizations once a statistic is known well enough.

    At n = check_every, 2 check_every, ... (and at ``realizations``, the maximum) the rule
    takes the first n realizations of the grid point, in realization order, and computes the
    statistic and its confidence interval exactly as ``pipeline.results.convergence`` does; the
    point stops at the first such n >= ``min_realizations`` (default: no minimum beyond the
    first check) where the half-width is <= ``target`` (relative: <= target x |estimate|).
    The decision depends only on realizations [0, n), so it is the same for every block
    size, worker count and interruption.
    """

    statistic: str
    target: float = Field(gt=0, allow_inf_nan=False)
    relative: bool = False
    mode: int | None = Field(default=None, ge=1)
    confidence: float = Field(default=0.95, gt=0, lt=1)
    check_every: int = Field(default=500, ge=1, le=100_000_000)
    min_realizations: int | None = Field(default=None, ge=1, le=100_000_000)

    @model_validator(mode="after")
    def _check(self) -> StoppingRule:
        if self.statistic not in STATISTICS:
            raise ValueError(f"statistic: {self.statistic!r} is not one of "
                             f"{sorted(STATISTICS)}")
        per_mode = STATISTICS[self.statistic].per_mode
        if per_mode and self.mode is None:
            raise ValueError(f"mode: {self.statistic} is a per-mode statistic; give 'mode' "
                             "(1-based, <= analyses.modal.n_modes)")
        if not per_mode and self.mode is not None:
            raise ValueError(f"mode: {self.statistic} is not a per-mode statistic; remove "
                             "'mode'")
        return self


class Study(_Frozen):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=128)
    description: str = ""
    model: ModelSpec = ModelSpec()
    disorder: tuple[Disorder, ...] = ()
    realizations: int = Field(ge=1, le=100_000_000)
    seed: int = Field(ge=0, lt=2**63)
    analyses: Analyses
    sweep: tuple[SweepAxis, ...] = ()
    stopping: StoppingRule | None = None
    rare_event: RareEvent | None = None
    run: RunOptions = RunOptions()

    @model_validator(mode="before")
    @classmethod
    def _rare_samples(cls, data: Any) -> Any:
        """A rare-event study has no ``realizations``: its samples are the levels'
        (``realizations`` is set to the sample slots, levels x samples per level)."""
        if not isinstance(data, Mapping) or data.get("rare_event") is None:
            return data
        if "realizations" in data:
            raise ValueError("realizations: not used by a rare-event study (each level has "
                             "rare_event.samples_per_level samples); remove it")
        return {**data, "realizations": rare_sample_slots(data["rare_event"])}

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # without [rare_event] the dump (the study's identity) is what it always was; with it,
        # realizations is derived and left out (parsing the dump sets it again)
        out: dict[str, Any] = handler(self)
        if self.rare_event is None:
            out.pop("rare_event", None)
        else:
            out.pop("realizations", None)
        return out


# ------------------------------------------------------------------ error formatting
#: The tags of the discriminated unions (they appear in pydantic's error locations).
_TAGGED: dict[str, type[BaseModel]] = {
    **DISTRIBUTIONS, "local": LocalDisorder, "distributed": DistributedDisorder}



def study_error(exc: pydantic.ValidationError, prefix: str = "") -> StudyError:
    """One StudyError naming every failing key (first line: the first key).

    Parameters
    ----------
    exc : pydantic.ValidationError
        The validation error of a study (of a union, only one branch's errors are reported).
    prefix : str, default ""
        Text put before the message.

    Returns
    -------
    StudyError
        The error to raise (not raised here); the messages joined by "; ", duplicates dropped
        (:func:`pipeline.study.definition.messages.error_text`).
    """
    return StudyError(f"{prefix}{error_text(exc, Study, _TAGGED)}")


def element_of(key: str, properties: tuple[str, ...], model: Model[Any]) -> str:
    """'car' or 'coupler': the properties of one disorder entry share one draw, so they are
    all per-car (per-site) or all per-coupler fields of the model.

    Parameters
    ----------
    key : str
        The entry's dotted key, for messages (``disorder[0]``).
    properties : tuple of str
        The entry's properties.
    model : Model
        The study's model.

    Returns
    -------
    str
        "car" or "coupler", the entry's element (and its index key).

    Raises
    ------
    StudyError
        For a property the model does not have, or a mix of per-car and per-coupler ones.
    """
    sites, couplers = model.site_properties, model.coupler_properties
    for prop in properties:
        if prop not in sites + couplers:
            raise StudyError(f"{key}.properties: {prop!r} is not a property of the "
                             f"{model.name} model (allowed: {', '.join(sites + couplers)})")
    if all(p in sites for p in properties):
        return "car"
    if all(p in couplers for p in properties):
        return "coupler"
    raise StudyError(
        f"{key}.properties: {list(properties)} mixes per-car {list(sites)} and per-coupler "
        f"{list(couplers)} properties; use one entry for each")


def check_model(study: Study) -> None:
    """The checks that need the study's model: the keys of ``[model.si]`` and
    ``[model.dimensionless]``, the ``[model]`` options, the disorder properties and the
    element they act on, and that analyses needing flow have a model with flow.

    Parameters
    ----------
    study : Study
        A validated study.

    Raises
    ------
    StudyError
        Naming the key.
    """
    spec = study.model
    model = spec.model
    for key, given, allowed in (("si", spec.si, model.si_keys),
                                ("dimensionless", spec.dimensionless, model.fields)):
        for name in given or {}:
            if name not in allowed:
                hint = (f"allowed: {', '.join(allowed)}" if allowed
                        else f"the {model.name} model takes none")
                raise StudyError(f"model.{key}.{name}: unknown key ({hint})")
    if spec.rigid_joints is not None and "rigid_joints" not in model.options:
        raise StudyError(f"model.rigid_joints: the {model.name} model has no rigid joints; "
                         "remove the key")
    if not model.has_flow:
        for key, analysis in (("critical_speed", study.analyses.critical_speed),
                              ("loci", study.analyses.loci)):
            if analysis is not None:
                raise StudyError(f"analyses.{key}: the {model.name} model ({model.description})"
                                 f" has no flow, so no {key.replace('_', ' ')}; remove "
                                 f"[analyses.{key}]")
    for i, entry in enumerate(study.disorder):
        key = f"disorder[{i}]"
        element = element_of(key, entry.properties, model)
        if isinstance(entry, LocalDisorder):
            if element == "car" and entry.car is None:
                raise StudyError(f"{key}.car: {list(entry.properties)} are per-car properties; "
                                 "give 'car'")
            if element == "coupler" and entry.coupler is None:
                raise StudyError(f"{key}.coupler: {list(entry.properties)} are per-coupler "
                                 "properties; give 'coupler'")


def check_rare_event(study: Study) -> None:
    """What a ``[rare_event]`` study needs beyond its own table
    (:func:`pipeline.study.definition.rare.rare_event_problem`).

    Parameters
    ----------
    study : Study
        A validated study (nothing is checked without ``[rare_event]``).

    Raises
    ------
    StudyError
        Naming the key.
    """
    problem = rare_event_problem(study)
    if problem is not None:
        raise StudyError(problem)


def check_sensitivity(study: Study) -> None:
    """What ``[analyses.sensitivity]`` needs beyond its own table: one grid point, neither a
    stopping rule nor ``[rare_event]`` (its realizations are the rows of one design), the
    analyses its outputs read, and distributed disorder to apportion.

    Parameters
    ----------
    study : Study
        A validated study (nothing is checked without ``[analyses.sensitivity]``).

    Raises
    ------
    StudyError
        Naming the key.
    """
    sens = study.analyses.sensitivity
    if sens is None:
        return
    key = "analyses.sensitivity"
    for other, present in (("sweep", bool(study.sweep)), ("stopping", study.stopping is not None),
                           ("rare_event", study.rare_event is not None)):
        if present:
            raise StudyError(f"{key}: a sensitivity study has one grid point and every row of "
                             f"its design; remove [{other}] (or [[{other}]])")
    an = study.analyses
    for name in sens.outputs:
        needs = SENSITIVITY_OUTPUTS[name][1]
        if getattr(an, needs) is None:
            raise StudyError(f"{key}.outputs: {name!r} needs [analyses.{needs}]")
    if not any(isinstance(e, DistributedDisorder) for e in study.disorder):
        raise StudyError(f"{key}: the study has no distributed disorder to apportion the "
                         "outputs' variance to (give a [[disorder]] with kind = "
                         "\"distributed\")")


def parse_study(data: Mapping[str, object]) -> Study:
    """Validate a study mapping (as read from TOML) into a frozen :class:`Study`, with the
    checks of its model (:func:`check_model`) and of its ``[rare_event]``
    (:func:`check_rare_event`).

    Parameters
    ----------
    data : Mapping[str, object]
        The study's content (as read from TOML).

    Returns
    -------
    Study
        The validated, frozen study.

    Raises
    ------
    StudyError
        Naming every failing key, or the model's own check.
    """
    try:
        study = Study.model_validate(dict(data))
    except pydantic.ValidationError as exc:
        raise study_error(exc) from None
    check_model(study)
    check_rare_event(study)
    check_sensitivity(study)
    return study


def _nesting_depth(path: Path) -> int:
    """The deepest bracket nesting of a file's text (strings and comments not told apart:
    for the message of a file too deep to parse)."""
    depth = deepest = 0
    for ch in path.read_bytes().decode("utf-8", "replace"):
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth = max(depth - 1, 0)
    return deepest


def read_study_file(path: str | Path) -> dict[str, Any]:
    """TOML -> dict; the study name defaults to the file stem.

    Parameters
    ----------
    path : str or pathlib.Path
        The study file (TOML).

    Returns
    -------
    dict[str, Any]
        Its content, not validated; ``name`` set to the file's stem if absent.

    Raises
    ------
    StudyError
        If the file does not exist, cannot be read, is not UTF-8 text or is not valid TOML
        (arrays or inline tables nested deeper than the parser's recursion limit included).
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise StudyError(f"{path}: study file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise StudyError(f"{path}: not a text study file (not UTF-8: byte {exc.start} is "
                         f"{exc.object[exc.start:exc.start + 1]!r})") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise StudyError(f"{path}: not valid TOML for a study: arrays or inline tables "
                         f"nested about {_nesting_depth(path)} levels deep (a study file "
                         "needs a few)") from None
    except OSError as exc:
        raise StudyError(f"{path}: cannot read the study file: {exc}") from None
    data.setdefault("name", path.stem)
    return data


__all__ = [
    "CLUSTER_SYSTEMS",
    "DEFAULT_MAX_REALIZATIONS",
    "STOPPING_STATISTICS",
    "Analyses",
    "ClusterOptions",
    "CriticalSpeedAnalysis",
    "Disorder",
    "DistributedDisorder",
    "LocalDisorder",
    "LociAnalysis",
    "ModalAnalysis",
    "SENSITIVITY_OUTPUTS",
    "SensitivityAnalysis",
    "ModelSpec",
    "RareEvent",
    "RunOptions",
    "StoppingRule",
    "Study",
    "StudyError",
    "SweepAxis",
    "SweepValue",
    "check_model",
    "check_rare_event",
    "check_sensitivity",
    "dotted",
    "element_of",
    "parse_study",
    "read_study_file",
    "study_error",
]
