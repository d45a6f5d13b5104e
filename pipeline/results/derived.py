"""Derived datasets the report's figures and the case tables need: mode shapes at a flow speed,
the infinite chain's gamma(omega) with the study's disorder beside the finite train, and
running Monte Carlo estimates per figure panel.

Everything here reads a store (through this package) and computes: it solves for modes, runs
transfer-matrix chains, estimates; :mod:`pipeline.report` only draws what these return. Each
function returns an :class:`xarray.Dataset` whose variables carry ``units`` and ``long_name``,
and raises :class:`DataUnavailable` (the message says what is missing) when the store cannot
support it.
"""

from __future__ import annotations

import functools
import math
import pickle
from collections.abc import Hashable, Mapping, Sequence
from typing import TypeAlias

import numpy as np
import pydantic
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from pipeline.codes import JSON
from pipeline.dynamics.flow_modes import mode_shapes_at_speed
from pipeline.localization.chain import infinite_chain_gamma
from pipeline.model import Parameters
from pipeline.model.distributions import DISTRIBUTIONS, Distribution, parse_distribution
from pipeline.results.convergence import convergence
from pipeline.results.dataset import completed, kmh_per_u, point_n_cars, study_attrs
from pipeline.results.points import Point, at_point, completed_realizations, default_point
from pipeline.results.store import ordered_parameters, realization_parameters, store_model
from pipeline.results.words import disorder_entries, disorder_words
from pipeline.stats import statistic

#: Study distribution types the infinite chain can sample (its per-cell relative deltas): all
#: of the family's.
CHAIN_TYPES: tuple[str, ...] = tuple(DISTRIBUTIONS)

#: A Dataset variable as (dims, values, attrs).
_Variable: TypeAlias = ("tuple[Hashable | tuple[Hashable, ...], NDArray[np.generic], "
                        "Mapping[Hashable, object]]")


class DataUnavailable(ValueError):
    """The store lacks what a derived dataset needs (the message says what)."""


def need(ds: xr.Dataset, *names: str) -> None:
    missing = [n for n in names if n not in ds]
    if missing:
        raise DataUnavailable(f"the store has no {', '.join(missing)}")


# ----------------------------------------------------------------------------- mode shapes
def flow_speed(ds: xr.Dataset, point: Point | None = None) -> float:
    """The u at which the report shows mode shapes with flow.

    The ordered train's critical speed at ``point`` rounded down to 0.1 (the paper shows
    u = 9.0, the ordered LTB train's onset); else 3/4 of the loci's u range; else 9.0.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).

    Returns
    -------
    float
        The dimensionless flow speed.
    """
    if "ordered_critical_speed" in ds:
        pt = default_point(ds) if point is None else dict(point)
        val = ds["ordered_critical_speed"]
        for k, v in pt.items():
            if k in val.dims:
                val = val.sel({k: v})
        u = float(val)
        if math.isfinite(u) and u > 0:
            return math.floor(u * 10) / 10
    if "u" in ds.coords:
        return float(np.round(0.75 * float(ds["u"].max()), 1))
    return 9.0


#: How modes are followed to u > 0: the banded continuation of the drawn branches where the
#: model has a band (several times cheaper than tracking every branch densely on a 0.05 grid;
#: the same shapes to ~1e-12 on the paper's trains), else densely; any branch the continuation
#: loses is tracked densely (:func:`pipeline.dynamics.flow_modes.mode_shapes_at_speed`).
SHAPES_METHOD = "banded"


@functools.lru_cache(maxsize=64)
def _ordered_shapes_at_speed(train: bytes, u: float, n_modes: int
                             ) -> tuple[np.ndarray, np.ndarray]:
    """mode_shapes_at_speed of a pickled ordered train, once per train and speed: the sweep
    points of a plane often share their ordered train (a disorder-strength axis)."""
    return _shapes_at_speed(pickle.loads(train), u, n_modes)


