"""Windows of a long train: the layout, and each window's parts as a train of its own.

A window is a run of cars [start, stop) of the train that *owns* the cars [own_lo, own_hi)
(its block). Its parts are those of the sub-train: its cars and couplers, the nose terms only
if it holds car 1, the tail terms only if it holds car N, and its cut couplers' springs and
dampers acting with the outside neighbour at rest (the rigid-joint form: the cut joint pinned),
so that a car at a cut keeps its interior stiffness. Windows of equal length and cuts are
assembled together (:func:`window_parts`) and searched in one lock-step batch of the dense
search (:func:`search_windows`). Used by :mod:`pipeline.dynamics.long_search`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.codes import FloatArray
from pipeline.dynamics.hidden import Crossing
from pipeline.dynamics.search import SearchResult, search_parts
from pipeline.model.banded import BandedParts
from pipeline.model.base import Parameters
from pipeline.model.matrices import MatrixParts, TrainBatch
from pipeline.model.parameters import TrainParameters

PARTS = ("M", "C0", "C1", "K0", "K2")


@dataclass(frozen=True)
class WindowOptions:
    """Window layout: ``block`` cars owned per window, ``margin`` cars on each side,
    ``max_grow`` doublings of the margin for a window whose critical mode is not owned, and
    ``order_margin``: windows whose onsets lie this close above the best refined onset (plus
    ``shift_factor`` times the largest window shift seen) are refined too; ``scan_step``:
    the largest step of the scan of an examined window past its first onset, up to that
    limit (:func:`pipeline.dynamics.hidden.scan_window`).

    ``shift_factor`` is 3, not more: the largest shift seen only grows, and each widening of
    the limit brings in windows of more extended modes, whose refined onsets move further
    from their windows' and widen it again. At 10 the LEB train of 1024 cars (bench_long)
    refined 62 windows in 3477 solves (11 s; the largest shift 0.19), at 3 in 565 solves
    (1.6 s), with the same onset; at N = 256, 50 trains, 3 gives the dense search's onset,
    kind and mode on all 50, no dense fallback."""

    block: int = 16
    margin: int = 16
    max_grow: int = 2
    order_margin: float = 0.1
    scan_step: float = 0.05
    shift_factor: float = 3.0

    def __post_init__(self) -> None:
        if (self.block < 1 or self.margin < 1 or self.max_grow < 0
                or not self.order_margin >= 0 or not self.scan_step > 0
                or not self.shift_factor >= 0):
            raise ValueError(f"WindowOptions: block, margin >= 1, max_grow, order_margin, "
                             f"shift_factor >= 0 and scan_step > 0, got {self}")


DEFAULT_WINDOWS = WindowOptions()
# per model, from the localization length at the critical frequency (LTB ~2 cars, LEB ~14)
# and the window-to-train shifts of onsets measured on 50 trains of 256 cars (LTB <= 7e-3,
# LEB ~ 2e-2; bench_long accuracy)
MODEL_WINDOWS = {"LTB": WindowOptions(block=12, margin=6, order_margin=0.02),
                 "LEB": WindowOptions(block=16, margin=16, order_margin=0.1)}


def default_windows(params: TrainParameters | TrainBatch[Parameters]) -> WindowOptions:
    """The window layout for a train's model (``MODEL_WINDOWS``).

    Parameters
    ----------
    params
        A train or a batch.

    Returns
    -------
    WindowOptions
        The layout.
    """
    base = params if isinstance(params, TrainParameters) else params.base
    return MODEL_WINDOWS.get(base.model, DEFAULT_WINDOWS)


@dataclass(frozen=True)
class Window:
    """Cars [start, stop) of a train; it owns cars [own_lo, own_hi)."""

    start: int
    stop: int
    own_lo: int
    own_hi: int


def layout(n_cars: int, opts: WindowOptions) -> list[Window]:
    """The windows of an N-car train (W = block + 2 margin cars each; needs N >= W).

    Parameters
    ----------
    n_cars
        N.
    opts
        The layout.

    Returns
    -------
    list of Window
        Blocks partition the cars; each window holds its blocks with >= margin cars to each
        cut (windows at the train's ends are shifted inward, and blocks sharing a window are
        merged into one).
    """
    W = opts.block + 2 * opts.margin
    if n_cars < W:
        raise ValueError(f"layout: N = {n_cars} is shorter than a window ({W} cars)")
    out: list[Window] = []
    for lo in range(0, n_cars, opts.block):
        hi = min(lo + opts.block, n_cars)
        s = min(max(lo - opts.margin, 0), n_cars - W)
        if out and out[-1].start == s:
            out[-1] = Window(s, s + W, out[-1].own_lo, hi)
        else:
            out.append(Window(s, s + W, lo, hi))
    return out


def _cut_triplets(arrays: dict[str, FloatArray], members: list[int], wins: list[Window],
                  n_cars: int, shear: bool) -> dict[str, list[tuple[list[int], list[int],
                                                                 FloatArray]]]:
    """The cut couplers' springs and dampers with the outside neighbour at rest, for windows
    of equal length and equal cuts (values stacked over the windows)."""
    out: dict[str, list[tuple[list[int], list[int], FloatArray]]] = {"K0": [], "C0": []}
    w0 = wins[0]
    W = w0.stop - w0.start
    mem = np.array(members)
    starts = np.array([w.start for w in wins])
    sides = []
    if w0.start > 0:
        sides.append((starts - 1, 0, 1.0))
    if w0.stop < n_cars:
        sides.append((starts + W - 1, W - 1, -1.0))
    for c, car, sign in sides:
        ia = 2 * car + 1
        for part, key in (("K0", "k_alpha"), ("C0", "c_alpha")):
            out[part].append(([ia], [ia], arrays[key][mem, c][:, None]))
        if shear:  # b = e(y) - l e(alpha) (left cut), -(e(y) + l e(alpha)) (right cut)
            iy = 2 * car
            la = -sign * arrays["half_length"][mem, starts + car]
            for part, key in (("K0", "k_eta"), ("C0", "c_eta")):
                v = arrays[key][mem, c]
                out[part].append(([iy, iy, ia, ia], [iy, ia, iy, ia],
                                  np.stack([v, v * la, v * la, v * la * la], axis=1)))
    return out


def window_parts(base: TrainParameters, arrays: dict[str, FloatArray], members: list[int],
                 wins: list[Window], n_cars: int) -> tuple[MatrixParts, int]:
    """Dense solver parts of windows of equal length and equal cuts, stacked, and the full
    DOF of their first DOF relative to their first car.

    A window is a train of its own (nose terms only if it holds car 1, tail terms only if
    it holds car N) whose cut couplers hold it to neighbours at rest: their springs and
    dampers act with the outside car fixed, and in the rigid-joint form the cut joint is
    pinned (its DOF dropped). So a car at a cut keeps its interior stiffness.

    Parameters
    ----------
    base
        Scalars of the train.
    arrays
        Per-car / per-coupler fields of the batch.
    members
        The member of each window.
    wins
        The windows (equal length; all or none at car 1, all or none at car N).
    n_cars
        N of the train.

    Returns
    -------
    (MatrixParts, int)
        The windows' parts (len(wins), n_w, n_w), in the solver form of the train, and the
        offset: window DOF i is full DOF (start or 2 start) + offset + i.
    """
    from pipeline.model.banded import cached_pattern, element_triplets, joint_triplets

    w0 = wins[0]
    W = w0.stop - w0.start
    sc = base.replace(f_n=base.f_n if w0.start == 0 else 1.0,
                      f_t=base.f_t if w0.stop == n_cars else 1.0,
                      C_b=base.C_b if w0.stop == n_cars else 0.0)
    mem = np.array(members)
    cars = np.array([np.arange(w.start, w.stop) for w in wins])
    wa = {k: (np.take_along_axis(v[mem], cars, axis=1) if v.shape[1] == n_cars
              else np.take_along_axis(v[mem], cars[:, :-1], axis=1))
          for k, v in arrays.items()}
    shear = not base.rigid_joints
    trip = element_triplets(sc, wa, shear)
    for part, extra in _cut_triplets(arrays, members, wins, n_cars, shear).items():
        r, c, v = trip[part]
        trip[part] = (np.concatenate([r] + [np.asarray(e[0]) for e in extra]),
                      np.concatenate([c] + [np.asarray(e[1]) for e in extra]),
                      np.concatenate([v] + [e[2] for e in extra], axis=1))
    if base.rigid_joints:
        trip = {k: joint_triplets(v, wa["half_length"]) for k, v in trip.items()}
        n, p = W + 1, 2
    else:
        n, p = 2 * W, 3
    key = ("window", W, w0.start == 0, w0.stop == n_cars, shear, base.rigid_joints)
    bp = BandedParts(**{k: cached_pattern(key + (k,), r, c, n, p).scatter(v)
                        for k, (r, c, v) in trip.items()}, p=p, joints=base.rigid_joints)
    d = bp.dense()
    off = 0
    if base.rigid_joints:
        keep = np.arange(n)
        if w0.start > 0:
            keep = keep[1:]
            off = 1
        if w0.stop < n_cars:
            keep = keep[:-1]
        d = MatrixParts(*(getattr(d, k)[:, keep][:, :, keep] for k in PARTS))
    return d, off




def _stack(ps: list[MatrixParts]) -> MatrixParts:
    return MatrixParts(*(np.concatenate([getattr(p, k) for p in ps]) for k in PARTS))


@dataclass
class Pending:
    """A searched window: its onset, parts, DOF offset and how often it was grown; ``pair``:
    for a branch its search did not report, its crossing (:mod:`pipeline.dynamics.hidden`;
    its ``r.mode`` is 0: not labelled yet)."""

    w: Window
    parts: MatrixParts
    off: int
    r: SearchResult
    grown: int
    pair: Crossing | None = None

    @property
    def u(self) -> float:
        return self.r.u if math.isfinite(self.r.u) else math.inf


def search_windows(base: TrainParameters, arrays: dict[str, FloatArray],
                    items: list[tuple[int, Window, int]], n_cars: int, u_max: float
                    ) -> list[Pending]:
    """Dense searches of windows (member, window, grown): those of equal length and cuts
    assembled together, those of equal size searched in one lock-step batch.

    Parameters
    ----------
    base : TrainParameters
        The ordered train.
    arrays : dict
        The batch's per-car and per-coupler arrays (``TrainBatch.arrays``).
    items : list of (int, Window, int)
        Per search: the batch member, its window and how often the window has grown.
    n_cars : int
        Cars of the whole train.
    u_max : float
        Upper end of the speed range searched.

    Returns
    -------
    list of Pending
        One per item, in order: the window's parts, its DOF offset in the train and its
        search result.
    """
    kinds: dict[tuple[int, bool, bool], list[int]] = {}
    for i, (_, w, _) in enumerate(items):
        kinds.setdefault((w.stop - w.start, w.start == 0, w.stop == n_cars), []).append(i)
    built: list[tuple[MatrixParts, int, int]] = []  # (parts of a kind, offset, row) per item
    slot: list[tuple[int, int]] = [(0, 0)] * len(items)
    groups: list[tuple[MatrixParts, int]] = []
    for rows in kinds.values():
        d, off = window_parts(base, arrays, [items[i][0] for i in rows],
                              [items[i][1] for i in rows], n_cars)
        groups.append((d, off))
        for k, i in enumerate(rows):
            slot[i] = (len(groups) - 1, k)
    del built
    by_size: dict[int, list[int]] = {}
    for i in range(len(items)):
        by_size.setdefault(groups[slot[i][0]][0].n, []).append(i)
    out: list[Pending | None] = [None] * len(items)
    for rows in by_size.values():
        one = [_member_parts(groups[slot[i][0]][0], slot[i][1]) for i in rows]
        res = search_parts(_stack(one), u_max)
        for i, part, r in zip(rows, one, res, strict=True):
            b, w, g = items[i]
            base_off = w.start if base.rigid_joints else 2 * w.start
            out[i] = Pending(w, part, base_off + groups[slot[i][0]][1], r, g)
    return [p for p in out if p is not None]


def _member_parts(d: MatrixParts, k: int) -> MatrixParts:
    return MatrixParts(*(getattr(d, f)[k:k + 1] for f in PARTS))


__all__ = ["DEFAULT_WINDOWS", "MODEL_WINDOWS", "PARTS", "Pending", "Window", "WindowOptions",
           "default_windows", "layout", "search_windows", "window_parts"]
