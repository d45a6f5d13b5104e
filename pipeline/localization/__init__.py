"""Localization of modes: finite-train measures and Lyapunov exponents of infinite chains.

Layering: uses :mod:`pipeline.codes` and :mod:`pipeline.model` (parameters) only; the Monte
Carlo engine calls :func:`mode_measures` per block of realizations and
:func:`infinite_chain_gamma` for the infinite-chain reference gamma(omega). :data:`MEASURES`
declares the per-mode measures (name, units, description, dtype, stored or derived); the store
schema derives its variables from it.
"""

from __future__ import annotations

from pipeline.localization.chain import (
    CELL_PROPERTIES,
    ChainGamma,
    cell_matrices,
    infinite_chain_gamma,
    nominal_cell,
    ordered_exponents,
    pass_band,
)
from pipeline.localization.lyapunov import LyapunovAccumulator, lyapunov_exponents
from pipeline.localization.measures import (
    CLASS_NAMES,
    EXTENDED,
    MEASURES,
    NOISE_FLOOR,
    STRONG,
    STRONG_GAMMA_N,
    STRONG_PR,
    WEAK,
    WEAK_MAC,
    Measure,
    ModeData,
    car_amplitudes,
    localization_class,
    localization_factor,
    localization_length,
    mac,
    mode_measures,
    participation_ratio,
    peak_car,
)
from pipeline.localization.transfer import (
    SYMPLECTIC_FORM,
    car_masses,
    car_matrix,
    cell_matrix,
    coupler_matrix,
    free_free_determinant,
    mono_coupled_theta_to_omega2,
    mono_coupled_transfer,
    train_transfer_matrices,
)

__all__ = [
    "CELL_PROPERTIES",
    "CLASS_NAMES",
    "EXTENDED",
    "MEASURES",
    "NOISE_FLOOR",
    "STRONG",
    "STRONG_GAMMA_N",
    "STRONG_PR",
    "SYMPLECTIC_FORM",
    "WEAK",
    "WEAK_MAC",
    "ChainGamma",
    "LyapunovAccumulator",
    "Measure",
    "ModeData",
    "car_amplitudes",
    "car_masses",
    "car_matrix",
    "cell_matrices",
    "cell_matrix",
    "coupler_matrix",
    "free_free_determinant",
    "infinite_chain_gamma",
    "localization_class",
    "localization_factor",
    "localization_length",
    "lyapunov_exponents",
    "mac",
    "mode_measures",
    "mono_coupled_theta_to_omega2",
    "mono_coupled_transfer",
    "nominal_cell",
    "ordered_exponents",
    "pass_band",
    "participation_ratio",
    "peak_car",
    "train_transfer_matrices",
]
