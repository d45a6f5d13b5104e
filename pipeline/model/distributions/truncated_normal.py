"""delta normal (mean, sigma) truncated to [low, high] (high may be inf)."""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike
from pydantic import Field, model_validator
from scipy.special import ndtr, ndtri

from pipeline.codes import FloatArray
from pipeline.model.distributions.base import Distribution


def _std_ppf(u: FloatArray, a: float, b: float) -> FloatArray:
    """Inverse CDF of the standard normal truncated to [a, b]."""
    pa, pb = ndtr(a), ndtr(b)
    z = ndtri(pa + u * (pb - pa))
    return np.asarray(np.clip(z, a, b))


def _phi(z: float) -> float:
    return 0.0 if math.isinf(z) else math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


class TruncatedNormal(Distribution):
    """delta normal (mean, sigma) truncated to [low, high]."""

    type: Literal["truncated_normal"] = "truncated_normal"
    sigma: float = Field(gt=0)
    mean: float = 0.0
    low: float
    high: float

    lowest_field: ClassVar[str | None] = "low"

    @model_validator(mode="after")
    def _ordered(self) -> TruncatedNormal:
        if not self.high > self.low:
            raise ValueError(f"high: must be > low = {self.low:g}, got {self.high:g}")
        return self

    def check_drawable(self) -> None:
        if not (math.isfinite(self.mean) and math.isfinite(self.sigma)):
            raise ValueError("mean and sigma must be finite")

    def ppf(self, u: ArrayLike) -> FloatArray:
        uu = np.asarray(u, dtype=float)
        a, b = (self.low - self.mean) / self.sigma, (self.high - self.mean) / self.sigma
        if a > 0:  # right tail: work with the mirror image for accuracy
            d = self.mean - self.sigma * _std_ppf(1.0 - uu, -b, -a)
        else:
            d = self.mean + self.sigma * _std_ppf(uu, a, b)
        return np.asarray(np.clip(d, self.low, self.high))

    def lowest_delta(self) -> float:
        return float(self.low)

    def _moments(self) -> tuple[float, float]:
        """Mean and variance of the standardised truncated normal."""
        a, b = (self.low - self.mean) / self.sigma, (self.high - self.mean) / self.sigma
        z = float(ndtr(b) - ndtr(a))
        pa, pb = _phi(a), _phi(b)
        m = (pa - pb) / z
        apa = 0.0 if math.isinf(a) else a * pa
        bpb = 0.0 if math.isinf(b) else b * pb
        return m, 1.0 + (apa - bpb) / z - m * m

    @property
    def delta_mean(self) -> float:
        return self.mean + self.sigma * self._moments()[0]

    @property
    def delta_std(self) -> float:
        return self.sigma * math.sqrt(max(self._moments()[1], 0.0))

    def describe(self) -> str:
        return (f"normal (mean {self.mean:g}, sigma {self.sigma:g}) truncated to "
                f"[{self.low:g}, {self.high:g}]")

    def symbol(self) -> str:
        return f"N({self.mean:g}, {self.sigma:g}²) on [{self.low:g}, {self.high:g}]"


__all__ = ["TruncatedNormal"]
