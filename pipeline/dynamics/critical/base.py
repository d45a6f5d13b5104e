"""What every critical-speed method returns and implements: :class:`CriticalSpeed` and
:class:`CriticalSpeedMethod` (the table of methods is in :mod:`pipeline.dynamics.critical`)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, cast

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import InstabilityKind
from pipeline.dynamics.system import System

Kind = Literal["flutter", "divergence", "none", "failed"]
#: the names of the InstabilityKind codes, indexed by code
KIND_NAMES = cast(tuple[Kind, ...], tuple(k.label for k in InstabilityKind))

#: the result's per-train fields, in order, and their dtypes in a batch result
FIELDS: dict[str, type] = {"u": np.float64, "kind": np.int8, "mode": np.int64,
                           "frequency": np.float64, "n_solves": np.int64, "flag": np.int8}


def blank(size: int) -> dict[str, NDArray[np.generic]]:
    """The fields of ``size`` trains, every one "none" (nan speeds, zero codes), to fill in.

    Parameters
    ----------
    size : int
        The trains.

    Returns
    -------
    dict
        :data:`FIELDS` name -> array.
    """
    return {k: np.full(size, math.nan) if t is np.float64 else np.zeros(size, t)
            for k, t in FIELDS.items()}


@dataclass(frozen=True)
class CriticalSpeed:
    """Lowest onset of instability in [0, u_max], of one train or of each train of a batch.

    For a batch every field is an array over the trains; for one train a scalar.

    Attributes
    ----------
    u : float or numpy.ndarray
        The critical speed (dimensionless); nan when stable up to u_max or failed.
    kind : str or numpy.ndarray
        One train: "flutter", "divergence", "none" (stable up to u_max) or "failed" (nothing
        is known: the search failed, ``flag`` says why). A batch: the int8
        :class:`~pipeline.codes.InstabilityKind` codes (as stored; :attr:`kind_name` gives
        the names).
    mode : int or numpy.ndarray
        The mode that loses stability first (rank by frequency at u = 0, continued along u);
        0 when none.
    frequency : float or numpy.ndarray
        Im lambda at the onset (0 for divergence, nan when none).
    n_solves : int or numpy.ndarray
        Eigen-solves spent (of the search itself; a penalty refinement is not counted).
    flag : int or numpy.ndarray
        0, or bits of :class:`~pipeline.codes.SearchFlag` (a residual check, a bracket, the
        mode continuation or the u = 0 start that failed).
    method : str
        The method that ran (:data:`pipeline.dynamics.critical.METHODS`).
    details : mapping
        The method's own diagnostics per train (arrays; e.g. the windowed search's
        ``n_windows``, ``window_shift``, ``dense_fallback``; ``refined``: the onset was
        refined in a penalty form's coordinates).
    """

    u: NDArray[np.float64] | float
    kind: NDArray[np.int8] | Kind
    mode: NDArray[np.int64] | int
    frequency: NDArray[np.float64] | float
    n_solves: NDArray[np.int64] | int
    flag: NDArray[np.int8] | int
    method: str = ""
    details: Mapping[str, NDArray[np.generic]] = field(default_factory=dict, repr=False)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[np.generic]], method: str,
                    details: Mapping[str, NDArray[np.generic]] | None = None
                    ) -> CriticalSpeed:
        """A batch result from arrays of the fields (:data:`FIELDS`, cast to their dtypes).

        Parameters
        ----------
        arrays : mapping
            ``u``, ``kind`` (codes), ``mode``, ``frequency``, ``n_solves``, ``flag``.
        method : str
            The method's name.
        details : mapping, optional
            The method's diagnostics.

        Returns
        -------
        CriticalSpeed
        """
        a: dict[str, NDArray[Any]] = {k: np.asarray(arrays[k]).astype(t, copy=False)
                                      for k, t in FIELDS.items()}
        return cls(a["u"], a["kind"], a["mode"], a["frequency"], a["n_solves"], a["flag"],
                   method, dict(details or {}))

    @property
    def size(self) -> int:
        """Trains in the result (1 for one train's)."""
        return int(np.size(self.u))

    @property
    def kind_name(self) -> Kind | NDArray[np.str_]:
        """The kind's name ("flutter", ...), per train for a batch."""
        if isinstance(self.kind, str):
            return self.kind
        return np.asarray(KIND_NAMES, dtype=str)[np.asarray(self.kind, dtype=np.intp)]

    def __getitem__(self, i: int) -> CriticalSpeed:
        """Train ``i`` of a batch result, with scalar fields (the kind by its name)."""
        if isinstance(self.kind, str):
            raise TypeError("a single train's CriticalSpeed has no members")
        a = self.arrays()
        return CriticalSpeed(float(a["u"][i]), KIND_NAMES[int(a["kind"][i])],
                             int(a["mode"][i]), float(a["frequency"][i]),
                             int(a["n_solves"][i]), int(a["flag"][i]), self.method,
                             {k: v[i:i + 1] for k, v in self.details.items()})

    def arrays(self) -> dict[str, NDArray[np.generic]]:
        """The per-train fields as arrays (dtypes :data:`FIELDS`; kind as codes).

        Returns
        -------
        dict
            ``u``, ``kind``, ``mode``, ``frequency``, ``n_solves``, ``flag``.
        """
        out: dict[str, NDArray[np.generic]] = {}
        for name, dtype in FIELDS.items():
            v = getattr(self, name)
            if name == "kind" and isinstance(v, str):
                v = int(InstabilityKind[v.upper()])
            out[name] = np.atleast_1d(np.asarray(v)).astype(dtype, copy=False)
        return out


def grid_step(du: float) -> float:
    """A grid method's step, checked: ValueError unless finite and > 0.

    Parameters
    ----------
    du : float
        The step.

    Returns
    -------
    float
    """
    if not (math.isfinite(du) and du > 0):
        raise ValueError(f"du: must be a finite step > 0, got {du!r}")
    return float(du)


class CriticalSpeedMethod(ABC):
    """A way to the lowest onset of a :class:`~pipeline.dynamics.system.System`.

    A subclass names itself (``name``, its key in :data:`pipeline.dynamics.critical.METHODS`),
    takes its options as keyword arguments of its constructor, says whether ``"auto"`` should
    pick it (:meth:`suits`) and searches (:meth:`solve`, a batch result). The front door checks
    ``u_max``, refines onsets of a penalty form and drops the batch axis for one train.
    """

    name: ClassVar[str]

    @classmethod
    def suits(cls, system: System) -> bool:
        """Whether ``"auto"`` picks this method for the system (default: never).

        Parameters
        ----------
        system : System
            The trains.

        Returns
        -------
        bool
        """
        return False

    @abstractmethod
    def solve(self, system: System, u_max: float) -> CriticalSpeed:
        """The lowest onset in [0, u_max] of every member (batch form).

        Parameters
        ----------
        system : System
            The trains.
        u_max : float
            Highest speed searched (finite, > 0; checked by the front door).

        Returns
        -------
        CriticalSpeed
            Arrays over the batch.
        """


__all__ = ["FIELDS", "KIND_NAMES", "CriticalSpeed", "CriticalSpeedMethod", "Kind", "blank",
           "grid_step"]
