"""The study layer's errors (kept apart so every module of the layer can raise them)."""

from __future__ import annotations


class StudyError(ValueError):
    """A study file (or a store it is run against) is invalid; the message names the key."""


class StoreError(ValueError):
    """The store cannot be used (other study, other block size, not a store, damaged, ...)."""


class UsageError(ValueError):
    """An option of the command (or of ``run_study``) out of its bounds, e.g. ``--workers``."""


class RunError(RuntimeError):
    """A task failed on a worker (completed blocks stay in the store; rerun to resume)."""


__all__ = ["RunError", "StoreError", "StudyError", "UsageError"]
