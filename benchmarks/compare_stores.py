"""Compare two stores variable by variable, bit for bit: the proof a refactor owes.

    python benchmarks/compare_stores.py OLD NEW [--ignore-attrs pipeline_version,...]
    python benchmarks/compare_stores.py --dirs OLD_DIR NEW_DIR   (every <name>.zarr in both)

Every data variable and coordinate of OLD must be in NEW with the same dims, dtype and bytes
(NaN equal to the same NaN); variables only in NEW are listed as additions. Root attributes
are compared too, except those named in ``--ignore-attrs`` (default: ``pipeline_version``).
Exit status 0 when every store matches, 1 otherwise. Reads through xarray (no pipeline code),
so stores of any pipeline version compare.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import xarray as xr


def _bytes_equal(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if a.dtype.kind in "OUS" or b.dtype.kind in "OUS":
        return a.shape == b.shape and bool(np.all(a.astype(str) == b.astype(str)))
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _max_difference(a: np.ndarray, b: np.ndarray) -> str:
    try:
        if a.shape != b.shape:
            return f"shape {a.shape} vs {b.shape}"
        if a.dtype.kind in "fc" and b.dtype.kind in "fc":
            with np.errstate(invalid="ignore"):
                d = np.abs(a.astype(complex) - b.astype(complex))
            nan = np.isnan(a) != np.isnan(b)
            n = int(np.count_nonzero((d > 0) | nan))
            return (f"{n} of {a.size} elements differ, max |diff| {np.nanmax(d):.3g}"
                    + (f", {int(nan.sum())} NaN patterns" if nan.any() else ""))
        n = int(np.count_nonzero(a != b))
        return f"{n} of {a.size} elements differ"
    except (TypeError, ValueError) as exc:
        return str(exc)


def _open(path: Path) -> xr.Dataset:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return xr.open_zarr(path, consolidated=False)


def compare(old: Path, new: Path, ignore_attrs: set[str]) -> list[str]:
    """The differences between two stores, one line each (empty: identical)."""
    a, b = _open(old), _open(new)
    out: list[str] = []
    for name in sorted(set(a.variables)):
        if name not in b.variables:
            out.append(f"{name}: missing from the new store")
            continue
        va, vb = a[name], b[name]
        if va.dims != vb.dims:
            out.append(f"{name}: dims {va.dims} vs {vb.dims}")
            continue
        xa, xb = np.asarray(va.values), np.asarray(vb.values)
        if xa.dtype != xb.dtype and not (xa.dtype.kind in "OUS" and xb.dtype.kind in "OUS"):
            out.append(f"{name}: dtype {xa.dtype} vs {xb.dtype}")
        elif not _bytes_equal(xa, xb):
            out.append(f"{name}: {_max_difference(xa, xb)}")
    added = sorted(set(b.variables) - set(a.variables))
    if added:
        out.append(f"(additions, not differences: {', '.join(added)})")
    for key in sorted((set(a.attrs) | set(b.attrs)) - ignore_attrs):
        if a.attrs.get(key) != b.attrs.get(key):
            if key not in a.attrs:
                out.append(f"(attr {key} added: {str(b.attrs[key])[:80]!r})")
            else:
                out.append(f"attr {key}: {str(a.attrs.get(key))[:80]!r} vs "
                           f"{str(b.attrs.get(key))[:80]!r}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--dirs", action="store_true", help="compare every <name>.zarr of two "
                    "directories")
    ap.add_argument("--ignore-attrs", default="pipeline_version",
                    help="comma-separated root attrs left out of the comparison")
    args = ap.parse_args(argv)
    ignore = {s for s in args.ignore_attrs.split(",") if s}
    pairs = ([(p, args.new / p.name) for p in sorted(args.old.glob("*.zarr"))] if args.dirs
             else [(args.old, args.new)])
    bad = 0
    for old, new in pairs:
        if not new.exists():
            print(f"{old.name}: no new store")
            bad += 1
            continue
        diff = compare(old, new, ignore)
        real = [d for d in diff if not d.startswith("(")]
        bad += bool(real)
        print(f"{old.name}: {'identical' if not real else 'DIFFERENT'}"
              + "".join(f"\n    {d}" for d in diff))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
