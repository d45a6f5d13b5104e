"""Lyapunov spectra of products of random matrices by the QR (Gram-Schmidt) method.

Wolf et al. (1985), Castanier & Pierre (1995): carry an orthonormal frame Q through the product
T_n ... T_1; every few cells replace the propagated frame by its QR factor,
T_k ... T_{i+1} Q = Q' R, and accumulate ln |R_ii|. After n cells (1/n) sum ln |R_ii| are the
exponents, per cell, natural log, on amplitude. All leading axes are independent chains and
are advanced together (batched matmul and QR).

Re-orthonormalisation interval. Inside a block of k cells the frame's columns are multiplied
by the block product P without correction (P is formed by k - 1 batched products, vectorised
over all blocks of a chunk, so only the QR steps run one after another); the smallest column
is then resolved to a relative accuracy of about eps * sigma_max(P) / sigma_min(P)
<= eps * prod_i kappa_i, kappa_i an upper bound of cond_2(T_i). By default k is the largest
number of cells (at most 64) for which prod kappa_i stays below 1e8, taking the worst cell
of the chunk being processed. Every exponent then loses at most ~1e-8 relative per block,
far below the statistical error of any feasible chain, whatever the size of gamma per cell:
when cells are strongly growing (kappa >= 1e4, i.e. gamma per cell >~ 4.6 for a 2 x 2 cell)
k drops to 1, a QR after every cell, which is the best one can do (a single cell with
kappa ~ 1/eps is not resolvable in double precision by any method working on its entries).
kappa is cheap and tight for 2 x 2 (exact cond_2 from ||T||_F^2 / |det T|) and for
symplectic matrices (singular values in pairs s, 1/s, bounded through ||T||_F); other
matrices get ||T||_F ||T^-1||_F from an explicit inverse.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from pipeline.codes import FloatArray
from pipeline.streams import fixed

#: Largest allowed bound on the growth ratio between frame columns within one block.
GROWTH_BUDGET = 1e8
#: Longest block between re-orthonormalisations.
MAX_INTERVAL = 64


def _initial_frame(d: int) -> FloatArray:
    """A fixed, generic orthonormal frame (no column starts in a special subspace)."""
    q, _ = np.linalg.qr(fixed("lyapunov_frame").standard_normal((d, d)))
    return np.asarray(q)


def _cond_from_ratio(x: float) -> float:
    """sigma_1^2 / (sigma_1 sigma_2) for a pair with sigma_1^2 + sigma_2^2 = x sigma_1 sigma_2."""
    return 0.5 * (x + math.sqrt(max(x * x - 4.0, 0.0)))


def _worst_log_condition(T: FloatArray) -> float:
    """max over cells of ln kappa, kappa >= cond_2 T (see the module docstring)."""
    d = T.shape[-1]
    nrm2 = np.einsum("...ij,...ij->...", T, T)
    if d % 2 == 0:
        m = d // 2
        J = np.zeros((d, d))
        J[:m, m:] = np.eye(m)
        J[m:, :m] = -np.eye(m)
        err = np.abs(np.swapaxes(T, -1, -2) @ J @ T - J).max(axis=(-2, -1))
        if np.all(err <= 1e-8 * nrm2):
            # symplectic: singular values s_i, 1/s_i, so ||T||_F^2 >= s_1^2 + 1/s_1^2 + 2(m-1)
            # and cond_2 = s_1^2 <= the root of that bound
            return math.log(_cond_from_ratio(float(np.max(nrm2)) - 2.0 * (m - 1)))
    inv_nrm2 = np.einsum("...ij,...ij->...", Tinv := np.linalg.inv(T), Tinv)
    return float(0.5 * np.log(np.max(nrm2 * inv_nrm2)))


def _worst_log_condition_2x2(a: FloatArray, b: FloatArray, c: FloatArray, e: FloatArray
                             ) -> float:
    """As :func:`_worst_log_condition` for 2 x 2 given as entry arrays: exact ln cond_2, from
    ||T||_F^2 / |det T| = (s_1^2 + s_2^2) / (s_1 s_2)."""
    nrm2 = a * a
    nrm2 += b * b
    nrm2 += c * c
    nrm2 += e * e
    det = a * e
    det -= b * c
    np.abs(det, out=det)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(nrm2, det, out=nrm2)
    worst = float(np.max(nrm2))
    return math.log(_cond_from_ratio(worst)) if math.isfinite(worst) else math.inf


def _qr_logdiag(Z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Q and ln |diag R| of Z = Q R, batched (Householder, LAPACK)."""
    q, r = np.linalg.qr(Z)
    return np.asarray(q), np.log(np.abs(np.diagonal(r, axis1=-2, axis2=-1)))


