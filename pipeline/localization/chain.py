"""Localization factor gamma(omega) of the infinite disordered train (a Lyapunov exponent).

The nominal cell (car + coupler) comes from a uniform :class:`TrainParameters` (the paper
preset); each cell then carries independent relative perturbations p_j = p (1 + delta_j) of the
properties named in the disorder spec:

    ``mass``     m (structural mass) and with it J (MODEL.md: mass disorder scales J); the
                 fluid's added mass is not perturbed
    ``inertia``  J alone (on top of ``mass``)
    ``k_fb``     k_f and k_b of the car, one shared draw (the paper's choice)
    ``k_f``, ``k_b``  each on its own
    ``k_alpha``, ``k_eta``  the coupler behind the car

Random numbers: one child of ``numpy.random.SeedSequence(seed)`` per (chain, property), each
draw the distribution's inverse CDF of one uniform of that stream, so a
property's draws do not change when other properties are added, and all frequencies see the same
chains (common random numbers: gamma(omega) is smooth in omega and differences between
frequencies are resolved better than the error bars suggest).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import BoolArray, FloatArray
from pipeline.localization.lyapunov import LyapunovAccumulator
from pipeline.localization.transfer import car_masses, cell_matrix
from pipeline.model.distributions import Distribution
from pipeline.model.parameters import TrainParameters

CELL_PROPERTIES: tuple[str, ...] = ("mass", "inertia", "k_fb", "k_f", "k_b", "k_alpha", "k_eta")

#: Matrices per chunk fed to the accumulator (bounds memory at ~17 MB for 4 x 4).
_CHUNK_MATRICES = 1 << 17


@dataclass(frozen=True)
class ChainGamma:
    """gamma(omega) of the infinite chain with its spread over chains.

    ``gamma`` (n_freq,): smallest positive exponent per cell (natural log, amplitude), taken as
    (lambda_2 - lambda_3) / 2 of the descending spectrum (the +- pair closest to zero);
    ``gamma_err`` its standard error, std over chains / sqrt(n_chains) (NaN for one chain);
    ``exponents`` (n_freq, n_chains, 4) every chain's full spectrum.
    """

    omega: FloatArray
    gamma: FloatArray
    gamma_err: FloatArray
    exponents: FloatArray
    n_cells: int
    burn_in: int


def nominal_cell(params: TrainParameters) -> dict[str, float]:
    """The cell of a uniform train (car 1 and coupler 1), checking all cells are equal."""
    for name in TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS:
        v = np.asarray(getattr(params, name))
        if not np.allclose(v, v[0], rtol=1e-12, atol=0.0):
            raise ValueError(
                f"{name}: the infinite chain repeats one nominal cell; pass an ordered (uniform)"
                f" train, got values from {v.min():g} to {v.max():g}"
            )
    m_y, m_a = car_masses(params)
    return {
        "half_length": float(params.half_length[0]),
        "mass": float(params.mass[0]),
        "inertia": float(params.inertia[0]),
        "added_mass_y": float(m_y[0] - params.mass[0]),
        "added_mass_alpha": float(m_a[0] - params.inertia[0]),
        "k_f": float(params.k_f[0]),
        "k_b": float(params.k_b[0]),
        "k_eta": float(params.k_eta[0]),
        "k_alpha": float(params.k_alpha[0]),
    }


_CELL_KEYS = ("half_length", "mass", "inertia", "added_mass_y", "added_mass_alpha", "k_f", "k_b",
              "k_eta", "k_alpha", "beta")

Nominal = TrainParameters | Mapping[str, float]


def _resolve_cell(params: Nominal) -> tuple[dict[str, float], float, bool]:
    """(nominal cell, beta, rigid_joints) from a uniform train or a nominal-cell mapping."""
    if isinstance(params, TrainParameters):
        return nominal_cell(params), float(params.beta), bool(params.rigid_joints)
    missing = [k for k in _CELL_KEYS if k not in params]
    if missing:
        raise ValueError(
            f"nominal cell: missing keys {missing}; a mapping needs {list(_CELL_KEYS)} "
            "(and optionally rigid_joints), as returned by nominal_cell plus beta"
        )
    cell = {k: float(params[k]) for k in _CELL_KEYS if k != "beta"}
    return cell, float(params["beta"]), bool(params.get("rigid_joints", False))


def _factors(disorder: Mapping[str, Distribution], rngs: dict[str, list[np.random.Generator]],
             n_chains: int, n: int) -> dict[str, FloatArray]:
    """1 + delta, (n_chains, n) per property: each chain's ``n`` next draws by inversion of its
    own stream (:meth:`~pipeline.model.distributions.Distribution.sample`)."""
    out: dict[str, FloatArray] = {}
    for name in disorder:
        f = 1.0 + np.stack([disorder[name].sample(g, n) for g in rngs[name]])
        strict = name in ("mass", "k_alpha", "k_eta")
        if np.any(f <= 0) if strict else np.any(f < 0):
            raise ValueError(
                f"disorder[{name!r}]: a draw gives 1 + delta {'<=' if strict else '<'} 0 "
                f"(min {f.min():.3g}); narrow the distribution"
            )
        out[name] = f
    return out


def cell_matrices(params: Nominal, omega: ArrayLike,
                  factors: Mapping[str, FloatArray]) -> FloatArray:
    """Transfer matrices of perturbed copies of the nominal cell.

    ``params``: a uniform train, or a nominal-cell mapping (the keys of :func:`nominal_cell`
    plus ``beta`` and optionally ``rigid_joints``). ``factors``: property name -> 1 + delta,
    arrays of one common shape S (missing = 1); ``omega`` (F,) -> (F, *S, 4, 4).
    """
    c, beta, rigid = _resolve_cell(params)
    shape = np.broadcast_shapes(*(np.shape(f) for f in factors.values())) if factors else ()
    one = np.ones(shape)

    def fac(name: str) -> FloatArray:
        return np.asarray(factors.get(name, one))

    mass_f = fac("mass")
    kfb = fac("k_fb")
    w = np.asarray(omega, dtype=float).reshape((-1,) + (1,) * len(shape))
    return cell_matrix(
        w,
        half_length=c["half_length"],
        mass_y=c["mass"] * mass_f + c["added_mass_y"],
        mass_alpha=c["inertia"] * mass_f * fac("inertia") + c["added_mass_alpha"],
        k_f=c["k_f"] * kfb * fac("k_f"),
        k_b=c["k_b"] * kfb * fac("k_b"),
        k_eta=c["k_eta"] * fac("k_eta"),
        k_alpha=c["k_alpha"] * fac("k_alpha"),
        beta=beta,
        rigid_joints=rigid,
    )


def infinite_chain_gamma(
    params: Nominal,
    omega: ArrayLike,
    disorder: Mapping[str, Distribution],
    *,
    n_cells: int = 20_000,
    n_chains: int = 8,
    burn_in: int | None = None,
    seed: int = 0,
) -> ChainGamma:
    """Localization factor gamma(omega) of the infinite train with per-cell disorder, u = 0.

    ``params``: a uniform train giving the nominal cell (e.g. ``TrainParameters.paper("LTB")``;
    ``rigid_joints`` selects the exact LEB joint), or a nominal-cell mapping (see
    :func:`cell_matrices`). ``omega`` scalar or (n_freq,).
    ``disorder``: property -> relative perturbation, any member of
    :mod:`pipeline.model.distributions` (names in the module docstring; ``{}`` gives the
    ordered chain; draws that make a factor negative are refused). Each of ``n_chains``
    independent chains runs ``burn_in`` (default n_cells // 10) cells to align the QR frame
    with the Oseledets directions, then ``n_cells`` accumulated cells; pick
    burn_in >> 1 / gamma and n_cells * n_chains >> 1 / gamma (spread ~ sqrt(gamma / n) per
    chain in weak disorder).
    """
    unknown = set(disorder) - set(CELL_PROPERTIES)
    if unknown:
        raise ValueError(
            f"disorder: unknown properties {sorted(unknown)}; allowed {list(CELL_PROPERTIES)}"
        )
    for name, dist in disorder.items():
        try:
            dist.check_drawable()
        except ValueError as exc:
            raise ValueError(f"disorder[{name!r}]: {exc}") from None
    if n_cells < 1 or n_chains < 1:
        raise ValueError(f"n_cells and n_chains must be >= 1, got {n_cells}, {n_chains}")
    burn = n_cells // 10 if burn_in is None else int(burn_in)
    if burn < 0:
        raise ValueError(f"burn_in: must be >= 0 cells, got {burn_in}")
    _resolve_cell(params)  # validate before drawing
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if w.ndim != 1:
        raise ValueError(f"omega: expected a scalar or 1-D array, got shape {w.shape}")
    children = np.random.SeedSequence(seed).spawn(n_chains * len(CELL_PROPERTIES))
    rngs = {
        name: [np.random.default_rng(children[c * len(CELL_PROPERTIES) + i])
               for c in range(n_chains)]
        for i, name in enumerate(CELL_PROPERTIES) if name in disorder
    }
    acc = LyapunovAccumulator((w.size, n_chains), 4, burn_in=burn)
    total = burn + n_cells
    chunk = max(1, _CHUNK_MATRICES // (w.size * n_chains))
    done = 0
    while done < total:
        n = min(chunk, total - done)
        if disorder:
            f = _factors(disorder, rngs, n_chains, n)
            T = cell_matrices(params, w, f)
        else:
            T0 = cell_matrices(params, w, {})
            T = np.broadcast_to(T0[:, None, None], (w.size, n_chains, n, 4, 4))
        acc.update(T)
        done += n
    ex = acc.exponents()
    g = 0.5 * (ex[..., 1] - ex[..., 2])
    err = g.std(axis=-1, ddof=1) / np.sqrt(n_chains) if n_chains > 1 else np.full(w.size, np.nan)
    return ChainGamma(w, g.mean(axis=-1), np.asarray(err), ex, n_cells, burn)


def ordered_exponents(params: Nominal, omega: ArrayLike) -> FloatArray:
    """Exact exponents of the ordered chain, ln |eigenvalues of T(omega)| descending,
    (...) -> (..., 4). gamma of the ordered chain is the second (0 in a pass band)."""
    w = np.asarray(omega, dtype=float)
    T = cell_matrices(params, w.reshape(-1), {}).reshape(w.shape + (4, 4))
    lam = np.log(np.abs(np.linalg.eigvals(T)))
    return np.asarray(-np.sort(-lam, axis=-1))


def pass_band(params: Nominal, omega: ArrayLike, tol: float = 1e-7) -> BoolArray:
    """True where the ordered cell has a propagating wave (an eigenvalue with |lambda| = 1)."""
    ex = ordered_exponents(params, omega)
    return np.asarray(np.min(np.abs(ex), axis=-1) <= tol)


__all__ = ["CELL_PROPERTIES", "ChainGamma", "Distribution", "Nominal",
           "cell_matrices", "infinite_chain_gamma", "nominal_cell", "ordered_exponents",
           "pass_band"]
