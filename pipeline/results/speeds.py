"""The critical-speed sample of a store at one sweep point, binned for the report's histogram:
the bulk of the distribution, the outliers beyond it, the onset kinds and modes."""

from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.codes import InstabilityKind
from pipeline.results.dataset import completed, kmh_per_u, speed_valid
from pipeline.results.derived import DataUnavailable
from pipeline.results.points import Point, at_point

#: Onset modes from this one on are one category ("modes 8+"), as the report colours them.
GROUP_MODES_FROM = 8
#: The bulk: [Q1 - WHISKER IQR, Q3 + WHISKER IQR] (within the sample's range).
WHISKER = 3.0


def _bins(u: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Freedman-Diaconis bins over [lo, hi] (between 10 and 80 of them)."""
    q1, q3 = np.percentile(u, [25, 75])
    width = 2 * (q3 - q1) / max(u.size, 1) ** (1 / 3)
    n = int(np.clip(np.ceil((hi - lo) / width), 10, 80)) if width > 0 else 10
    if hi <= lo:
        lo, hi = lo - 0.05, hi + 0.05
    return np.linspace(lo, hi, n + 1)


def critical_speed_histogram(ds: xr.Dataset, point: Point | None = None, *,
                             whisker: float = WHISKER, bins: int | None = None,
                             group_from: int = GROUP_MODES_FROM) -> xr.Dataset:
    """The critical speeds of the completed realizations at ``point`` (those whose search
    succeeded), with a stacked histogram of their bulk by the kind and mode of the first
    instability.

    Parameters
    ----------
    ds : xarray.Dataset
        A store's Dataset with ``critical_speed``.
    point : mapping or None
        The sweep point (None: :func:`~pipeline.results.default_point`).
    whisker : float
        The bulk is [Q1 - whisker IQR, Q3 + whisker IQR] of the unstable realizations' u_cr,
        cut to the sample's range; the values outside are counted, not binned.
    bins : int or None
        Bins over the bulk (None: Freedman-Diaconis, 10 to 80).
    group_from : int
        Onset modes from this one on form one category.

    Returns
    -------
    xarray.Dataset
        ``u`` (sample: the unstable realizations' u_cr, sorted), ``count`` (category, bin)
        over the bulk and ``edges`` (edge); coordinates ``category`` (labels such as
        "flutter, mode 1", "flutter, modes 8+"), ``category_kind`` and ``category_mode`` (the
        mode, ``group_from`` for the group). attrs ``n`` (completed realizations with a
        successful search), ``failed`` (completed ones without a valid critical speed:
        instability_kind 3, left out), ``stable`` (of them stable up to u_max), ``low`` /
        ``high`` (the bulk), ``below`` / ``above`` (unstable realizations outside it),
        ``ordered`` (the
        ordered train's u_cr, NaN if unknown or stable), ``kmh_per_u``.

    Raises
    ------
    DataUnavailable
        Without ``critical_speed``, without a completed realization, or when none loses
        stability below u_max.
    """
    d = at_point(ds, point)
    if "critical_speed" not in d:
        raise DataUnavailable("the store has no critical_speed")
    finished = completed(d)
    done = speed_valid(d, finished).values
    n, failed = int(done.sum()), int((finished.values & ~done).sum())
    if n == 0:
        raise DataUnavailable("no completed realization with a valid critical speed"
                              + (f" ({failed} failed)" if failed else ""))
    u = d["critical_speed"].values[done]
    kind = (d["instability_kind"].values[done] if "instability_kind" in d
            else np.full(u.size, int(InstabilityKind.FLUTTER)))
    mode = d["instability_mode"].values[done] if "instability_mode" in d else np.ones(u.size)
    ok = np.isfinite(u)
    if not ok.any():
        raise DataUnavailable(f"none of the {n} completed realizations loses stability below "
                              "u_max (all stable up to it)"
                              + (f"; {failed} failed" if failed else ""))
    u, kind, mode = u[ok], kind[ok].astype(int), np.minimum(mode[ok].astype(int), group_from)
    q1, q3 = np.percentile(u, [25, 75])
    lo = max(float(u.min()), q1 - whisker * (q3 - q1))
    hi = min(float(u.max()), q3 + whisker * (q3 - q1))
    edges = (_bins(u[(u >= lo) & (u <= hi)], lo, hi) if bins is None
             else np.linspace(lo, hi if hi > lo else lo + 0.1, int(bins) + 1))
    cats = sorted({(int(k), int(m)) for k, m in zip(kind, mode, strict=True)})
    counts = np.array([np.histogram(u[(kind == k) & (mode == m)], edges)[0] for k, m in cats],
                      dtype=np.int64).reshape(len(cats), edges.size - 1)
    labels = [f"{_kind_label(k)}, " + (f"modes {m}+" if m >= group_from else f"mode {m}")
              for k, m in cats]
    order = np.argsort(u)
    ordered = float(d["ordered_critical_speed"]) if "ordered_critical_speed" in d else np.nan
    return xr.Dataset(
        {"u": ("sample", u[order], {"units": "1", "long_name": "u_cr of the unstable "
                                    "realizations, sorted"}),
         "count": (("category", "bin"), counts, {"units": "1", "long_name": "realizations "
                                                  "per bin of the bulk"}),
         "edges": ("edge", edges, {"units": "1", "long_name": "bin edges"})},
        coords={"category": labels, "category_kind": ("category", [k for k, _ in cats]),
                "category_mode": ("category", [m for _, m in cats])},
        attrs={"n": n, "failed": failed, "stable": int(n - u.size), "low": float(edges[0]),
               "high": float(edges[-1]), "below": int(np.sum(u < edges[0])),
               "above": int(np.sum(u > edges[-1])), "ordered": ordered,
               "kmh_per_u": kmh_per_u(ds)})


def _kind_label(kind: int) -> str:
    try:
        return InstabilityKind(kind).label
    except ValueError:
        return f"kind {kind}"


__all__ = ["GROUP_MODES_FROM", "WHISKER", "critical_speed_histogram"]
