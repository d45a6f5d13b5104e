"""Disorder distributions: one family used by studies, the engine's draws, the infinite chain
and the regime maps.

Each member is one file declaring a frozen pydantic model (``extra="forbid"``) whose ``type``
field names it: its config fields and their validation, the inverse CDF (``ppf``), the lowest
delta (``lowest_delta``; -inf for the unbounded normal), ``delta_mean`` / ``delta_std`` and its
descriptions (``describe`` for attrs, ``symbol`` for figure titles). Members register under
their ``type`` (:data:`DISTRIBUTIONS`); :data:`AnyDistribution` is the discriminated union a
study validates against. Adding a distribution: one new file here and its import below.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Union

from pydantic import Field, TypeAdapter

from pipeline.model.distributions.base import DISTRIBUTIONS, HALF_ULP, Distribution

# isort: off
# The import order is the order of the choices in a study's error messages.
from pipeline.model.distributions.uniform import Uniform
from pipeline.model.distributions.normal import Normal
from pipeline.model.distributions.truncated_normal import TruncatedNormal
from pipeline.model.distributions.lognormal import LogNormal
# isort: on

if TYPE_CHECKING:
    AnyDistribution = Distribution
else:
    #: The study's distribution field: the registered members, discriminated by ``type``.
    AnyDistribution = Annotated[Union[tuple(DISTRIBUTIONS.values())],  # noqa: UP007
                                Field(discriminator="type")]

_ADAPTER: TypeAdapter[Distribution] = TypeAdapter(AnyDistribution)


def parse_distribution(data: Mapping[str, Any]) -> Distribution:
    """The member a mapping describes (``{"type": "uniform", "low": 0, "high": 0.1}``).

    Parameters
    ----------
    data : mapping
        A study's ``distribution`` table.

    Returns
    -------
    Distribution
        The validated member.

    Raises
    ------
    pydantic.ValidationError
        Unknown type, unknown or missing keys, values out of range.
    """
    return _ADAPTER.validate_python(dict(data))


__all__ = ["DISTRIBUTIONS", "HALF_ULP", "AnyDistribution", "Distribution", "LogNormal", "Normal",
           "TruncatedNormal", "Uniform", "parse_distribution"]
