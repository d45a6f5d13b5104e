"""Active learning of a rare event (``[rare_event] method = "active_learning"``).

The learner (:class:`pipeline.stats.active.ActiveLearner`) works in the same standard-normal
image of the distributed disorder as subset simulation (:mod:`.subset`: its
:func:`~pipeline.study.sampling.subset.disorder_factors`, its response y = the critical speed,
+inf when stable up to u_max, capped at u_max for the surrogate): a Gaussian-process
surrogate of u_cr is refined, ``learning_batch`` true critical-speed searches per round, where
the sign of u_cr - below is uncertain; then the correction stage (``correction_samples``,
:mod:`pipeline.stats.correction`) searches samples of the surrogate's failure density and the
probability is P_eps alpha from those true searches (without it: subset simulation on the
surrogate). Each round's samples go out in blocks of ``block_size`` rows as ordinary
:class:`~pipeline.study.running.kernel.BlockTask` s (with ``normal`` set) and come back in any
order; a round's points depend only on the earlier rounds' stored samples and the seed, so the
store depends only on the study file.

What persists to resume: each completed round as one ``level`` unit (its samples, their
critical speeds, the round's estimate and the GP's hyperparameters); a rerun replays the
initial design's streams, refits the surrogate of the last stored round from the stored
samples with its stored hyperparameters (one BLAS thread: bit-identical) and continues. The
final values (estimate, interval, its sampling and classification parts, the pattern given the
event, the most probable failing sample) are written when the learner stops.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy.special import ndtr

from pipeline.stats.active import ActiveLearner, ActiveOptions, ActiveResult
from pipeline.stats.subset_stats import plain_mc_evaluations
from pipeline.study.definition.disorder import n_uniforms
from pipeline.study.definition.rare import event_threshold
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.faults import checkpoint
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask
from pipeline.study.sampling.base import BarStart, Sampler, Task
from pipeline.study.sampling.plain import plural
from pipeline.study.sampling.subset import N_AUX, disorder_factors
from pipeline.study.store.writer import StoreWriter

#: round variables of the store -> key of ActiveLearner.round_arrays
ROUND_KEYS: dict[str, str] = {
    "round_probability": "probability", "round_cov_sampling": "cov_sampling",
    "round_cov_classification": "cov_classification",
    "round_misclassified_safe": "misclassified_safe",
    "round_misclassified_failing": "misclassified_failing",
    "round_calibration": "calibration", "round_theta": "theta", "round_stage": "stage",
}


@dataclass(frozen=True)
class ActiveSummary:
    """What an active-learning run did and what its store holds."""

    name: str
    store: Path
    rounds_done: int
    rounds_computed: int
    evaluations: int
    probability: float
    ci: tuple[float, float]
    cov: float
    cov_classification: float
    converged: bool
    seconds: float
    workers: int

    @property
    def complete(self) -> bool:
        return True

    def line(self) -> str:
        """The one-line report ``pipeline run`` prints at the end."""
        who = plural(self.workers, "worker") if self.workers else "in process"
        state = "converged" if self.converged else "NOT converged (max_evaluations)"
        return (f"{self.name}: P = {self.probability:.4g} [{self.ci[0]:.3g}, {self.ci[1]:.3g}]"
                f", CoV {self.cov:.3f} (classification {self.cov_classification:.3f}), "
                f"{plural(self.rounds_done, 'round')} ({state}), {self.evaluations} "
                f"critical-speed searches, in {self.store}; this run: "
                f"{plural(self.rounds_computed, 'round')} in {self.seconds:.1f} s ({who})")


def active_options(rs: ResolvedStudy) -> ActiveOptions:
    """The learner's options from the study.

    Parameters
    ----------
    rs : ResolvedStudy
        A study with ``[rare_event] method = "active_learning"``.

    Returns
    -------
    ActiveOptions
    """
    re, cs = rs.study.rare_event, rs.study.analyses.critical_speed
    assert re is not None and cs is not None
    b = event_threshold(rs)
    return ActiveOptions(dim=n_uniforms(rs.study), threshold=b, initial=re.initial_samples,
                         batch=re.learning_batch, max_evaluations=re.max_evaluations,
                         target_cov=re.cov_goal, samples_per_level=re.samples_per_level,
                         p0=re.p0, max_levels=re.max_levels, cap=cs.u_max - b,
                         space=re.surrogate_space, seed=rs.seed,
                         confidence=re.confidence, n_aux=N_AUX,
                         correction=re.correction)


def read_rounds(read: object, n: int) -> list[dict[str, np.ndarray]]:
    """The first ``n`` stored rounds as :meth:`ActiveLearner.from_arrays` wants them.

    Parameters
    ----------
    read : callable
        Store variable name -> its values.
    n : int
        Rounds to read.

    Returns
    -------
    list of dict
    """
    get = read  # a callable (name) -> ndarray
    v = {name: np.asarray(get(name)[:n]) for name in  # type: ignore[operator]
         ("sample_z", "sample_critical_speed", "sample_instability_mode",
          "sample_solver_flag", *ROUND_KEYS)}
    out = []
    for r in range(n):
        u = np.asarray(v["sample_critical_speed"][r], dtype=float)
        d = {"z": v["sample_z"][r], "y": np.where(np.isnan(u), np.inf, u),
             "aux": np.stack([v["sample_instability_mode"][r].astype(float),
                              v["sample_solver_flag"][r].astype(float)], axis=-1)}
        for name, key in ROUND_KEYS.items():
            d[key] = v[name][r]
        out.append(d)
    return out


def round_values(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The store variables of one completed round (no level axis).

    Parameters
    ----------
    arrays : dict
        :meth:`ActiveLearner.round_arrays`.

    Returns
    -------
    dict
    """
    y = np.asarray(arrays["y"], dtype=float)
    out: dict[str, np.ndarray] = {
        "sample_z": np.asarray(arrays["z"]),
        "sample_critical_speed": np.where(np.isinf(y), np.nan, y),
        "sample_instability_mode": np.asarray(arrays["aux"][:, 0]).astype(np.int16),
        "sample_solver_flag": np.asarray(arrays["aux"][:, 1]).astype(np.int8),
    }
    for name, key in ROUND_KEYS.items():
        out[name] = np.asarray(arrays[key], dtype=float)
    return out


