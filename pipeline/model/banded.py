"""Banded assembly of M, C0, C1, K0, K2 in O(N) time and memory, batched over realizations.

The same parts as :func:`pipeline.model.matrices.assemble` (docs/model.md), from the same
per-car and per-coupler arrays, without ever forming an n x n array. Every element (support,
coupler, fluid term, nose, tail) touches the DOFs of one car or of two neighbouring cars, so in
the DOF order (y_1, alpha_1, ..., y_N, alpha_N) every part has bandwidth 3, and after the
rigid-joint reduction q = T w (joint displacements w_1..w_{N+1}) bandwidth 2.

Storage is LAPACK's general band form with kl = ku = p for every part:
``ab[..., p + i - j, j] = A[i, j]``, shape (B, 2p + 1, n). The element contributions are
generated as triplets (row, column, value) whose pattern is shared by all realizations, and
summed into the band by one sparse scatter (``BandPattern``), so a batch costs one matrix
product per part. :meth:`BandedParts.dense` gives :class:`~pipeline.model.matrices.MatrixParts`
back (tests, small N), :meth:`BandedParts.sparse` one member as ``scipy.sparse``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pipeline.codes import IntArray
from pipeline.model.matrices import MatrixParts, TrainBatch
from pipeline.model.parameters import FloatArray, TrainParameters

PARTS = ("M", "C0", "C1", "K0", "K2")
FULL_BANDWIDTH = 3  # (y_j, alpha_j) couple to (y_{j+1}, alpha_{j+1}) at most
JOINT_BANDWIDTH = 2  # car j spans joints j, j + 1; a coupler spans cars j, j + 1

# triplets of one part: rows (k,), cols (k,), values (B, k)
Triplets = tuple[np.ndarray, np.ndarray, FloatArray]
# a piece of one part (element triplets before :func:`_cat` joins them): rows, cols (index
# arrays or lists of k), values (B, k)
Piece = tuple[IntArray | list[int], IntArray | list[int], FloatArray]


@dataclass(frozen=True)
class BandedParts:
    """``M``, ``C(u) = C0 + u C1``, ``K(u) = K0 + u^2 K2`` in general band storage.

    Each part is (B, 2p + 1, n) with ``ab[b, p + i - j, j] = A_b[i, j]``. ``joints``: the parts
    are the rigid-joint reduced ones (n = N + 1 joint DOFs) rather than the 2N car DOFs.
    """

    M: FloatArray
    C0: FloatArray
    C1: FloatArray
    K0: FloatArray
    K2: FloatArray
    p: int
    joints: bool = False

    @property
    def n(self) -> int:
        return int(self.M.shape[-1])

    @property
    def size(self) -> int:
        return int(self.M.shape[0])

    def part(self, name: str) -> FloatArray:
        """The band array of one part by name ("M", "C0", "C1", "K0", "K2")."""
        arr: FloatArray = getattr(self, name)
        return arr

    def dense(self) -> MatrixParts:
        """The same parts as dense (B, n, n) arrays (for tests and small N)."""
        return MatrixParts(*(band_to_dense(self.part(k), self.p) for k in PARTS))

    def sparse(self, name: str, b: int = 0) -> sp.csc_matrix:
        """Member b's part ``name`` as a CSC matrix."""
        return band_to_sparse(self.part(name)[b], self.p)

    def at(self, u: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Band arrays of (M, C(u), K(u)) at one speed, each (B, 2p + 1, n)."""
        return self.M, self.C0 + u * self.C1, self.K0 + u * u * self.K2

    def member(self, b: int) -> BandedParts:
        """Member b alone (batch size 1, views)."""
        return BandedParts(self.M[b:b + 1], self.C0[b:b + 1], self.C1[b:b + 1],
                           self.K0[b:b + 1], self.K2[b:b + 1], p=self.p, joints=self.joints)


def band_to_dense(ab: FloatArray, p: int) -> FloatArray:
    """Dense (..., n, n) matrices from band arrays (..., 2p + 1, n) (ku = kl = p).

    Parameters
    ----------
    ab
        Band arrays, ``ab[..., p + i - j, j] = A[..., i, j]``.
    p
        The bandwidth.

    Returns
    -------
    ndarray
        The dense matrices.
    """
    n = ab.shape[-1]
    out = np.zeros(ab.shape[:-2] + (n, n))
    j = np.arange(n)
    for r in range(2 * p + 1):
        i = j + r - p
        ok = (i >= 0) & (i < n)
        out[..., i[ok], j[ok]] = ab[..., r, j[ok]]
    return out


def band_to_sparse(ab: FloatArray, p: int) -> sp.csc_matrix:
    """One band array (2p + 1, n) as a CSC matrix.

    Parameters
    ----------
    ab
        The band array.
    p
        The bandwidth.

    Returns
    -------
    scipy.sparse.csc_matrix
        The matrix, explicit zeros of the band dropped.
    """
    n = ab.shape[-1]
    # dia_matrix's diagonal k holds A[j - k, j] at column j; band row r holds offset p - r
    m = sp.dia_matrix((ab, p - np.arange(2 * p + 1)), shape=(n, n)).tocsc()
    m.eliminate_zeros()
    return m


def symmetric_lower(ab: FloatArray, p: int) -> FloatArray:
    """LAPACK symmetric lower band storage (..., p + 1, n) of a symmetric band array:
    ``sb[d, j] = A[j + d, j]`` (what ``dpbtrf``/``eig_banded(lower=True)`` read).

    Parameters
    ----------
    ab
        General band arrays (..., 2p + 1, n) of symmetric matrices.
    p
        The bandwidth.

    Returns
    -------
    ndarray
        The lower band rows.
    """
    return np.ascontiguousarray(ab[..., p:, :])


class BandPattern:
    """The scatter of a fixed triplet pattern into band storage, as one sparse matrix."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, n: int, p: int):
        off = p + rows - cols
        if np.any(np.abs(rows - cols) > p) or np.any((rows < 0) | (rows >= n)) or np.any(
                (cols < 0) | (cols >= n)):
            raise ValueError("BandPattern: an entry lies outside the band or the matrix")
        flat = off * n + cols
        k = rows.size
        self.n, self.p = n, p
        self.S = sp.csr_matrix((np.ones(k), (np.arange(k), flat)), shape=(k, (2 * p + 1) * n))

    def scatter(self, vals: FloatArray) -> FloatArray:
        """Band arrays (B, 2p + 1, n) of the triplet values (B, k), duplicates summed."""
        out = np.asarray(self.S.T @ vals.T).T if vals.shape[1] else np.zeros(
            (vals.shape[0], (2 * self.p + 1) * self.n))
        return np.ascontiguousarray(out.reshape(vals.shape[0], 2 * self.p + 1, self.n))


_PATTERNS: dict[tuple[object, ...], BandPattern] = {}
_PATTERNS_MAX = 64


def cached_pattern(key: tuple[object, ...], rows: np.ndarray, cols: np.ndarray, n: int, p: int
                   ) -> BandPattern:
    """The :class:`BandPattern` of a triplet pattern, cached under ``key`` (which must fix the
    pattern: e.g. the form, the number of cars and which end terms are present).

    Parameters
    ----------
    key
        The cache key.
    rows, cols
        The pattern (used when not cached).
    n, p
        Size and bandwidth.

    Returns
    -------
    BandPattern
        The scatter.
    """
    pat = _PATTERNS.get(key)
    if pat is None or pat.S.shape[0] != rows.size:
        if len(_PATTERNS) >= _PATTERNS_MAX:
            _PATTERNS.clear()
        pat = _PATTERNS[key] = BandPattern(rows, cols, n, p)
    return pat


def _cat(items: list[Piece], B: int) -> Triplets:
    """Concatenate (rows, cols, values) pieces; values broadcast to (B, k)."""
    if not items:
        return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((B, 0))
    rows = np.concatenate([np.atleast_1d(np.asarray(r, dtype=np.intp)) for r, _, _ in items])
    cols = np.concatenate([np.atleast_1d(np.asarray(c, dtype=np.intp)) for _, c, _ in items])
    vals = np.concatenate([np.broadcast_to(np.asarray(v, dtype=float).reshape(B, -1),
                                           (B, np.atleast_1d(r).size))
                           for r, _, v in items], axis=1)
    return rows, cols, vals


def _spring(out: list[Piece], coef: FloatArray, dofs: list[IntArray],
            b: list[float | FloatArray]) -> None:
    """Triplets of coef * b b^T per element (as ``matrices._add_spring``)."""
    for ia, ba in zip(dofs, b, strict=True):
        for ib, bb in zip(dofs, b, strict=True):
            out.append((ia, ib, coef * ba * bb))


def element_triplets(base: TrainParameters, arrays: dict[str, FloatArray],
                     include_shear: bool) -> dict[str, Triplets]:
    """The triplets of every part, element by element, as docs/model.md lists them.

    Parameters
    ----------
    base
        The scalars (beta, chi, mu, C_N, ...) of the train.
    arrays
        Per-car fields (B, N) and per-coupler fields (B, N - 1), as ``TrainBatch.arrays``.
    include_shear
        Add the couplers' shear spring and damper (the unconstrained / penalty form).

    Returns
    -------
    dict
        Part name -> (rows, cols, values (B, k)) in the 2N car DOFs.
    """
    a = arrays
    B, N = a["mass"].shape
    n = 2 * N
    l = a["half_length"]
    chi, mu = base.chi, base.mu
    y = np.arange(0, n, 2)
    al = y + 1
    t: dict[str, list[Piece]] = {k: [] for k in PARTS}
    t["M"].append((y, y, a["mass"] + 2 * chi * mu * l))
    t["M"].append((al, al, a["inertia"] + (2.0 / 3.0) * chi * mu * l**3))
    bl = base.beta * l
    for k, c, sign in (("k_f", "c_f", -1.0), ("k_b", "c_b", 1.0)):
        _spring(t["K0"], a[k], [y, al], [1.0, sign * bl])
        _spring(t["C0"], a[c], [y, al], [1.0, sign * bl])
    yj, aj, yk, ak = y[:-1], al[:-1], y[1:], al[1:]
    if include_shear:
        b_shear: list[float | FloatArray] = [-1.0, -l[:, :-1], 1.0, -l[:, 1:]]
        _spring(t["K0"], a["k_eta"], [yj, aj, yk, ak], b_shear)
        _spring(t["C0"], a["c_eta"], [yj, aj, yk, ak], b_shear)
    _spring(t["K0"], a["k_alpha"], [aj, ak], [-1.0, 1.0])
    _spring(t["C0"], a["c_alpha"], [aj, ak], [-1.0, 1.0])
    t["C1"].append((y, al, 2 * chi * mu * l))
    t["C1"].append((al, y, -2 * chi * mu * l))
    visc_y = 2 * mu * l / np.pi
    visc_a = 2 * mu * l**3 / (3 * np.pi)
    t["C1"].append((y, y, visc_y * base.C_N))
    t["C1"].append((al, al, visc_a * base.C_N))
    t["C0"].append((y, y, visc_y * base.drag_damping))
    t["C0"].append((al, al, visc_a * base.drag_damping))
    t["K2"].append((y, al, (2 * mu * l / np.pi)
                    * (base.C_N - base.C_T * (1 + (1 - base.eps) / base.r_h))))
    t["K2"].append((al, al, -2 * chi * mu * l))
    l1 = l[:, :1]
    cn = (1 - base.f_n) * chi * mu
    nose = np.array([0, 1])
    _spring(t["C1"], np.full((B, 1), cn), [nose[:1], nose[1:]], [1.0, -l1])
    t["K2"].append(([0, 1], [1, 1], np.concatenate([np.full((B, 1), cn), -cn * l1], axis=1)))
    lN = l[:, -1:]
    ct = (1 - base.f_t) * chi * mu
    iy, ia = n - 2, n - 1
    _spring(t["C1"], np.full((B, 1), ct), [np.array([iy]), np.array([ia])], [1.0, lN])
    kt = mu * ((1 - base.f_t) * chi - 2 * base.C_b / np.pi)
    t["K2"].append(([iy, ia], [ia, ia], np.concatenate([np.full((B, 1), kt), kt * lN], axis=1)))
    return {k: _cat(v, B) for k, v in t.items()}


def joint_triplets(tr: Triplets, half_length: FloatArray) -> Triplets:
    """Triplets of T^T X T from those of X (the rigid-joint reduction, docs/model.md).

    Row r of T (car j = r // 2) has two entries, at joints j and j + 1: (1/2, 1/2) for y_j
    and (-1/(2 l_j), 1/(2 l_j)) for alpha_j; each triplet of X gives four.

    Parameters
    ----------
    tr
        (rows, cols, values (B, k)) in the 2N car DOFs.
    half_length
        (B, N) half-lengths.

    Returns
    -------
    tuple
        The triplets in the N + 1 joint DOFs.
    """
    rows, cols, vals = tr
    l = half_length
    out_r, out_c, out_v = [], [], []

    def coef(dof: np.ndarray, s: int) -> FloatArray:
        car = dof // 2
        yaw = (dof % 2 == 1)
        inv = 0.5 / l[:, car]
        return np.where(yaw, (inv if s else -inv), 0.5)

    for s in (0, 1):
        cs = coef(rows, s)
        for t_ in (0, 1):
            out_r.append(rows // 2 + s)
            out_c.append(cols // 2 + t_)
            out_v.append(cs * vals * coef(cols, t_))
    return np.concatenate(out_r), np.concatenate(out_c), np.concatenate(out_v, axis=1)


def _batch(params: TrainBatch[TrainParameters] | TrainParameters) -> TrainBatch[TrainParameters]:
    return TrainBatch.from_parameters(params) if isinstance(params, TrainParameters) else params


def banded_from_arrays(base: TrainParameters, arrays: dict[str, FloatArray], *,
                       include_shear: bool | None = None, joints: bool | None = None
                       ) -> BandedParts:
    """Banded parts from the scalars of ``base`` and per-car / per-coupler arrays.

    Parameters
    ----------
    base
        Scalars, ``rigid_joints`` (the defaults of the two options below).
    arrays
        Per-car (B, N) and per-coupler (B, N - 1) fields; any N >= 2 (e.g. a window of a
        longer train).
    include_shear
        Couplers' shear terms (default: not ``base.rigid_joints``).
    joints
        Reduce to the N + 1 joint DOFs (default: ``base.rigid_joints``).

    Returns
    -------
    BandedParts
        p = 3 in the car DOFs, 2 in the joint DOFs.
    """
    if include_shear is None:
        include_shear = not base.rigid_joints
    if joints is None:
        joints = base.rigid_joints
    B, N = arrays["mass"].shape
    trip = element_triplets(base, arrays, include_shear)
    if joints:
        trip = {k: joint_triplets(v, arrays["half_length"]) for k, v in trip.items()}
        n, p = N + 1, JOINT_BANDWIDTH
    else:
        n, p = 2 * N, FULL_BANDWIDTH
    key = ("parts", N, include_shear, joints)
    out = {k: cached_pattern(key + (k,), r, c, n, p).scatter(v) for k, (r, c, v) in trip.items()}
    return BandedParts(**out, p=p, joints=joints)


def assemble_banded(batch: TrainBatch[TrainParameters] | TrainParameters, *,
                    include_shear: bool | None = None) -> BandedParts:
    """The full 2N-DOF parts of :func:`~pipeline.model.matrices.assemble`, banded, in O(N).

    Parameters
    ----------
    batch
        One train or a batch of realizations.
    include_shear
        As in ``assemble`` (default: not ``rigid_joints``).

    Returns
    -------
    BandedParts
        (B, 7, 2N) per part.
    """
    b = _batch(batch)
    return banded_from_arrays(b.base, b.arrays, include_shear=include_shear, joints=False)


def solver_parts_banded(batch: TrainBatch[TrainParameters] | TrainParameters) -> BandedParts:
    """The parts the solvers use, banded: as :func:`~pipeline.model.matrices.solver_parts`.

    Reduced to the N + 1 joint DOFs when ``rigid_joints`` is set (then shapes map back by
    :func:`expand_joints`), the 2N car DOFs otherwise.

    Parameters
    ----------
    batch
        One train or a batch of realizations.

    Returns
    -------
    BandedParts
        ``joints`` tells which form.
    """
    b = _batch(batch)
    return banded_from_arrays(b.base, b.arrays)


def expand_joints(w: np.ndarray, half_length: FloatArray) -> np.ndarray:
    """q = T w without forming T: (..., N + 1, k) joint vectors to (..., 2N, k) car DOFs.

    Parameters
    ----------
    w
        Joint displacements, (..., N + 1, k).
    half_length
        (..., N) half-lengths.

    Returns
    -------
    ndarray
        y_j = (w_j + w_{j+1}) / 2 and alpha_j = (w_{j+1} - w_j) / (2 l_j), interleaved.
    """
    l = np.asarray(half_length)[..., :, None]
    lo, hi = w[..., :-1, :], w[..., 1:, :]
    q = np.empty(w.shape[:-2] + (2 * (w.shape[-2] - 1), w.shape[-1]), dtype=w.dtype)
    q[..., 0::2, :] = 0.5 * (lo + hi)
    q[..., 1::2, :] = (hi - lo) / (2 * l)
    return q


def band_matvec(ab: np.ndarray, p: int, x: np.ndarray) -> np.ndarray:
    """A x for band arrays (..., 2p + 1, n) and vectors (..., n) or (..., n, k), in O(n p).

    Parameters
    ----------
    ab
        Band arrays.
    p
        The bandwidth.
    x
        Vectors (real or complex).

    Returns
    -------
    ndarray
        The products, shaped as x.
    """
    vec = x.ndim == ab.ndim - 1
    X = x[..., None] if vec else x
    n = ab.shape[-1]
    out = np.zeros(np.broadcast_shapes(ab.shape[:-2], X.shape[:-2]) + X.shape[-2:],
                   dtype=np.result_type(ab, X))
    for r in range(2 * p + 1):
        d = r - p  # A[j + d, j] = ab[r, j]
        if d >= 0:
            out[..., d:, :] += ab[..., r, :n - d, None] * X[..., :n - d, :]
        else:
            out[..., :n + d, :] += ab[..., r, -d:, None] * X[..., -d:, :]
    return out[..., 0] if vec else out


__all__ = ["FULL_BANDWIDTH", "JOINT_BANDWIDTH", "PARTS", "BandPattern", "BandedParts",
           "assemble_banded", "cached_pattern", "band_matvec", "band_to_dense", "band_to_sparse",
           "banded_from_arrays", "element_triplets", "expand_joints", "joint_triplets",
           "solver_parts_banded", "symmetric_lower"]
