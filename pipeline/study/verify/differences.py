"""Bit-for-bit comparison of stored and recomputed arrays, and the one-line description of the
first element that differs (``pipeline verify``'s messages); recomputed values in the stored
form (dtype, and a ``model.n_cars`` sweep's padding)."""

from __future__ import annotations

import numpy as np

from pipeline.study.store.schema import END_LABELS, VarSpec

__all__ = ["as_stored", "bits_equal", "first_difference"]


def as_stored(spec: VarSpec, fresh: np.ndarray, padded: dict[str, int] | None) -> np.ndarray:
    """A kernel result as the writer stores it: ``spec``'s dtype and, in a ``model.n_cars``
    sweep (``padded``: the store's sizes of the padded dims), padded with the fill value.

    Parameters
    ----------
    spec : VarSpec
        The variable.
    fresh : numpy.ndarray
        The recomputed values of one grid point, realization first.
    padded : dict or None
        The store's padded dim sizes; None: not a length sweep, no padding.

    Returns
    -------
    numpy.ndarray
        The values to compare with the stored ones.
    """
    value = np.asarray(fresh).astype(spec.dtype, copy=False)
    return value if padded is None else spec.pad(value, padded)


def bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arrays have the same shape, dtype and bytes (NaN equals the same NaN).

    Parameters
    ----------
    a, b : numpy.ndarray
        The arrays.

    Returns
    -------
    bool
        True when bit for bit equal.
    """
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _label(dims: tuple[str, ...], idx: tuple[int, ...]) -> str:
    parts = []
    for d, i in zip(dims, idx, strict=True):
        if d in ("mode", "car", "coupler"):
            parts.append(f"{d} {i + 1}")
        elif d == "end":
            parts.append(f"end {END_LABELS[i]}")
        else:
            parts.append(f"{d} index {i}")
    return ", ".join(parts)


def first_difference(spec: VarSpec, stored: np.ndarray, fresh: np.ndarray) -> str:
    """' at mode 2: stored x, recomputed y' for the first differing element.

    Parameters
    ----------
    spec : VarSpec
        The variable (its dims name the element).
    stored, fresh : numpy.ndarray
        One realization's stored and recomputed values.

    Returns
    -------
    str
        The phrase to append to a mismatch message.
    """
    s, f = np.ascontiguousarray(np.atleast_1d(stored)), np.ascontiguousarray(np.atleast_1d(fresh))
    if s.shape != f.shape:
        return f": shape {s.shape} stored, {f.shape} recomputed"
    sb = s.view(np.uint8).reshape(s.shape + (-1,))
    fb = f.view(np.uint8).reshape(f.shape + (-1,))
    idx = tuple(int(i) for i in np.argwhere(np.any(sb != fb, axis=-1))[0])
    where = f" at {_label(spec.dims[1:], idx)}" if stored.ndim else ""
    return f"{where}: stored {s[idx].item()!r}, recomputed {f[idx].item()!r}"
