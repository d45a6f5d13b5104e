"""Mode shapes with flow: the displacement part of tracked first-order eigenvectors at a speed u
(the paper's Figs 14, 16 and 18 show them beside the u = 0 shapes).

Two ways to follow modes 1..n from u = 0: the dense tracker of every branch on a grid
(:func:`pipeline.dynamics.stability.eigenvalue_loci`, O(N^3) per step), or, for long trains,
the banded continuation of those n branches alone (the lowest modes at u = 0 from
:func:`pipeline.dynamics.modal_analysis` by its banded method, then
:meth:`pipeline.dynamics.banded_eig.BandedQuadratic.continue_to`, O(N) per step). A length
sweep's 512-car LEB train took minutes per train the dense way.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.codes import FloatArray
from pipeline.dynamics.banded_eig import BandedQuadratic
from pipeline.dynamics.modal import DENSE_MAX_DOF, modal_analysis
from pipeline.dynamics.stability import track_parts
from pipeline.dynamics.system import System, Trains
from pipeline.model.banded import expand_joints


def mode_shapes_at_speed(train: Trains, u: float, n_modes: int = 3, *,
                         du: float = 0.05, method: str = "auto"
                         ) -> tuple[FloatArray, FloatArray]:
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
    train
        One train (or a system of one).
    u
        Flow speed (finite, >= 0).
    n_modes
        Number of modes, from mode 1.
    du
        Largest step of the tracking grid from 0 to u (dense).
    method
        "dense", "banded" (trains only: the n_modes branches continued alone; any branch the
        continuation cannot tell falls back to dense) or "auto": banded for trains above
        ``DENSE_MAX_DOF`` solver DOFs, like the modal analysis.

    Returns
    -------
    (ndarray, ndarray)
        Car-end displacements (n_modes, N, 2) and Im lambda (n_modes,) at u.
    """
    if not (math.isfinite(u) and u >= 0):
        raise ValueError(f"u: must be a finite speed >= 0, got {u!r}")
    if method not in ("auto", "dense", "banded"):
        raise ValueError(f"method: must be 'auto', 'dense' or 'banded', got {method!r}")
    system = System.of(train)
    sites = system.sites
    if system.size != 1 or sites is None:
        raise ValueError("mode_shapes_at_speed: one train (of a model with sites)")
    if system.banded is not None and method != "dense":
        if method == "banded" or system.n_dof > DENSE_MAX_DOF:
            with np.errstate(invalid="ignore", divide="ignore"):  # a lost branch: NaN, None
                got = _banded_shapes(system, u, n_modes)
            if got is not None:
                shapes, freq = got
                ends = sites(shapes[None])[0]
                ends = ends / np.max(np.abs(ends), axis=(-1, -2), keepdims=True)
                return np.asarray(ends), freq
    parts, T = system.parts, system.T
    n_steps = max(int(math.ceil(u / du)), 1)
    grid = np.linspace(0.0, u, n_steps + 1)
    br = track_parts(parts, grid, keep_vectors=True)
    assert br.vectors is not None
    n = parts.n
    shapes = np.empty((n if T is None else T.shape[-2], n_modes))
    freq = np.empty(n_modes)
    for k in range(n_modes):
        cols = np.flatnonzero((br.mode == k + 1) & (br.sign == 1))
        b = int(cols[0])
        z = br.vectors[-1, :n, b]
        q = z if T is None else T[0] @ z if T.ndim == 3 else T @ z
        shapes[:, k] = _peak_real(q)
        freq[k] = float(br.eigenvalues[-1, b].imag)
    ends = sites(shapes[None])[0]
    ends = ends / np.max(np.abs(ends), axis=(-1, -2), keepdims=True)
    return np.asarray(ends), freq


def _peak_real(q: np.ndarray) -> FloatArray:
    """The real part of q rotated so that its largest component is real and positive."""
    peak = q[np.argmax(np.abs(q))]
    return np.real(q * np.conj(peak) / abs(peak))


def _banded_shapes(system: System, u: float, n_modes: int
                   ) -> tuple[FloatArray, FloatArray] | None:
    """Car-DOF shapes (2N, n_modes) and Im lambda of modes 1..n_modes at u by banded
    continuation from u = 0; None if a branch is lost (the caller tracks densely)."""
    bp = system.banded
    assert bp is not None
    rest = modal_analysis(system, n_modes, method="banded")
    assert rest.reduced is not None
    bq = BandedQuadratic(bp, 0)
    hl = system.site_arrays("half_length")
    shapes = np.empty((2 * hl.shape[-1], n_modes))
    freq = np.empty(n_modes)
    for k in range(n_modes):
        start = bq.pair(1j * float(rest.omega[k]), rest.reduced[:, k].astype(complex), 0.0)
        if start.iterations >= 30:
            return None
        pr = bq.continue_to(start, u)
        if pr is None:
            return None
        z = expand_joints(pr.x[None, :, None], hl)[0, :, 0] if bp.joints else pr.x
        shapes[:, k] = _peak_real(z)
        freq[k] = abs(pr.lam.imag)
    return shapes, freq


__all__ = ["mode_shapes_at_speed"]
