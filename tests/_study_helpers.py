"""Small studies and helpers shared by the tests/test_study_*.py files."""

from __future__ import annotations

import copy
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from pipeline.study.engine import BLAS_ENV

ROOT = Path(__file__).resolve().parents[1]

#: 16-car LTB train, k_f = k_b uniform [0, 0.1] (one draw per car) and mass uniform [0, 0.05];
#: modes at u = 0, a light critical-speed scan (coarse grid up to u = 8.8: about one in six
#: realizations flutters below 8.8) and the loci of two realizations.
LIGHT: dict[str, Any] = {
    "name": "light",
    "realizations": 200,
    "seed": 12345,
    "model": {"preset": "LTB", "n_cars": 16},
    "disorder": [
        {"kind": "distributed", "properties": ["k_f", "k_b"],
         "distribution": {"type": "uniform", "low": 0.0, "high": 0.1}},
        {"kind": "distributed", "properties": ["mass"],
         "distribution": {"type": "uniform", "low": 0.0, "high": 0.05}},
    ],
    "analyses": {
        "modal": {"n_modes": 6},
        "critical_speed": {"u_max": 8.8},
        "loci": {"u_max": 2.0, "n_u": 11, "realizations": 2},
    },
    "run": {"block_size": 50},
}


def study(base: dict[str, Any] | None = None, **changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(LIGHT if base is None else base)
    out.update(changes)
    return out


def toml_text(data: dict[str, Any]) -> str:
    """A minimal TOML writer for the study dicts used in tests (tables, arrays, scalars)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return repr(v) if np.isfinite(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        return str(v)

    def table(prefix: str, d: dict[str, Any], array: bool = False) -> None:
        simple = {k: v for k, v in d.items() if not _is_table(v)}
        nested = {k: v for k, v in d.items() if _is_table(v)}
        if prefix:
            lines.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        for k, v in simple.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in nested.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, list):
                for item in v:
                    table(name, item, array=True)
            else:
                table(name, v)

    table("", data)
    return "\n".join(lines) + "\n"


def _is_table(v: Any) -> bool:
    return isinstance(v, dict) or (isinstance(v, list) and bool(v)
                                   and all(isinstance(x, dict) for x in v))


def write_study(tmp: Path, data: dict[str, Any], name: str = "study.toml") -> Path:
    path = tmp / name
    path.write_text(toml_text(data))
    return path


def subprocess_env() -> dict[str, str]:
    """Environment for `python -m pipeline` / dask subprocesses: the repo importable."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env.update(BLAS_ENV)  # one BLAS thread per process, as the engine's workers
    return env


def pipeline_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


def science(path: Path) -> xr.Dataset:
    """The store's Dataset, loaded, without attrs that legitimately differ between runs."""
    with xr.open_zarr(path) as ds:
        out = ds.load()
    out.attrs.pop("block_size", None)
    return out
