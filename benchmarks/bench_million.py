"""The million-realization study: wall time, client memory, resume and ``summarize``.

Run: ``python benchmarks/bench_million.py`` (``studies/ltb_million_modal.toml``: 10^6
realizations of the u = 0 modes and measures, N = 16, on 2 workers; 55 min on the 2-core
machine under heavy load on 2026-12-25, 305 realizations/s, a 5.2 GB store in a temporary
directory: benchmarks/results.md) or ``--realizations 100000`` for a shorter
check of the same study; ``--store STORE --summarize-only`` times step 2 alone on a finished
store.

1. ``pipeline run`` in a subprocess, interrupted (SIGINT, as Ctrl-C) once a third of the blocks
   are in the ledger, then run again to the end: the time the resumed run takes to start (from
   its launch to its progress bar's first line, which it prints once the store is reopened and
   every written chunk checksummed) and the wall time of both parts together. The client's
   resident memory (the ``pipeline run`` process alone, not its workers) is sampled every 0.1 s
   with psutil: its peak, and its value at a quarter and at the end of the second part (flat
   memory: the two stay close).
2. ``xarray.open_zarr`` and :func:`pipeline.results.summarize` of the finished store in a fresh
   process, timed.

Criteria (issue 24): the study completes, client peak RSS <= 1.5 GB, summarize <= 10 s. The
closing line holds every figure.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import zarr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import record  # noqa: E402
from pipeline.study.running.scheduler import BLAS_ENV  # noqa: E402

STUDY = ROOT / "studies" / "ltb_million_modal.toml"
GB = 1e9


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env.update(BLAS_ENV)
    return env


def _blocks_done(store: Path) -> int:
    try:
        return int(np.count_nonzero(
            np.asarray(zarr.open_array(store / "_ledger" / "block_writes", mode="r")[...]) > 0))
    except Exception:  # noqa: BLE001 (not created yet, or being written)
        return 0


def _default_sigint() -> None:
    """SIGINT back to its default in the child (a shell's background job ignores it, and
    Python then leaves it ignored: the interruption would not interrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Run:
    """One ``pipeline run`` subprocess, its client RSS sampled."""

    def __init__(self, study: Path, store: Path, workers: int) -> None:
        self.cmd = [sys.executable, "-m", "pipeline", "run", str(study), "--store", str(store),
                    "--workers", str(workers)]
        self.t0 = time.perf_counter()
        self.err = tempfile.TemporaryFile(mode="w+")
        self.proc = psutil.Popen(self.cmd, env=_env(), stdout=subprocess.PIPE,
                                 stderr=self.err, text=True, preexec_fn=_default_sigint)
        self.rss: list[tuple[float, int]] = []

    def sample(self) -> None:
        try:
            rss = self.proc.memory_info().rss
        except psutil.NoSuchProcess:
            return
        if rss:  # 0: exited, not yet reaped
            self.rss.append((time.perf_counter() - self.t0, rss))

    def first_bar(self) -> float | None:
        """Seconds from launch to the first progress-bar line (None: not yet)."""
        self.err.seek(0)
        return self.t_bar if "realization" in self.err.read() else None

    def wait(self, stop_at_blocks: int | None = None, store: Path | None = None) -> str:
        self.t_bar: float = 0.0
        seen_bar = False
        while self.proc.poll() is None:
            self.sample()
            if not seen_bar:
                self.t_bar = time.perf_counter() - self.t0
                seen_bar = self.first_bar() is not None
            if stop_at_blocks is not None and store is not None and \
                    _blocks_done(store) >= stop_at_blocks:
                self.proc.send_signal(signal.SIGINT)
                stop_at_blocks = None
            time.sleep(0.1)
        self.wall = time.perf_counter() - self.t0
        out = self.proc.stdout.read() if self.proc.stdout else ""
        self.err.seek(0)
        err = self.err.read()
        if self.proc.returncode not in (0, 130) or (self.proc.returncode == 130
                                                    and stop_at_blocks is not None):
            raise SystemExit(f"{' '.join(self.cmd)} failed ({self.proc.returncode}):\n{err}")
        return out.strip() or err.strip().splitlines()[-1]


def _time_summarize(store: Path) -> tuple[float, float, int]:
    """Seconds of ``xr.open_zarr`` and of ``summarize(ds).load()`` in a fresh process, and
    the number of summary variables."""
    code = ("import sys, time, xarray as xr; from pipeline.results import summarize; "
            "t = time.perf_counter(); ds = xr.open_zarr(sys.argv[1]); "
            "t1 = time.perf_counter(); s = summarize(ds); s.load(); "
            "t2 = time.perf_counter(); print(f'{t1 - t:.2f} {t2 - t1:.2f} {len(s.data_vars)}')")
    out = subprocess.run([sys.executable, "-c", code, str(store)], env=_env(),
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1]), int(out[2])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realizations", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--store", type=Path, default=None,
                        help="where the store goes (default: a temporary directory, removed)")
    parser.add_argument("--summarize-only", action="store_true",
                        help="only time xr.open_zarr and summarize on the finished --store")
    args = parser.parse_args(argv)
    if args.summarize_only:
        if args.store is None or not args.store.exists():
            parser.error("--summarize-only: give the finished store with --store")
        t_open, t_sum, n_vars = _time_summarize(args.store)
        line = (f"xr.open_zarr {t_open:.2f} s, summarize {t_sum:.2f} s ({n_vars} variables); "
                f"summarize {t_sum:.1f} s (criterion <= 10); load average "
                f"{os.getloadavg()[0]:.2f}")
        print(line)
        record("summarize", line, seconds=round(t_sum, 2), open_seconds=round(t_open, 2))
        return 0 if t_sum <= 10 else 1
    text = re.sub(r"(?m)^realizations = \d+", f"realizations = {args.realizations}",
                  STUDY.read_text(), count=1)
    with tempfile.TemporaryDirectory(prefix="bench-million-") as tmp:
        study = Path(tmp) / "ltb_million_modal.toml"
        study.write_text(text)
        store = args.store or Path(tmp) / "million.zarr"
        bs = int(re.search(r"(?m)^block_size = (\d+)", text).group(1))  # type: ignore[union-attr]
        n_blocks = -(-args.realizations // bs)
        first = Run(study, store, args.workers)
        line1 = first.wait(stop_at_blocks=max(1, n_blocks // 3), store=store)
        done1 = _blocks_done(store)
        print(f"first part: {first.wall:.1f} s, interrupted at {done1}/{n_blocks} blocks "
              f"({line1})")
        second = Run(study, store, args.workers)
        line2 = second.wait()
        print(f"resumed:    {second.wall:.1f} s, progress bar after {second.t_bar:.1f} s: "
              f"{line2}")
        if _blocks_done(store) != n_blocks:
            raise SystemExit(f"the study did not complete: {_blocks_done(store)}/{n_blocks}")
        rss = first.rss + [(t + first.wall, r) for t, r in second.rss]
        peak = max(r for _, r in rss)
        quarter = second.rss[len(second.rss) // 4][1]
        end = second.rss[-1][1]
        t_open, t_sum, n_vars = _time_summarize(store)
        size = sum(f.stat().st_size for f in store.rglob("*") if f.is_file())
        load = os.getloadavg()[0]
    wall = first.wall + second.wall
    n = args.realizations
    print(f"client RSS: peak {peak / GB:.2f} GB; resumed run at a quarter {quarter / GB:.2f} GB,"
          f" at its end {end / GB:.2f} GB; store {size / GB:.2f} GB in {n_blocks} chunks along "
          "realization")
    print(f"xr.open_zarr {t_open:.2f} s, summarize {t_sum:.2f} s ({n_vars} variables)")
    ok = peak <= 1.5 * GB and t_sum <= 10.0
    line = (f"million: {n} realizations complete in {wall:.0f} s ({n / wall:.0f} "
            f"realizations/s, {args.workers} workers, interrupted at a third and resumed: "
            f"started in {second.t_bar:.1f} s); client peak RSS {peak / GB:.2f} GB (criterion "
            f"<= 1.5); summarize {t_sum:.1f} s (criterion <= 10); load average {load:.2f}"
            f"{'' if ok else '; CRITERION MISSED'}")
    print(line)
    if n == 1_000_000:  # the table's row is the full study's
        record("million", line, realizations=n, seconds=round(wall), workers=args.workers,
               peak_rss_gb=round(peak / GB, 2), resume_start_seconds=round(second.t_bar, 1),
               store_gb=round(size / GB, 2))
        record("summarize", line, seconds=round(t_sum, 2), open_seconds=round(t_open, 2))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
