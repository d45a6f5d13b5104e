"""Small results stores for the stats/report tests, built from the real solvers.

The layout follows the engine's store (``pipeline.study``): dims ``realization``, ``mode``,
``car``, ``end``, ``u``, ``loci_realization``, ``branch`` and optional sweep dims in front.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline import __version__
from pipeline.localization.measures import mode_measures
from pipeline.modal import modal_analysis
from pipeline.model import TrainParameters, system_matrices
from pipeline.stability import critical_speed, eigenvalue_loci

KIND_CODE = {"none": 0, "flutter": 1, "divergence": 2}


def _one(params: TrainParameters, ref: object, n_modes: int, u_max: float,
         with_speed: bool) -> dict[str, object]:
    r = modal_analysis(params, n_modes=n_modes)
    M = system_matrices(params, 0.0)[0]
    mm = mode_measures(r.end_displacements, r.shapes, M, ref.shapes)  # type: ignore[attr-defined]
    out: dict[str, object] = {"omega": r.omega, "ends": r.end_displacements, **mm}
    if with_speed:
        c = critical_speed(params, u_max, du=0.05)
        out.update(u=c.u, kind=KIND_CODE[c.kind], mode=c.mode, freq=c.frequency)
    else:
        out.update(u=np.nan, kind=0, mode=0, freq=np.nan)
    return out


def build_dataset(n_cars: int = 12, n_realizations: int = 10, n_modes: int = 4,
                  width: float = 0.1, sweep: dict[str, list[float]] | None = None,
                  u_max: float = 12.0, n_loci: int = 2, loci_du: float = 0.25,
                  seed: int = 7, with_speed: bool = True) -> xr.Dataset:
    """k_f = k_b disorder, factor 1 + delta, delta ~ U[0, width] per car (the paper's).

    ``sweep``: optional {"disorder_width": [...]} (one sweep dim, overrides ``width``).
    """
    base = TrainParameters.paper(n_cars=n_cars)
    ref = modal_analysis(base)
    ordered = _one(base, ref, n_modes, u_max, with_speed)
    rng = np.random.default_rng(seed)
    widths = (sweep or {}).get("disorder_width", [width])
    u_grid = np.arange(0.0, u_max + 1e-9, loci_du)
    per_point = []
    for w in widths:
        draws = rng.uniform(0.0, w, (n_realizations, n_cars))
        members = [base.replace(k_f=base.k_f * (1 + d), k_b=base.k_b * (1 + d)) for d in draws]
        res = [_one(p, ref, n_modes, u_max, with_speed) for p in members]
        loci = []
        for p in members[:n_loci]:
            br = eigenvalue_loci(p, u_grid)
            keep = np.flatnonzero(br.mode <= n_modes)
            order = keep[np.lexsort((-br.sign[keep], br.mode[keep]))]
            loci.append(br.eigenvalues[:, order])
            bmode, bsign = br.mode[order], br.sign[order]
        per_point.append((draws, res, np.stack(loci)))
    br0 = eigenvalue_loci(base, u_grid)
    keep = np.flatnonzero(br0.mode <= n_modes)
    order0 = keep[np.lexsort((-br0.sign[keep], br0.mode[keep]))]

    def stack(key: str) -> np.ndarray:
        return np.stack([np.stack([np.asarray(r[key]) for r in res]) for _, res, _ in per_point])

    rdim = ("realization",)
    rm = ("realization", "mode")
    data = {
        "critical_speed": (rdim, stack("u")),
        "instability_kind": (rdim, stack("kind").astype(np.int8)),
        "instability_mode": (rdim, stack("mode").astype(np.int16)),
        "onset_frequency": (rdim, stack("freq")),
        "frequency": (rm, stack("omega")),
        "mode_shape": (rm + ("car", "end"), stack("ends")),
        "participation_ratio": (rm, stack("participation_ratio")),
        "localization_factor": (rm, stack("localization_factor")),
        "localization_length": (rm, stack("localization_length")),
        "peak_car": (rm, stack("peak_car").astype(np.int16)),
        "mac_ordered": (rm, stack("mac")),
        "localization_class": (rm, stack("localization_class").astype(np.int8)),
        "solver_flag": (rdim, np.zeros(stack("u").shape, np.int8)),
        "factor_k_f": (("realization", "car"), 1 + np.stack([d for d, _, _ in per_point])),
        "factor_k_b": (("realization", "car"), 1 + np.stack([d for d, _, _ in per_point])),
        "loci_eigenvalue_real": (("loci_realization", "u", "branch"),
                                 np.stack([lo.real for _, _, lo in per_point])),
        "loci_eigenvalue_imag": (("loci_realization", "u", "branch"),
                                 np.stack([lo.imag for _, _, lo in per_point])),
    }
    sweep_dims: tuple[str, ...] = ("disorder_width",) if sweep else ()
    ds = xr.Dataset()
    for k, (dims, arr) in data.items():
        a = np.asarray(arr)
        if not sweep:
            a = a[0]
        ds[k] = (sweep_dims + tuple(dims), a)
    ds["instability_kind"].attrs.update(flag_values=[0, 1, 2],
                                        flag_meanings="none flutter divergence")
    ds["localization_class"].attrs.update(flag_values=[0, 1, 2],
                                          flag_meanings="extended weak strong")
    ds["critical_speed"].attrs.update(units="1", long_name="critical flow speed u_cr")
    ds["ordered_frequency"] = ("mode", np.asarray(ordered["omega"]))
    ds["ordered_critical_speed"] = ((), float(ordered["u"]))  # type: ignore[arg-type]
    ds["ordered_instability_kind"] = ((), np.int8(ordered["kind"]))  # type: ignore[call-overload]
    ds["ordered_instability_mode"] = ((), np.int16(ordered["mode"]))  # type: ignore[call-overload]
    ds["ordered_mode_shape"] = (("mode", "car", "end"), np.asarray(ordered["ends"]))
    ds["ordered_loci_eigenvalue_real"] = (("u", "branch"), br0.eigenvalues[:, order0].real)
    ds["ordered_loci_eigenvalue_imag"] = (("u", "branch"), br0.eigenvalues[:, order0].imag)
    ds["branch_mode"] = ("branch", bmode.astype(np.int16))
    ds["branch_sign"] = ("branch", bsign.astype(np.int8))
    ds = ds.assign_coords(realization=np.arange(n_realizations), mode=np.arange(1, n_modes + 1),
                          car=np.arange(1, n_cars + 1), end=["front", "back"], u=u_grid,
                          loci_realization=np.arange(n_loci))
    if sweep:
        ds = ds.assign_coords(disorder_width=np.asarray(widths))
    n_blocks = max(n_realizations // 2, 1)
    ds["block_done"] = (("block",), np.ones(n_blocks, bool))
    study = {"name": "report-test", "n_realizations": n_realizations, "seed": seed,
             "model": "LTB", "n_cars": n_cars, "u_max": u_max,
             "disorder": {"k_f": {"distribution": "uniform", "low": 0.0, "high": width}}}
    ds.attrs.update(study=json.dumps(study), study_name="report-test", seed=seed,
                    package_version=__version__, schema_version=1,
                    n_realizations=n_realizations)
    return ds


def write_store(ds: xr.Dataset, path: Path) -> Path:
    ds.to_zarr(path, mode="w", zarr_format=3, consolidated=False)
    return path


def half_finished(ds: xr.Dataset, done: int) -> xr.Dataset:
    """The same dataset with only the first ``done`` realizations complete (rest NaN)."""
    out = ds.copy(deep=True)
    undone = out["realization"] >= done
    for name, v in out.data_vars.items():
        if "realization" in v.dims and v.dtype.kind == "f":
            out[name] = v.where(~undone)
    nb = out.sizes["block"]
    out["block_done"] = ("block", np.arange(nb) < done // 2)
    return out
