"""The base of the disorder distributions: a frozen pydantic model per family member, the
registry its members enter by the name of their ``type`` field.

A member declares its config fields (with their validation), the inverse CDF
delta = F^-1(u) on u in (0, 1), the lowest delta it can produce, its mean and standard
deviation, and two descriptions. Everything else (the study's discriminated union and its
error messages, the engine's draws, the infinite chain's ``sample``) derives from that.
"""

from __future__ import annotations

import re
from abc import abstractmethod
from typing import Any, ClassVar, Literal, get_args, get_origin

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict

from pipeline.codes import FloatArray

#: Generator.random() is a multiple of 2**-53 in [0, 1): adding half of that step moves every
#: uniform into the open interval (0, 1), where every inverse CDF is finite.
HALF_ULP = 2.0**-54

#: name (the ``type`` of a study's distribution) -> member class, in declaration order (the
#: order of the choices in the study's error messages).
DISTRIBUTIONS: dict[str, type[Distribution]] = {}

_FIELD_MESSAGE = re.compile(r"^([A-Za-z_]\w*): (.*)$")


class Distribution(BaseModel):
    """A distribution of the relative imperfection delta (a property p becomes p (1 + delta)).

    Subclasses declare ``type: Literal["<name>"] = "<name>"`` and so register under that name
    (:data:`DISTRIBUTIONS`). ``lowest_field`` names the config field that sets the lowest
    delta (the key an error about a negative factor points at); None when the member is
    unbounded below by nature (its ``type`` is then the key).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: str
    lowest_field: ClassVar[str | None] = None

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        field = cls.model_fields.get("type")
        args = get_args(field.annotation) if field is not None else ()
        if (field is None or get_origin(field.annotation) is not Literal or len(args) != 1
                or field.default != args[0]):
            raise TypeError(f"{cls.__name__}: declare type: Literal['<name>'] = '<name>'")
        name = str(args[0])
        if name in DISTRIBUTIONS and DISTRIBUTIONS[name] is not cls:
            raise TypeError(f"{cls.__name__}: distribution type {name!r} is already taken by "
                            f"{DISTRIBUTIONS[name].__name__}")
        DISTRIBUTIONS[name] = cls

    # ------------------------------------------------------------------ declared per member
    @abstractmethod
    def ppf(self, u: ArrayLike) -> FloatArray:
        """delta = F^-1(u), elementwise.

        Parameters
        ----------
        u : array_like
            Uniforms in the open interval (0, 1).

        Returns
        -------
        numpy.ndarray
            The relative imperfections, the shape of ``u``.
        """

    @abstractmethod
    def lowest_delta(self) -> float:
        """The infimum of delta (-inf when unbounded below): a factor 1 + delta can reach
        1 + this, which the study compares with 0."""

    @property
    @abstractmethod
    def delta_mean(self) -> float:
        """E[delta]."""

    @property
    @abstractmethod
    def delta_std(self) -> float:
        """The standard deviation of delta."""

    @abstractmethod
    def describe(self) -> str:
        """One line for attrs, e.g. 'uniform [0, 0.1]'."""

    @abstractmethod
    def symbol(self) -> str:
        """A compact formula for figure titles, e.g. 'U[0, 0.1]'."""

    def check_drawable(self) -> None:
        """Raise ``ValueError("<field>: ...")`` when valid fields still cannot be drawn from
        (an infinite bound, say). Checked after the study's negative-factor check, so a study
        names that first; the default accepts everything."""

    # ------------------------------------------------------------------ derived
    def sample(self, rng: np.random.Generator, n: int) -> FloatArray:
        """``n`` deltas by inversion of ``rng``'s uniforms (kept off 0 as the engine's are).

        Parameters
        ----------
        rng : numpy.random.Generator
            The random stream.
        n : int
            How many draws.

        Returns
        -------
        numpy.ndarray
            (n,) relative imperfections.
        """
        return self.ppf(rng.random(n) + HALF_ULP)

    @classmethod
    def field_message(cls, text: str) -> tuple[str | None, str]:
        """Split a validation message ``"<field>: rest"`` into (field, rest) when the field is
        one of this member's config fields, else (None, text)."""
        m = _FIELD_MESSAGE.match(text)
        if m and m.group(1) in cls.model_fields:
            return m.group(1), m.group(2)
        return None, text


__all__ = ["DISTRIBUTIONS", "HALF_ULP", "Distribution"]
