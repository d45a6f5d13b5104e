"""The store's variables, declared once: dims, dtype, units, long_name, fill value, CF attrs,
which solver_flag bit invalidates it and what NaN means for it.

The writer and template (:mod:`pipeline.study.template`, :mod:`pipeline.study.store`), the
guards (:mod:`pipeline.study.guards`) and ``pipeline verify`` derive from these declarations;
the per-mode localization measures come from :data:`pipeline.localization.MEASURES`.

Dims listed here exclude the sweep dims, which every variable gets in front. Groups:
``block`` variables have a ``realization`` dim and are written one block of realizations at a
time; ``point`` variables (the ordered train's reference values and the eigenvalue loci) are
written once per grid point; ``stop`` variables (the outcome of the study's stopping rule)
once per grid point when its rule decides.

Padding: a ``model.n_cars`` sweep puts trains of different length in one store. The ``car``,
``coupler`` and ``branch`` dims (:data:`PADDED_DIMS`) are then sized to the largest train of
the grid, and a grid point's values occupy the first N cars, N - 1 couplers and 2 n_dof
branches; the positions past them hold the variable's ``fill`` (NaN for floats, 0 for
integers; :meth:`VarSpec.pad`), and such variables carry a ``padding`` attr saying so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import InstabilityKind, SolverFlag, enum_attrs, flag_attrs
from pipeline.localization.measures import MEASURES, Measure

SCHEMA_VERSION = 2  # 2: every array carries the crc32c codec; the ledger hashes the root attrs

KIND_ATTRS: dict[str, Any] = enum_attrs(InstabilityKind)
SOLVER_FLAG_ATTRS: dict[str, Any] = {
    **flag_attrs(SolverFlag),
    "comment": "1: the modal values (frequency, mode_shape, measures) of the realization are "
               "NaN (integers 0); 2: its critical-speed values are NaN (integers 0), not a "
               "stable train; 4: a mode failed the eigen-residual or finiteness check; 8: "
               "ill-conditioned, estimated relative error of omega^2 above 1e-3; 16: the "
               "reported onset (or 'stable up to u_max') disagrees with the spectrum of A(u) "
               "there; 32: the critical-speed search failed; 64: the mode that loses "
               "stability first is uncertain (u and the frequency are kept)",
}
END_LABELS = ("front", "back")


class Nan(Enum):
    """What a NaN of a variable means (its fill value, NaN or 0, also stands for "not written")."""

    INVALID = "invalid"  # only where solver_flag invalidates the value
    STABLE = "stable up to u_max"  # also when instability_kind is none, and then always
    FLAT = "inf allowed: flat envelope"  # +inf is a value (gamma = 0); NaN is invalid
    NEVER = "never"  # a disorder factor: always a finite number >= 0


@dataclass(frozen=True)
class VarSpec:
    """One store variable.

    ``dims`` exclude the sweep dims; ``group``: "block" | "point" | "stop" (when it is
    written); ``needs``: the analysis that produces it (modal | measures | critical_speed |
    loci | disorder | stopping | always); ``attrs``: further CF attrs; ``invalidated_by``: the
    solver_flag bit that sets it to its fill value (None: never invalidated); ``nan``: what
    NaN means for it; ``fill``: the template's fill value and the invalid value (default NaN
    for floats, 0 for integers), and the value of the padded positions of a ``model.n_cars``
    sweep (car, coupler or branch positions past a grid point's train; NaN in ``mode_shape``,
    ``factor_*`` and the loci, whatever ``nan`` says of the values themselves).
    """

    dims: tuple[str, ...]
    dtype: str
    units: str
    long_name: str
    group: str
    needs: str
    attrs: dict[str, Any] = field(default_factory=dict)
    invalidated_by: SolverFlag | None = None
    nan: Nan = Nan.INVALID
    fill: float | None = None

    def __post_init__(self) -> None:
        if self.fill is None:
            object.__setattr__(self, "fill", math.nan if np.dtype(self.dtype).kind == "f" else 0)

    def blank(self, shape: tuple[int, ...]) -> NDArray[Any]:
        """An array of fill values of this variable's dtype.

        Parameters
        ----------
        shape : tuple of int
            Shape of the array.

        Returns
        -------
        numpy.ndarray
            ``shape`` filled with :attr:`fill`.
        """
        return np.full(shape, self.fill, dtype=np.dtype(self.dtype))

    def is_blank(self, values: NDArray[Any]) -> bool:
        """True if every value is the fill value (any NaN counts as NaN).

        Parameters
        ----------
        values : numpy.ndarray
            Values of this variable.

        Returns
        -------
        bool
            Whether ``values`` holds nothing but fill values.
        """
        a = np.asarray(values)
        if self.fill is not None and math.isnan(self.fill):
            return bool(np.isnan(a).all())
        return bool(np.all(a == self.fill))

    def pad(self, values: NDArray[Any], sizes: dict[str, int], lead: int = 0) -> NDArray[Any]:
        """``values`` padded with :attr:`fill` to ``sizes`` along the :data:`PADDED_DIMS`.

        Parameters
        ----------
        values : numpy.ndarray
            This variable's values for one grid point; ``lead`` axes before :attr:`dims`.
        sizes : dict
            Store size of each padded dim (dims not named keep their size).
        lead : int
            Axes in front of :attr:`dims` (a block's ``realization`` is one of the dims).

        Returns
        -------
        numpy.ndarray
            ``values`` itself when nothing is padded, else a padded copy.
        """
        a = np.asarray(values)
        widths = [(0, 0)] * lead + [
            (0, sizes[d] - a.shape[lead + i]) if d in sizes and d in PADDED_DIMS else (0, 0)
            for i, d in enumerate(self.dims)]
        if not any(w[1] for w in widths):
            return a
        if any(w[1] < 0 for w in widths):
            raise ValueError(f"values {a.shape} larger than the store's {sizes}")
        return np.pad(a, widths, constant_values=np.array(self.fill, dtype=a.dtype))

    def crop(self, values: NDArray[Any], sizes: dict[str, int], lead: int = 0) -> NDArray[Any]:
        """The inverse of :meth:`pad`: the first ``sizes[d]`` positions of each padded dim.

        Parameters
        ----------
        values : numpy.ndarray
            Stored values; ``lead`` axes before :attr:`dims`.
        sizes : dict
            A grid point's own size of each padded dim.
        lead : int
            Axes in front of :attr:`dims`.

        Returns
        -------
        numpy.ndarray
            A view of ``values``.
        """
        sel = [slice(None)] * lead + [slice(0, sizes[d]) if d in sizes and d in PADDED_DIMS
                                      else slice(None) for d in self.dims]
        return np.asarray(values)[tuple(sel)]


#: dims a ``model.n_cars`` sweep pads to the largest train (see the module docstring)
PADDED_DIMS = ("car", "coupler", "branch")

_R = ("realization",)
_RM = ("realization", "mode")
_MODAL = SolverFlag.MODAL_INVALID
_STABILITY = SolverFlag.STABILITY_INVALID


def measure_spec(measure: Measure) -> VarSpec:
    """The block variable of a stored per-mode localization measure.

    Parameters
    ----------
    measure : Measure
        Its declaration in :data:`pipeline.localization.MEASURES`.

    Returns
    -------
    VarSpec
        (realization, mode), invalidated with the modal values.
    """
    attrs = enum_attrs(measure.codes) if measure.codes is not None else {}
    return VarSpec(_RM, measure.dtype, measure.units, measure.description, "block", "measures",
                   attrs, invalidated_by=_MODAL, nan=Nan.FLAT if measure.inf_allowed else
                   Nan.INVALID)


VARIABLES: dict[str, VarSpec] = {
    # ---- per realization (block)
    "frequency": VarSpec(_RM, "float64", "1", "undamped circular frequency omega at u = 0 "
                         "(dimensionless; time scaled by sqrt(m0 a / k0))", "block", "modal",
                         invalidated_by=_MODAL),
    "mode_shape": VarSpec(_RM + ("car", "end"), "float64", "1",
                          "car-end lateral displacements y_j -/+ l_j alpha_j of the "
                          "mass-normalised mode at u = 0 (dimensionless, lengths / a)",
                          "block", "modal", invalidated_by=_MODAL),
    **{m.name: measure_spec(m) for m in MEASURES.values() if m.stored},
    "critical_speed": VarSpec(_R, "float64", "1", "lowest critical flow speed u in "
                              "[0, u_max] (dimensionless u = U sqrt(m0/(k0 a))); nan if "
                              "stable up to u_max", "block", "critical_speed",
                              invalidated_by=_STABILITY, nan=Nan.STABLE),
    "critical_speed_kmh": VarSpec(_R, "float64", "km/h", "critical train speed U",
                                  "block", "critical_speed", invalidated_by=_STABILITY,
                                  nan=Nan.STABLE),
    "instability_kind": VarSpec(_R, "int8", "1", "kind of the first instability",
                                "block", "critical_speed", KIND_ATTRS,
                                invalidated_by=_STABILITY),
    "instability_mode": VarSpec(_R, "int16", "1", "mode (rank by frequency at u = 0) that "
                                "loses stability first; 0 = none", "block", "critical_speed",
                                invalidated_by=_STABILITY),
    "onset_frequency": VarSpec(_R, "float64", "1", "Im lambda at the onset (dimensionless; 0 "
                               "for divergence, nan if stable)", "block", "critical_speed",
                               invalidated_by=_STABILITY, nan=Nan.STABLE),
    # the solves were spent whether or not the result is valid: never invalidated
    "n_solves": VarSpec(_R, "int32", "1", "eigenvalue solves spent on the critical speed",
                        "block", "critical_speed"),
    "solver_flag": VarSpec(_R, "int8", "1", "numerical guards, bit mask; 0 = ok", "block",
                           "always", SOLVER_FLAG_ATTRS),
    # ---- per grid point: the ordered train
    "ordered_frequency": VarSpec(("mode",), "float64", "1", "ordered train: omega at u = 0",
                                 "point", "modal"),
    "ordered_mode_shape": VarSpec(("mode", "car", "end"), "float64", "1",
                                  "ordered train: car-end displacements of the mode at u = 0",
                                  "point", "modal"),
    # ordered_<measure>: the measure of the ordered train's modes (see ORDERED_MEASURES)
    "ordered_participation_ratio": VarSpec(("mode",), "float64", "1", "ordered train: "
                                           "participation ratio", "point", "measures"),
    "ordered_localization_factor": VarSpec(("mode",), "float64", "1/car", "ordered train: "
                                           "decay rate per car", "point", "measures"),
    "ordered_critical_speed": VarSpec((), "float64", "1", "ordered train: lowest critical u",
                                      "point", "critical_speed", nan=Nan.STABLE),
    "ordered_critical_speed_kmh": VarSpec((), "float64", "km/h", "ordered train: critical "
                                          "train speed U", "point", "critical_speed",
                                          nan=Nan.STABLE),
    "ordered_instability_kind": VarSpec((), "int8", "1", "ordered train: kind of the first "
                                        "instability", "point", "critical_speed", KIND_ATTRS),
    "ordered_instability_mode": VarSpec((), "int16", "1", "ordered train: first unstable "
                                        "mode; 0 = none", "point", "critical_speed"),
    "ordered_onset_frequency": VarSpec((), "float64", "1", "ordered train: Im lambda at the "
                                       "onset", "point", "critical_speed", nan=Nan.STABLE),
    "ordered_loci_eigenvalue_real": VarSpec(("u", "branch"), "float64", "1", "ordered train: "
                                            "Re lambda along u (tracked branches)", "point",
                                            "loci"),
    "ordered_loci_eigenvalue_imag": VarSpec(("u", "branch"), "float64", "1", "ordered train: "
                                            "Im lambda along u (tracked branches)", "point",
                                            "loci"),
    "loci_eigenvalue_real": VarSpec(("loci_realization", "u", "branch"), "float64", "1",
                                    "Re lambda along u for the first realizations (tracked "
                                    "branches; Re > 0 unstable)", "point", "loci"),
    "loci_eigenvalue_imag": VarSpec(("loci_realization", "u", "branch"), "float64", "1",
                                    "Im lambda along u for the first realizations (tracked "
                                    "branches)", "point", "loci"),
    # ---- per grid point: the stopping rule ([stopping] in the study file); NaN/0: undecided
    "stopping_realizations": VarSpec((), "int64", "1", "realizations used: the first n, where "
                                     "the stopping rule was met or the study's maximum; 0 = "
                                     "not decided yet", "stop", "stopping"),
    "stopping_estimate": VarSpec((), "float64", "1", "the stopping statistic over the first "
                                 "stopping_realizations realizations", "stop", "stopping"),
    "stopping_halfwidth": VarSpec((), "float64", "1", "half-width of the stopping statistic's "
                                  "confidence interval there", "stop", "stopping"),
    "stopping_target_met": VarSpec((), "int8", "1", "1: the half-width reached the target "
                                   "(the point stopped early or at the maximum), 0: not (yet)",
                                   "stop", "stopping"),
}

#: store name -> key in the result of pipeline.localization's mode_measures
MEASURE_KEYS: dict[str, str] = {m.name: m.key for m in MEASURES.values() if m.stored}
#: measures stored for the ordered train too, as ordered_<name> (point variables)
ORDERED_MEASURES: tuple[str, ...] = tuple(
    m.name for m in MEASURES.values() if f"ordered_{m.name}" in VARIABLES)
#: the variables each summary bit of solver_flag invalidates (the rest stay valid)
INVALIDATED: dict[SolverFlag, tuple[str, ...]] = {
    bit: tuple(n for n, spec in VARIABLES.items() if spec.invalidated_by == bit)
    for bit in (SolverFlag.MODAL_INVALID, SolverFlag.STABILITY_INVALID)
}

COORD_ATTRS: dict[str, dict[str, str]] = {
    "realization": {"long_name": "realization index (0-based); with the grid point, the key "
                    "of its random stream", "units": "1"},
    "mode": {"long_name": "mode number, rank by frequency at u = 0 (1-based)", "units": "1"},
    "car": {"long_name": "car number, 1 = leading car", "units": "1"},
    "coupler": {"long_name": "coupler number c, joining cars c and c + 1", "units": "1"},
    "end": {"long_name": "car end: front (y - l alpha) or back (y + l alpha)"},
    "u": {"long_name": "dimensionless flow speed u = U sqrt(m0/(k0 a))", "units": "1"},
    "branch": {"long_name": "eigenvalue branch, ordered by (mode, sign)", "units": "1"},
    "branch_mode": {"long_name": "mode of the branch (rank by frequency at u = 0)",
                    "units": "1"},
    "branch_sign": {"long_name": "+1: the branch with Im lambda >= 0 at u = 0, -1: its "
                    "partner", "units": "1"},
    "loci_realization": {"long_name": "realization index of the loci (the first ones)",
                         "units": "1"},
}


def factor_name(field_name: str) -> str:
    """Store variable of the disorder factors of a parameter field.

    Parameters
    ----------
    field_name : str
        A per-car or per-coupler field of :class:`~pipeline.model.TrainParameters`.

    Returns
    -------
    str
        ``factor_<field_name>``.
    """
    return f"factor_{field_name}"


def factor_spec(field_name: str, element: str, description: str) -> VarSpec:
    """The block variable of a field's disorder factors (never NaN, never invalidated).

    Parameters
    ----------
    field_name : str
        The parameter field.
    element : str
        Its dim: "car" or "coupler".
    description : str
        The field's description (in the long_name).

    Returns
    -------
    VarSpec
        (realization, element) float64.
    """
    return VarSpec(("realization", element), "float64", "1",
                   f"multiplicative factor 1 + delta applied to {field_name} ({description}); "
                   "the disordered value is the ordered train's value times this factor",
                   "block", "disorder", nan=Nan.NEVER)


__all__ = [
    "COORD_ATTRS",
    "END_LABELS",
    "INVALIDATED",
    "KIND_ATTRS",
    "MEASURE_KEYS",
    "ORDERED_MEASURES",
    "PADDED_DIMS",
    "SCHEMA_VERSION",
    "SOLVER_FLAG_ATTRS",
    "VARIABLES",
    "Nan",
    "VarSpec",
    "factor_name",
    "factor_spec",
    "measure_spec",
]
