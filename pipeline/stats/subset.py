"""Subset simulation (Au & Beck 2001) of a small probability P = P[y(z) < b*], z ~ N(0, I_d).

The sampler works in the standard-normal space only (a caller maps x = F^-1(Phi(z)) itself) and
never evaluates y: it is an ask/tell state, so the evaluations can go out in blocks to any
engine. :func:`subset_simulation` drives it with a vectorised function.

Algorithm. Level 0 draws N independent samples. When a level is complete and at least
N_c = N p0 of its samples lie below b*, the run stops with
P = p_0 ... p_{m-1} n_fail / N. Otherwise the level's threshold b_k is the midpoint of the N_c-th
and the (N_c + 1)-th smallest y (just above the N_c-th when the next one is +inf), its
conditional probability is p_k = #{y < b_k} / N (N_c / N = p0 unless y ties at the quantile:
responses capped at u_max, or a chain state repeated by rejected moves; then fewer samples lie
below b_k = that value), and the samples below b_k seed the next level's chains: each seed
grows a chain to N / n_seeds states (the seed is the first state, so a level costs
N - n_seeds evaluations) by modified Metropolis (Au & Beck): per component, a Gaussian step of
spread sigma_j accepted with the standard-normal density ratio; then the whole candidate is
accepted only if y(candidate) < b_{k-1}, else the chain repeats its state. A run that reaches
``max_levels`` levels without N_c samples below b*, or whose samples all tie at the quantile,
stops unconverged (``SubsetResult.status``); its estimate is flagged and ``bound`` is the
estimated probability of the last level's event, which contains the target event.

Lock-step rounds. Within a level all chains advance together: round s (s = 1, 2, ...) asks for
one candidate per chain (fewer: a chain whose components were all rejected keeps its state and
needs no evaluation), so N = 2000, p0 = 0.1 costs 2000 evaluations at level 0, then 9 rounds of
about 200 per level.

Proposal spread. ``"adaptive"`` (default): sigma_j = min(1, lambda sigma_hat_j), sigma_hat_j the
standard deviation of the seeds' component j, and ln lambda moved by (a_s - a*) / sqrt(s) after
each round s from the round's acceptance a_s over all chains (a* = 0.44), lambda carried from
level to level, starting at 0.6: the adaptive scaling of Papaioannou et al. (2015), adapted
over lock-step rounds instead of over groups of chains run one after another. ``"unit"``:
sigma_j = 1 throughout (Au & Beck's fixed spread). At 1e-6 (N = 2000, 100 seeds, linear d = 32
and sphere d = 16; benchmarks/bench_subset.py) the adaptive spread keeps the acceptance at
0.41-0.43 where the unit one falls to 0.27-0.33 (0.1 at the deepest levels), the chain
correlation gamma at 1.9-2.1 instead of 2.6-3.1, and the empirical CoV at 0.33-0.35 instead
of 0.40-0.42, for the same evaluations: it is the default. ``"acs"``: adaptive conditional
sampling (Papaioannou et al. 2015): the candidate z' = sqrt(1 - s_j^2) z_j + s_j eps_j with
s_j = min(1, lambda sigma_hat_j) (same adaptation) leaves N(0, I) invariant, so every
component moves and only the level's event rejects (the component draws u are still taken,
so the streams stay those of the other proposals). On the linear d = 32 case at 1e-3 (N = 1000,
40 seeds) it gave gamma 1.8 against 2.0 and an empirical CoV of 0.22 against 0.26 for the same
evaluations; the rare-event studies use it.

Random numbers. Level 0 sample i draws ``standard_normal(d)`` from
``Generator(PCG64(SeedSequence(seed, spawn_key=(*prefix, 0, i, 0))))``; step s of chain c at
level k >= 1 draws ``standard_normal(d)`` (steps), then ``random(d)`` (component acceptance)
from the stream of spawn key ``(*prefix, k, c, s)``. Chains are numbered by the seeds' sample
index. Results therefore do not depend on how the evaluations are split, on the workers, or on
an interruption between levels (:meth:`SubsetSampler.to_arrays`, ``from_arrays``).

Statistics: :mod:`pipeline.stats.subset_stats` (:func:`subset_estimate` works on the arrays).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from pipeline.codes import FloatArray
from pipeline.stats.subset_stats import (
    ARRAY_KEYS,
    CONVERGED,
    MAX_LEVELS,
    RUNNING,
    STALLED,
    SubsetError,
    SubsetOptions,
    SubsetResult,
    subset_estimate,
)
from pipeline.streams import stream

_INT = np.int64
_LAMBDA_MIN, _LAMBDA_MAX = 1e-3, 1e3  # keeps an extreme acceptance run from over/underflowing


def _level_threshold(y: FloatArray, nc: int) -> float:
    ys = np.sort(y)
    lo, hi = float(ys[nc - 1]), float(ys[nc])
    if lo == hi:
        return lo  # tie at the quantile: fewer than N_c samples lie below
    if math.isinf(hi):
        return float(np.nextafter(lo, math.inf))
    return lo + 0.5 * (hi - lo)


@dataclass
class _Level:
    """Buffers of one level; chain c's states are rows start[c] .. start[c] + length[c] - 1."""

    index: int
    bound: float  # the event the level is conditioned on: y < bound (level 0: +inf)
    z: FloatArray
    y: FloatArray
    aux: FloatArray
    chain: np.ndarray
    step: np.ndarray
    parent: np.ndarray
    start: np.ndarray
    length: np.ndarray
    sigma_hat: FloatArray
    accepted: int = 0
    proposed: int = 0
    evaluations: int = 0
    threshold: float = math.nan
    n_below: int = 0
    scale: float = math.nan

    def arrays(self) -> dict[str, np.ndarray]:
        acc = self.accepted / self.proposed if self.proposed else math.nan
        return {"z": self.z.copy(), "y": self.y.copy(), "aux": self.aux.copy(),
                "chain": self.chain.copy(), "step": self.step.copy(),
                "parent": self.parent.copy(), "threshold": np.asarray(self.threshold, float),
                "n_below": np.asarray(self.n_below, _INT), "acceptance": np.asarray(acc, float),
                "scale": np.asarray(self.scale, float),
                "evaluations": np.asarray(self.evaluations, _INT)}


