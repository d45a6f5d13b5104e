"""Localization factor gamma(omega) of an infinite disordered chain (a Lyapunov exponent).

The nominal cell comes from a uniform ordered model (the paper's train, or any model that
declares a :class:`~pipeline.model.TransferCell`); each cell then carries independent relative
perturbations p_j = p (1 + delta_j) of the properties named in the disorder spec. The train's
cell (:class:`pipeline.model.train_cell.TrainCell`) takes

    ``mass``     m (structural mass) and with it J (docs/model.md: mass disorder scales J); the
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
from typing import Never

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import BoolArray, FloatArray
from pipeline.localization.lyapunov import LyapunovAccumulator
from pipeline.model.base import Parameters, TransferCell
from pipeline.model.distributions import Distribution
from pipeline.model.registry import model_of
from pipeline.model.train_cell import TRAIN_CELL
from pipeline.streams import stream

#: The train cell's disorder names (:class:`pipeline.model.train_cell.TrainCell`).
CELL_PROPERTIES: tuple[str, ...] = TRAIN_CELL.properties

#: Matrices per chunk fed to the accumulator (bounds memory at ~17 MB for 4 x 4).
_CHUNK_MATRICES = 1 << 17


@dataclass(frozen=True)
class ChainGamma:
    """gamma(omega) of the infinite chain with its spread over chains.

    ``gamma`` (n_freq,): smallest positive exponent per cell (natural log, amplitude), taken as
    (lambda_{d/2} - lambda_{d/2+1}) / 2 of the descending spectrum of the d x d cell (the +-
    pair closest to zero; the train's d = 4: (lambda_2 - lambda_3) / 2);
    ``gamma_err`` its standard error, std over chains / sqrt(n_chains) (NaN for one chain);
    ``exponents`` (n_freq, n_chains, d) every chain's full spectrum.
    """

    omega: FloatArray
    gamma: FloatArray
    gamma_err: FloatArray
    exponents: FloatArray
    n_cells: int
    burn_in: int


def nominal_cell(params: Parameters) -> dict[str, float]:
    """The nominal cell of a uniform ordered model (a train: car 1 and coupler 1, with beta and
    rigid_joints), checking all cells are equal.

    Parameters
    ----------
    params : Parameters
        An ordered model whose model declares a transfer cell.

    Returns
    -------
    dict
        The cell's nominal values (:meth:`pipeline.model.TransferCell.nominal`).
    """
    return model_of(params).cell.nominal(params)


#: A uniform ordered model, or a train's nominal-cell mapping (the keys of
#: :func:`nominal_cell`; ``rigid_joints`` optional).
Nominal = Parameters | Mapping[str, float]


def _resolve_cell(params: Nominal) -> tuple[TransferCell[Never], dict[str, float]]:
    """(cell, nominal values) from a uniform ordered model or a train's nominal-cell mapping
    (the cell of any model: its parameter type is not needed past here)."""
    if isinstance(params, Mapping):
        return TRAIN_CELL, TRAIN_CELL.from_mapping(params)
    cell = model_of(params).cell
    return cell, cell.nominal(params)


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

    ``params``: a uniform ordered model, or a train's nominal-cell mapping (the keys of
    :func:`nominal_cell`, ``rigid_joints`` optional). ``factors``: property name -> 1 + delta,
    arrays of one common shape S (missing = 1); ``omega`` (F,) -> ``(F, *S, d, d)``.

    Parameters
    ----------
    params : Parameters or Mapping[str, float]
        The ordered model (or the nominal-cell mapping) giving the nominal cell.
    omega : ArrayLike
        Angular frequencies (dimensionless), flattened to (F,).
    factors : Mapping[str, FloatArray]
        Property name -> factor 1 + delta, all of one shape S (broadcast); properties missing
        here keep their nominal value.

    Returns
    -------
    FloatArray
        Cell matrices, shape ``(F, *S, d, d)``, d the cell's dimension (4 for the trains, 2 for the
        mono-coupled chain).

    Raises
    ------
    ValueError
        If ``params`` has no transfer cell or is not uniform (from the cell resolution).
    """
    cell, nominal = _resolve_cell(params)
    shape = np.broadcast_shapes(*(np.shape(f) for f in factors.values())) if factors else ()
    one = np.ones(shape)
    full = {name: np.asarray(factors.get(name, one)) for name in cell.properties}
    w = np.asarray(omega, dtype=float).reshape((-1,) + (1,) * len(shape))
    return cell.matrices(nominal, w, full)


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
    """Localization factor gamma(omega) of the infinite chain with per-cell disorder, u = 0.

    ``params``: a uniform ordered model giving the nominal cell (e.g.
    ``TrainParameters.paper("LTB")``; ``rigid_joints`` selects the exact LEB joint), or a
    train's nominal-cell mapping (see :func:`cell_matrices`). ``omega`` scalar or (n_freq,).
    ``disorder``: property -> relative perturbation, any member of
    :mod:`pipeline.model.distributions` (the cell's ``properties``, for the train in the module
    docstring; ``{}`` gives the ordered chain; draws that make a factor negative are refused).
    Each of ``n_chains``
    independent chains runs ``burn_in`` (default n_cells // 10) cells to align the QR frame
    with the Oseledets directions, then ``n_cells`` accumulated cells; pick
    burn_in >> 1 / gamma and n_cells * n_chains >> 1 / gamma (spread ~ sqrt(gamma / n) per
    chain in weak disorder).

    Parameters
    ----------
    params : Parameters or Mapping[str, float]
        The nominal cell's model or mapping.
    omega : ArrayLike
        Angular frequencies (dimensionless), scalar or (n_freq,).
    disorder : Mapping[str, Distribution]
        Property -> distribution of delta, drawn independently per cell.
    n_cells : int, default 20_000
        Cells accumulated per chain after the burn-in.
    n_chains : int, default 8
        Independent chains (their spread gives ``gamma_err``).
    burn_in : int or None, default None
        Cells run before accumulating; None means ``n_cells // 10``.
    seed : int, default 0
        Seed of the ``SeedSequence`` spawning one generator per chain and property.

    Returns
    -------
    ChainGamma
        ``omega`` (n_freq,), ``gamma`` and ``gamma_err`` (n_freq,), ``exponents``
        (n_freq, n_chains, d), ``n_cells`` and ``burn_in``.

    Raises
    ------
    ValueError
        For an unknown property in ``disorder``, a distribution that can make a factor
        negative, ``n_cells`` or ``n_chains`` < 1, ``burn_in`` < 0, ``omega`` of more than one
        dimension, or a model without a uniform transfer cell.
    """
    cell, _ = _resolve_cell(params)  # validate before drawing
    names = cell.properties
    unknown = set(disorder) - set(names)
    if unknown:
        raise ValueError(
            f"disorder: unknown properties {sorted(unknown)}; allowed {list(names)}"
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
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if w.ndim != 1:
        raise ValueError(f"omega: expected a scalar or 1-D array, got shape {w.shape}")
    rngs = {  # SeedSequence(seed).spawn(k)[j] is the stream (seed, (j,))
        name: [stream(seed, (c * len(names) + i,)) for c in range(n_chains)]
        for i, name in enumerate(names) if name in disorder
    }
    d = cell.dim
    acc = LyapunovAccumulator((w.size, n_chains), d, burn_in=burn)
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
            T = np.broadcast_to(T0[:, None, None], (w.size, n_chains, n, d, d))
        acc.update(T)
        done += n
    ex = acc.exponents()
    g = 0.5 * (ex[..., d // 2 - 1] - ex[..., d // 2])
    err = g.std(axis=-1, ddof=1) / np.sqrt(n_chains) if n_chains > 1 else np.full(w.size, np.nan)
    return ChainGamma(w, g.mean(axis=-1), np.asarray(err), ex, n_cells, burn)


def ordered_exponents(params: Nominal, omega: ArrayLike) -> FloatArray:
    """Exact exponents of the ordered chain, ln |eigenvalues of T(omega)| descending,
    (...) -> (..., d). gamma of the ordered chain is the d/2-th (0 in a pass band).

    Parameters
    ----------
    params : Parameters or Mapping[str, float]
        The ordered model or nominal-cell mapping.
    omega : ArrayLike
        Angular frequencies (dimensionless), shape (...).

    Returns
    -------
    FloatArray
        ln |eigenvalues| of the ordered cell, descending, shape (..., d); come in +- pairs.
    """
    w = np.asarray(omega, dtype=float)
    T = cell_matrices(params, w.reshape(-1), {})
    T = T.reshape(w.shape + T.shape[-2:])
    lam = np.log(np.abs(np.linalg.eigvals(T)))
    return np.asarray(-np.sort(-lam, axis=-1))


def pass_band(params: Nominal, omega: ArrayLike, tol: float = 1e-7) -> BoolArray:
    """True where the ordered cell has a propagating wave (an eigenvalue with |lambda| = 1).

    Parameters
    ----------
    params : Parameters or Mapping[str, float]
        The ordered model or nominal-cell mapping.
    omega : ArrayLike
        Angular frequencies (dimensionless), shape (...).
    tol : float, default 1e-7
        Largest |ln |lambda|| counted as |lambda| = 1.

    Returns
    -------
    BoolArray
        Shape (...): True inside a pass band.
    """
    ex = ordered_exponents(params, omega)
    return np.asarray(np.min(np.abs(ex), axis=-1) <= tol)


__all__ = ["CELL_PROPERTIES", "ChainGamma", "Distribution", "Nominal",
           "cell_matrices", "infinite_chain_gamma", "nominal_cell", "ordered_exponents",
           "pass_band"]
