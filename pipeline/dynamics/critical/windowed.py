"""The windowed method: the critical speed of long trains from the dense search on
overlapping windows, refined exactly on the whole train (O(N) per step).

The modes of a long disordered train are localized (docs/model.md): a mode whose amplitude
has decayed to e^-(gamma g) at g cars from its peak is, to that order, a mode of any window
of the train that holds those cars. So, per train:

1. **Windows.** The cars are cut into blocks of ``block`` cars; window k is block k with
   ``margin`` cars on each side (shifted inward at the train's ends, so all windows have
   W = block + 2 margin cars). A window is a train of its own: its cars and couplers, free at
   its cuts, with the nose terms only if it holds car 1 and the tail terms only if it holds
   car N. A mode is *owned* by the window whose block holds its peak car.
2. **Window searches.** The dense search (:func:`pipeline.dynamics.search.search_parts`)
   runs on all windows of all trains in lock-step, each a 4W x 4W problem. Its safety argument
   holds for each window's own spectrum: every eigenvalue of window k is stable below the
   window's onset u_k.
3. **Candidates.** In increasing u_k: the window's critical eigenpair at u_k (one dense solve
   of the window) must be owned, at u_k and at u = 0 (its mode at rank ``mode`` of the
   window's u = 0 modes); a window whose critical mode is not owned (a mode at a cut) is
   searched again grown to own the critical mode's peak car too, with twice the margin, up to
   ``max_grow`` times; then the train falls back to the dense search of the whole train.
4. **Refinement.** An owned candidate is refined on the full train (:mod:`.banded_eig`):
   Newton in u on Re lambda = 0 with the banded LU of the full quadratic problem, O(N) per
   step, so u is exact to rounding. Its mode number is the rank of the branch's u = 0
   frequency among the full train's, from two Sylvester counts
   (:func:`pipeline.dynamics.banded_modal.sylvester_count`): of the train's mode nearest the
   window's u = 0 mode of that label, or, when the window's branch is not the train's (MAC <
   ``MAC_MIN`` at u = 0 or at onset) or has no label (5), of the train's branch continued
   down to u = 0 (:meth:`~.banded_eig.BandedQuadratic.to_rest`, banded solves). The mode is
   flagged AMBIGUOUS when neither is clear, or when the window's onset pair is not the
   train's. Windows whose u_k lies within ``order_margin`` (plus ``shift_factor`` times the
   largest window-to-full shift seen, of refined pairs that are their window's branch: MAC
   >= ``SHIFT_MAC``) of the best refined onset are refined too, and the lowest refined onset
   wins. A refinement that does not converge sends the train to the dense search, unless
   its window onset lies above the best by more than ``order_margin`` plus the largest
   shift seen.
5. **Past the first onset.** A window's search stops at its first onset, but a second branch
   of the same window can be the train's first onset (its window error can exceed the gap:
   LEB, N = 256, a mode extended over 80 cars, moved by 5e-2 by windows of 48, hid behind a
   localized one 7e-3 above it). So every examined window is scanned past its first onset up
   to that same limit (:func:`pipeline.dynamics.hidden.scan_window`), and each branch that
   turns unstable there is a candidate as in 3 and 4.

What is bounded, and what is assumed. The dense search bounds each window's branches (its
Hermite safety test). A full-train mode equals a window mode up to the window error (the
refinement measures it: ``window_shift`` = |u_full - u_window| of the winning onset). The
scan of 5 sees each window's eigenvalues at steps of ``scan_step`` (a branch unstable only
between two of them is missed). The method assumes that every full-train mode on [0, u_cr]
has a window whose error on it is below the ordering limit (checked for the critical mode
only, at u = 0 and at onset); trains whose modes are extended over more than a window (the
ordered train, weak disorder, the LEB train's long localization length) need larger margins
or the dense search. ``"auto"`` picks this method for trains of more than
``DENSE_MAX_CARS`` cars that are at least three windows long; shorter ones take the dense
method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import ClassVar, cast

import numpy as np

from pipeline.codes import FloatArray, InstabilityKind, SearchFlag
from pipeline.dynamics.banded_eig import BandedQuadratic, Pair
from pipeline.dynamics.critical.base import CriticalSpeed, CriticalSpeedMethod
from pipeline.dynamics.hidden import Crossing, Known, scan_window
from pipeline.dynamics.modal.banded import sylvester_count
from pipeline.dynamics.modal.dense import symmetric_modes
from pipeline.dynamics.search import SearchResult, search_parts
from pipeline.dynamics.system import System
from pipeline.dynamics.tracking import state_eig
from pipeline.dynamics.windows import (
    DEFAULT_WINDOWS,
    MODEL_WINDOWS,
    Pending,
    Window,
    WindowOptions,
    default_windows,
    layout,
    search_windows,
    window_parts,
)
from pipeline.model.banded import BandedParts
from pipeline.model.base import MatrixParts
from pipeline.model.parameters import TrainParameters

DENSE_MAX_CARS = 96  # auto: the dense search of the whole train up to this N (benchmark)
SHIFT_MAX = 1e-2  # a refined onset this far from its window's: margins doubled, searched again
RANK_REL = 1e-11  # Sylvester counts at w^2 (1 -/+ this) give a branch's rank at u = 0


@dataclass
class LongResult:
    """Lowest onset of one long train (as :class:`pipeline.dynamics.search.SearchResult`),
    with the window diagnostics: ``n_windows`` searched (regrown ones included),
    ``window_solves`` (eigen-solves of all its windows), ``n_lu`` (banded LUs of the
    refinement), ``window_shift`` (|u_full - u_window| of the winning onset; the guard
    ``SHIFT_MAX`` reads it), ``max_shift`` (the largest over all refined onsets),
    ``residual`` (backward error of the refined pair) and ``method`` ("windows" or "dense")."""

    u: float
    kind: InstabilityKind
    mode: int
    frequency: float
    flag: SearchFlag
    n_windows: int = 0
    window_solves: int = 0
    n_lu: int = 0
    window_shift: float = 0.0
    max_shift: float = 0.0
    residual: float = math.nan
    method: str = "windows"
    notes: list[str] = field(default_factory=list)

    @property
    def n_solves(self) -> int:
        """The window solves, under the name the dense search's results use."""
        return self.window_solves


