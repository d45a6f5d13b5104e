"""Codes shared by every layer: instability kinds, localization classes, solver flag bits,
and the array type aliases. Each code is declared here once; the store's CF attributes
(``flag_values``, ``flag_meanings``, ``flag_masks``) are derived from these enums.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import IntEnum, IntFlag
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]
#: a JSON value: a store's attrs, a study's dump, ``pipeline info --json`` (zarr's own alias,
#: covariant: any list or dict of JSON values is one)
JSON: TypeAlias = "str | int | float | Mapping[str, JSON] | Sequence[JSON] | None"


class InstabilityKind(IntEnum):
    """Kind of the first loss of stability (store variable ``instability_kind``)."""

    NONE = 0  # stable up to u_max
    FLUTTER = 1  # a complex pair crosses into Re lambda > 0
    DIVERGENCE = 2  # a real eigenvalue crosses 0 (det K(u) = 0)
    FAILED = 3  # no valid result: the search failed or the guards rejected it (not stable)

    @property
    def label(self) -> str:
        return self.name.lower()


class LocalizationClass(IntEnum):
    """Localization class of a mode (store variable ``localization_class``)."""

    EXTENDED = 0
    WEAK = 1
    STRONG = 2

    @property
    def label(self) -> str:
        return self.name.lower()


class SolverFlag(IntFlag):
    """Bits of the store variable ``solver_flag`` (0 = every check passed).

    MODAL_INVALID and STABILITY_INVALID say which values of a realization are NaN (integers 0);
    the other bits give the reasons.
    """

    MODAL_INVALID = 1
    STABILITY_INVALID = 2
    MODAL_RESIDUAL = 4
    ILL_CONDITIONED = 8
    ONSET_INCONSISTENT = 16
    SEARCH_FAILED = 32
    MODE_AMBIGUOUS = 64


class SearchFlag(IntFlag):
    """Bits of the critical-speed search's own ``flag`` (:mod:`pipeline.dynamics.search`)."""

    RESIDUAL = 1  # an eigen-solve's residual on the critical pair failed the check
    BRACKET = 2  # a bracket collapsed or the solve budget ran out
    AMBIGUOUS = 4  # the critical branch's continuation stayed ambiguous (mode uncertain)
    DEGENERATE = 8  # K0 not positive definite or the u = 0 labelling failed


def enum_attrs(codes: type[IntEnum]) -> dict[str, JSON]:
    """CF ``flag_values`` / ``flag_meanings`` of an enumeration of codes.

    Parameters
    ----------
    codes : type[IntEnum]
        The enumeration (e.g. ``InstabilityKind``, ``LocalizationClass``).

    Returns
    -------
    dict[str, JSON]
        ``{"flag_values": [int, ...], "flag_meanings": "name1 name2 ..."}`` in the enumeration's
        order, the names lower-cased, ready to merge into a variable's attributes.
    """
    return {"flag_values": [int(c) for c in codes],
            "flag_meanings": " ".join(c.name.lower() for c in codes)}


def flag_attrs(bits: type[IntFlag]) -> dict[str, JSON]:
    """CF ``flag_masks`` / ``flag_meanings`` of a bit mask.

    Parameters
    ----------
    bits : type[IntFlag]
        The bit-flag class (e.g. ``SolverFlag``, ``SearchFlag``).

    Returns
    -------
    dict[str, JSON]
        ``{"flag_masks": [int, ...], "flag_meanings": "name1 name2 ..."}``, one mask per bit, the
        names lower-cased.
    """
    return {"flag_masks": [int(b) for b in bits],
            "flag_meanings": " ".join(str(b.name).lower() for b in bits)}


__all__ = ["JSON", "BoolArray", "ComplexArray", "FloatArray", "InstabilityKind", "IntArray",
           "LocalizationClass", "SearchFlag", "SolverFlag", "enum_attrs", "flag_attrs"]
