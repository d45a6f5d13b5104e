"""The random streams of the rare-event samplers: one generator per spawn key."""

from __future__ import annotations

import numpy as np

__all__ = ["spawn_rng"]


def spawn_rng(seed: int, key: tuple[int, ...]) -> np.random.Generator:
    """The generator ``Generator(PCG64(SeedSequence(seed, spawn_key=key)))`` of one stream.

    Parameters
    ----------
    seed : int
        The study seed.
    key : tuple of int
        The stream's spawn key (prefix included).

    Returns
    -------
    numpy.random.Generator
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))
