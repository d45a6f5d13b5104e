"""The model registry: preset name -> model plug-in, one line per model.

A study's ``[model] preset`` picks its model here; parameters find theirs by their ``model``
field (:func:`model_of`). Adding a model is its file in :mod:`pipeline.model` and its line in
:data:`MODELS` (see :mod:`pipeline.model.base` for what a model declares).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pipeline.codes import JSON
from pipeline.model.base import Model, P, Parameters
from pipeline.model.chain import CHAIN
from pipeline.model.trains import LEB, LTB

#: The preset of a study that names none (and of parameters without a ``model`` key).
DEFAULT_PRESET = LTB.name

#: Preset name -> model, in the order messages list them.
MODELS: Mapping[str, Model[Any]] = {model.name: model for model in (
    LTB,
    LEB,
    CHAIN,
)}


def get_model(name: str) -> Model[Any]:
    """The model of a preset name.

    Parameters
    ----------
    name : str
        A key of :data:`MODELS`.

    Returns
    -------
    Model
        The model.

    Raises
    ------
    ValueError
        For a name that is not registered (the message lists the registered ones).
    """
    if name not in MODELS:
        raise ValueError(f"model: {name!r} is not a model preset; allowed: "
                         f"{preset_names()}")
    return MODELS[name]


def preset_names() -> str:
    """The registered preset names as text: "'LTB' or 'LEB'".

    Returns
    -------
    str
        The keys of ``MODELS`` in their registry order, each ``repr``-quoted, comma-separated with
        "or" before the last (for error messages).
    """
    names = [repr(n) for n in MODELS]
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def model_of(params: P) -> Model[P]:
    """The model that parameters belong to (their ``model`` field).

    Parameters
    ----------
    params : Parameters
        Any model's parameters.

    Returns
    -------
    Model
        Its model (a model of parameters of the type of ``params``).
    """
    return get_model(params.model)


def parameters_from_dict(data: Mapping[str, JSON]) -> Parameters:
    """Parameters from their ``as_dict()`` form (a store's ``ordered_trains``).

    Parameters
    ----------
    data : mapping
        The dict; its ``model`` key names the model (default :data:`DEFAULT_PRESET`).

    Returns
    -------
    Parameters
        Validated parameters of that model.
    """
    model = get_model(str(data.get("model", DEFAULT_PRESET)))
    return model.parameters.from_dict(dict(data))


__all__ = ["DEFAULT_PRESET", "MODELS", "get_model", "model_of", "parameters_from_dict",
           "preset_names"]
