"""delta normal (mean, sigma): unbounded below, so a study refuses it for every train property
(the infinite chain takes it and refuses draws that make a factor negative)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field
from scipy.special import ndtri

from pipeline.codes import FloatArray
from pipeline.model.distributions.base import Distribution


class Normal(Distribution):
    """delta normal with mean ``mean`` and standard deviation ``sigma``."""

    type: Literal["normal"] = "normal"
    sigma: float = Field(gt=0)
    mean: float = 0.0

    def check_drawable(self) -> None:
        if not (math.isfinite(self.mean) and math.isfinite(self.sigma)):
            raise ValueError("mean and sigma must be finite")

    def ppf(self, u: ArrayLike) -> FloatArray:
        return np.asarray(self.mean + self.sigma * ndtri(np.asarray(u, dtype=float)))

    def lowest_delta(self) -> float:
        return -math.inf

    @property
    def delta_mean(self) -> float:
        return float(self.mean)

    @property
    def delta_std(self) -> float:
        return float(self.sigma)

    def describe(self) -> str:
        return f"normal (mean {self.mean:g}, sigma {self.sigma:g})"

    def symbol(self) -> str:
        return f"N({self.mean:g}, {self.sigma:g}²)"


__all__ = ["Normal"]