def active_final_values(rs: ResolvedStudy, learner: ActiveLearner, r: ActiveResult
                        ) -> dict[str, np.ndarray]:
    """The final variables of the store from the learner's result.

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    learner : ActiveLearner
        The learner, done (its evaluated samples).
    r : ActiveResult
        Its result.

    Returns
    -------
    dict of str to ndarray
    """
    re = rs.study.rare_event
    assert re is not None
    o = learner.options
    fac = disorder_factors(rs, r.final_z)
    mean, std, se = r.conditional(fac)
    zf = r.final_z[r.failing]
    nan = math.nan
    d = o.dim
    z_mean = zf.mean(axis=0) if zf.shape[0] else np.full(d, nan)
    z_std = zf.std(axis=0, ddof=1) if zf.shape[0] > 1 else np.full(d, nan)
    fail = learner.y < o.threshold
    modes = learner.aux[fail, 0].astype(np.int64)
    frac = np.zeros(rs.n_dof)
    if modes.size:
        counts = np.bincount(np.clip(modes, 0, rs.n_dof), minlength=rs.n_dof + 1)[1:]
        frac = counts / modes.size
    p, c = r.probability, r.cov
    n0 = o.initial
    found = bool(np.isfinite(r.best_z).all())
    design_factor = disorder_factors(rs, r.best_z[None, :])[0] if found else np.full(d, nan)
    learned = [e.probability for e in learner.rounds if e.stage != 1]
    last = learned[-1] if learned else nan
    corr = r.correction
    return {
        "event_probability": np.asarray(p), "event_probability_ci": np.asarray(r.ci),
        "event_cov": np.asarray(c), "event_cov_interval": np.asarray(c),
        "event_converged": np.asarray(int(r.converged)),
        "event_cov_target_met": np.asarray(int(c <= re.cov_goal)),
        "model_evaluations": np.asarray(r.evaluations),
        "plain_mc_evaluations": np.asarray(plain_mc_evaluations(p, c)),
        "event_disorder_mean": mean, "event_disorder_std": std, "event_disorder_se": se,
        "disorder_mean": disorder_factors(rs, learner.z[:n0]).mean(axis=0),
        "event_mode_fraction": frac,
        "event_cov_sampling": np.asarray(r.cov_sampling),
        "event_cov_classification": np.asarray(r.cov_classification),
        "event_misclassified": np.asarray(r.misclassified),
        "event_sigma_inflation": np.asarray(r.inflation),
        "event_surrogate_samples": np.asarray(r.samples_per_level),
        "event_learning_probability": np.asarray(last),
        "event_z_mean": z_mean, "event_z_std": z_std,
        "event_design_z": r.best_z, "event_design_factor": design_factor,
        "event_design_critical_speed": np.asarray(r.best_y),
        "event_design_beta": np.asarray(float(np.linalg.norm(r.best_z)) if found else nan),
        "event_correction_factor": np.asarray(corr.alpha if corr else nan),
        "event_augmented_probability": np.asarray(corr.augmented if corr else nan),
        "event_correction_samples": np.asarray(corr.samples if corr else 0),
        "event_correction_failing": np.asarray(corr.failing if corr else 0),
        "event_surrogate_disagrees": np.asarray(int(corr.disagrees) if corr else 0),
    }


