"""Global sensitivity of a study's outputs: Sobol indices from a Saltelli design
(``[analyses.sensitivity]``).

The realizations are the rows of the design (:func:`pipeline.stats.sobol.saltelli_uniforms`):
realization r's disorder takes its uniforms from row r through each entry's inverse CDF
(:func:`pipeline.study.definition.disorder.draw_factors`), so the blocks are ordinary plain
blocks (:class:`~pipeline.study.sampling.plain.PlainMonteCarlo`), computed by the same kernel,
written and resumed by the same ledger, and recomputed by ``pipeline verify`` exactly as the run
did. Once every block is in, :meth:`SobolSensitivity.finish` reads each output over all rows and
writes the first-order and total indices of every disordered element, with their bootstrap
intervals (:func:`pipeline.stats.sobol.sobol_indices`, resampled by the stream
(point, :data:`~pipeline.study.definition.disorder.SOBOL_KEY`, 1) of the study's seed), as the
store's ``final`` unit. The indices depend only on the stored values and the seed: the same
store whatever the workers, the block size or the interruptions; a run killed before the final
write writes it on resume.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pipeline.codes import InstabilityKind
from pipeline.stats.sobol import SobolResult, sobol_indices
from pipeline.streams import stream
from pipeline.study.definition.config import SENSITIVITY_OUTPUTS
from pipeline.study.definition.disorder import SOBOL_KEY, n_uniforms
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.faults import checkpoint
from pipeline.study.sampling.plain import PlainMonteCarlo, RunSummary
from pipeline.study.store.layout import variables_layout
from pipeline.study.store.writer import StoreWriter

#: the final variables, in the order :func:`sensitivity_values` gives them
FINAL_NAMES = ("sobol_first", "sobol_first_ci", "sobol_total", "sobol_total_ci",
               "sobol_output_mean", "sobol_output_variance", "sobol_nonfinite",
               "sobol_capped")


def output_values(rs: ResolvedStudy, name: str, read: dict[str, np.ndarray]
                  ) -> tuple[np.ndarray, int]:
    """The response ``name`` of every row (:data:`SENSITIVITY_OUTPUTS`) from the stored block
    variables ``read`` (realization first), and how many rows were capped.

    ``critical_speed`` is u_cr capped at u_max: a train stable up to u_max (instability_kind
    none) counts as u_max, the censored value (an invalid one stays NaN).
    ``localization_factor`` is mode 1's.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    name : str
        An output.
    read : dict
        Store variable -> its values over all realizations (:func:`output_variables`).

    Returns
    -------
    (ndarray, int)
        The (realizations,) response, and the rows set to u_max.
    """
    var = SENSITIVITY_OUTPUTS[name][0]
    a = np.asarray(read[var], dtype=float)
    if a.ndim == 2:  # a per-mode variable: mode 1
        return a[:, 0], 0
    if name == "critical_speed":
        cs = rs.study.analyses.critical_speed
        assert cs is not None
        stable = np.asarray(read["instability_kind"]) == int(InstabilityKind.NONE)
        return np.where(stable, float(cs.u_max), a), int(np.count_nonzero(stable))
    return a, 0


def sensitivity_values(rs: ResolvedStudy, read: dict[str, np.ndarray]
                       ) -> dict[str, np.ndarray]:
    """The final variables of a sensitivity study from its block values.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[analyses.sensitivity]``.
    read : dict
        The block variables its outputs read, over all realizations.

    Returns
    -------
    dict
        :data:`FINAL_NAMES` -> values (outputs first).
    """
    sens = rs.study.analyses.sensitivity
    assert sens is not None
    d = n_uniforms(rs.study)
    results: list[SobolResult] = []
    capped = []
    for k, name in enumerate(sens.outputs):
        # one bootstrap stream per output
        rng = stream(rs.seed, (rs.points[0].index, SOBOL_KEY, 1, k))
        y, n_capped = output_values(rs, name, read)
        capped.append(n_capped)
        results.append(sobol_indices(y, d, sens.base_samples, sens.confidence,
                                     sens.resamples, rng))
    return {
        "sobol_first": np.stack([r.first for r in results]),
        "sobol_first_ci": np.stack([r.first_ci for r in results]),
        "sobol_total": np.stack([r.total for r in results]),
        "sobol_total_ci": np.stack([r.total_ci for r in results]),
        "sobol_output_mean": np.array([r.mean for r in results]),
        "sobol_output_variance": np.array([r.variance for r in results]),
        "sobol_nonfinite": np.array([r.nonfinite for r in results], dtype=np.int64),
        "sobol_capped": np.array(capped, dtype=np.int64),
    }


def output_variables(rs: ResolvedStudy) -> list[str]:
    """The block variables the study's outputs read."""
    sens = rs.study.analyses.sensitivity
    assert sens is not None
    names = {SENSITIVITY_OUTPUTS[n][0] for n in sens.outputs}
    if "critical_speed" in sens.outputs:
        names.add("instability_kind")  # stable rows are capped at u_max
    return sorted(names)


