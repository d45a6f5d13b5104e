"""The store's variables, declared once: dims, dtype, units, description, CF attrs.

Dims listed here exclude the sweep dims, which every variable gets in front. Groups:
``block`` variables have a ``realization`` dim and are written one block of realizations at a
time; ``point`` variables (the ordered train's reference values and the eigenvalue loci) are
written once per grid point; ``stop`` variables (the outcome of the study's stopping rule)
once per grid point when its rule decides.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SCHEMA_VERSION = 1

KIND_CODES = {"none": 0, "flutter": 1, "divergence": 2}
KIND_ATTRS: dict[str, Any] = {
    "flag_values": [0, 1, 2],
    "flag_meanings": "none flutter divergence",
}
# solver_flag bits (pipeline.study.guards): 1 and 2 say which values are NaN (0 for integers)
MODAL_INVALID, STABILITY_INVALID, MODAL_RESIDUAL, MODAL_ILL_CONDITIONED = 1, 2, 4, 8
ONSET_INCONSISTENT, SEARCH_FAILED, MODE_AMBIGUOUS = 16, 32, 64
SOLVER_FLAG_ATTRS: dict[str, Any] = {
    "flag_masks": [1, 2, 4, 8, 16, 32, 64],
    "flag_meanings": "modal_invalid stability_invalid modal_residual ill_conditioned "
                     "onset_inconsistent search_failed mode_ambiguous",
    "comment": "1: the modal values (frequency, mode_shape, measures) of the realization are "
               "NaN (integers 0); 2: its critical-speed values are NaN (integers 0), not a "
               "stable train; 4: a mode failed the eigen-residual or finiteness check; 8: "
               "ill-conditioned, estimated relative error of omega^2 above 1e-3; 16: the "
               "reported onset (or 'stable up to u_max') disagrees with the spectrum of A(u) "
               "there; 32: the critical-speed search failed; 64: the mode that loses "
               "stability first is uncertain (u and the frequency are kept)",
}
CLASS_ATTRS: dict[str, Any] = {
    "flag_values": [0, 1, 2],
    "flag_meanings": "extended weak strong",
}
END_LABELS = ("front", "back")


@dataclass(frozen=True)
class VarSpec:
    dims: tuple[str, ...]
    dtype: str
    units: str
    description: str
    group: str  # "block" | "point"
    needs: str  # analysis that produces it: modal | critical_speed | loci | measures | disorder
    attrs: dict[str, Any] = field(default_factory=dict)


_R = ("realization",)
_RM = ("realization", "mode")

VARIABLES: dict[str, VarSpec] = {
    # ---- per realization (block)
    "frequency": VarSpec(_RM, "float64", "1", "undamped circular frequency omega at u = 0 "
                         "(dimensionless; time scaled by sqrt(m0 a / k0))", "block", "modal"),
    "mode_shape": VarSpec(_RM + ("car", "end"), "float64", "1",
                          "car-end lateral displacements y_j -/+ l_j alpha_j of the "
                          "mass-normalised mode at u = 0 (dimensionless, lengths / a)",
                          "block", "modal"),
    "participation_ratio": VarSpec(_RM, "float64", "1", "participation ratio PR = "
                                   "(sum A_j^2)^2 / (N sum A_j^4), A_j the larger car-end "
                                   "displacement", "block", "measures"),
    "localization_factor": VarSpec(_RM, "float64", "1/car", "decay rate gamma per car of the "
                                   "mode envelope (natural log, amplitude)", "block",
                                   "measures"),
    "localization_length": VarSpec(_RM, "float64", "car", "localization length 1/gamma "
                                   "(inf for a flat envelope)", "block", "measures"),
    "peak_car": VarSpec(_RM, "int16", "1", "car (1-based) with the largest amplitude",
                        "block", "measures"),
    "mac_ordered": VarSpec(_RM, "float64", "1", "mass-weighted MAC against the ordered "
                           "train's mode of the same rank", "block", "measures"),
    "mac_best": VarSpec(_RM, "float64", "1", "largest mass-weighted MAC against any mode of "
                        "the ordered train", "block", "measures"),
    "mac_best_mode": VarSpec(_RM, "int16", "1", "ordered-train mode (1-based) giving mac_best",
                             "block", "measures"),
    "localization_class": VarSpec(_RM, "int8", "1", "0 extended, 1 weak, 2 strong "
                                  "localization (pipeline.localization thresholds)", "block",
                                  "measures", CLASS_ATTRS),
    "critical_speed": VarSpec(_R, "float64", "1", "lowest critical flow speed u in "
                              "[0, u_max] (dimensionless u = U sqrt(m0/(k0 a))); nan if "
                              "stable up to u_max", "block", "critical_speed"),
    "critical_speed_kmh": VarSpec(_R, "float64", "km/h", "critical train speed U",
                                  "block", "critical_speed"),
    "instability_kind": VarSpec(_R, "int8", "1", "kind of the first instability",
                                "block", "critical_speed", KIND_ATTRS),
    "instability_mode": VarSpec(_R, "int16", "1", "mode (rank by frequency at u = 0) that "
                                "loses stability first; 0 = none", "block", "critical_speed"),
    "onset_frequency": VarSpec(_R, "float64", "1", "Im lambda at the onset (dimensionless; 0 "
                               "for divergence, nan if stable)", "block", "critical_speed"),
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
    "ordered_participation_ratio": VarSpec(("mode",), "float64", "1", "ordered train: "
                                           "participation ratio", "point", "measures"),
    "ordered_localization_factor": VarSpec(("mode",), "float64", "1/car", "ordered train: "
                                           "decay rate per car", "point", "measures"),
    "ordered_critical_speed": VarSpec((), "float64", "1", "ordered train: lowest critical u",
                                      "point", "critical_speed"),
    "ordered_critical_speed_kmh": VarSpec((), "float64", "km/h", "ordered train: critical "
                                          "train speed U", "point", "critical_speed"),
    "ordered_instability_kind": VarSpec((), "int8", "1", "ordered train: kind of the first "
                                        "instability", "point", "critical_speed", KIND_ATTRS),
    "ordered_instability_mode": VarSpec((), "int16", "1", "ordered train: first unstable "
                                        "mode; 0 = none", "point", "critical_speed"),
    "ordered_onset_frequency": VarSpec((), "float64", "1", "ordered train: Im lambda at the "
                                       "onset", "point", "critical_speed"),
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
    # ---- per grid point: the stopping rule ([stopping] in the study file)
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

MEASURE_KEYS = {  # store name -> key returned by pipeline.localization's mode_measures
    "participation_ratio": "participation_ratio",
    "localization_factor": "localization_factor",
    "localization_length": "localization_length",
    "peak_car": "peak_car",
    "mac_ordered": "mac",
    "mac_best": "mac_best",
    "localization_class": "localization_class",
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
    return f"factor_{field_name}"


def factor_spec(field_name: str, element: str, description: str) -> VarSpec:
    return VarSpec(("realization", element), "float64", "1",
                   f"multiplicative factor 1 + delta applied to {field_name} ({description}); "
                   "the disordered value is the ordered train's value times this factor",
                   "block", "disorder")
