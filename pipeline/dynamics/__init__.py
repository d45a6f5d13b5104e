"""Dynamics of a model: modes at u = 0, first-order eigen-solves, mode tracking along u,
stability events and the critical-speed search."""

__all__: list[str] = []
