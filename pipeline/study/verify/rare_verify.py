"""``pipeline verify`` of a rare-event store: replay, recompute, compare bit for bit.

Three checks: (1) the stored levels replay through the sampler (every chain state is the
candidate its (seed, level, chain, step) stream proposes, or the previous state; thresholds,
acceptance and counts agree); (2) the final values (estimate, interval, CoVs, the disorder
pattern given the event, the modes) are recomputed from the stored levels and equal the stored
ones bit for bit; (3) ``sample`` random samples are recomputed through the kernel and their
critical speed, instability mode and solver flag equal the stored ones bit for bit. With an
importance stage, (2) also redraws its samples from the levels and recomputes its estimate
from the stored critical speeds, and (3) also recomputes ``sample`` of its samples.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from pipeline.stats.subset import SubsetSampler
from pipeline.stats.subset_stats import SubsetError
from pipeline.streams import choice
from pipeline.study.definition.config import StudyError, parse_study
from pipeline.study.definition.resolve import ResolvedStudy, resolve
from pipeline.study.errors import StoreError
from pipeline.study.running.kernel import BlockTask, compute_block
from pipeline.study.running.rare_engine import _ordered_u, final_values, subset_options
from pipeline.study.sampling.rare_importance import importance_values, run_importance
from pipeline.study.store.rare_store import final_done, levels_done, read_levels
from pipeline.study.store.reader import open_root

DEFAULT_SAMPLE = 5


@dataclass
class RareVerifyReport:
    """Outcome of :func:`verify_rare`; ``ok`` is True when no problem was found."""

    store: Path
    study_name: str = ""
    levels: int = 0
    final: bool = False
    sampled: list[tuple[int, int]] = field(default_factory=list)  # (level, sample)
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self) -> str:
        lines = [f"verify {self.store}: {'OK' if self.ok else 'FAILED'}",
                 f"  study       {self.study_name} (rare-event store)",
                 f"  levels      {self.levels} replayed through the sampler",
                 f"  final       {'recomputed bit for bit' if self.final else 'not written'}",
                 f"  recomputed  {len(self.sampled)} samples bit for bit ("
                 + ", ".join(f"level {k} sample {i}" if k >= 0 else f"importance sample {i}"
                             for k, i in self.sampled[:10])
                 + f") in {self.seconds:.1f} s"]
        lines += [f"  problem     {p}" for p in self.problems]
        return "\n".join(lines)


def _resolve_stored(attrs: dict[str, Any]) -> ResolvedStudy:
    try:
        data = json.loads(attrs["study"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"root attribute 'study' is missing or not JSON ({exc})") from None
    try:
        return resolve(parse_study(data))
    except StudyError as exc:
        raise StoreError(f"the study stored in the root attrs is not valid: {exc}") from None


def verify_rare(store_path: str | Path, sample: int | None = None, seed: int | None = None
                ) -> RareVerifyReport:
    """Verify a rare-event store (the checks: module docstring).

    Parameters
    ----------
    store_path : str or pathlib.Path
        The store.
    sample : int, optional
        Samples recomputed through the kernel (default :data:`DEFAULT_SAMPLE`).
    seed : int, optional
        Fixes the random choice of samples.

    Returns
    -------
    RareVerifyReport
    """
    path = Path(store_path)
    _, attrs = open_root(path)
    report = RareVerifyReport(path, study_name=str(attrs.get("study_name", "")))
    rs = _resolve_stored(attrs)
    if rs.study_hash != attrs.get("study_hash"):
        report.problems.append("study_hash: the stored study resolves to another hash")
        return report
    n = levels_done(path)
    report.levels = n
    levels = read_levels(path, n)
    try:
        sampler = SubsetSampler.from_arrays(subset_options(rs), levels)
    except SubsetError as exc:
        report.problems.append(f"levels do not replay: {exc}")
        return report
    with xr.open_zarr(path, consolidated=False) as ds:
        stored = ds.load()
    if final_done(path) and n:
        report.final = True
        want = final_values(rs, sampler.result(), levels["z"][0], _ordered_u(rs))
        if "importance_used" in stored:
            want.update(_replayed_stage(rs, sampler, levels, stored, report.problems))
        for name, v in want.items():
            got = stored[name].values
            if name.startswith("level_"):
                got = got[:n]
            if not np.array_equal(np.asarray(v, dtype=got.dtype), got, equal_nan=True):
                report.problems.append(f"{name}: stored {got!r} != recomputed {v!r}")
    k = DEFAULT_SAMPLE if sample is None else int(sample)
    rng = choice(seed)
    n_s = levels["y"].shape[1] if n else 0
    picks = sorted({(int(rng.integers(n)), int(rng.integers(n_s))) for _ in range(k)}
                   ) if n and k else []
    t0 = time.perf_counter()
    for lev, i in picks:
        z = levels["z"][lev][i:i + 1]
        out = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, 1, rs.factor_fields, False,
                                      normal=z))
        for name, store_name in (("critical_speed", "sample_critical_speed"),
                                 ("instability_mode", "sample_instability_mode"),
                                 ("solver_flag", "sample_solver_flag")):
            a = np.asarray(out[name][0])
            b = np.asarray(stored[store_name].values[lev, i])
            if not np.array_equal(a.astype(b.dtype), b, equal_nan=True):
                report.problems.append(f"{store_name}[level {lev}, sample {i}]: stored {b} != "
                                       f"recomputed {a}")
        report.sampled.append((lev, i))
    if "importance_z" in stored and k:  # and samples of the importance stage
        z_is = stored.importance_z.values
        for i in sorted({int(rng.integers(z_is.shape[0])) for _ in range(k)}):
            out = compute_block(BlockTask(rs.points[0], rs.seed, 0, 0, 1, rs.factor_fields,
                                          False, normal=z_is[i:i + 1]))
            a, b = np.asarray(out["critical_speed"][0]), stored.importance_critical_speed[i]
            if not np.array_equal(a, b.values, equal_nan=True):
                report.problems.append(f"importance_critical_speed[{i}]: stored {b.values} != "
                                       f"recomputed {a}")
            report.sampled.append((-1, i))
    report.seconds = time.perf_counter() - t0
    return report


def _replayed_stage(rs: ResolvedStudy, sampler: SubsetSampler, levels: dict[str, np.ndarray],
                    stored: xr.Dataset, problems: list[str]) -> dict[str, np.ndarray]:
    """The importance stage's final values recomputed from the levels (its samples redrawn,
    which costs no model evaluation) and its stored critical speeds."""
    u = stored.importance_critical_speed.values
    aux = np.stack([stored.importance_instability_mode.values,
                    stored.importance_solver_flag.values], axis=-1).astype(float)

    def replay(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not np.array_equal(z, stored.importance_z.values):
            problems.append("importance_z: the stage's samples do not replay from the levels")
        return np.where(np.isnan(u), np.inf, u), aux

    return importance_values(run_importance(rs, subset_options(rs), levels, replay),
                             sampler.result())


__all__ = ["DEFAULT_SAMPLE", "RareVerifyReport", "verify_rare"]