def _dof_car(joints: bool, n_dof: int) -> np.ndarray:
    """Car of each DOF (joint i sits between cars i - 1 and i: counted to car min(i, N-1))."""
    if joints:
        return np.minimum(np.arange(n_dof), n_dof - 2)
    return np.arange(n_dof) // 2


def _peak_car(x: np.ndarray, joints: bool, scale: np.ndarray) -> int:
    """Car of a displacement vector's largest scaled component."""
    return int(_dof_car(joints, x.size)[int(np.argmax(np.abs(x) * scale))])


def _dof_scale(n_dof: int, joints: bool, half_length: FloatArray) -> np.ndarray:
    """Per DOF, what turns it into an end displacement (1 for y and joints, l for alpha)."""
    if joints:
        return np.ones(n_dof)
    s = np.ones(n_dof)
    s[1::2] = half_length
    return s


def long_critical_speeds(system: System, u_max: float = 15.0, *,
                         windows: WindowOptions | None = None) -> list[LongResult]:
    """Critical speed of every member of a batch of long trains (windows + exact refinement).

    Parameters
    ----------
    system
        The trains (a banded model; N >= block + 2 margin).
    u_max
        Highest speed searched.
    windows
        The window layout (default: :func:`default_windows`). A member whose refined onset
        lies more than ``SHIFT_MAX`` from its window's is searched again with the margins
        doubled (the windows were too short for its localization length), ``max_grow``
        times, then densely.

    Returns
    -------
    list of LongResult
        One per member.
    """
    assert system.batch is not None and system.banded is not None
    opts = default_windows(system.batch) if windows is None else windows
    base, arrays = cast(TrainParameters, system.batch.base), system.batch.arrays  # banded: trains
    B, N = arrays["mass"].shape
    full = system.banded
    out: list[LongResult | None] = [None] * B
    todo = list(range(B))
    spent = [(0, 0)] * B  # windows and solves of earlier rounds
    for grow in range(opts.max_grow + 1):
        cur = replace(opts, margin=opts.margin * 2**grow)
        if N < 3 * (cur.block + 2 * cur.margin) // 2:  # windows about as long as the train
            for b in todo:
                out[b] = _dense_fallback(system, b, u_max, ["train too short for windows"])
            todo = []
            break
        lay = layout(N, cur)
        # the windows of all members in lock-step, one search per window size
        pend = search_windows(base, arrays, [(b, w, 0) for b in todo for w in lay], N, u_max)
        K = len(lay)
        again = []
        for i, b in enumerate(todo):
            r = _finish(system, b, N, full, pend[i * K:(i + 1) * K], u_max, cur)
            r.n_windows += spent[b][0]
            r.window_solves += spent[b][1]
            if r.method == "windows" and r.window_shift > SHIFT_MAX and grow < opts.max_grow:
                spent[b] = (r.n_windows, r.window_solves)
                again.append(b)
            else:
                out[b] = r
        todo = again
        if not todo:
            break
    for b in todo:
        out[b] = _dense_fallback(system, b, u_max, ["window shift above SHIFT_MAX"])
    return [r for r in out if r is not None]