@dataclass(frozen=True)
class SensitivitySummary(RunSummary):
    """A sensitivity run: the plain run's line, and the leading elements of each output."""

    ranking: tuple[str, ...] = ()

    def line(self) -> str:
        """The plain line, then ``; Sobol <output>: largest S_T ...`` per output."""
        return super().line() + "".join(f"; {r}" for r in self.ranking)


class SobolSensitivity(PlainMonteCarlo):
    """The rows of a Saltelli design as plain blocks, then the Sobol indices (module
    docstring)."""

    name: ClassVar[str] = "sensitivity"

    @staticmethod
    def runs(rs: ResolvedStudy) -> bool:
        """A study with ``[analyses.sensitivity]``."""
        return rs.study.rare_event is None and rs.study.analyses.sensitivity is not None

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        super().__init__(rs, writer, measures)
        missing = [v for v in output_variables(rs) if v not in writer.specs]
        if missing:
            raise ValueError(f"analyses.sensitivity.outputs: the store holds no {missing} "
                             "(the localization measures are off for this run)")

    def finish(self) -> None:
        w, rs = self.writer, self.rs
        if bool(w.done("final")) or not np.all(w.block_counts > 0):
            return
        read = {v: w.values(v) for v in output_variables(rs)}  # one grid point: no sweep dims
        w.write("final", (), sensitivity_values(rs, read))
        checkpoint("sensitivity:final")

    def summary(self, seconds: float, workers: int) -> SensitivitySummary:
        run = dataclasses.asdict(super().summary(seconds, workers))
        if not bool(self.writer.done("final")):
            return SensitivitySummary(**run)
        sens = self.rs.study.analyses.sensitivity
        assert sens is not None
        total = self.writer.values("sobol_total")
        element = np.asarray(sensitivity_elements(self.rs))
        lines = []
        for k, name in enumerate(sens.outputs):
            t = total[k]
            order = np.argsort(-np.where(np.isfinite(t), t, -np.inf), kind="stable")[:4]
            top = ", ".join(f"{element[i]} {t[i]:.2f}" for i in order)
            lines.append(f"Sobol {name}: largest S_T {top}")
        return SensitivitySummary(**run, ranking=tuple(lines))


def sensitivity_elements(rs: ResolvedStudy) -> list[str]:
    """A label per variable: ``car j`` (or ``coupler j``), with the entry's properties when
    the study has several distributed entries."""
    entry, element = variables_layout(rs)
    several = len(set(entry.tolist())) > 1
    out = []
    for e, j in zip(entry.tolist(), element.tolist(), strict=True):
        d = rs.study.disorder[e]
        noun = "coupler" if d.properties[0] in rs.model.coupler_properties else "car"
        out.append(f"{noun} {j}" + (f" ({'/'.join(d.properties)})" if several else ""))
    return out


__all__ = ["FINAL_NAMES", "SensitivitySummary", "SobolSensitivity", "output_values",
           "output_variables", "sensitivity_elements", "sensitivity_values"]
