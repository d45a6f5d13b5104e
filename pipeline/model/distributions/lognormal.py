"""Lognormal factor: 1 + delta = exp(mu + sigma z), z standard normal (median factor exp(mu))."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field
from scipy.special import ndtri

from pipeline.codes import FloatArray
from pipeline.model.distributions.base import Distribution


class LogNormal(Distribution):
    """factor 1 + delta = exp(mu + sigma z): always > 0."""

    type: Literal["lognormal"] = "lognormal"
    sigma: float = Field(ge=0, le=10)
    mu: float = Field(default=0.0, ge=-50, le=50)

    def ppf(self, u: ArrayLike) -> FloatArray:
        return np.asarray(np.expm1(self.mu + self.sigma * ndtri(np.asarray(u, dtype=float))))

    def lowest_delta(self) -> float:
        return math.nextafter(-1.0, 0.0)  # factor exp(.) > 0

    @property
    def delta_mean(self) -> float:
        return math.expm1(self.mu + 0.5 * self.sigma**2)

    @property
    def delta_std(self) -> float:
        s2 = self.sigma**2
        return math.sqrt(math.expm1(s2)) * math.exp(self.mu + 0.5 * s2)

    def describe(self) -> str:
        return f"lognormal factor exp({self.mu:g} + {self.sigma:g} z)"

    def symbol(self) -> str:
        return f"exp(N({self.mu:g}, {self.sigma:g}²)) - 1"


__all__ = ["LogNormal"]