def _window_pair(pw: Pending) -> tuple[complex, np.ndarray]:
    """The window's critical eigenpair at its onset (one dense solve of the window)."""
    lam, V = state_eig(pw.parts, pw.r.u)
    assert V is not None
    lam, V = lam[0], V[0]
    target = 1j * pw.r.frequency if pw.r.kind == InstabilityKind.FLUTTER else 0.0
    j = int(np.argmin(np.abs(lam - target)))
    return complex(lam[j]), V[:pw.parts.n, j]


MAC_MIN = 0.99  # window mode against the full train's (u = 0 and onset): below, AMBIGUOUS
#: a refined onset's shift from its window's counts as a window error (widening the ordering
#: limit) when the refined pair is the window's branch: MAC at least this
SHIFT_MAC = 0.9


def _mac(a: np.ndarray, b: np.ndarray, M: np.ndarray, p: int) -> float:
    """Mass-weighted MAC of two displacement vectors."""
    from pipeline.model.banded import band_matvec

    ab = abs(np.vdot(a, band_matvec(M, p, b))) ** 2
    return float(ab / (abs(np.vdot(a, band_matvec(M, p, a))) * abs(np.vdot(b, band_matvec(
        M, p, b)))))


def _rank0(full: BandedParts, b: int, x0: np.ndarray, w2: float) -> tuple[int, bool]:
    """Rank at u = 0 of the full-train mode near (w2, x0): (rank, unambiguous). Ambiguous
    when the Sylvester counts do not differ by one, or the full-train mode is not the
    window's (MAC < ``MAC_MIN``: the window's mode is not a mode of the train)."""
    from scipy.linalg import solve_banded

    from pipeline.model.banded import band_matvec

    p = full.p
    K, M = full.K0[b], full.M[b]
    x = x0.copy()
    lam = w2
    for _ in range(8):  # Rayleigh quotient iteration on the full train (banded solves)
        try:
            v = solve_banded((p, p), K - lam * M, band_matvec(M, p, x))
        except (np.linalg.LinAlgError, ValueError):
            break
        x = v / np.linalg.norm(v)
        new = float(x @ band_matvec(K, p, x) / (x @ band_matvec(M, p, x)))
        done = abs(new - lam) <= 1e-15 * abs(new)
        lam = new
        if done:
            break
    lo = sylvester_count(full, b, lam * (1 - RANK_REL))
    hi = sylvester_count(full, b, lam * (1 + RANK_REL))
    same = _mac(x0, x, M, p) >= MAC_MIN
    return lo + 1, lo >= 0 and hi == lo + 1 and same


def _rank_at_rest(full: BandedParts, b: int, bq: BandedQuadratic, pr: Pair
                  ) -> tuple[int, bool]:
    """Mode number of the full train's branch through the onset pair ``pr``: continued down
    to u = 0 (:meth:`BandedQuadratic.to_rest`), then ranked among the train's u = 0 modes
    (:func:`_rank0` from its vector there). (rank, unambiguous); (0, False) when the
    continuation loses the branch."""
    rest = bq.to_rest(pr)
    if rest is None:
        return 0, False
    x = rest.x * np.exp(-1j * np.angle(rest.x[int(np.argmax(np.abs(rest.x)))]))
    return _rank0(full, b, x.real.copy(), float(abs(rest.lam) ** 2))


def _grow(w: Window, peaks: list[int], margin: int, n_cars: int) -> Window:
    """The window grown to own the cars up to the given peak cars too, with ``margin`` cars
    on each side (clipped at the train's ends)."""
    lo, hi = min([w.own_lo] + peaks), max([w.own_hi] + [c + 1 for c in peaks])
    return Window(max(lo - margin, 0), min(hi + margin, n_cars), lo, hi)


@dataclass
class _Scan:
    """An examined window, scanned past its first onset up to ``to`` (``known``: its branches
    unstable there, :data:`pipeline.dynamics.hidden.Known`)."""

    pw: Pending
    to: float
    known: Known


