"""Audit of the realizations a study stored with solver_flag bit 64 (mode number uncertain).

Run: ``python benchmarks/audit_mode_flags.py STORE [--limit K] [--dense J]``

The fast search sets bit 64 (``SearchFlag.AMBIGUOUS``) when the continuation of the critical
branch from u = 0 to the onset is still ambiguous after its budget of mode fixes (extra solves
placed where the branch matching is in doubt, ``SearchOptions.max_mode_fixes = 8``): u and
the frequency are kept, the mode number is in doubt. For each such realization, rebuilt from
the store's study and seed, this asks:

* the search again with the shipped options: the stored u, mode and flag are reproduced;
* the search with 8x and 64x the mode-fix budget (64 and 512 fixes): if the flag clears, the
  doubt was a budget matter (*resolved*, with the mode it settles on); if it stays, the
  branch passes another closer than any affordable step resolves (*genuine*);
* the geometry: the relative frequency gap of the critical mode to its nearest neighbour at
  u = 0 (near-degenerate modes make the rank itself ill-defined);
* for the first J realizations also the dense tracking (``stability_events``, du = 0.02,
  every branch followed from u = 0 by eigenvector matching), an independent mode number.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.codes import SearchFlag  # noqa: E402
from pipeline.dynamics.search import search_parts  # noqa: E402
from pipeline.dynamics.search.options import SearchOptions  # noqa: E402
from pipeline.dynamics.stability import stability_events  # noqa: E402
from pipeline.dynamics.tracking import label_modes, state_eig  # noqa: E402
from pipeline.model import solver_parts  # noqa: E402
from pipeline.model.matrices import TrainBatch  # noqa: E402
from pipeline.study import resolve_study  # noqa: E402
from pipeline.study.definition.disorder import member_parameters  # noqa: E402

BUDGETS = (8, 64, 512)
AMBIGUOUS = int(SearchFlag.AMBIGUOUS)  # the search's bit; stored as solver_flag bit 64


def gap_at_rest(parts: Any, mode: int) -> float:
    """Relative gap |w_m - w_neighbour| / w_m of mode ``mode`` at u = 0."""
    lam = state_eig(parts, 0.0, vectors=False)[0][0]
    modes, signs = label_modes(lam)
    w = np.abs(lam[signs == 1])
    m = modes[signs == 1]
    order = np.argsort(m)
    w, m = w[order], m[order]
    if mode < 1 or mode > m.size:
        return float("nan")
    j = mode - 1
    near = [abs(w[j] - w[i]) for i in (j - 1, j + 1) if 0 <= i < w.size]
    return float(min(near) / w[j])


def audit_one(p: Any, u_max: float, dense: bool) -> dict[str, Any]:
    """The looks at one realization's train."""
    parts = solver_parts(TrainBatch.from_parameters(p))[0]
    runs = {b: search_parts(parts, u_max, options=SearchOptions(max_mode_fixes=b))[0]
            for b in BUDGETS}
    base = runs[BUDGETS[0]]
    out: dict[str, Any] = {"u": base.u, "mode": base.mode, "flag": int(base.flag),
                           "gap0": gap_at_rest(parts, base.mode)}
    for b in BUDGETS[1:]:
        out[f"mode_{b}"] = runs[b].mode
        out[f"flag_{b}"] = int(runs[b].flag)
        out[f"du_{b}"] = abs(runs[b].u - base.u)
    out["dense_mode"] = None
    if dense:
        on = [e for e in stability_events(parts, u_max, du=0.02)
              if e.kind in ("flutter", "divergence")]
        out["dense_mode"] = on[0].mode if on else 0
        out["dense_du"] = abs(on[0].u - base.u) if on else float("nan")
    top = BUDGETS[-1]
    if not out[f"flag_{top}"] & AMBIGUOUS:
        first = next(b for b in BUDGETS[1:] if not out[f"flag_{b}"] & AMBIGUOUS)
        out["verdict"] = (f"resolved with {first} fixes: mode {out[f'mode_{first}']}"
                          + (" (the stored mode)" if out[f"mode_{first}"] == base.mode
                             else f" (stored {base.mode})"))
    else:
        out["verdict"] = f"genuine: still ambiguous with {top} fixes"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("store", type=Path)
    ap.add_argument("--limit", type=int, default=0, help="audit only the first K (0: all)")
    ap.add_argument("--dense", type=int, default=10,
                    help="dense tracking for the first J audited (default 10)")
    args = ap.parse_args()
    with xr.open_zarr(args.store, consolidated=False) as ds:
        flag = ds.solver_flag.values.reshape(-1).astype(np.int64)
        u = ds.critical_speed.values.reshape(-1)
        mode = ds.instability_mode.values.reshape(-1)
        study = json.loads(ds.attrs["study"])
    rs = resolve_study(study)
    point = rs.points[0]
    cs = rs.study.analyses.critical_speed
    assert cs is not None and len(rs.points) == 1, "a one-point study with critical speeds"
    flagged = np.flatnonzero((flag & 64) != 0)
    print(f"{args.store}: {flagged.size} of {flag.size} realizations carry bit 64")
    todo = flagged[:args.limit] if args.limit else flagged
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for i, r in enumerate(todo.tolist()):
        p = member_parameters(point.study, point.base, rs.seed, point.index, r)
        row = audit_one(p, cs.u_max, i < args.dense)
        row["same"] = (row["u"] == u[r] and row["mode"] == mode[r]
                       and bool(row["flag"] & AMBIGUOUS))
        rows.append(row)
        dense = (f" dense mode {row['dense_mode']} (|du| {row['dense_du']:.1e})"
                 if row["dense_mode"] is not None else "")
        print(f"r={r:6d} u={row['u']:.10f} mode {row['mode']} gap0 {row['gap0']:.1e} "
              f"fixes 64: mode {row['mode_64']} flag {row['flag_64']}, 512: mode "
              f"{row['mode_512']} flag {row['flag_512']}{dense}: {row['verdict']}",
              flush=True)
    n = len(rows)
    print(f"\n{n} audited in {time.perf_counter() - t0:.0f} s; stored u, mode and flag "
          f"reproduced: {sum(r['same'] for r in rows)}/{n}")
    genuine = [r for r in rows if r["verdict"].startswith("genuine")]
    resolved = [r for r in rows if not r["verdict"].startswith("genuine")]
    kept = sum(r["verdict"].endswith("(the stored mode)") for r in resolved)
    print(f"resolved by a larger budget: {len(resolved)} ({kept} on the stored mode, "
          f"{len(resolved) - kept} on another); genuinely ambiguous: {len(genuine)}")
    for name, group in (("resolved", resolved), ("genuine", genuine)):
        if group:
            g = np.array([r["gap0"] for r in group])
            print(f"  {name}: gap at u = 0 median {np.nanmedian(g):.1e}, min {np.nanmin(g):.1e}"
                  f", max {np.nanmax(g):.1e}")
    moved = max((r[f"du_{b}"] for r in rows for b in BUDGETS[1:]), default=0.0)
    print(f"largest |u change| with a larger budget: {moved:.1e}")
    checked = [r for r in rows if r["dense_mode"] is not None]
    if checked:
        agree = sum(r["dense_mode"] == (r["mode_512"]) for r in checked)
        stored = sum(r["dense_mode"] == r["mode"] for r in checked)
        print(f"dense tracking (du = 0.02) on {len(checked)}: mode = the 512-fix search's in "
              f"{agree}, = the stored one in {stored}; max |u_dense - u| "
              f"{max(r['dense_du'] for r in checked):.1e}")


if __name__ == "__main__":
    main()