def _block_products(T: FloatArray, k: int) -> FloatArray:
    """Products of consecutive blocks of k cells (n divisible by k), later cells on the left:
    (..., n, d, d) -> (..., n / k, d, d); vectorised over blocks, k - 1 batched matmuls."""
    Tb = T.reshape(T.shape[:-3] + (T.shape[-3] // k, k) + T.shape[-2:])
    P = Tb[..., 0, :, :]
    for i in range(1, k):
        P = Tb[..., i, :, :] @ P
    return np.asarray(P)


def _block_products_2x2(ent: list[FloatArray], k: int) -> list[FloatArray]:
    """2 x 2 case of :func:`_block_products` on the four entry arrays (..., n): elementwise,
    ~4x faster than matmul on stacks of 2 x 2."""
    # (k, ..., n / k) contiguous copies: the products below then run on contiguous rows
    blk = [np.ascontiguousarray(np.moveaxis(x.reshape(x.shape[:-1] + (x.shape[-1] // k, k)),
                                            -1, 0)) for x in ent]
    a, b, c, e = (x[0] for x in blk)
    for i in range(1, k):
        a1, b1, c1, e1 = (x[i] for x in blk)
        a, b, c, e = (a1 * a + b1 * c, a1 * b + b1 * e, c1 * a + e1 * c, c1 * b + e1 * e)
    return [a, b, c, e]


class LyapunovAccumulator:
    """Streaming QR estimate of the Lyapunov spectra of ``batch_shape`` independent chains.

    Feed consecutive chunks of cells with :meth:`update` (arrays ``(*batch_shape, n, d, d)``, in
    order T_1, T_2, ...); the first ``burn_in`` cells are multiplied but not accumulated.
    :meth:`exponents` returns ``(*batch_shape, d)``, descending. Chunked feeding lets chains of
    10^5 - 10^7 cells run in bounded memory.
    """

    def __init__(self, batch_shape: tuple[int, ...], dim: int, *, burn_in: int = 0,
                 reorth_every: int | None = None) -> None:
        if dim < 1:
            raise ValueError(f"dim: the matrices must be at least 1 x 1, got {dim}")
        if burn_in < 0:
            raise ValueError(f"burn_in: must be >= 0 cells, got {burn_in}")
        if reorth_every is not None and reorth_every < 1:
            raise ValueError(f"reorth_every: must be >= 1 cell (or None), got {reorth_every}")
        self.batch_shape = tuple(batch_shape)
        self.dim = int(dim)
        self.burn_in = int(burn_in)
        self.reorth_every = reorth_every
        self.frame = np.broadcast_to(_initial_frame(dim), self.batch_shape + (dim, dim)).copy()
        self.log_sum = np.zeros(self.batch_shape + (dim,))
        self.n_seen = 0
        self.n_accumulated = 0
        self.last_interval: int | None = None

    def _interval(self, worst: float) -> int:
        """Cells per block, see the module docstring."""
        if self.reorth_every is not None:
            return int(self.reorth_every)
        if not math.isfinite(worst):
            raise ValueError("transfer_matrices: singular or non-finite matrix in the chain")
        k = MAX_INTERVAL if worst <= 0 else math.floor(math.log(GROWTH_BUDGET) / worst)
        return min(MAX_INTERVAL, max(1, k))

    def _advance(self, T: FloatArray, accumulate: bool) -> None:
        n = T.shape[-3]
        if n == 0:
            return
        if self.dim == 2:
            ent = [T[..., i, j] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1))]
            worst = 0.0 if self.reorth_every is not None else _worst_log_condition_2x2(*ent)
        else:
            worst = 0.0 if self.reorth_every is not None else _worst_log_condition(T)
        k = min(self._interval(worst), n)
        self.last_interval = k
        nb = n // k
        if self.dim == 2:
            logd = self._sweep_2x2(_block_products_2x2([x[..., : nb * k] for x in ent], k))
            if nb * k < n:
                tail = [np.asarray(x[..., nb * k:]) for x in ent]
                logd += self._sweep_2x2(_block_products_2x2(tail, n - nb * k))
        else:
            logd = self._sweep(_block_products(T[..., : nb * k, :, :], k))
            if nb * k < n:
                logd += self._sweep(_block_products(T[..., nb * k:, :, :], n - nb * k))
        if accumulate:
            self.log_sum += logd
            self.n_accumulated += n
        self.n_seen += n

    def _sweep(self, blocks: FloatArray) -> FloatArray:
        """Carry the frame through the block products (..., nb, d, d); sum of ln |diag R|."""
        Q = self.frame
        acc = np.zeros_like(self.log_sum)
        for j in range(blocks.shape[-3]):
            Q, logd = _qr_logdiag(blocks[..., j, :, :] @ Q)
            acc += logd
        self.frame = Q
        return acc

    def _sweep_2x2(self, blocks: list[FloatArray]) -> FloatArray:
        """2 x 2 sweep: only the first frame column is carried (the second is its normal);
        r_22 = |det P| / r_11 per block, with det P taken over all blocks at once."""
        a, b, c, e = (np.ascontiguousarray(np.moveaxis(x, -1, 0)) for x in blocks)  # (nb, ...)
        v0 = self.frame[..., 0, 0].copy()
        v1 = self.frame[..., 1, 0].copy()
        r1 = np.empty(a.shape)
        for j in range(a.shape[0]):
            x = a[j] * v0 + b[j] * v1
            y = c[j] * v0 + e[j] * v1
            r = np.hypot(x, y)
            v0 = x / r
            v1 = y / r
            r1[j] = r
        self.frame[..., 0, 0] = v0
        self.frame[..., 1, 0] = v1
        self.frame[..., 0, 1] = -v1
        self.frame[..., 1, 1] = v0
        l1 = np.log(r1).sum(axis=0)
        with np.errstate(divide="ignore"):
            ldet = np.log(np.abs(a * e - b * c)).sum(axis=0)
        return np.stack([l1, ldet - l1], axis=-1)

    def update(self, transfer_matrices: ArrayLike) -> None:
        """Apply the next chunk of cells to every chain.

        Parameters
        ----------
        transfer_matrices : ArrayLike
            Shape ``(*batch_shape, n, d, d)``, cells in chain order; n may be 0. Cells still
            inside the burn-in are applied without being accumulated.

        Raises
        ------
        ValueError
            If the shape does not match ``(*batch_shape, n, d, d)``, or a matrix is singular or not
            finite (when the QR interval is chosen from the norms).
        """
        T = np.asarray(transfer_matrices, dtype=float)
        want = self.batch_shape + (self.dim, self.dim)
        if T.ndim != len(want) + 1 or T.shape[:-3] + T.shape[-2:] != want:
            raise ValueError(
                f"transfer_matrices: expected shape {self.batch_shape + ('n_cells',)}"
                f" + ({self.dim}, {self.dim}), got {T.shape}"
            )
        skip = min(max(self.burn_in - self.n_seen, 0), T.shape[-3])
        self._advance(T[..., :skip, :, :], accumulate=False)
        self._advance(T[..., skip:, :, :], accumulate=True)

    def exponents(self) -> FloatArray:
        """Exponents per cell accumulated so far, descending, ``(*batch_shape, d)``.

        Returns
        -------
        FloatArray
            The accumulated log growth over ``n_accumulated`` cells, per cell (natural log,
            amplitude), shape ``(*batch_shape, d)``.

        Raises
        ------
        ValueError
            If no cell has been accumulated yet (all still in the burn-in).
        """
        if self.n_accumulated == 0:
            raise ValueError(
                f"no cells accumulated yet: {self.n_seen} seen, burn_in = {self.burn_in}"
            )
        lam = self.log_sum / self.n_accumulated
        return np.asarray(-np.sort(-lam, axis=-1))


def lyapunov_exponents(transfer_matrices: ArrayLike, reorth_every: int | None = None,
                       burn_in: int = 0) -> FloatArray:
    """All Lyapunov exponents of the products T_n ... T_1, per cell, descending.

    ``transfer_matrices`` (..., n_cells, d, d): the leading axes are independent chains, cell
    i of a chain is applied i-th. Returns (..., d): natural log, amplitude growth per cell,
    accumulated over the cells after the first ``burn_in``. ``reorth_every`` None chooses the
    QR interval from the matrix norms (module docstring); an integer forces it.

    Parameters
    ----------
    transfer_matrices : ArrayLike
        Shape (..., n_cells, d, d).
    reorth_every : int or None, default None
        Cells between QR re-orthonormalisations; None chooses it from the matrix norms.
    burn_in : int, default 0
        Leading cells applied but not accumulated (aligns the frame).

    Returns
    -------
    FloatArray
        The d exponents per chain, descending, shape (..., d).

    Raises
    ------
    ValueError
        If the input is not (..., n_cells, d, d) with square cells, or ``burn_in`` >= n_cells.
    """
    T = np.asarray(transfer_matrices, dtype=float)
    if T.ndim < 3 or T.shape[-1] != T.shape[-2]:
        raise ValueError(
            f"transfer_matrices: expected shape (..., n_cells, d, d), got {T.shape}"
        )
    if burn_in >= T.shape[-3]:
        raise ValueError(
            f"burn_in: must be smaller than n_cells = {T.shape[-3]}, got {burn_in}"
        )
    acc = LyapunovAccumulator(T.shape[:-3], T.shape[-1], burn_in=burn_in,
                              reorth_every=reorth_every)
    acc.update(T)
    return acc.exponents()


__all__ = ["GROWTH_BUDGET", "MAX_INTERVAL", "LyapunovAccumulator", "lyapunov_exponents"]
