"""The store's variables, declared once: dims, dtype, units, long_name, fill value, CF attrs,
which solver_flag bit invalidates it and what NaN means for it.

The writer and template (:mod:`pipeline.study.store.layout`, :mod:`pipeline.study.store.reader`),
the
guards (:mod:`pipeline.study.running.guards`) and ``pipeline verify`` derive from these
declarations;
the per-mode localization measures come from :data:`pipeline.localization.MEASURES`.

Dims listed here exclude the sweep dims, which every variable gets in front. The group says
when a variable is written (each group is a kind of ledger entry, :mod:`pipeline.study.store`):
``block`` variables have a ``realization`` dim and are written one block of realizations at a
time; ``point`` variables (the ordered train's reference values and the eigenvalue loci) are
written once per grid point; ``stop`` variables (the outcome of the study's stopping rule)
once per grid point when its rule decides; ``level`` variables (a rare-event study's subset
levels) have a ``level`` dim and are written level by level; ``final`` variables (a rare-event
study's estimate) once, at the end. Each sampling algorithm writes some of the groups
(:mod:`pipeline.study.sampling`): plain Monte Carlo and the stopping rule block, point and
stop; subset simulation point, level and final.

Padding: a ``model.n_cars`` sweep puts trains of different length in one store. The ``car``,
``coupler`` and ``branch`` dims (:data:`PADDED_DIMS`) are then sized to the largest train of
the grid, and a grid point's values occupy the first N cars, N - 1 couplers and 2 n_dof
branches; the positions past them hold the variable's ``fill`` (NaN for floats, 0 for
integers; :meth:`VarSpec.pad`), and such variables carry a ``padding`` attr saying so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import JSON, InstabilityKind, SolverFlag, enum_attrs, flag_attrs
from pipeline.localization.registry import MEASURES, Measure

#: 2: every array carries the crc32c codec; the ledger hashes the root attrs. 3: one store kind
#: for every sampling algorithm (a rare-event store has the ledger, checksums and consolidated
#: metadata of a plain one); the ledger's arrays carry dimension names. 4: list-valued attributes
#: (``sweep_dims``, a sweep coordinate's ``study_path``) are one space-separated string, so that
#: a store converts to netCDF (netCDF-3 has no list-of-string attributes).
SCHEMA_VERSION = 4


def names_attr(names: Sequence[str]) -> str:
    """Names (sweep dims, study paths: no spaces in them) as one attribute string."""
    for n in names:
        if not n or any(c.isspace() for c in n):
            raise ValueError(f"a name stored in an attribute must be non-empty without spaces: "
                             f"{n!r}")
    return " ".join(names)


def read_names_attr(value: object) -> tuple[str, ...]:
    """The names of a `names_attr` string; a list (schema <= 3) or a missing value (None) too."""
    if value is None:
        return ()
    if isinstance(value, str):
        return tuple(value.split())
    if isinstance(value, list | tuple | np.ndarray):
        return tuple(str(v) for v in value)
    raise ValueError(f"not a names attribute: {value!r}")


KIND_ATTRS: dict[str, JSON] = enum_attrs(InstabilityKind)
SOLVER_FLAG_ATTRS: dict[str, JSON] = {
    **flag_attrs(SolverFlag),
    "comment": "1: the modal values (frequency, mode_shape, measures) of the realization are "
               "NaN (integers 0); 2: its critical-speed values are NaN (integers 0, "
               "instability_kind 3 = failed), not a stable train; 4: a mode failed the "
               "eigen-residual or finiteness check; 8: ill-conditioned, estimated relative "
               "error of omega^2 above 1e-3; 16: the reported onset (or 'stable up to "
               "u_max') disagrees with the spectrum of A(u) there; 32: the critical-speed "
               "search failed; 64: the mode that loses stability first is uncertain (u and "
               "the frequency are kept)",
}
END_LABELS = ("front", "back")


class Nan(Enum):
    """What a NaN of a variable means (its fill value, NaN or 0, also stands for "not written")."""

    INVALID = "invalid"  # only where solver_flag invalidates the value
    STABLE = "stable up to u_max"  # also when instability_kind is none, and then always
    FLAT = "inf allowed: flat envelope"  # +inf is a value (gamma = 0); NaN is invalid
    NEVER = "never"  # a disorder factor: always a finite number >= 0
    NO_FLUTTER = "no flutter onset"  # NaN exactly where the onset is not flutter (or invalid)


@dataclass(frozen=True)
class VarSpec:
    """One store variable.

    ``dims`` exclude the sweep dims; ``group``: "block" | "point" | "stop" | "level" |
    "final" (when it is written); ``needs``: what produces it (the analyses modal | measures |
    critical_speed | loci, the disorder, the stopping rule, subset simulation (``subset``) and
    its importance stage (``importance``), or ``always``); ``attrs``: further CF attrs;
    ``invalidated_by``: the
    solver_flag bit that sets it to its invalid value (None: never invalidated); ``nan``:
    what NaN means for it; ``fill``: the template's fill value, which also stands for "not
    written" (default NaN for floats, 0 for integers), and the value of the padded positions
    of a ``model.n_cars`` sweep (car, coupler or branch positions past a grid point's train;
    NaN in ``mode_shape``, ``factor_*`` and the loci, whatever ``nan`` says of the values
    themselves); ``invalid``: the value an invalidated entry gets (default: ``fill``;
    ``instability_kind``: 3 = failed, so that an invalid critical speed never reads as
    "none", stable).
    """

    dims: tuple[str, ...]
    dtype: str
    units: str
    long_name: str
    group: str
    needs: str
    attrs: dict[str, JSON] = field(default_factory=dict)
    invalidated_by: SolverFlag | None = None
    nan: Nan = Nan.INVALID
    fill: float | None = None
    invalid: float | None = None

    def __post_init__(self) -> None:
        if self.fill is None:
            object.__setattr__(self, "fill", math.nan if np.dtype(self.dtype).kind == "f" else 0)
        if self.invalid is None:
            object.__setattr__(self, "invalid", self.fill)

    def blank(self, shape: tuple[int, ...]) -> NDArray[np.generic]:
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

    def is_blank(self, values: NDArray[np.generic]) -> bool:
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

    def pad(self, values: NDArray[np.generic], sizes: dict[str, int], lead: int = 0
            ) -> NDArray[np.generic]:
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

    def crop(self, values: NDArray[np.generic], sizes: dict[str, int], lead: int = 0
             ) -> NDArray[np.generic]:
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


_PLAIN_VARIABLES: dict[str, VarSpec] = {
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
    # a realization without a valid critical speed is "failed" (3), never "none" (stable)
    "instability_kind": VarSpec(_R, "int8", "1", "kind of the first instability; 3 = failed: "
                                "no valid critical speed (solver_flag bit 2), not stable",
                                "block", "critical_speed", KIND_ATTRS,
                                invalidated_by=_STABILITY,
                                invalid=int(InstabilityKind.FAILED)),
    "instability_mode": VarSpec(_R, "int16", "1", "mode (rank by frequency at u = 0) that "
                                "loses stability first; 0 = none", "block", "critical_speed",
                                invalidated_by=_STABILITY),
    "onset_frequency": VarSpec(_R, "float64", "1", "Im lambda at the onset (dimensionless; 0 "
                               "for divergence, nan if stable)", "block", "critical_speed",
                               invalidated_by=_STABILITY, nan=Nan.STABLE),
    # the two branches nearest each other at the onset (pipeline.dynamics.onset_gap)
    "onset_mode_gap": VarSpec(_R, "float64", "1", "relative gap |lambda_c - lambda_n| / "
                              "|lambda_c| at the onset between the critical eigenvalue and "
                              "the nearest other one (Im >= 0); nan unless the onset is a "
                              "flutter onset (stable, divergence, invalid)", "block",
                              "critical_speed", invalidated_by=_STABILITY, nan=Nan.NO_FLUTTER),
    "mode_ambiguous": VarSpec(_R, "int8", "1", "1: onset_mode_gap < 1e-3, two branches "
                              "nearly tied at the onset: the instability_mode label is "
                              "ambiguous (u and the frequency stand); 0: not", "block",
                              "critical_speed", {"flag_values": [0, 1],
                                                 "flag_meanings": "unambiguous tied"},
                              invalidated_by=_STABILITY),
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


# ---- rare-event studies ([rare_event]): one subset simulation, written level by level
_L, _LS, _IS = ("level",), ("level", "sample"), ("importance_sample",)
RARE_STORE_KIND = "rare_event"  # root attr ``store_kind`` of a rare-event store
_RARE_VARIABLES: dict[str, VarSpec] = {
    # per level (written when the level completes; NaN / 0: level not reached)
    "level_threshold": VarSpec(_L, "float64", "1", "intermediate threshold b_k of u_cr "
                               "(dimensionless); the last level: the event's threshold",
                               "level", "subset"),
    "level_probability": VarSpec(_L, "float64", "1", "conditional probability p_k = "
                                 "#{u_cr < b_k} / N of the level", "level", "subset"),
    "level_cov": VarSpec(_L, "float64", "1", "CoV delta_k of p_k with the chains' "
                         "correlation (Au-Beck)", "level", "subset"),
    "level_gamma": VarSpec(_L, "float64", "1", "chain-correlation factor gamma_k of the "
                           "level (0 at level 0)", "level", "subset"),
    "level_acceptance": VarSpec(_L, "float64", "1", "accepted / proposed chain moves (level "
                                "0: NaN)", "level", "subset"),
    "level_scale": VarSpec(_L, "float64", "1", "adaptive proposal scale lambda at the end "
                           "of the level", "level", "subset"),
    "level_n_below": VarSpec(_L, "int64", "1", "samples below the level's threshold",
                             "level", "subset"),
    "level_evaluations": VarSpec(_L, "int64", "1", "model evaluations (critical-speed "
                                 "searches) of the level", "level", "subset"),
    "sample_z": VarSpec(_LS + ("variable",), "float64", "1", "standard-normal coordinates z "
                        "of the sample; its disorder is x = F^-1(Phi(z))", "level",
                        "rare"),
    "sample_critical_speed": VarSpec(_LS, "float64", "1", "critical speed u_cr of the "
                                     "sample; nan if stable up to u_max (or invalid: "
                                     "sample_solver_flag)", "level", "rare",
                                     nan=Nan.STABLE),
    "sample_instability_mode": VarSpec(_LS, "int16", "1", "mode that loses stability first; "
                                       "0 = none", "level", "rare"),
    "sample_solver_flag": VarSpec(_LS, "int8", "1", "solver flags of the sample (as "
                                  "solver_flag of a plain study)", "level", "rare",
                                  SOLVER_FLAG_ATTRS),
    "sample_chain": VarSpec(_LS, "int64", "1", "chain of the sample (level 0: the sample "
                            "index)", "level", "subset"),
    "sample_step": VarSpec(_LS, "int64", "1", "position along the chain (0: the seed)",
                           "level", "subset"),
    "sample_parent": VarSpec(_LS, "int64", "1", "the chain seed's sample index in the "
                             "previous level (level 0: -1)", "level", "subset"),
    # final (written when the run stops)
    "event_probability": VarSpec((), "float64", "1", "estimated P[u_cr < threshold] (the "
                                 "product of the levels' p_k)", "final", "rare"),
    "event_probability_ci": VarSpec(("bound",), "float64", "1", "confidence interval of "
                                    "event_probability (lognormal, from the interval CoV)",
                                    "final", "rare"),
    "event_cov": VarSpec((), "float64", "1", "coefficient of variation of event_probability "
                         "(Au-Beck, with the chains' correlation, levels independent)",
                         "final", "rare"),
    "event_cov_lineage": VarSpec((), "float64", "1", "CoV of event_probability from the "
                                 "level-0 lineages (includes correlation between levels)",
                                 "final", "subset"),
    "event_cov_interval": VarSpec((), "float64", "1", "CoV the interval is built from: "
                                  "sqrt(max(event_cov, event_cov_lineage) x fully correlated "
                                  "CoV)", "final", "rare"),
    "event_bound": VarSpec((), "float64", "1", "estimated probability of the last level's "
                           "event, which contains the target event (the answer when the "
                           "run did not converge)", "final", "subset"),
    "event_converged": VarSpec((), "int8", "1", "1: the last level reached the threshold; "
                               "0: stopped at max_levels (event_probability is then not an "
                               "estimate; read event_bound)", "final", "rare"),
    "event_cov_target_met": VarSpec((), "int8", "1", "1: event_cov_interval <= "
                                    "rare_event.target_cov (0 also without a target)",
                                    "final", "rare"),
    "model_evaluations": VarSpec((), "int64", "1", "critical-speed searches of the run",
                                 "final", "rare"),
    "plain_mc_evaluations": VarSpec((), "float64", "1", "plain Monte Carlo realizations for "
                                    "the same CoV: (1 - P) / (P event_cov_interval^2)",
                                    "final", "rare"),
    "event_disorder_mean": VarSpec(("variable",), "float64", "1", "mean disorder factor "
                                   "1 + delta given the event (the pattern that causes "
                                   "early flutter)", "final", "rare"),
    "event_disorder_std": VarSpec(("variable",), "float64", "1", "standard deviation of the "
                                  "disorder factor given the event", "final", "rare"),
    "event_disorder_se": VarSpec(("variable",), "float64", "1", "standard error of "
                                 "event_disorder_mean (clustered by level-0 lineage)",
                                 "final", "rare"),
    "disorder_mean": VarSpec(("variable",), "float64", "1", "unconditional mean disorder "
                             "factor (the level-0 samples)", "final", "rare"),
    "event_mode_fraction": VarSpec(("mode",), "float64", "1", "fraction of the failing "
                                   "samples whose first unstable mode is this one",
                                   "final", "rare"),
    # active learning (rare_event.method = "active_learning"): a level is a learning round
    **{f"round_{k}": VarSpec(dims, "float64", "1", text, "level", "active_learning")
       for k, dims, text in (
        ("probability", _L, "P_s of the round's surrogate (subset simulation on its mean, the "
         "same streams every round; NaN: initial design not complete)"),
        ("cov_sampling", _L, "delta_s: the interval CoV of that subset simulation"),
        ("cov_classification", _L, "delta_c = (M+ + M-) / P_s: the surrogate's expected "
         "misclassified probability relative to P_s"),
        ("misclassified_safe", _L, "M+: probability called safe by the surrogate that may "
         "fail"),
        ("misclassified_failing", _L, "M-: probability called failing that may be safe"),
        ("calibration", _L, "RMS of (u_cr - mu) / sigma of the round's samples under the "
         "previous round's surrogate (NaN: none); sigma is read inflated by the last rounds' "
         "RMS when above 1"),
        ("theta", _L + ("hyperparameter",), "the GP kernel's log hyperparameters (log "
         "amplitude, then the log length scale of each variable)"),
        ("stage", _L, "0: a learning round; 1: a correction round (its samples drawn from the "
         "surrogate's failure density, not learned; round_probability is then the corrected "
         "estimate, round_cov_sampling delta_eps, round_cov_classification delta_alpha and "
         "round_misclassified_* the measured misclassified probabilities)"))},
    **{f"event_{k}": VarSpec(dims, t, "1", text, "final", "active_learning")
       for k, dims, t, text in (
        ("cov_sampling", (), "float64", "delta_s: the CoV of the subset simulation on the "
         "surrogate (with a correction stage: of P_eps, delta_eps)"),
        ("cov_classification", (), "float64", "delta_c: the classification error relative to "
         "the estimate ((M+ + M-) / P; with a correction stage: delta_alpha, the CoV of the "
         "correction factor, measured by the true searches)"),
        ("misclassified", ("bound",), "float64", "the expected misclassified probability: "
         "0 = called safe that may fail (M+), 1 = called failing that may be safe (M-); with "
         "a correction stage both are estimated from the true searches"),
        ("sigma_inflation", (), "float64", "the factor on the GP's sigma (>= 1, from the "
         "prediction errors of the last rounds)"),
        ("surrogate_samples", (), "int64", "samples per level of the final subset simulation "
         "on the surrogate"),
        ("learning_probability", (), "float64", "P_s of the last learning round (other "
         "streams): a cross-check of event_probability"),
        ("z_mean", ("variable",), "float64", "mean standard-normal z given the event (on the "
         "surrogate's population): each variable's shift, its importance for the event"),
        ("z_std", ("variable",), "float64", "standard deviation of z given the event"),
        ("design_z", ("variable",), "float64", "the most probable failing sample found: the "
         "evaluated sample in the event of smallest |z| (NaN: none)"),
        ("design_factor", ("variable",), "float64", "its disorder factors 1 + delta"),
        ("design_critical_speed", (), "float64", "its critical speed"),
        ("design_beta", (), "float64", "its |z|; P_FORM = Phi(-|z|) is reported beside the "
         "estimate"),
        ("correction_factor", (), "float64", "alpha = mean(1[u_cr < threshold] / pi) over "
         "the correction samples: the true P over the surrogate's P_eps (NaN: no correction "
         "stage)"),
        ("augmented_probability", (), "float64", "P_eps = E[pi(z)], pi = Phi(-mu / sigma) "
         "the surrogate's failure probability at z (NaN: no correction stage)"),
        ("correction_samples", (), "int64", "critical-speed searches of the correction "
         "stage"),
        ("correction_failing", (), "int64", "of them, those below the threshold"),
        ("surrogate_disagrees", (), "int8", "1: alpha's interval excludes 1, the surrogate "
         "alone is wrong beyond its sampling error; 0: it agrees (or no correction stage)"))},
    # the importance-sampling stage (only with rare_event.importance_samples > 0)
    **{f"importance_{k}": VarSpec(dims, t, "1", text, "final", "importance", **kw)
       for k, dims, t, text, kw in (
        ("z", _IS + ("variable",), "float64", "standard-normal coordinates z of the sample "
         "(the first round(0.1 n): from the disorder, the rest: from the surrogate's event)", {}),
        ("critical_speed", _IS, "float64", "critical speed u_cr of the sample; nan if stable "
         "up to u_max", {"nan": Nan.STABLE}),
        ("instability_mode", _IS, "int16", "mode that loses stability first; 0 = none", {}),
        ("solver_flag", _IS, "int8", "solver flags of the sample", {"attrs": SOLVER_FLAG_ATTRS}),
        ("weight", _IS, "float64", "importance weight 1 / (0.1 + 0.9 inside / P~)", {}),
        ("inside", _IS, "int8", "1: the sample lies in the surrogate's event", {}),
        ("probability", (), "float64", "estimate of the importance stage", {}),
        ("probability_ci", ("bound",), "float64", "its interval (lognormal)", {}),
        ("cov", (), "float64", "its coefficient of variation (sample variance and P~'s)", {}),
        ("surrogate_probability", (), "float64", "P~: probability of the surrogate's event", {}),
        ("hits", (), "int64", "samples in the event", {}),
        ("outside", (), "int64", "samples in the event outside the surrogate's event", {}),
        ("used", (), "int8", "1: event_probability is this stage's estimate (>= 10 hits); "
         "0: the subset estimate stands", {}))},
    **{f"subset_{k}": VarSpec(dims, "float64", "1", f"{text} of subset simulation alone",
                              "final", "importance")
       for k, dims, text in (("probability", (), "the estimate"),
                             ("probability_ci", ("bound",), "the interval"),
                             ("cov_interval", (), "the interval CoV"))},
}
# ---- sensitivity studies ([analyses.sensitivity]): the Sobol indices, once, at the end
_SV = ("sobol_output", "variable")
_SENSITIVITY_VARIABLES: dict[str, VarSpec] = {
    "sobol_first": VarSpec(_SV, "float64", "1", "first-order Sobol index S_i of the output "
                           "with respect to the variable (Saltelli 2010)", "final",
                           "sensitivity"),
    "sobol_first_ci": VarSpec(_SV + ("bound",), "float64", "1", "bootstrap interval of "
                              "sobol_first (estimate -/+ z x bootstrap std)", "final",
                              "sensitivity"),
    "sobol_total": VarSpec(_SV, "float64", "1", "total Sobol index S_Ti of the output with "
                           "respect to the variable (Jansen)", "final", "sensitivity"),
    "sobol_total_ci": VarSpec(_SV + ("bound",), "float64", "1", "bootstrap interval of "
                              "sobol_total", "final", "sensitivity"),
    "sobol_output_mean": VarSpec(("sobol_output",), "float64", "1", "mean of the output over "
                                 "the design's rows", "final", "sensitivity"),
    "sobol_output_variance": VarSpec(("sobol_output",), "float64", "1", "variance of the "
                                     "output over the design's rows", "final",
                                     "sensitivity"),
    "sobol_nonfinite": VarSpec(("sobol_output",), "int64", "1", "rows whose output is not "
                               "finite (invalid, or a flat envelope): the indices are then NaN",
                               "final", "sensitivity"),
    "sobol_capped": VarSpec(("sobol_output",), "int64", "1", "rows stable up to u_max, whose "
                            "critical speed counts as u_max (the capped u_cr)", "final",
                            "sensitivity"),
}
#: every variable of every store kind, declared once
VARIABLES: dict[str, VarSpec] = {**_PLAIN_VARIABLES, **_RARE_VARIABLES,
                                 **_SENSITIVITY_VARIABLES}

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

COORD_ATTRS.update({
    "level": {"long_name": "subset level (0: plain Monte Carlo)", "units": "1"},
    "sample": {"long_name": "sample within the level, chain-major", "units": "1"},
    "variable": {"long_name": "standard-normal variable: one per disordered element",
                 "units": "1"},
    "variable_entry": {"long_name": "index of the variable's [[disorder]] entry",
                       "units": "1"},
    "variable_element": {"long_name": "car (or coupler) number of the variable, 1-based",
                         "units": "1"},
    "bound": {"long_name": "interval bound: 0 = lower, 1 = upper", "units": "1"},
    "importance_sample": {"long_name": "sample of the importance-sampling stage",
                          "units": "1"},
    "sobol_output": {"long_name": "output of the sensitivity analysis (localization_factor: "
                     "mode 1's)"},
    "hyperparameter": {"long_name": "GP hyperparameter: 0 = log amplitude, 1 + j = log "
                       "length scale of variable j", "units": "1"},
})

def branch_labels(n_dof: int) -> tuple[np.ndarray, np.ndarray]:
    """branch_mode and branch_sign of the canonical branch order for n_dof DOFs: columns
    (mode 1 +, mode 1 -, mode 2 +, ...) of the loci.

    Parameters
    ----------
    n_dof : int
        Degrees of freedom of the solver's parts (2N, or N + 1 with rigid joints).

    Returns
    -------
    tuple of numpy.ndarray
        (2 n_dof,) int16 mode numbers and (2 n_dof,) int8 signs.
    """
    mode = np.repeat(np.arange(1, n_dof + 1), 2)
    sign = np.tile(np.array([1, -1]), n_dof)
    return mode.astype(np.int16), sign.astype(np.int8)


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
    "names_attr",
    "read_names_attr",
    "SOLVER_FLAG_ATTRS",
    "VARIABLES",
    "RARE_STORE_KIND",
    "Nan",
    "VarSpec",
    "branch_labels",
    "factor_name",
    "factor_spec",
    "measure_spec",
]
