"""Study settings in words, for figure titles and captions."""

from __future__ import annotations

import copy

import pydantic
import xarray as xr

from pipeline.codes import JSON
from pipeline.model.distributions import parse_distribution
from pipeline.results.dataset import study_attrs
from pipeline.results.points import Point, default_point
from pipeline.results.store import store_model
from pipeline.study.store.schema import read_names_attr


def set_path(node: JSON, path: str, value: float) -> None:
    """Set ``value`` at a study key such as ``disorder[0].distribution.high`` in ``node``.

    Parameters
    ----------
    node : JSON
        Nested dicts and lists of a study (modified in place).
    path : str
        Dotted key with list indices in brackets (a sweep dim's ``study_path``).
    value : float
        The value to set at the last key.

    Raises
    ------
    KeyError, IndexError, TypeError
        If ``path`` names a key or an index ``node`` does not have.
    """
    parts = path.replace("]", "").replace("[", ".").split(".")
    for key in parts[:-1]:
        if key.isdigit() and isinstance(node, list):
            node = node[int(key)]
        elif not key.isdigit() and isinstance(node, dict):
            node = node[key]
        else:
            raise TypeError(f"{path}: {key!r} indexes no {type(node).__name__}")
    if not isinstance(node, dict):
        raise TypeError(f"{path}: {parts[-1]!r} is not a key of a {type(node).__name__}")
    node[parts[-1]] = value


def disorder_entries(ds: xr.Dataset, point: Point) -> list[dict[str, JSON]]:
    """The study's ``disorder`` entries at a sweep point: copies of the stored ones with the
    values of the sweep dims that set disorder keys (``study_path`` ``disorder...``) applied.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (its root attr ``study``).
    point : Point
        The sweep point {dim: coordinate value} ({} without a sweep).

    Returns
    -------
    list[dict[str, JSON]]
        The entries, in the study's order (deep copies: the stored study is not changed).
    """
    stored = study_attrs(ds).get("disorder", [])
    entries: list[JSON] = copy.deepcopy(stored) if isinstance(stored, list) else []
    holder: dict[str, JSON] = {"disorder": entries}
    for dim, value in point.items():
        paths = read_names_attr(ds[dim].attrs.get("study_path")) if dim in ds.coords else ()
        for p in paths:
            if p.startswith("disorder"):
                set_path(holder, p, float(value))
    out = holder["disorder"]
    return [e for e in out if isinstance(e, dict)] if isinstance(out, list) else []


def disorder_words(ds: xr.Dataset, point: Point | None = None) -> str:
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
    entries = disorder_entries(ds, pt)
    coupler = set(store_model(ds).coupler_fields)
    parts = []
    for e in entries:
        listed = e.get("properties", [])
        props = [str(p) for p in listed] if isinstance(listed, list) else []
        element = "coupler" if props and set(props) <= coupler else "car"
        names = " and ".join(props) if len(props) <= 2 else ", ".join(props)
        if e.get("kind") != "distributed":
            where = e.get(element, e.get("car", e.get("coupler", "?")))
            parts.append(f"{names} of {element} {where} times {e.get('factor', '?')}")
            continue
        spec = e.get("distribution", {})
        spec = spec if isinstance(spec, dict) else {}
        try:
            dist = parse_distribution(spec).describe()
        except (pydantic.ValidationError, KeyError, TypeError, ValueError):
            dist = str(spec.get("type", "?"))
        share = f" (one draw per {element})" if len(props) > 1 else f" (per {element})"
        parts.append(f"{names}{share}, {dist}")
    return "; ".join(parts) or "ordered"


__all__ = ["disorder_entries", "disorder_words", "set_path"]
