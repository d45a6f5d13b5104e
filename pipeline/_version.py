"""The package version, the one place it is declared (``pyproject.toml`` reads it from here).

Stores record it (``pipeline_version``); results of two versions are never mixed in one store.
"""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.8.0"
