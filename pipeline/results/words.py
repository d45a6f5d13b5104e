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


#: How a swept distribution key reads: key -> words (the distribution's type follows).
_DISTRIBUTION_KEYS = {"high": "upper bound", "low": "lower bound", "sigma": "standard deviation",
                      "mean": "mean", "mu": "mean", "scale": "scale", "shape": "shape"}


def _path_words(ds: xr.Dataset, path: str) -> tuple[str, str]:
    """(description, units) of one swept study key, derived from the key and the stored
    study (the disorder entry it sets, the model's field descriptions)."""
    parts = path.replace("]", "").replace("[", ".").split(".")
    model = store_model(ds)
    if path == "model.n_cars":
        return f"number of {model.site_noun}s N", ""
    if parts[0] == "model" and len(parts) >= 3:
        field = parts[2]
        text = model.descriptions.get(field, field)
        if parts[1] == "si":
            return f"{field} (SI units)", ""
        return text.removesuffix(" (dimensionless)"), ""
    if parts[0] == "disorder" and len(parts) >= 3 and parts[1].isdigit():
        stored = study_attrs(ds).get("disorder", [])
        entry = (stored[int(parts[1])] if isinstance(stored, list)
                 and int(parts[1]) < len(stored) else {})
        entry = entry if isinstance(entry, dict) else {}
        listed = entry.get("properties", [])
        props = ", ".join(str(p) for p in listed) if isinstance(listed, list) else "?"
        if parts[2] == "distribution" and len(parts) >= 4:
            spec = entry.get("distribution", {})
            kind = str(spec.get("type", "")) if isinstance(spec, dict) else ""
            kind = kind.replace("_", " ")
            what = _DISTRIBUTION_KEYS.get(parts[3], parts[3])
            return (f"disorder strength of {props} ({what} of the {kind} relative "
                    "imperfection δ)", "")
        if parts[2] in ("car", "coupler"):
            return f"{parts[2]} with the defect in {props} (1 = leading {parts[2]})", ""
        if parts[2] == "factor":
            return f"factor on {props} of the defective {model.site_noun}", ""
        return f"{parts[2]} of the disorder of {props}", ""
    return path, ""


def sweep_axis_words(ds: xr.Dataset, dim: str) -> tuple[str, str]:
    """The description and units of a sweep dim, for axis labels and table heads: the study's
    ``[[sweep]]`` ``description`` and ``units`` where it gives them, else words derived from
    the swept key ("disorder strength of k_f, k_b (upper bound of the uniform relative
    imperfection δ)", "number of cars N", a model field's description).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset (its root attr ``study`` and the dim's coordinate attrs), or any
        Dataset with the dim (then the coordinate's ``long_name`` and ``units`` or the name).
    dim : str
        A sweep dim.

    Returns
    -------
    description, units : str
        ``units`` is "" for a dimensionless value or an index.
    """
    stored = study_attrs(ds).get("sweep", []) if "study" in ds.attrs else []
    axis = next((a for a in stored if isinstance(a, dict) and a.get("name") == dim), None) \
        if isinstance(stored, list) else None
    coord = ds[dim].attrs if dim in ds.coords else {}
    units = str(axis.get("units") or "") if axis else str(coord.get("units", "") or "")
    if axis and axis.get("description"):
        return str(axis["description"]), units
    if axis is None:
        long_name = str(coord.get("long_name", "") or "")
        return (long_name if long_name and not long_name.startswith("sweep over ")
                else dim), units
    path = axis.get("path")
    paths = [str(path)] if isinstance(path, str) else [str(p) for p in path or []]
    words = [_path_words(ds, p) for p in paths]
    return "; ".join(w for w, _ in words) or dim, units or "; ".join(
        u for _, u in words if u)


def sweep_label(ds: xr.Dataset, dim: str) -> str:
    """A sweep dim's axis label: "description (units)", or the description alone for a
    dimensionless value (:func:`sweep_axis_words`).

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset.
    dim : str
        A sweep dim.

    Returns
    -------
    str
        The label.
    """
    text, units = sweep_axis_words(ds, dim)
    return f"{text} ({units})" if units and units != "1" else text


__all__ = ["disorder_entries", "disorder_words", "set_path", "sweep_axis_words", "sweep_label"]
