"""Where the search starts: the slots at u = 0, and the divergence speeds that end it.

At u = 0 without dampers the modes come from the symmetric problem K0 phi = w^2 M phi
(:func:`modal_start`, lambda = i w); with dampers from a first-order solve, numbered as
:func:`pipeline.dynamics.tracking.label_modes` does (:func:`label_start`). Divergence (a real
eigenvalue through 0) is exactly the roots of det K(u) = 0: u^2 = -1 / nu for the real negative
eigenvalues nu of K0^-1 K2, one small solve (:func:`divergence_speeds`).
"""

from __future__ import annotations

import numpy as np

from pipeline.codes import BoolArray, FloatArray
from pipeline.dynamics.eigensolve import REL_NOISE, Candidates
from pipeline.dynamics.modal.dense import symmetric_modes
from pipeline.dynamics.search.points import Cand, Point, cands
from pipeline.dynamics.tracking import label_modes
from pipeline.model.matrices import MatrixParts


def label_start(cd: Cand) -> tuple[Point, bool]:
    """Slots at u = 0 from a first-order solve (dampers present): label_modes' numbering.

    Parameters
    ----------
    cd
        The candidates of the solve at u = 0.

    Returns
    -------
    (Point, bool)
        The start point, and False if the labelling did not give every mode a candidate
        (the slots are then the first candidates, and the search is flagged degenerate).
    """
    lam = cd.lam
    mode, sign = label_modes(np.concatenate([lam, np.conj(lam[~cd.real])]))
    n = int(mode.max()) if mode.size else 0
    sel = np.full(n, -1, dtype=np.intp)
    for idx in range(lam.size):
        if sign[idx] == 1 and mode[idx] > 0:
            sel[mode[idx] - 1] = idx
    ok = bool((sel >= 0).all())
    if not ok:
        sel = np.arange(min(n, lam.size), dtype=np.intp)
    return Point(cd, sel, None), ok


#: a mode at u = 0 is trusted when its w^2 exceeds its rounding level this many times (the
#: study guards' CONDITION_MAX: an estimated relative error of w^2 up to 1e-3)
START_CONDITION_MAX = 1e-3


def start_trusted(M: FloatArray, K0: FloatArray, w2: FloatArray, phi: FloatArray) -> BoolArray:
    """Members whose every mode at u = 0 stands clear of rounding: no rigid-body mode.

    The rounding level of a computed w^2 is eps ||K0|| ||phi|| / ||M phi|| (the floor of the
    residual of a backward-stable solve, as :func:`pipeline.study.running.guards.modal_flags`
    estimates it); a rigid-body mode's w^2 lies at that level (either sign), a genuine mode far
    above it. A member is trusted when every w^2 > 0 exceeds its level 1 / START_CONDITION_MAX
    times. Scale-aware, unlike a fixed ratio w^2_min / w^2_max: the paper's LEB penalty form
    (k_eta ~ 2.8e9, w^2_min / w^2_max = 7.1e-13) is 7e3 times above its level; a free-free
    train's rigid-body modes are within a few times of theirs.

    Parameters
    ----------
    M, K0
        (B, n, n) mass and stiffness at u = 0.
    w2, phi
        (B, n) the eigenvalues w^2 and (B, n, n) the M-normalised modes (columns).

    Returns
    -------
    ndarray
        (B,) True where every mode is trusted.
    """
    eps = np.finfo(float).eps
    nK = np.linalg.norm(K0, axis=(-2, -1))[:, None]
    ratio = np.linalg.norm(M @ phi, axis=-2) / np.linalg.norm(phi, axis=-2)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.all(w2 * ratio * START_CONDITION_MAX > eps * nK, axis=-1))


