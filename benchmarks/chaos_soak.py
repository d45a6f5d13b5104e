"""Chaos soak: a study of many minutes on the local cluster while its workers are killed,
paused and restarted at random and its client is killed twice; the final store must be
identical to an undisturbed run's, with every realization accounted for.

    python benchmarks/chaos_soak.py [--realizations 20000] [--seed 1] [--every 3 8]

1. The undisturbed reference: ``pipeline run --workers 2`` of a 16-car LTB study (k_f, k_b
   disorder, 16 modes with the measures, the critical speed) into ``ref.zarr``.
2. The same study into ``soak.zarr`` while, every 3-8 s (seeded) when both workers are up and
   none is paused, one worker process is SIGKILLed (its nanny restarts it) or SIGSTOPped for
   30 s then continued; when a third and
   two thirds of the blocks are done, the client's whole process group is SIGKILLed and the
   run started again (it resumes).
3. The two stores compared variable by variable (bit for bit), ``pipeline info`` complete with
   every realization done, ``pipeline verify`` OK.

The default size takes about 5 minutes undisturbed on an idle 2-core machine (10,000
realizations of this study take 139 s there); the faults make the soak itself last longer.
Prints each fault as it happens and a closing
line ``chaos soak: F faults survived ...``.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
STUDY = """\
name = "chaos_soak"
realizations = {n}
seed = 2026

[model]
preset = "LTB"

[[disorder]]
kind = "distributed"
properties = ["k_f", "k_b"]
distribution = {{ type = "uniform", low = 0.0, high = 0.1 }}

[analyses.modal]
n_modes = 16

[analyses.critical_speed]
u_max = 15.0

