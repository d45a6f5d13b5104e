"""Modes at u = 0: one front door, :func:`modal_analysis`, and its table of methods.

============  =====================================================================
``"dense"``   batched ``eigh`` of the solver's dense parts (:mod:`.dense`), every model
``"banded"``  shift-invert Lanczos on the banded parts, O(N) per mode (:mod:`.banded`),
              trains
``"auto"``    banded for a train above 256 solver DOFs when few modes are asked for,
              else dense
============  =====================================================================

A method is a :class:`ModalMethod` subclass in a file of its own, registered in
:data:`METHODS`; ``method`` may also be such a class. Every method returns a
:class:`ModalResult`.
"""

from __future__ import annotations

from pipeline.dynamics.modal.banded import DENSE_MAX_DOF, BandedModal
from pipeline.dynamics.modal.base import ModalMethod, ModalResult
from pipeline.dynamics.modal.dense import DenseModal, symmetric_modes
from pipeline.dynamics.system import System, Trains

#: name -> method, in the order "auto" tries them (the last one suits every system)
METHODS: dict[str, type[ModalMethod]] = {m.name: m for m in (BandedModal, DenseModal)}


def modal_method(method: str | type[ModalMethod], system: System, n_modes: int | None
                 ) -> ModalMethod:
    """The method instance ``method`` names (``"auto"``: the first of :data:`METHODS` that
    suits the system).

    Parameters
    ----------
    method : str or type
        A key of :data:`METHODS`, ``"auto"``, or a :class:`ModalMethod` subclass.
    system : System
        The trains.
    n_modes : int or None
        The modes asked for.

    Returns
    -------
    ModalMethod
    """
    if isinstance(method, type):
        return method()
    if method == "auto":
        return next(m for m in METHODS.values() if m.suits(system, n_modes))()
    if method not in METHODS:
        raise ValueError(f"method: must be 'auto' or one of {', '.join(map(repr, METHODS))}, "
                         f"got {method!r}")
    return METHODS[method]()


def modal_analysis(trains: Trains, n_modes: int | None = None, *,
                   method: str | type[ModalMethod] = "auto") -> ModalResult:
    """Frequencies and mass-normalised mode shapes at u = 0 (dampers ignored).

    With a constraint (a train's ``rigid_joints``) the constrained problem
    T^T K T w = omega^2 T^T M T w is solved and the shapes mapped back to the full DOFs by
    q = T w.

    Parameters
    ----------
    trains : Parameters, TrainBatch, sequence of Parameters or System
        One parameter set of any model (results without the batch axis), a batch, several
        parameter sets sharing their scalars, or a
        :class:`~pipeline.dynamics.system.System`.
    n_modes : int or None
        The lowest modes kept (None: all).
    method : str or ModalMethod subclass
        ``"auto"`` (default), ``"dense"`` or ``"banded"`` (:data:`METHODS`).

    Returns
    -------
    ModalResult
        ``omega``, ``shapes``, ``end_displacements`` (and ``reduced``, ``method``).

    Examples
    --------
    >>> from pipeline import TrainParameters, modal_analysis
    >>> m = modal_analysis(TrainParameters.paper("LTB"), 4)
    >>> m.omega.round(4).tolist()
    [0.374, 0.3741, 0.3743, 0.3748]
    """
    if n_modes is not None and int(n_modes) < 1:
        raise ValueError(f"n_modes: must be >= 1 (or None for all), got {n_modes}")
    system = System.of(trains)
    res = modal_method(method, system, n_modes).solve(system, n_modes)
    return res.member(0) if system.single else res


__all__ = ["DENSE_MAX_DOF", "METHODS", "ModalMethod", "ModalResult", "System", "modal_analysis",
           "modal_method", "symmetric_modes"]
