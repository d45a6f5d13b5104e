"""The error a store that cannot be used raises (kept apart so every store module can raise it)."""

from __future__ import annotations


class StoreError(ValueError):
    """The store cannot be used (other study, other block size, not a store, damaged, ...)."""


class UsageError(ValueError):
    """An option of the command (or of ``run_study``) out of its bounds, e.g. ``--workers``."""


__all__ = ["StoreError", "UsageError"]