def modal_start(parts: MatrixParts) -> tuple[list[Point | None], BoolArray]:
    """u = 0 from the symmetric problem K0 phi = w^2 M phi where there are no dampers.

    lambda = i w and d lambda/du = -phi^T C1 phi / 2 (phi M-normalised; C1's skew part drops).
    A diagonal M (the unconstrained form) is scaled out directly before ``eigh``.

    Parameters
    ----------
    parts
        The batch's matrix parts, (B, n, n) each.

    Returns
    -------
    (list, ndarray)
        Per member the start point (None where there are dampers: :func:`label_start` after a
        first-order solve), and (B,) True where K0 has a rigid-body mode, is not positive
        definite or is too ill-conditioned for a mode to be told from one
        (:func:`start_trusted`; degenerate).
    """
    B, n = parts.M.shape[0], parts.n
    undamped = ~np.any(parts.C0 != 0, axis=(1, 2))
    starts: list[Point | None] = [None] * B
    bad = np.zeros(B, dtype=bool)
    ids = np.flatnonzero(undamped)
    if ids.size == 0:
        return starts, bad
    if ids.size == B:
        M, K0, C1 = parts.M, parts.K0, parts.C1
    else:
        M, K0, C1 = parts.M[ids], parts.K0[ids], parts.C1[ids]
    dm = np.diagonal(M, axis1=1, axis2=2)
    if np.array_equal(M, dm[:, :, None] * np.eye(n)) and np.all(dm > 0):
        s = 1 / np.sqrt(dm)
        A = s[:, :, None] * K0
        A *= s[:, None, :]
        S = A + np.swapaxes(A, 1, 2)
        S *= 0.5
        w2, phi = np.linalg.eigh(S)
        phi *= s[:, :, None]
    else:
        w2, phi = symmetric_modes(M, K0)
    d = -0.5 * np.einsum("bji,bji->bi", phi, C1 @ phi)
    good = start_trusted(M, K0, w2, phi)
    bad[ids[~good]] = True
    g = np.flatnonzero(good)
    ld = np.empty((g.size, 2, n), dtype=complex)  # lambda = i w and d lambda/du per member
    ld[:, 0] = 1j * np.sqrt(w2[g])
    ld[:, 1] = d[g]
    fl = REL_NOISE * np.abs(ld[:, 0]) + 1e-15
    real = np.zeros(n, dtype=bool)
    sel = np.arange(n, dtype=np.intp)
    cds = cands([Candidates(0.0, ld[r, 0], ld[r, 1], real, ld=ld[r], fl=fl[r])
                 for r in range(g.size)])
    for cd, k in zip(cds, g.tolist(), strict=True):
        starts[int(ids[k])] = Point(cd, sel, None)
    return starts, bad


def divergence_speeds(parts: MatrixParts, u_max: float) -> FloatArray:
    """Lowest u in (0, u_max] with det K(u) = 0 per member (inf if none).

    det(K0 + s K2) = det K0 prod(1 + s nu) over the eigenvalues nu of K0^-1 K2; only K2's
    nonzero columns matter, so the solve is on that (usually N x N) block.

    Parameters
    ----------
    parts
        The batch's matrix parts, (B, n, n) each.
    u_max
        Highest speed of interest.

    Returns
    -------
    ndarray
        (B,) the divergence speed of each member, inf if none in (0, u_max].
    """
    cols = np.flatnonzero(np.any(parts.K2 != 0, axis=(0, 1)))
    out = np.full(parts.M.shape[0], np.inf)
    if cols.size == 0:
        return out
    try:
        X = np.linalg.solve(parts.K0, parts.K2[:, :, cols])[:, cols, :]
    except np.linalg.LinAlgError:  # a member with singular K0 (flagged elsewhere)
        X = np.zeros((out.size, cols.size, cols.size))
        for i in range(out.size):
            try:
                X[i] = np.linalg.solve(parts.K0[i], parts.K2[i][:, cols])[cols]
            except np.linalg.LinAlgError:
                pass
    nu = np.linalg.eigvals(X)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where((nu.imag == 0) & (nu.real < 0), -1.0 / nu.real, np.inf)
    s = np.where(s <= u_max**2, s, np.inf)
    return np.asarray(np.sqrt(np.min(s, axis=1)))


__all__ = ["divergence_speeds", "label_start", "modal_start", "start_trusted",
           "START_CONDITION_MAX"]
