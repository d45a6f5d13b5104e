"""Empirical distributions on plain arrays: quantiles with missing values and +inf, and
densities on fixed bins."""

from __future__ import annotations

import numpy as np

from pipeline.codes import FloatArray


def quantiles(x: FloatArray, q: FloatArray) -> FloatArray:
    """Linear-interpolation quantiles along the last axis; NaN = missing, +inf allowed.

    Parameters
    ----------
    x : FloatArray
        Values, shape (..., R); NaN marks a missing value, +inf (e.g. no onset) is a value.
    q : FloatArray
        Probabilities in [0, 1], shape (n_q,).

    Returns
    -------
    FloatArray
        Shape (..., n_q); NaN where no value is present; +inf where the interpolation reaches an
        infinite value.
    """
    xs = np.sort(x, axis=-1)  # NaN sorts last, after +inf
    n = np.sum(~np.isnan(x), axis=-1)
    out = np.full(x.shape[:-1] + (q.size,), np.nan)
    for i, qi in enumerate(q):
        h = (n - 1) * qi
        lo = np.floor(h).astype(int)
        hi = np.ceil(h).astype(int)
        frac = h - lo
        lo_c = np.clip(lo, 0, x.shape[-1] - 1)[..., None]
        hi_c = np.clip(hi, 0, x.shape[-1] - 1)[..., None]
        a = np.take_along_axis(xs, lo_c, axis=-1)[..., 0]
        b = np.take_along_axis(xs, hi_c, axis=-1)[..., 0]
        with np.errstate(invalid="ignore"):
            v = np.where(frac == 0, a, np.where(np.isinf(b), np.inf, a + (b - a) * frac))
        out[..., i] = np.where(n > 0, v, np.nan)
    return out


def histogram(x: FloatArray, edges: FloatArray) -> FloatArray:
    """Density on fixed bins along the last axis (counts / (n * width)); values outside the
    edges count in n but in no bin (see the ``_fraction_outside`` variables).

    Parameters
    ----------
    x : FloatArray
        Values, shape (..., R); NaN is not counted.
    edges : FloatArray
        Increasing bin edges, shape (n_bins + 1,); the last bin is closed on the right.

    Returns
    -------
    FloatArray
        Density per bin, shape (..., n_bins); NaN where no value is present.
    """
    n = np.sum(~np.isnan(x), axis=-1)
    idx = np.searchsorted(edges, x, side="right") - 1
    idx[x == edges[-1]] = edges.size - 2  # right edge closed
    nb = edges.size - 1
    inside = (idx >= 0) & (idx < nb) & ~np.isnan(x)
    # one pass: bin b of row i counts at i * nb + b
    m = int(np.prod(x.shape[:-1], dtype=np.int64))
    row = np.broadcast_to(np.arange(m, dtype=np.int64)[:, None] * nb, (m, x.shape[-1]))
    counts = np.bincount((row + idx.reshape(m, -1))[inside.reshape(m, -1)],
                         minlength=m * nb).reshape(*x.shape[:-1], nb)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(counts / (n[..., None] * np.diff(edges)))


__all__ = ["histogram", "quantiles"]