[run]
block_size = {block}
"""
BLOCK = 50  # blocks of about a second: progress outpaces a fault every few seconds


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


def _start(study: Path, store: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(_cmd("run", str(study), "--store", str(store), "--workers", "2",
                                 "--no-progress"), env=_env(), start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _workers(client: subprocess.Popen[str]) -> list[psutil.Process]:
    """The worker processes: the client's children that multiprocessing spawned (the local
    cluster's nannies run in the client and spawn one worker process each; the resource
    tracker aside)."""
    try:
        kids = psutil.Process(client.pid).children()
    except psutil.NoSuchProcess:
        return []
    out = []
    for p in kids:
        try:
            if "spawn_main" in " ".join(p.cmdline()):
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _blocks_done(store: Path) -> int:
    """Blocks the ledger marks written (its chunk files; a cheap progress reading)."""
    ledger = store / "_ledger" / "block_writes" / "c" / "0"
    return len(list(ledger.iterdir())) if ledger.is_dir() else 0


def _science(path: Path) -> xr.Dataset:
    ds = xr.open_zarr(path, consolidated=False).load()
    return ds.drop_attrs() if hasattr(ds, "drop_attrs") else ds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--realizations", type=int, default=20000, help="study size")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fault schedule")
    ap.add_argument("--every", type=float, nargs=2, default=(3.0, 8.0),
                    help="seconds between faults: uniform in [LOW, HIGH]")
    ap.add_argument("--pause", type=float, default=30.0, help="SIGSTOP length, s")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="chaos-soak-") as tmp:
        study = Path(tmp) / "chaos_soak.toml"
        study.write_text(STUDY.format(n=args.realizations, block=BLOCK))
        ref, soak = Path(tmp) / "ref.zarr", Path(tmp) / "soak.zarr"
        t0 = time.monotonic()
        done = subprocess.run(_cmd("run", str(study), "--store", str(ref), "--workers", "2",
                                   "--no-progress"), env=_env(), capture_output=True, text=True)
        t_ref = time.monotonic() - t0
        assert done.returncode == 0, done.stderr
        print(f"reference: {args.realizations} realizations in {t_ref:.0f} s", flush=True)
        faults = {"worker killed": 0, "worker paused 30 s": 0, "client killed": 0}
        n_blocks = -(-args.realizations // BLOCK)
        client_kills = [n_blocks // 3, 2 * n_blocks // 3]  # at a third and two thirds done
        t0 = time.monotonic()
        proc = _start(study, soak)
        # worker faults only once the (re)started run has written a block: a worker killed
        # while the local cluster starts makes the start fail ("Nanny failed to start")
        armed_at = 0
        paused: list[tuple[float, psutil.Process]] = []
        next_fault = time.monotonic() + rng.uniform(*args.every)
        starts = 1
        while True:
            now = time.monotonic()
            for until, p in list(paused):
                if now >= until:
                    try:
                        p.send_signal(signal.SIGCONT)
                    except psutil.NoSuchProcess:
                        pass
                    paused.remove((until, p))
            if proc.poll() is not None:
                if proc.returncode == 0:
                    break
                _, err = proc.communicate()
                lines = [ln for ln in err.splitlines() if ln.strip()]
                print(f"  run ended with exit {proc.returncode} ({lines[-1:]}); resuming",
                      flush=True)
                proc, starts = _start(study, soak), starts + 1
                armed_at = _blocks_done(soak)
                continue
            if client_kills and _blocks_done(soak) >= client_kills[0]:
                client_kills.pop(0)
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                faults["client killed"] += 1
                paused.clear()
                print(f"{now - t0:6.0f} s  client SIGKILLed (process group) at "
                      f"{_blocks_done(soak)}/{n_blocks} blocks; resuming", flush=True)
                proc, starts = _start(study, soak), starts + 1
                armed_at = _blocks_done(soak)
                continue
            if now >= next_fault and _blocks_done(soak) > armed_at:
                next_fault = now + rng.uniform(*args.every)
                live = [p for p in _workers(proc) if all(p.pid != q.pid for _, q in paused)]
                # one worker at a time is disturbed: the other one keeps the study going (a
                # restarted worker needs seconds to import the package on a busy machine)
                if len(live) >= 2 and not paused:
                    victim = rng.choice(live)
                    try:
                        if rng.random() < 0.5:
                            victim.send_signal(signal.SIGKILL)
                            faults["worker killed"] += 1
                            what = "SIGKILL"
                        else:
                            victim.send_signal(signal.SIGSTOP)
                            paused.append((now + args.pause, victim))
                            faults["worker paused 30 s"] += 1
                            what = "SIGSTOP"
                        print(f"{now - t0:6.0f} s  worker {victim.pid} {what}", flush=True)
                    except psutil.NoSuchProcess:
                        pass
            time.sleep(0.2)
        t_soak = time.monotonic() - t0
        a, b = _science(ref), _science(soak)
        identical = True
        for name in sorted(set(a.variables) | set(b.variables)):
            if name not in a.variables or name not in b.variables or not a[name].equals(
                    b[name]):
                identical = False
                print(f"DIFFERENT: {name}")
        info = subprocess.run(_cmd("info", str(soak), "--json"), env=_env(),
                              capture_output=True, text=True)
        import json

        got = json.loads(info.stdout)
        accounted = (got["complete"] and got["realizations_done"] == args.realizations
                     and got["damage"] is None)
        ver = subprocess.run(_cmd("verify", str(soak), "--sample", "20"), env=_env(),
                             capture_output=True, text=True)
    total = sum(faults.values())
    print(f"chaos soak: {total} faults survived ({', '.join(f'{v} {k}' for k, v in faults.items())}"
          f"; {starts} client starts) in {t_soak / 60:.1f} min (undisturbed {t_ref / 60:.1f} min);"
          f" store identical to the undisturbed run: {'yes' if identical else 'NO'}; "
          f"{got['realizations_done']}/{args.realizations} realizations accounted for"
          f"{'' if accounted else ' (NOT complete)'}; verify: "
          f"{'OK' if ver.returncode == 0 else 'FAILED'}")
    return 0 if identical and accounted and ver.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
