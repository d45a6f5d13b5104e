"""The reference quantities of the dimensionless form and the conversions to SI units
(docs/model.md, "Cars, coordinates and scaling")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray

__all__ = ["PAPER_SCALES", "Scales"]


@dataclass(frozen=True)
class Scales:
    """Reference quantities of the dimensionless form (SI units)."""

    car_radius: float = 1.77  # a, m
    k_ref: float = 353_000.0  # k0, N/m
    mass_per_length: float = 151.6 * math.pi * 1.77**2  # m0 = rho_car * pi a^2, kg/m

    @property
    def speed(self) -> float:
        """U per unit u, in m/s."""
        return math.sqrt(self.k_ref * self.car_radius / self.mass_per_length)

    @property
    def time(self) -> float:
        """Seconds per unit dimensionless time."""
        return math.sqrt(self.mass_per_length * self.car_radius / self.k_ref)

    def u_to_ms(self, u: ArrayLike) -> FloatArray:
        """Dimensionless flow speed u to the train speed U in m/s."""
        return np.asarray(u, dtype=float) * self.speed

    def u_to_kmh(self, u: ArrayLike) -> FloatArray:
        """Dimensionless flow speed u to the train speed U in km/h."""
        return np.asarray(u, dtype=float) * self.speed * 3.6

    def ms_to_u(self, speed_ms: ArrayLike) -> FloatArray:
        """Train speed in m/s to the dimensionless u."""
        return np.asarray(speed_ms, dtype=float) / self.speed

    def omega_to_hz(self, omega: ArrayLike) -> FloatArray:
        """Dimensionless circular frequency to Hz."""
        return np.asarray(omega, dtype=float) / (2 * math.pi * self.time)


PAPER_SCALES = Scales()