def form_probability(beta: float) -> float:
    """P_FORM = Phi(-beta) of a design point at distance beta."""
    return float(ndtr(-beta))


class ActiveLearning(Sampler):
    """Active learning on a Gaussian-process surrogate, round by round (module docstring)."""

    name: ClassVar[str] = "active_learning"

    @staticmethod
    def runs(rs: ResolvedStudy) -> bool:
        """A study with ``[rare_event] method = "active_learning"``."""
        return rs.study.rare_event is not None and rs.study.rare_event.active

    def __init__(self, rs: ResolvedStudy, writer: StoreWriter, measures: bool) -> None:
        super().__init__(rs, writer, measures)
        re = rs.study.rare_event
        assert re is not None
        self.re = re
        self.options = active_options(rs)
        written = writer.done("level")
        n_done = 0
        while n_done < written.size and written[n_done]:
            n_done += 1
        self.learner = ActiveLearner.from_arrays(self.options,
                                                 read_rounds(writer.values, n_done))
        self.final_written = bool(writer.done("final"))
        self.queue: deque[Task] = deque()
        if not writer.done("point")[0]:
            self.queue.append(PointTask(rs.points[0], rs.seed, rs.factor_fields, 0, False))
        self.counter = 0
        self.rounds_computed = 0
        self.rows: dict[int, int] = {}
        self.y = self.aux = np.empty(0)
        self.waiting = 0

    def bar_start(self) -> BarStart:
        return BarStart(self.re.max_evaluations, self.learner.evaluations, "search",
                        f"{self.rs.name} round {self.learner.rounds_completed}")

    def next_task(self) -> Task | None:
        if not self.queue and not self.waiting:
            z = self.learner.ask()
            if z is not None:
                self._submit(z)
        return self.queue.popleft() if self.queue else None

    def _submit(self, z: np.ndarray) -> None:
        m = z.shape[0]
        self.y, self.aux = np.empty(m), np.empty((m, N_AUX))
        self.rows, self.waiting = {}, 0
        bs, rs = self.rs.block_size, self.rs
        for i in range(0, m, bs):
            rows = z[i:i + bs]
            self.queue.append(BlockTask(rs.points[0], rs.seed, self.counter, 0, rows.shape[0],
                                        rs.factor_fields, False, normal=rows))
            self.rows[self.counter] = i
            self.counter += 1
            self.waiting += 1

    def receive(self, task: Task, arrays: Arrays) -> None:
        if isinstance(task, PointTask):
            self.writer.write_point(task.point, arrays)
            return
        s0 = self.rows[task.block]
        u = np.asarray(arrays["critical_speed"], dtype=float)
        self.y[s0:s0 + u.size] = np.where(np.isnan(u), np.inf, u)
        self.aux[s0:s0 + u.size, 0] = arrays["instability_mode"]
        self.aux[s0:s0 + u.size, 1] = arrays["solver_flag"]
        self.waiting -= 1
        if self.waiting:
            return
        a = self.learner
        self.bar.set_description(f"{self.rs.name} round {a.rounds_completed} (surrogate)")
        a.tell(self.y, self.aux)
        k = a.rounds_completed - 1
        self.writer.write("level", (k,), round_values(a.round_arrays(k)))
        self.rounds_computed += 1
        self.bar.update(self.y.shape[0])
        checkpoint("rare:level")
        self.bar.set_description(f"{self.rs.name} round {a.rounds_completed}")

    def postfix(self) -> str:
        rounds = self.learner.rounds
        if not rounds or not math.isfinite(rounds[-1].probability):
            return ""
        e = rounds[-1]
        return f"P_s {e.probability:.3g}, delta_c {e.cov_classification:.3f}"

    def finish(self) -> None:
        if self.final_written:
            return
        r = self.learner.result()
        self.writer.write("final", (), active_final_values(self.rs, self.learner, r))

    def summary(self, seconds: float, workers: int) -> ActiveSummary:
        v = self.writer.values
        return ActiveSummary(
            name=self.rs.name, store=self.store, rounds_done=self.learner.rounds_completed,
            rounds_computed=self.rounds_computed, evaluations=int(v("model_evaluations")),
            probability=float(v("event_probability")),
            ci=(float(v("event_probability_ci")[0]), float(v("event_probability_ci")[1])),
            cov=float(v("event_cov")), cov_classification=float(v("event_cov_classification")),
            converged=bool(int(v("event_converged"))), seconds=seconds, workers=workers)


__all__ = ["ROUND_KEYS", "ActiveLearning", "ActiveSummary", "active_final_values",
           "active_options", "form_probability", "read_rounds", "round_values"]