@dataclass
class _Round:
    z: FloatArray  # (m, d) candidates to evaluate
    rows: np.ndarray  # (m,) their rows in the level's buffers
    active_rows: np.ndarray  # (a,) rows written by this round (one per active chain)


def _rng(o: SubsetOptions, key: tuple[int, ...]) -> np.random.Generator:
    return stream(o.seed, (*o.spawn_prefix, *key))


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape:
        return False
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


class SubsetSampler:
    """Ask/tell state of one subset simulation (the algorithm: the module docstring).

    ``ask()`` gives the current round's candidates z, shape (m, d) (None when the run is
    done; m = N at level 0, at most one per chain later, possibly 0); evaluate them in any
    split and order and pass the responses, in the rows' order, to ``tell(y, aux)``. ``y``
    must not be NaN: map "no event up to the search limit" to +inf or to that limit. ``tell``
    returns True when it completed a level: then :meth:`level_arrays` of that level (or
    :meth:`to_arrays`) is the checkpoint, and :meth:`from_arrays` resumes from it bit for bit.

    Parameters
    ----------
    options : SubsetOptions
        The run's settings.
    """

    def __init__(self, options: SubsetOptions) -> None:
        self.options = options
        self._levels: list[_Level] = []
        self._status = RUNNING
        self._lam = options.initial_scale if options.proposal != "unit" else 1.0
        self._round = 0
        self._pending: _Round | None = None
        n, d, na = options.samples_per_level, options.dim, options.n_aux
        idx = np.arange(n, dtype=_INT)
        self._cur: _Level | None = _Level(
            index=0, bound=math.inf, z=np.full((n, d), np.nan), y=np.full(n, np.nan),
            aux=np.full((n, na), np.nan), chain=idx, step=np.zeros(n, _INT),
            parent=np.full(n, -1, _INT), start=idx, length=np.ones(n, _INT),
            sigma_hat=np.ones(d))

    # -- progress ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True once the run has stopped (converged, or :data:`MAX_LEVELS` / :data:`STALLED`)."""
        return self._cur is None

    @property
    def status(self) -> str:
        """"running", then "converged", "max_levels" or "stalled" (module subset_stats)."""
        return self._status

    @property
    def levels_completed(self) -> int:
        """Completed levels (each one a checkpoint)."""
        return len(self._levels)

    @property
    def round(self) -> int:
        """Round within the level in progress (level 0: 0; chain levels: 1 .. N/n_seeds - 1)."""
        return self._round

    @property
    def evaluations(self) -> int:
        """Model evaluations told so far."""
        cur = self._cur.evaluations if self._cur is not None else 0
        return sum(lv.evaluations for lv in self._levels) + cur

    # -- ask / tell ----------------------------------------------------------------------
    def ask(self) -> FloatArray | None:
        """The current round's candidates, shape (m, d); the same ones until told.

        Returns
        -------
        ndarray or None
            Candidates to evaluate, or None when the run is done.
        """
        if self._cur is None:
            return None
        if self._pending is None:
            self._pending = self._make_round(self._cur)
        return self._pending.z.copy()

    def pending_rows(self) -> np.ndarray:
        """Rows (sample numbers within the level in progress) of the asked candidates."""
        if self._pending is None:
            raise SubsetError("pending_rows: nothing asked; call ask() first")
        return self._pending.rows.copy()

    def tell(self, y: FloatArray, aux: FloatArray | None = None) -> bool:
        """Responses of the asked candidates, in their order.

        Parameters
        ----------
        y : ndarray, shape (m,)
            y(z) per candidate; +inf allowed, NaN refused.
        aux : ndarray, shape (m, n_aux), optional
            The caller's values per candidate (required when ``n_aux`` > 0), carried along
            the chains with y; NaN allowed.

        Returns
        -------
        bool
            True if this round completed a level.
        """
        o, lv, rd = self.options, self._cur, self._pending
        if lv is None or rd is None:
            raise SubsetError("tell: nothing asked" + (" (the run is done)" if lv is None else
                                                       "; call ask() first"))
        m = rd.rows.size
        ya = np.asarray(y, dtype=float)
        if ya.shape != (m,):
            raise SubsetError(f"y: shape {ya.shape}; the round asked for {m} values, shape ({m},)")
        if np.isnan(ya).any():
            raise SubsetError("y: NaN; map a response without an event (e.g. stable up to u_max) "
                              "to +inf or to the search limit")
        if o.n_aux == 0 and aux is None:
            aa = np.empty((m, 0))
        elif aux is None:
            raise SubsetError(f"aux: missing; n_aux = {o.n_aux} values per candidate expected")
        else:
            aa = np.asarray(aux, dtype=float).reshape(m, -1) if m else np.empty((0, o.n_aux))
            if aa.shape != (m, o.n_aux):
                raise SubsetError(f"aux: shape {np.shape(aux)}; expected ({m}, {o.n_aux})")
        if lv.index == 0:
            lv.y[:], lv.aux[:] = ya, aa
        else:
            ar = rd.active_rows
            lv.z[ar], lv.y[ar], lv.aux[ar] = lv.z[ar - 1], lv.y[ar - 1], lv.aux[ar - 1]
            ok = ya < lv.bound
            rows = rd.rows[ok]
            lv.z[rows], lv.y[rows], lv.aux[rows] = rd.z[ok], ya[ok], aa[ok]
            n_ok = int(np.count_nonzero(ok))
            lv.accepted += n_ok
            lv.proposed += ar.size
            if o.proposal != "unit":
                rate = n_ok / ar.size
                lam = math.log(self._lam) + (rate - o.target_acceptance) / math.sqrt(self._round)
                self._lam = min(_LAMBDA_MAX, max(_LAMBDA_MIN, math.exp(lam)))
        lv.evaluations += m
        self._pending = None
        self._round += 1
        if self._round < int(lv.length.max()):
            return False
        self._finish_level(lv)
        return True

    # -- levels --------------------------------------------------------------------------
    def _make_round(self, lv: _Level) -> _Round:
        o, d = self.options, self.options.dim
        if lv.index == 0:
            for i in range(o.samples_per_level):
                lv.z[i] = _rng(o, (0, i, 0)).standard_normal(d)
            rows = np.arange(o.samples_per_level, dtype=_INT)
            return _Round(z=lv.z.copy(), rows=rows, active_rows=rows)
        s = self._round
        active = np.flatnonzero(lv.length > s)
        rows = lv.start[active] + s
        cur = lv.z[rows - 1]
        eps = np.empty((active.size, d))
        u = np.empty((active.size, d))
        for j, c in enumerate(active):
            g = _rng(o, (lv.index, int(c), s))
            eps[j] = g.standard_normal(d)
            u[j] = g.random(d)
        if o.proposal == "acs":
            # conditional sampling: z' = sqrt(1 - s^2) z + s eps leaves N(0, 1) invariant, so
            # every component moves and only the level's event can reject
            s_acs = np.minimum(1.0, self._lam * lv.sigma_hat)
            cand = np.sqrt(1.0 - s_acs * s_acs) * cur + s_acs * eps
            return _Round(z=cand, rows=rows, active_rows=rows)
        sigma = np.minimum(1.0, self._lam * lv.sigma_hat) if o.proposal == "adaptive" else 1.0
        cand = cur + sigma * eps
        # component-wise Metropolis on the standard-normal density: accept w.p. phi(c)/phi(z)
        take = u < np.exp(np.minimum(0.5 * (cur * cur - cand * cand), 0.0))
        cand = np.where(take, cand, cur)
        moved = np.any(cand != cur, axis=1)
        return _Round(z=cand[moved], rows=rows[moved], active_rows=rows)

    def _finish_level(self, lv: _Level) -> None:
        o = self.options
        lv.scale = self._lam
        self._levels.append(lv)
        self._cur, self._round = None, 0
        n_fail = int(np.count_nonzero(lv.y < o.threshold))
        if n_fail >= o.n_chains:
            lv.threshold, lv.n_below, self._status = o.threshold, n_fail, CONVERGED
            return
        lv.threshold = _level_threshold(lv.y, o.n_chains)
        seeds = np.flatnonzero(lv.y < lv.threshold)
        lv.n_below = int(seeds.size)
        if len(self._levels) >= o.max_levels:
            self._status = MAX_LEVELS
        elif seeds.size == 0:
            self._status = STALLED
        else:
            self._cur, self._round = self._seed_level(lv, seeds), 1

    def _seed_level(self, prev: _Level, seeds: np.ndarray) -> _Level:
        o = self.options
        n, ns = o.samples_per_level, int(seeds.size)
        length = np.full(ns, n // ns, _INT)
        length[: n % ns] += 1
        start = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(_INT)
        lv = _Level(
            index=prev.index + 1, bound=prev.threshold, z=np.full((n, o.dim), np.nan),
            y=np.full(n, np.nan), aux=np.full((n, o.n_aux), np.nan),
            chain=np.repeat(np.arange(ns, dtype=_INT), length),
            step=np.arange(n, dtype=_INT) - np.repeat(start, length),
            parent=np.repeat(seeds.astype(_INT), length), start=start, length=length,
            sigma_hat=np.ones(o.dim))
        lv.z[start], lv.y[start], lv.aux[start] = prev.z[seeds], prev.y[seeds], prev.aux[seeds]
        if ns > 1:
            sd = prev.z[seeds].std(axis=0, ddof=1)
            lv.sigma_hat = np.where(sd > 0, sd, 1.0)
        return lv

    # -- checkpoints ---------------------------------------------------------------------
    def level_arrays(self, level: int) -> dict[str, np.ndarray]:
        """The arrays of one completed level (keys and shapes: :data:`ARRAY_KEYS`).

        Parameters
        ----------
        level : int
            0 .. levels_completed - 1.

        Returns
        -------
        dict of str to ndarray
        """
        if not 0 <= level < len(self._levels):
            raise SubsetError(f"level: {level} is outside the completed levels "
                              f"[0, {len(self._levels) - 1}]")
        return self._levels[level].arrays()

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The completed levels stacked along a leading level axis (the level in progress is
        not included: resuming restarts it).

        Returns
        -------
        dict of str to ndarray
            Keys of :data:`ARRAY_KEYS`, each with a leading axis of length levels_completed.
        """
        o = self.options
        if not self._levels:
            n, d = o.samples_per_level, o.dim
            shapes = {"z": ((0, n, d), float), "y": ((0, n), float),
                      "aux": ((0, n, o.n_aux), float), "chain": ((0, n), _INT),
                      "step": ((0, n), _INT), "parent": ((0, n), _INT),
                      "n_below": ((0,), _INT), "evaluations": ((0,), _INT)}
            return {k: np.empty(*shapes.get(k, ((0,), float))) for k in ARRAY_KEYS}
        per = [lv.arrays() for lv in self._levels]
        return {k: np.stack([a[k] for a in per]) for k in ARRAY_KEYS}

    @classmethod
    def from_arrays(cls, options: SubsetOptions, arrays: Mapping[str, np.ndarray]
                    ) -> SubsetSampler:
        """Resume from :meth:`to_arrays` (or the stored levels stacked the same way).

        The stored levels are replayed through the sampler itself: every candidate is drawn
        again from its (level, chain, step) stream and compared with the stored state, which
        must be either that candidate (accepted: its stored y is told) or the previous state
        (rejected). Any mismatch (other options or seed, corrupted arrays) raises.

        Parameters
        ----------
        options : SubsetOptions
            The same options as the interrupted run.
        arrays : mapping of str to ndarray
            Keys of :data:`ARRAY_KEYS`, leading axis = levels completed (0 allowed).

        Returns
        -------
        SubsetSampler
            At the start of the next level (or done), identical to the uninterrupted run.
        """
        missing = [key for key in ARRAY_KEYS if key not in arrays]
        if missing:
            raise SubsetError(f"arrays: missing {', '.join(missing)}")
        a = {key: np.asarray(arrays[key]) for key in ARRAY_KEYS}
        n_lev = a["y"].shape[0] if a["y"].ndim else 0
        n = options.samples_per_level
        want = {"z": (n, options.dim), "y": (n,), "aux": (n, options.n_aux), "chain": (n,),
                "step": (n,), "parent": (n,)}
        for key in ARRAY_KEYS:
            if a[key].shape != (n_lev, *want.get(key, ())):
                raise SubsetError(f"arrays: {key} has shape {a[key].shape}; expected "
                                  f"{(n_lev, *want.get(key, ()))} for these options")
        if n_lev > options.max_levels:
            raise SubsetError(f"arrays: {n_lev} levels; max_levels = {options.max_levels}")
        s = cls(options)
        for lev in range(n_lev):
            if s.done:
                raise SubsetError(f"arrays: level {lev} follows a run that stopped ({s.status})")
            while s.levels_completed == lev:
                z = s.ask()
                rows = s.pending_rows()
                stored = a["z"][lev][rows]
                if lev == 0:
                    if not _equal(stored, np.asarray(z)):
                        raise SubsetError("arrays: level 0 samples differ from their streams "
                                          "(other seed, spawn_prefix or dim?)")
                    s.tell(a["y"][0], a["aux"][0])
                    continue
                # a stored state equal to its candidate was accepted; otherwise rejected
                acc = np.all(stored == z, axis=1)
                s.tell(np.where(acc, a["y"][lev][rows], np.inf),
                       np.where(acc[:, None], a["aux"][lev][rows], np.nan))
            got = s._levels[lev].arrays()
            bad = [key for key in ARRAY_KEYS if not _equal(got[key], a[key][lev])]
            if bad:
                raise SubsetError(f"arrays: level {lev} does not replay ({', '.join(bad)} "
                                  "differ): other options, or corrupted arrays")
        return s

    # -- estimate ------------------------------------------------------------------------
    def result(self) -> SubsetResult:
        """The estimate (see :class:`SubsetResult`) of the completed levels.

        Before the run is done its status is "running" and it reads like an unconverged one
        (``bound`` is the probability of the last level's event).

        Returns
        -------
        SubsetResult
        """
        if not self._levels:
            raise SubsetError("result: no level completed yet")
        o = self.options
        return subset_estimate(self.to_arrays(), o.threshold, confidence=o.confidence,
                               status=self._status)


__all__ = ["SubsetSampler"]
