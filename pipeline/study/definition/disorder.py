"""Disorder draws: multiplicative factors per realization, keyed by (root seed, point, realization).

Each property p of car (site) or coupler j becomes p_j (1 + delta_j) (docs/model.md); the
factor 1 + delta_j is what is drawn and stored. Realization r of grid point k draws from
``numpy.random.SeedSequence(seed, spawn_key=(k, r))`` alone, so a realization's draws do not
depend on the block it is computed in, on the worker, or on how often the run was
interrupted. Every distributed entry takes one uniform per element from that stream, in the
order of the study's ``disorder`` list, and maps it through its distribution's inverse CDF
(``ppf``, :mod:`pipeline.model.distributions`); the properties of one entry share the draw
(the paper's k_f and k_b). A sensitivity study (``[analyses.sensitivity]``) takes realization
r's uniforms from row r of its Saltelli design instead (:func:`design_uniforms`), the same
for every block, worker and interruption. Local entries draw nothing. A property's factor
also multiplies the factors of its model's ``linked_factors`` (a train's mass disorder scales
the yaw inertia J with it). Which fields are per car and per coupler, the model says.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.special import ndtr

from pipeline.codes import FloatArray
from pipeline.model import Model, Parameters, TrainBatch, model_of
from pipeline.model.distributions import HALF_ULP
from pipeline.stats.sobol import saltelli_uniforms
from pipeline.streams import stream
from pipeline.study.definition.config import (
    DistributedDisorder,
    LocalDisorder,
    Study,
)


def realization_rng(seed: int, point: int, realization: int) -> np.random.Generator:
    """The random stream of one realization: SeedSequence(seed, spawn_key=(point, r)).

    Parameters
    ----------
    seed : int
        The study's seed.
    point : int
        The grid point's flat index.
    realization : int
        The realization index (global, not within the block).

    Returns
    -------
    numpy.random.Generator
        A PCG64 generator; the same arguments always give the same stream, independent of the
        block size and of the order in which blocks run.
    """
    return stream(seed, (point, realization))


def n_elements(entry: DistributedDisorder | LocalDisorder, n_cars: int, model: Model[Any]
               ) -> int:
    """Elements an entry acts on: N - 1 couplers or N cars (sites) of the model.

    Parameters
    ----------
    entry : DistributedDisorder or LocalDisorder
        A ``[[disorder]]`` entry; its first property decides coupler or site.
    n_cars : int
        Sites of the model (cars of a train).
    model : Model
        The study's model.

    Returns
    -------
    int
        ``n_cars - 1`` for a coupler property, else ``n_cars``.
    """
    return n_cars - 1 if entry.properties[0] in model.coupler_properties else n_cars


def n_uniforms(study: Study) -> int:
    """Uniform draws per realization (one per element of each distributed entry).

    Parameters
    ----------
    study : Study
        A validated study (one grid point's).

    Returns
    -------
    int
        The sum of `n_elements` over its distributed entries (local entries draw nothing).
    """
    n, model = study.model.n_cars, study.model.model
    return sum(n_elements(e, n, model) for e in study.disorder
               if isinstance(e, DistributedDisorder))


def uniforms(seed: int, point: int, realizations: Sequence[int] | range, count: int
             ) -> FloatArray:
    """(B, count) uniforms in (0, 1), row b from realization ``realizations[b]``'s stream.

    Parameters
    ----------
    seed : int
        The study's seed.
    point : int
        The grid point's flat index.
    realizations : Sequence[int] or range
        The B realizations (global indices) of the block.
    count : int
        Draws per realization (`n_uniforms`).

    Returns
    -------
    FloatArray
        Shape (B, count); ``random() + HALF_ULP`` (2^-54), so never 0 (a ``ppf`` never sees 0).
    """
    out = np.empty((len(realizations), count))
    for b, r in enumerate(realizations):
        out[b] = realization_rng(seed, point, r).random(count) + HALF_ULP
    return out


#: the stream key of a sensitivity study's design scramble: (point, SOBOL_KEY, 0); its
#: bootstrap: (point, SOBOL_KEY, 1)
SOBOL_KEY = 2_000_000


@functools.lru_cache(maxsize=8)
def _design(seed: int, point: int, d: int, n_base: int) -> FloatArray:
    x = saltelli_uniforms(d, n_base, stream(seed, (point, SOBOL_KEY, 0)))
    x.setflags(write=False)
    return x


def design_uniforms(study: Study, seed: int, point: int,
                    realizations: Sequence[int] | range) -> FloatArray:
    """(B, n_uniforms) uniforms of a sensitivity study: rows ``realizations`` of its Saltelli
    design (:func:`pipeline.stats.sobol.saltelli_uniforms`, scrambled by the stream
    (point, :data:`SOBOL_KEY`, 0) of the study's seed).

    Parameters
    ----------
    study : Study
        A study with ``[analyses.sensitivity]``.
    seed, point : int
        The study's seed and the grid point's flat index.
    realizations : sequence of int
        Rows of the design.

    Returns
    -------
    FloatArray
    """
    sens = study.analyses.sensitivity
    assert sens is not None
    x = _design(int(seed), int(point), n_uniforms(study), sens.base_samples)
    return np.array(x[np.asarray(list(realizations), dtype=np.intp)])


def normal_uniforms(z: FloatArray) -> FloatArray:
    """Phi(z), kept inside (0, 1) so that every inverse CDF stays finite.

    Parameters
    ----------
    z : ndarray
        Standard-normal coordinates.

    Returns
    -------
    ndarray
        Uniforms in [HALF_ULP, 1 - HALF_ULP].
    """
    u = ndtr(np.asarray(z, dtype=float))
    return np.asarray(np.clip(u, HALF_ULP, 1.0 - HALF_ULP))


def draw_factors(study: Study, base: Parameters, seed: int, point: int,
                 realizations: Sequence[int] | range, fields: Sequence[str], *,
                 normal: FloatArray | None = None) -> dict[str, FloatArray]:
    """Multiplicative factors (B, N) or (B, N - 1) for every field in ``fields``.

    Fields without disorder at this point get factors of exactly 1.

    Parameters
    ----------
    study : Study
        The grid point's study.
    base : Parameters
        Its ordered model.
    seed, point : int
        The study's seed and the grid point's flat index.
    realizations : sequence of int
        Realization indices (their streams).
    fields : sequence of str
        The fields whose factors are returned.
    normal : ndarray, shape (B, n_uniforms), optional
        Standard-normal coordinates z of each realization (a rare-event study's samples):
        the uniforms are then Phi(z) instead of the realization streams' draws. Without it a
        sensitivity study's uniforms are its design's rows (:func:`design_uniforms`).

    Returns
    -------
    dict
        field -> (B, N) or (B, N - 1) factors.
    """
    model = model_of(base)
    n_cars = base.n_sites
    B = len(realizations)
    factors: dict[str, FloatArray] = {
        f: np.ones((B, n_cars - 1 if f in model.coupler_fields else n_cars)) for f in fields
    }
    if normal is not None:
        U = normal_uniforms(normal)
    elif study.analyses.sensitivity is not None:
        U = design_uniforms(study, seed, point, realizations)
    else:
        U = uniforms(seed, point, realizations, n_uniforms(study))
    col = 0
    for entry in study.disorder:
        if isinstance(entry, DistributedDisorder):
            n = n_elements(entry, n_cars, model)
            factor = 1.0 + entry.distribution.ppf(U[:, col:col + n])
            col += n
            for prop in entry.properties:
                factors[prop] *= factor
        else:
            j = entry.index
            for prop in entry.properties:
                if entry.factor is not None:
                    f = float(entry.factor)
                else:
                    assert entry.value is not None
                    nominal = float(np.asarray(getattr(base, prop))[j])
                    f = 1.0 if nominal == 0 else float(entry.value) / nominal
                factors[prop][:, j] *= f
    for prop, linked in model.linked_factors.items():  # a train's mass disorder scales J
        for name in linked:
            if prop in factors and name in factors:
                factors[name] *= factors[prop]
    for name, arr in factors.items():
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"disorder: factor of {name} outside [0, inf)")  # guarded upstream
    return factors


def disordered_batch(base: Parameters, factors: dict[str, FloatArray], size: int
                     ) -> TrainBatch[Parameters]:
    """The B disordered models: every per-site/per-coupler field, nominal times its factor.

    Parameters
    ----------
    base : Parameters
        The ordered model.
    factors : dict
        field -> (B, N) or (B, N - 1) factors (missing fields: 1).
    size : int
        B.

    Returns
    -------
    TrainBatch
        The batch (scalars and options from ``base``).
    """
    arrays: dict[str, FloatArray] = {}
    for name in base.SITE_FIELDS + base.COUPLER_FIELDS:
        nominal = np.asarray(getattr(base, name), dtype=float)
        arr = np.array(np.broadcast_to(nominal, (size, nominal.size)))
        if name in factors:
            arr *= factors[name]
        arrays[name] = arr
    return TrainBatch(base, arrays)


def disordered_member(base: Parameters, factors: dict[str, FloatArray]) -> Parameters:
    """One disordered model from its factors, by :func:`disordered_batch` (so to the bit the
    member the kernel computed).

    Parameters
    ----------
    base : Parameters
        The ordered model.
    factors : dict
        field -> (N,) or (1, N) factors (missing fields: 1).

    Returns
    -------
    Parameters
        The disordered model, validated (``base``'s dataclass).
    """
    rows = {k: np.reshape(np.asarray(v, dtype=float), (1, -1)) for k, v in factors.items()}
    return disordered_batch(base, rows, 1).member(0)


def member_parameters(study: Study, base: Parameters, seed: int, point: int,
                      realization: int) -> Parameters:
    """The validated parameters of one realization (to recompute it from a store).

    Parameters
    ----------
    study : Study
        The grid point's study.
    base : Parameters
        Its ordered model.
    seed, point, realization : int
        The realization's stream key.

    Returns
    -------
    Parameters
        The disordered model (``base``'s dataclass).
    """
    fields = base.SITE_FIELDS + base.COUPLER_FIELDS
    return disordered_member(base, draw_factors(study, base, seed, point, [realization], fields))


__all__ = [
    "SOBOL_KEY",
    "design_uniforms",
    "disordered_batch",
    "disordered_member",
    "draw_factors",
    "member_parameters",
    "n_elements",
    "n_uniforms",
    "normal_uniforms",
    "realization_rng",
    "uniforms",
]
