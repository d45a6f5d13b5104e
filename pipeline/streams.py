"""Every random generator of the package is made here, from a seed and a named path of keys.

A stream is ``Generator(PCG64(SeedSequence(seed, spawn_key=key)))``: the same seed and key
always give the same numbers, whatever else is drawn, on whichever worker, in whatever order.
The paths in use (each a tuple of non-negative integers under its seed):

=======================  =========================  ===========================================
what                     seed                       key
=======================  =========================  ===========================================
a realization's disorder the study's                (point, realization)
subset simulation        the study's                (*prefix, level, chain, step)
the importance stage     the study's                (*prefix, 10^6, 0, 0) prior draws;
                                                    (*prefix, 10^6, 1, b) rejection batch b
a sensitivity design     the study's                (point, 2 x 10^6, 0) the scramble;
                                                    (point, 2 x 10^6, 1) the bootstrap
an infinite chain        the chain study's          (chain x properties + property,)
=======================  =========================  ===========================================

Three computations need numbers that are fixed rather than random (a generic start vector, a
generic frame, the resampling of a bootstrap interval): they take a generator argument whose
default is a fixed stream of :data:`FIXED`, so that a result never depends on a hidden global
state. Nothing else in the package makes a generator (``tests/test_architecture.py`` checks
it), and no other module holds a seed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

#: The fixed streams of deterministic numerics: name -> seed (key ()), and what uses them.
FIXED: Mapping[str, int] = {
    # the shift-invert Lanczos start vector of the banded modal method (reproducible modes)
    "lanczos_start": 20261214,
    # the generic orthonormal start frame of the Lyapunov-exponent QR iteration
    "lyapunov_frame": 20100101,
    # the resampling of the bootstrap (BCa) confidence intervals of the report's statistics
    "bootstrap": 20100101,
}


def stream(seed: int, key: Sequence[int] = ()) -> np.random.Generator:
    """The generator of one stream: ``Generator(PCG64(SeedSequence(seed, spawn_key=key)))``.

    Parameters
    ----------
    seed : int
        The seed (a study's ``seed``), >= 0.
    key : sequence of int
        The stream's path (module docstring).

    Returns
    -------
    numpy.random.Generator
    """
    ss = np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))
    return np.random.Generator(np.random.PCG64(ss))


def fixed(name: str) -> np.random.Generator:
    """A fresh generator of the fixed stream ``name`` (:data:`FIXED`).

    Parameters
    ----------
    name : str
        A key of :data:`FIXED`.

    Returns
    -------
    numpy.random.Generator
    """
    return stream(FIXED[name])


def choice(seed: int | None) -> np.random.Generator:
    """The generator of a choice that need not be reproducible unless asked (which stored
    realizations ``pipeline verify`` recomputes): from ``seed``, or fresh OS entropy.

    Parameters
    ----------
    seed : int or None
        A seed, or None for OS entropy.

    Returns
    -------
    numpy.random.Generator
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


__all__ = ["FIXED", "choice", "fixed", "stream"]