def _shapes_at_speed(train: Parameters, u: float, n_modes: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """mode_shapes_at_speed by :data:`SHAPES_METHOD`, densely for a system too small for
    the banded modal solve (a few DOFs)."""
    try:
        return mode_shapes_at_speed(train, u, n_modes, method=SHAPES_METHOD)
    except ValueError:  # n_modes beyond what the banded solve of a tiny system gives
        return mode_shapes_at_speed(train, u, n_modes, method="dense")


def flow_mode_shapes(ds: xr.Dataset, u: float = 0.0, *, modes: Sequence[int] = (1, 2, 3),
                     realizations: Sequence[int] | None = None, n_samples: int = 1,
                     point: Point | None = None) -> xr.Dataset:
    """Car-end displacements of the lowest modes of the ordered train and of sample
    realizations at flow speed ``u``.

    At u = 0 the stored shapes and frequencies are returned as stored. At u > 0 the trains
    are rebuilt from the stored disorder factors (:func:`~pipeline.results.
    realization_parameters`) and their modes tracked from u = 0 to u
    (:func:`pipeline.dynamics.flow_modes.mode_shapes_at_speed`: the real part of the complex
    shape, scaled to a peak of 1); the frequencies are then Im lambda.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with ``mode_shape`` and ``ordered_mode_shape``.
    u : float
        Dimensionless flow speed (>= 0).
    modes : sequence of int
        Modes (rank by frequency at u = 0); those the store lacks are left out.
    realizations : sequence of int or None
        Positions along ``realization``; None: the first ``n_samples`` completed ones.
    n_samples : int
        How many completed realizations when ``realizations`` is None.
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).

    Returns
    -------
    xarray.Dataset
        ``ordered_shape`` (mode, car, end), ``shape`` (realization, mode, car, end) (car: the
        point's own N in a ``model.n_cars`` sweep, not the padded dim) and, where
        known, ``ordered_frequency`` (mode) and ``frequency`` (realization, mode); attrs
        ``u``, ``site`` (what a site is called: "car") and ``shape_text`` (how the model's
        site displacements are drawn). The ``realization`` coordinate holds the positions.

    Raises
    ------
    DataUnavailable
        Without stored shapes, without a completed realization, or at u > 0 for a model
        without flow.
    """
    pt = default_point(ds) if point is None else dict(point)
    d = at_point(ds, pt)
    need(d, "mode_shape", "ordered_mode_shape")
    model = store_model(ds)
    if u > 0 and not model.has_flow:
        raise DataUnavailable(f"the {model.name} model has no flow: its modes do not change "
                              "with u")
    picked = [int(m) for m in modes if int(m) in d["mode"].values]
    reals = [int(r) for r in (realizations if realizations is not None
                              else completed_realizations(d)[:n_samples])]
    if not reals:
        raise DataUnavailable("no completed realization to draw")
    data: dict[str, _Variable] = {}
    if u > 0:
        top = max(picked)
        rows = [m - 1 for m in picked]
        o_ends, o_freq = _ordered_shapes_at_speed(pickle.dumps(ordered_parameters(ds, pt)),
                                                  u, top)
        flows = [_shapes_at_speed(realization_parameters(ds, pt, r), u, top) for r in reals]
        ordered = o_ends[rows]
        shapes = np.stack([f[0][rows] for f in flows])
        data["ordered_frequency"] = ("mode", o_freq[rows], {
            "units": "1", "long_name": f"ordered train: Im lambda at u = {u:g}"})
        data["frequency"] = (("realization", "mode"), np.stack([f[1][rows] for f in flows]),
                             {"units": "1", "long_name": f"Im lambda at u = {u:g}"})
        how = f"at u = {u:g}, tracked from u = 0 (real part, peak 1)"
    else:
        ordered = d["ordered_mode_shape"].sel(mode=picked).values
        shapes = d["mode_shape"].sel(mode=picked).isel(realization=reals).values
        for name in ("ordered_frequency", "frequency"):
            if name in d:
                sel = d[name].sel(mode=picked)
                if "realization" in sel.dims:
                    sel = sel.isel(realization=reals)
                data[name] = (sel.dims, sel.values, dict(d[name].attrs))
        how = "at u = 0 (as stored)"
    cars = point_n_cars(d)  # a model.n_cars sweep: the point's own N (car dim padded)
    ordered, shapes = ordered[:, :cars], shapes[:, :, :cars]
    data["ordered_shape"] = (("mode", "car", "end"), ordered, {
        "units": "1", "long_name": f"ordered train: car-end displacements of the mode {how}"})
    data["shape"] = (("realization", "mode", "car", "end"), shapes, {
        "units": "1", "long_name": f"car-end displacements of the mode {how}"})
    coords = {"mode": picked, "realization": reals, "car": d["car"].values[:cars],
              "end": d["end"].values}
    return xr.Dataset(data, coords=coords, attrs={"u": float(u), "site": model.site_noun,
                                                  "shape_text": model.shape_text})


# ----------------------------------------------------------------------------- infinite chain
def chain_disorder(ds: xr.Dataset, point: Point, *,
                   types: Sequence[str] = CHAIN_TYPES) -> dict[str, Distribution]:
    """The study's distributed disorder at one sweep point as the infinite chain's spec.

    Sweep values that set disorder keys (a dim whose ``study_path`` starts with
    ``disorder``) replace the stored study's; k_f and k_b disordered together become the
    chain's shared ``k_fb`` draw.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (its root attr ``study``).
    point : mapping
        The sweep point {dim: coordinate value}.
    types : sequence of str
        Distribution types accepted, a subset of :data:`CHAIN_TYPES`.

    Returns
    -------
    dict
        {chain property: a member of :mod:`pipeline.model.distributions`}, for
        :func:`pipeline.localization.infinite_chain_gamma`.

    Raises
    ------
    DataUnavailable
        Local disorder, a distribution type outside ``types``, a distribution the family does
        not accept, a property the chain's cell does not have, or a model without a transfer
        cell.
    """
    cell = store_model(ds).cell
    spec: dict[str, Distribution] = {}
    for e in disorder_entries(ds, point):
        if e.get("kind") != "distributed":
            raise DataUnavailable("local disorder has no infinite-chain counterpart")
        d = e.get("distribution", {})
        d = d if isinstance(d, dict) else {}
        kind = d.get("type")
        if kind not in types or kind not in CHAIN_TYPES:
            raise DataUnavailable(f"the infinite chain takes {' or '.join(types)} disorder "
                                  f"here, not {kind!r}")
        try:
            dist = parse_distribution(d)
        except pydantic.ValidationError as exc:
            raise DataUnavailable(f"the stored {kind} distribution is not valid: {exc}") from None
        listed = e.get("properties", [])
        props = tuple(str(p) for p in listed) if isinstance(listed, list) else ()
        for name in cell.study_properties(props):
            if name not in cell.properties:
                raise DataUnavailable(f"property {name!r} has no infinite-chain counterpart")
            spec[name] = dist
    return spec


def _describe(spec: Mapping[str, Distribution]) -> str:
    return ", ".join(f"{k}: {v.symbol()}" for k, v in spec.items())


def _chain_inputs(ds: xr.Dataset, point: Point, types: Sequence[str]
                  ) -> tuple[dict[str, Distribution], Parameters]:
    model = store_model(ds)
    if not model.cell.dim:
        raise DataUnavailable(f"the {model.name} model has no transfer-matrix cell (no "
                              "infinite chain)")
    spec = chain_disorder(ds, point, types=types)
    base = ordered_parameters(ds, point)
    if not all(np.ptp(np.asarray(getattr(base, f))) == 0 for f in model.cell.uniform_fields):
        raise DataUnavailable(f"the ordered {model.noun} is not uniform (no periodic cell)")
    return spec, base


def _run_chain(base: Parameters, spec: Mapping[str, Distribution], omega: ArrayLike,
               n_cells: int, n_chains: int, seed: int) -> xr.Dataset:
    res = infinite_chain_gamma(base, omega, spec, n_cells=n_cells, n_chains=n_chains, seed=seed)
    return xr.Dataset(
        {"gamma": ("omega", np.asarray(res.gamma), {
            "units": "1/car", "long_name": "localization factor gamma of the infinite chain "
            "(smallest positive Lyapunov exponent per cell)"}),
         "gamma_err": ("omega", np.asarray(res.gamma_err), {
             "units": "1/car", "long_name": "standard error of gamma over the independent "
             "chains (NaN for one chain)"})},
        coords={"omega": ("omega", np.asarray(res.omega), {
            "units": "1", "long_name": "dimensionless circular frequency omega"})},
        attrs={"n_cells": int(n_cells), "n_chains": int(n_chains), "burn_in": int(res.burn_in),
               "seed": int(seed), "disorder": _describe(spec)})


def chain_gamma(ds: xr.Dataset, point: Point, omega: ArrayLike, *,
                n_cells: int = 4000, n_chains: int = 4, seed: int = 0,
                types: Sequence[str] = CHAIN_TYPES) -> xr.Dataset:
    """gamma(omega) of the infinite chain whose cell is the ordered train's at ``point`` and
    whose disorder is the study's there (:func:`chain_disorder`), at u = 0.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.
    point : mapping
        The sweep point {dim: coordinate value} ({} without a sweep).
    omega : array_like
        Dimensionless circular frequencies, scalar or 1-D.
    n_cells, n_chains, seed : int
        Cells per chain, independent chains, seed of
        :func:`pipeline.localization.infinite_chain_gamma`.
    types : sequence of str
        Distribution types accepted (:func:`chain_disorder`).

    Returns
    -------
    xarray.Dataset
        ``gamma`` and ``gamma_err`` (omega), 1/car; attrs ``n_cells``, ``n_chains``,
        ``burn_in``, ``seed`` and ``disorder`` (a one-line description of the spec).

    Raises
    ------
    DataUnavailable
        See :func:`chain_disorder`; also when the ordered train is not uniform.
    """
    spec, base = _chain_inputs(ds, point, types)
    return _run_chain(base, spec, omega, n_cells, n_chains, seed)


def chain_and_train(ds: xr.Dataset, point: Point | None = None, *,
                    n_omega: int = 40, n_cells: int = 4000, n_chains: int = 4, seed: int = 0,
                    types: Sequence[str] = CHAIN_TYPES, chain: bool = True) -> xr.Dataset:
    """The finite train's (omega, gamma) of every completed realization and stored mode at
    ``point``, with the infinite chain's gamma(omega) on ``n_omega`` frequencies spanning them
    (5 % margin each side).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with ``frequency`` and ``localization_factor``.
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).
    n_omega : int
        Frequencies of the chain's curve.
    n_cells, n_chains, seed : int
        See :func:`chain_gamma`.
    types : sequence of str
        Distribution types accepted (:func:`chain_disorder`).
    chain : bool
        False: no chain is run and the result holds the finite train only.

    Returns
    -------
    xarray.Dataset
        ``frequency`` and ``localization_factor`` (realization, mode) of the completed
        realizations, ``mode_frequency`` and ``mode_gamma`` (mode: their medians); with
        ``chain``, ``gamma`` and ``gamma_err`` (omega) and the attrs of :func:`chain_gamma`.
        attrs ``n_cars``, ``noun`` and ``site`` (what the model and its sites are called:
        "train", "car") and ``disorder_words`` (:func:`disorder_words`).

    Raises
    ------
    DataUnavailable
        Missing variables, no completed realization, or see :func:`chain_gamma`.
    """
    pt = default_point(ds) if point is None else dict(point)
    d = at_point(ds, pt)
    need(d, "frequency", "localization_factor")
    inputs = _chain_inputs(ds, pt, types) if chain else None
    done = completed(d).values
    if not done.any():
        raise DataUnavailable("no completed realization")
    w = d["frequency"].values[done]
    g = d["localization_factor"].values[done]
    cars = point_n_cars(d)  # a model.n_cars sweep: the point's own N (car dim padded)
    train = xr.Dataset(
        {"frequency": (("realization", "mode"), w, dict(d["frequency"].attrs)),
         "localization_factor": (("realization", "mode"), g,
                                 dict(d["localization_factor"].attrs))},
        coords={"realization": d["realization"].values[done], "mode": d["mode"].values},
        attrs={"n_cars": cars, "noun": store_model(ds).noun,
               "site": store_model(ds).site_noun})
    # per mode, where its realizations lie: the medians (the figure marks them)
    train["mode_frequency"] = ("mode", np.nanmedian(w, axis=0), {
        "units": "1", "long_name": "median omega of the mode over the realizations"})
    train["mode_gamma"] = ("mode", np.nanmedian(np.where(np.isfinite(g), g, np.nan), axis=0), {
        "units": "1/car", "long_name": "median gamma of the mode over the realizations"})
    train.attrs["disorder_words"] = disorder_words(ds, pt)
    if inputs is None:
        return train
    lo, hi = np.nanmin(w), np.nanmax(w)
    pad = 0.05 * (hi - lo) + 1e-3
    omega = np.linspace(lo - pad, hi + pad, n_omega)
    curve = _run_chain(inputs[1], inputs[0], omega, n_cells, n_chains, seed)
    out = xr.merge([train, curve], combine_attrs="drop")
    out.attrs = {**curve.attrs, **train.attrs}
    return out


# ----------------------------------------------------------------------------- convergence
#: The convergence panels of the report: (statistic, mode or None for train-level ones).
DEFAULT_CONVERGENCE: tuple[tuple[str, int | None], ...] = (
    ("localization_factor_mean", 1), ("strong_probability", 1),
    ("critical_speed_mean", None), ("below_ordered_probability", None))


def _rule_mode(rule: Mapping[str, JSON]) -> int | None:
    """The mode of a stored stopping rule (None: a train-level statistic)."""
    mode = rule.get("mode")
    return mode if isinstance(mode, int) else None


def _panel(name: str, mode: int | None) -> str:
    return name if mode is None else f"{name}[{mode}]"


def convergence_panels(ds: xr.Dataset, statistics: Sequence[tuple[str, int | None]] | None = None,
                       point: Point | None = None) -> xr.Dataset:
    """Running Monte Carlo estimates of several statistics at one sweep point, one panel each
    (:func:`~pipeline.results.convergence`).

    Statistics whose variables the store lacks, and those without an interval at any n (no
    realization with a value, or only one), are left out. Without ``statistics``, a study
    with a stopping rule gets its statistic first.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.
    statistics : sequence of (str, int or None) or None
        (statistic, mode) pairs; mode None for train-level statistics. None:
        :data:`DEFAULT_CONVERGENCE`.
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).

    Returns
    -------
    xarray.Dataset
        ``estimate`` (panel, n) and ``ci`` (panel, n, bound); coordinates ``panel``
        ("name" or "name[mode]"), ``statistic``, ``mode`` (0: train-level) and ``units`` per
        panel. attrs ``confidence``, ``kmh_per_u``, and with a stopping rule ``stopping``
        (the rule) and ``stopping_panel`` (its panel, when shown).

    Raises
    ------
    DataUnavailable
        When no statistic is usable, or fewer than two realizations are complete.
    """
    d = at_point(ds, point)
    wanted = list(statistics) if statistics is not None else list(DEFAULT_CONVERGENCE)
    rule = study_attrs(ds).get("stopping") or None
    ruled = None if not isinstance(rule, Mapping) else (str(rule["statistic"]), _rule_mode(rule))
    if ruled is not None and statistics is None:
        wanted = [ruled] + [w for w in wanted if w != ruled]
    usable = [(name, mode) for name, mode in wanted
              if all(v in d for v in statistic(name).reads)]
    if not usable:
        raise DataUnavailable("the store has none of the variables the statistics need")
    n_done = int(completed(d).sum())
    if n_done < 2:
        raise DataUnavailable("no completed realization" if not n_done else
                              "one completed realization: a running estimate needs two")
    ests, cis, units = [], [], []
    kept: list[tuple[str, int | None]] = []
    confidence = None
    for name, mode in usable:
        c = convergence(d, name)
        est, ci = c["estimate"], c["ci"]
        if mode is not None and "mode" in est.dims:
            est, ci = est.sel(mode=mode), ci.sel(mode=mode)
        if est.dims != ("n",):
            raise ValueError(f"{name}: give the mode of a per-mode statistic")
        if not np.isfinite(ci.values).any():  # no interval at any n: an empty panel
            continue
        kept.append((name, mode))
        ests.append(est.reset_coords(drop=True))
        cis.append(ci.reset_coords(drop=True).transpose("n", "bound"))
        units.append(str(est.attrs.get("units", "")))
        confidence = c.attrs["confidence"]
    if not kept:
        raise DataUnavailable("no statistic has an interval yet (too few realizations with "
                              "a value)")
    usable = kept
    panels = [_panel(n, m) for n, m in usable]
    out = xr.Dataset({"estimate": xr.concat(ests, dim="panel"), "ci": xr.concat(cis, dim="panel")})
    out = out.assign_coords(panel=panels, statistic=("panel", [n for n, _ in usable]),
                            mode=("panel", [0 if m is None else int(m) for _, m in usable]),
                            units=("panel", units))
    out["estimate"].attrs = {"long_name": "running estimate against the completed realizations"}
    out["ci"].attrs = {"long_name": f"{confidence:.0%} confidence interval (Wilson for "
                       "probabilities, Student t for means)"}
    out["n"].attrs = {"units": "1", "long_name": "number of completed realizations"}
    out.attrs = {"confidence": confidence, "kmh_per_u": kmh_per_u(ds)}
    if isinstance(rule, Mapping) and ruled is not None:
        out.attrs["stopping"] = dict(rule)
        if ruled in usable:
            out.attrs["stopping_panel"] = _panel(*ruled)
    return out


__all__ = ["CHAIN_TYPES", "DEFAULT_CONVERGENCE", "DataUnavailable",
           "chain_and_train", "chain_disorder", "chain_gamma", "convergence_panels",
           "disorder_words", "flow_mode_shapes", "flow_speed"]