def _hidden(pw: Pending, c: Crossing) -> Pending:
    """A branch of pw's window found by its scan, as a candidate (label unknown: mode 0)."""
    kind = InstabilityKind.DIVERGENCE if c.lam.imag == 0 else InstabilityKind.FLUTTER
    r = SearchResult(c.u, kind, 0, abs(c.lam.imag), 0, SearchFlag(0))
    return Pending(pw.w, pw.parts, pw.off, r, pw.grown, c)


def _finish(system: System, b: int, N: int, full: BandedParts, pend: list[Pending],
            u_max: float, opts: WindowOptions) -> LongResult:
    """One member's windows: ownership, regrowth, the scan past each examined window's first
    onset (:mod:`.hidden`), refinement, mode number."""
    assert system.batch is not None
    base, arrays = cast(TrainParameters, system.batch.base), system.batch.arrays  # banded: trains
    joints = full.joints
    hl = arrays["half_length"][b]
    n_full = full.n
    scale_full = _dof_scale(n_full, joints, hl)
    bq = BandedQuadratic(full, b)
    n_windows, solves = len(pend), sum(p.r.n_solves for p in pend)
    best: LongResult | None = None
    max_shift = 0.0
    flag = SearchFlag(0)
    notes: list[str] = []
    pend = list(pend)
    scans: list[_Scan] = []
    while True:
        limit = (math.inf if best is None
                 else best.u + opts.order_margin + opts.shift_factor * max_shift)
        for s in scans:  # the branches the searches of examined windows did not report
            top = min(limit, u_max)
            if s.to < top:
                found, s.known, k = scan_window(s.pw.parts, s.known, s.to, top, opts.scan_step)
                s.to, solves = top, solves + k
                pend.extend(_hidden(s.pw, c) for c in found)
        pend.sort(key=lambda q: q.u)
        if not pend or not math.isfinite(pend[0].u) or pend[0].u > limit:
            break
        pw = pend.pop(0)
        r, w = pw.r, pw.w
        lam, xw = _window_pair(pw) if pw.pair is None else (pw.pair.lam, pw.pair.x)
        x = np.zeros(n_full, dtype=complex)
        x[pw.off:pw.off + xw.size] = xw
        w2v, Phi = symmetric_modes(pw.parts.M[0], pw.parts.K0[0])
        if pw.pair is not None:  # found by a scan: refined if owned at onset (else its own
            # window's search or scan has it)
            if not w.own_lo <= _peak_car(x, joints, scale_full) < w.own_hi:
                continue
        else:
            w2, phi = float(w2v[r.mode - 1]), Phi[:, r.mode - 1]
            x0 = np.zeros(n_full)
            x0[pw.off:pw.off + phi.size] = phi
            peaks = [_peak_car(x, joints, scale_full), _peak_car(x0, joints, scale_full)]
            owned = all(w.own_lo <= c < w.own_hi for c in peaks)
            if not owned:
                if best is not None and pw.u >= best.u:
                    # its own cars are stable up to the best onset, but for the branches
                    # its search did not report
                    scans.append(_Scan(pw, pw.u, [xw]))
                    continue
                if pw.grown >= opts.max_grow:
                    notes.append(f"window {w.start}-{w.stop}: critical mode not owned")
                    return _dense_fallback(system, b, u_max, notes)
                nw = _grow(w, peaks, opts.margin * 2 ** (pw.grown + 1), N)
                if nw.stop - nw.start >= N:
                    return _dense_fallback(system, b, u_max, notes + ["window grew to N"])
                pend.extend(search_windows(base, arrays, [(b, nw, pw.grown + 1)], N, u_max))
                n_windows += 1
                solves += pend[-1].r.n_solves
                continue
            scans.append(_Scan(pw, pw.u, [xw]))
        cflag = SearchFlag(r.flag)  # the flags of this candidate (the winner's are returned)
        if r.kind == InstabilityKind.DIVERGENCE:
            pr, steps = bq.divergence(x, r.u)
            u_on, freq = pr.u, 0.0
        else:
            pr, steps = bq.onset(lam, x, r.u)
            u_on, freq = pr.u, abs(pr.lam.imag)
        if steps >= 30 or not abs(pr.u - r.u) < 0.5:
            if best is not None and r.u > best.u + opts.order_margin + max_shift:
                # earlier than the best only with a window error beyond every one measured
                notes.append(f"window {w.start}-{w.stop}: not refined, u = {r.u:.4g}")
                continue
            notes.append(f"window {w.start}-{w.stop}: refinement did not converge")
            return _dense_fallback(system, b, u_max, notes)
        same = _mac(x, pr.x, full.M[b], full.p)
        if same >= SHIFT_MAC:  # (else Newton went to another branch: no window error)
            max_shift = max(max_shift, abs(pr.u - r.u))
        if r.kind == InstabilityKind.FLUTTER and same < MAC_MIN:
            cflag |= SearchFlag.AMBIGUOUS  # the window's onset mode is not the train's
        if best is not None and u_on >= best.u:
            continue
        mode, clear = 0, False
        if pw.pair is None:  # the window search's label, as the train's mode at u = 0
            mode, clear = _rank0(full, b, x0, w2)
        elif r.kind == InstabilityKind.DIVERGENCE:  # (no label: rare, left to the dense search)
            notes.append(f"window {w.start}-{w.stop}: scanned divergence branch")
            return _dense_fallback(system, b, u_max, notes)
        if r.kind == InstabilityKind.FLUTTER and (not clear or same < MAC_MIN):
            # no window label, or the window's branch is not the train's: the train's branch
            # continued down to u = 0, ranked there
            mode, clear = _rank_at_rest(full, b, bq, pr)
        if not clear:
            cflag |= SearchFlag.AMBIGUOUS
        best = LongResult(u_on, r.kind, mode, freq, cflag, residual=pr.residual,
                          window_shift=abs(u_on - r.u))
    if best is None:
        return LongResult(math.nan, InstabilityKind.NONE, 0, math.nan, flag, n_windows, solves,
                          bq.n_lu, 0.0, method="windows", notes=notes)
    best.n_windows, best.window_solves, best.n_lu = n_windows, solves, bq.n_lu
    best.max_shift = max_shift
    best.notes = notes
    return best


