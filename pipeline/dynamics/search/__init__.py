"""The critical-speed search: few eigen-solves per realization, batched over realizations."""

from __future__ import annotations

from pipeline.dynamics.search.core import *  # noqa: F403
from pipeline.dynamics.search.core import __all__  # noqa: F401
