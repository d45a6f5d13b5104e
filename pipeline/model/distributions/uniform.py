"""delta uniform on [low, high] (the paper's disorder: [0, 0.1])."""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import model_validator

from pipeline.codes import FloatArray
from pipeline.model.distributions.base import Distribution


class Uniform(Distribution):
    """delta uniform on [low, high]."""

    type: Literal["uniform"] = "uniform"
    low: float
    high: float

    lowest_field: ClassVar[str | None] = "low"

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if not self.high >= self.low:
            raise ValueError(f"high: must be >= low = {self.low:g}, got {self.high:g} "
                             "(a uniform draw needs low <= high)")
        return self

    def check_drawable(self) -> None:
        if not math.isfinite(self.high):
            raise ValueError(f"high: must be finite for a uniform draw, got {self.high}")

    def ppf(self, u: ArrayLike) -> FloatArray:
        return np.asarray(self.low + (self.high - self.low) * np.asarray(u, dtype=float))

    def lowest_delta(self) -> float:
        return float(self.low)

    @property
    def delta_mean(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def delta_std(self) -> float:
        return (self.high - self.low) / math.sqrt(12.0)

    def describe(self) -> str:
        return f"uniform [{self.low:g}, {self.high:g}]"

    def symbol(self) -> str:
        return f"U[{self.low:g}, {self.high:g}]"


__all__ = ["Uniform"]