def _dense_fallback(system: System, b: int, u_max: float, notes: list[str]) -> LongResult:
    """Member b by the dense search of the whole train (the system's dense parts)."""
    p = system.parts
    one = MatrixParts(p.M[b:b + 1], p.C0[b:b + 1], p.C1[b:b + 1], p.K0[b:b + 1], p.K2[b:b + 1])
    r = search_parts(one, u_max)[0]
    return LongResult(r.u, r.kind, r.mode, r.frequency, r.flag, window_solves=r.n_solves,
                      method="dense", notes=notes)


class WindowedSearch(CriticalSpeedMethod):
    """The windowed search of long trains (module docstring). ``"auto"`` picks it for a
    banded model's trains of more than :data:`DENSE_MAX_CARS` cars that are at least three
    windows long (shorter trains: the dense method).

    Parameters
    ----------
    windows : WindowOptions or None
        The window layout (default per model, :data:`MODEL_WINDOWS`).
    """

    name: ClassVar[str] = "windowed"

    def __init__(self, *, windows: WindowOptions | None = None) -> None:
        self.windows = windows

    @classmethod
    def suits(cls, system: System) -> bool:
        """A banded model's train above ``DENSE_MAX_CARS`` cars and three windows."""
        if system.banded is None or system.batch is None:
            return False
        opts = default_windows(system.batch)
        return system.n_sites > max(DENSE_MAX_CARS, 3 * (opts.block + 2 * opts.margin))

    def solve(self, system: System, u_max: float) -> CriticalSpeed:
        """The windowed search of every member; ``details``: ``n_windows``,
        ``window_shift`` and ``dense_fallback`` per train.

        Parameters
        ----------
        system : System
            Trains of a banded model.
        u_max : float
            Highest speed searched.

        Returns
        -------
        CriticalSpeed
        """
        if system.banded is None:
            raise ValueError(f"method: 'windowed' needs a model with a banded assembly (the "
                             f"trains), not {system.model.name if system.model else 'parts'}")
        res = long_critical_speeds(system, u_max, windows=self.windows)
        return CriticalSpeed(
            np.array([r.u for r in res], dtype=float),
            np.array([r.kind for r in res], dtype=np.int8),
            np.array([r.mode for r in res], dtype=np.int64),
            np.array([r.frequency for r in res], dtype=float),
            np.array([r.n_solves for r in res], dtype=np.int64),
            np.array([r.flag for r in res], dtype=np.int8), self.name,
            {"n_windows": np.array([r.n_windows for r in res], dtype=np.int64),
             "window_shift": np.array([r.window_shift for r in res], dtype=float),
             "dense_fallback": np.array([r.method == "dense" for r in res], dtype=bool)})


__all__ = ["DEFAULT_WINDOWS", "DENSE_MAX_CARS", "MAC_MIN", "MODEL_WINDOWS", "SHIFT_MAX",
           "LongResult", "Window", "WindowOptions", "WindowedSearch", "default_windows",
           "layout", "long_critical_speeds", "window_parts"]
