"""The critical speed: one front door, :func:`critical_speed`, and its table of methods.

==============  ===================================================================
``"dense"``     the adaptive search on dense parts, about ten eigen-solves per train
                (:mod:`.dense`, :mod:`pipeline.dynamics.search`); every model with flow
``"windowed"``  the dense search on overlapping windows of a long train, refined on the
                whole train in O(N) per step (:mod:`.windowed`); trains
``"tracking"``  every branch tracked on a grid, each onset refined by Brent (:mod:`.tracking`;
                ~750 solves: the independent check)
``"scan"``      a grid scan of max Re lambda and Brent, no mode numbers (:mod:`.scan`; the
                plain check)
``"auto"``      windowed for a train of more than 96 cars and three windows, else dense
==============  ===================================================================

Whatever the method, the onsets of a train whose model has a penalty form (the LEB train with
``rigid_joints = false``: its joints imposed by a shear spring 10^9 stiffer than the rest) are
refined in the penalty's coordinates (:mod:`pipeline.dynamics.penalty`), where the dense solve
loses digits to the penalty. A method is a :class:`CriticalSpeedMethod` subclass in a file of
its own, registered in :data:`METHODS`; ``method`` may also be such a class. Every method
returns a :class:`CriticalSpeed`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.codes import InstabilityKind, SearchFlag
from pipeline.dynamics.critical.base import (
    FIELDS,
    KIND_NAMES,
    CriticalSpeed,
    CriticalSpeedMethod,
    Kind,
)
from pipeline.dynamics.critical.dense import DenseSearch
from pipeline.dynamics.critical.scan import MaxReScan
from pipeline.dynamics.critical.tracking import GridTracking
from pipeline.dynamics.critical.windowed import WindowedSearch
from pipeline.dynamics.penalty import onset_errors, refine_search_onset, stiff
from pipeline.dynamics.search import check_u_max
from pipeline.dynamics.system import System, Trains

#: name -> method, in the order "auto" tries them (dense suits every system)
METHODS: dict[str, type[CriticalSpeedMethod]] = {
    m.name: m for m in (WindowedSearch, DenseSearch, GridTracking, MaxReScan)}
_AUTO = ("windowed", "dense")


def critical_method(method: str | type[CriticalSpeedMethod], system: System,
                    options: dict[str, Any]) -> CriticalSpeedMethod:
    """The method instance ``method`` names, built with ``options`` (``"auto"``: windowed or
    dense, whichever suits the system first).

    Parameters
    ----------
    method : str or type
        A key of :data:`METHODS`, ``"auto"``, or a :class:`CriticalSpeedMethod` subclass.
    system : System
        The trains.
    options : dict
        Keyword arguments of the method's constructor.

    Returns
    -------
    CriticalSpeedMethod
    """
    if isinstance(method, type):
        return method(**options)
    if method == "auto":
        cls = next(METHODS[m] for m in _AUTO if METHODS[m].suits(system))
    elif method in METHODS:
        cls = METHODS[method]
    else:
        raise ValueError(f"method: must be 'auto' or one of {', '.join(map(repr, METHODS))}, "
                         f"got {method!r}")
    try:
        return cls(**options)
    except TypeError as exc:
        raise TypeError(f"critical_speed(method={cls.name!r}): {exc}") from None


def refine_penalty_onsets(system: System, res: CriticalSpeed) -> CriticalSpeed:
    """The onsets of a system with a penalty form refined in the penalty's coordinates where
    the dense rounding estimate exceeds 1e-9
    (:func:`pipeline.dynamics.penalty.refine_search_onset`); a refinement that fails keeps
    the onset and sets ``SearchFlag.RESIDUAL``. Without a penalty form, ``res`` itself; and
    also for a long train (more than 96 cars) whose penalty is not stiff
    (:func:`pipeline.dynamics.penalty.stiff`, e.g. the LTB shear coupler): its dense estimate
    would cost O(N^3), and its windowed onsets are already found on the whole train.

    Parameters
    ----------
    system : System
        The trains.
    res : CriticalSpeed
        A method's batch result.

    Returns
    -------
    CriticalSpeed
        With ``details["refined"]`` (bool per train) when there is a penalty form.
    """
    form = system.penalty
    if form is None or (system.long and not stiff(form)):
        # (a long train's soft penalty, the LTB shear coupler: its windowed onset is refined
        # on the whole train already, and the dense estimate would cost O(N^3))
        return res
    a = {k: np.array(v, copy=True) for k, v in res.arrays().items()}
    refined = np.zeros(res.size, dtype=bool)
    onset = np.isin(a["kind"], (InstabilityKind.FLUTTER, InstabilityKind.DIVERGENCE))
    todo = np.flatnonzero(onset & np.isfinite(a["u"]))
    # the rounding estimates of all onsets at once (stacked solves), handed to each onset's
    # refine_search_onset
    est = onset_errors(form, system.parts, todo, a["u"][todo], a["frequency"][todo],
                       a["kind"][todo] == InstabilityKind.DIVERGENCE)
    for i, e in zip(todo.tolist(), est.tolist(), strict=True):
        got = refine_search_onset(form, system.parts, i, float(a["u"][i]),
                                  float(a["frequency"][i]),
                                  a["kind"][i] == InstabilityKind.DIVERGENCE, e)
        if got is not None:
            a["u"][i], a["frequency"][i] = got[0], got[1]
            refined[i] = got[2]
            if not got[2]:
                a["flag"][i] |= int(SearchFlag.RESIDUAL)
    return CriticalSpeed.from_arrays(a, res.method, {**res.details, "refined": refined})


def critical_speed(trains: Trains, u_max: float = 15.0, *,
                   method: str | type[CriticalSpeedMethod] = "auto",
                   **options: Any) -> CriticalSpeed:
    """Lowest critical u in [0, u_max] with its kind, mode and onset frequency.

    Parameters
    ----------
    trains : Parameters, TrainBatch, sequence of Parameters or System
        One train (a result of scalars), a batch or several trains sharing their scalars
        (arrays over the trains, each searched independently of the others), or a
        :class:`~pipeline.dynamics.system.System`.
    u_max : float
        Highest speed searched (finite, > 0).
    method : str or CriticalSpeedMethod subclass
        ``"auto"`` (default), ``"dense"``, ``"windowed"``, ``"tracking"`` or ``"scan"``
        (:data:`METHODS`).
    **options
        Options of the method: ``search`` (a :class:`~pipeline.dynamics.search.SearchOptions`,
        dense), ``windows`` (a :class:`~pipeline.dynamics.windows.WindowOptions`, windowed),
        ``du`` (tracking and scan: the grid step).

    Returns
    -------
    CriticalSpeed
        ``u``, ``kind``, ``mode``, ``frequency``, ``n_solves``, ``flag`` (scalars for one train,
        arrays for a batch), ``method`` and the method's ``details``. ``kind`` "none" and ``u``
        nan when stable up to u_max; "failed" (``u`` nan) when the search failed.

    Examples
    --------
    >>> from pipeline import TrainParameters, critical_speed
    >>> cs = critical_speed(TrainParameters.paper("LTB"), 15.0)
    >>> f"{cs.u:.4f} {cs.kind} mode {cs.mode}"
    '9.0401 flutter mode 1'
    """
    check_u_max(u_max)
    system = System.of(trains)
    if not system.has_flow:
        assert system.model is not None
        raise ValueError(f"critical_speed: the {system.model.name} model "
                         f"({system.model.description}) has no flow, so no critical speed")
    chosen = critical_method(method, system, options)
    res = refine_penalty_onsets(system, chosen.solve(system, u_max))
    return res[0] if system.single else res


__all__ = ["FIELDS", "KIND_NAMES", "METHODS", "CriticalSpeed", "CriticalSpeedMethod", "Kind",
           "critical_method", "critical_speed", "refine_penalty_onsets"]
