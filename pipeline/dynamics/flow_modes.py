"""Mode shapes with flow: the displacement part of tracked first-order eigenvectors at a speed u
(the paper's Figs 14, 16 and 18 show them beside the u = 0 shapes)."""

from __future__ import annotations

import math

import numpy as np

from pipeline.codes import FloatArray
from pipeline.dynamics.stability import eigenvalue_loci
from pipeline.model.base import Parameters, TrainBatch
from pipeline.model.registry import model_of


def mode_shapes_at_speed(params: Parameters, u: float, n_modes: int = 3, *,
                         du: float = 0.05) -> tuple[FloatArray, FloatArray]:
    """Site displacements (n_modes, N, 2) of modes 1..n_modes at flow speed ``u`` (a train: its
    car-end displacements), and their eigenvalues' imaginary parts (n_modes,).

    Modes are followed from u = 0 (rank by frequency there) along a grid of step <= ``du`` by
    the tracker of :mod:`pipeline.dynamics.stability`; the branch with Im lambda >= 0 at u = 0
    is used.
    The complex eigenvector's displacement part is rotated so that its largest component is
    real and positive, then its real part is taken (the shape at the instant of peak motion)
    and scaled to a peak end displacement of 1.

    Parameters
    ----------
    params
        One train.
    u
        Flow speed (finite, >= 0).
    n_modes
        Number of modes, from mode 1.
    du
        Largest step of the tracking grid from 0 to u.

    Returns
    -------
    (ndarray, ndarray)
        Car-end displacements (n_modes, N, 2) and Im lambda (n_modes,) at u.
    """
    if not (math.isfinite(u) and u >= 0):
        raise ValueError(f"u: must be a finite speed >= 0, got {u!r}")
    batch = TrainBatch.from_parameters(params)
    model = model_of(params)
    parts, T = model.solver_parts(batch)
    n_steps = max(int(math.ceil(u / du)), 1)
    grid = np.linspace(0.0, u, n_steps + 1)
    br = eigenvalue_loci(parts, grid, keep_vectors=True)
    assert br.vectors is not None
    n = parts.n
    shapes = np.empty((n if T is None else T.shape[-2], n_modes))
    freq = np.empty(n_modes)
    for k in range(n_modes):
        cols = np.flatnonzero((br.mode == k + 1) & (br.sign == 1))
        b = int(cols[0])
        z = br.vectors[-1, :n, b]
        q = z if T is None else T[0] @ z if T.ndim == 3 else T @ z
        peak = q[np.argmax(np.abs(q))]
        shapes[:, k] = np.real(q * np.conj(peak) / abs(peak))
        freq[k] = float(br.eigenvalues[-1, b].imag)
    ends = model.site_map(batch)(shapes[None])[0]
    ends = ends / np.max(np.abs(ends), axis=(-1, -2), keepdims=True)
    return np.asarray(ends), freq


__all__ = ["mode_shapes_at_speed"]
