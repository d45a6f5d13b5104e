"""Bit-for-bit comparison of stored and recomputed arrays, and the one-line description of the
first element that differs (``pipeline verify``'s messages)."""

from __future__ import annotations

import numpy as np

from pipeline.study.schema import END_LABELS, VarSpec

__all__ = ["bits_equal", "first_difference"]


def bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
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
    """' at mode 2: stored x, recomputed y' for the first differing element."""
    s, f = np.ascontiguousarray(np.atleast_1d(stored)), np.ascontiguousarray(np.atleast_1d(fresh))
    if s.shape != f.shape:
        return f": shape {s.shape} stored, {f.shape} recomputed"
    sb = s.view(np.uint8).reshape(s.shape + (-1,))
    fb = f.view(np.uint8).reshape(f.shape + (-1,))
    idx = tuple(int(i) for i in np.argwhere(np.any(sb != fb, axis=-1))[0])
    where = f" at {_label(spec.dims[1:], idx)}" if stored.ndim else ""
    return f"{where}: stored {s[idx].item()!r}, recomputed {f[idx].item()!r}"
