"""Study settings in words, for figure titles and captions."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import pydantic
import xarray as xr

from pipeline.model.distributions import parse_distribution
from pipeline.results.dataset import study_attrs
from pipeline.results.points import default_point
from pipeline.results.store import store_model


def set_path(node: Any, path: str, value: float) -> None:
    """Set ``value`` at a study key such as ``disorder[0].distribution.high`` in ``node``.

    Parameters
    ----------
    node : Any
        Nested dicts and lists of a study (modified in place).
    path : str
        Dotted key with list indices in brackets (a sweep dim's ``study_path``).
    value : float
        The value to set at the last key.
    """
    parts = path.replace("]", "").replace("[", ".").split(".")
    for key in parts[:-1]:
        node = node[int(key)] if key.isdigit() else node[key]
    node[parts[-1]] = value


def disorder_words(ds: xr.Dataset, point: Mapping[str, Any] | None = None) -> str:
    """The study's disorder at a sweep point in words, for figure titles: "k_f and k_b (one
    draw per car), uniform [0, 0.1]"; entries joined by "; ".

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (its root attr ``study``).
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).

    Returns
    -------
    str
        The description ("ordered" without disorder).
    """
    pt = default_point(ds) if point is None else dict(point)
    holder = {"disorder": copy.deepcopy(list(study_attrs(ds).get("disorder", [])))}
    for dim, value in pt.items():
        paths = ds[dim].attrs.get("study_path", []) if dim in ds.coords else []
        for p in paths if isinstance(paths, list) else []:
            if str(p).startswith("disorder"):
                set_path(holder, str(p), float(value))
    coupler = set(store_model(ds).coupler_fields)
    parts = []
    for e in holder["disorder"]:
        props = [str(p) for p in e.get("properties", ())]
        element = "coupler" if props and set(props) <= coupler else "car"
        names = " and ".join(props) if len(props) <= 2 else ", ".join(props)
        if e.get("kind") != "distributed":
            where = e.get(element, e.get("car", e.get("coupler", "?")))
            parts.append(f"{names} of {element} {where} times {e.get('factor', '?')}")
            continue
        try:
            dist = parse_distribution(e.get("distribution", {})).describe()
        except (pydantic.ValidationError, KeyError, TypeError, ValueError):
            dist = str(e.get("distribution", {}).get("type", "?"))
        share = f" (one draw per {element})" if len(props) > 1 else f" (per {element})"
        parts.append(f"{names}{share}, {dist}")
    return "; ".join(parts) or "ordered"


__all__ = ["disorder_words", "set_path"]
