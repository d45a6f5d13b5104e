"""Computing on a cluster (docs/cluster.md): the ``[run.cluster]`` table and ``--cluster``
(dask-jobqueue job scripts rendered without a queue system, a study run through a fake
one-machine SLURM queue), the listening sockets of a local run, the warning for an unencrypted
scheduler on another machine, and the runnable blocks of docs/cluster.md."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psutil
import pytest
import xarray as xr

from pipeline.cli import _CLUSTER_SYSTEMS, main
from pipeline.study import resolve_study, run_study
from pipeline.study.definition.config import (
    CLUSTER_SYSTEMS,
    ClusterOptions,
    StudyError,
    parse_study,
)
from pipeline.study.errors import UsageError
from pipeline.study.running import scheduler

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "cluster.md"

TABLE = {"system": "slurm", "jobs": 4, "cores": 16, "memory": "64GB", "walltime": "04:00:00",
         "queue": "normal", "account": "myproject"}


@pytest.fixture(scope="module")
def tiny(study: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """Modes of a 6-car train, 6 realizations in 3 blocks: seconds on one worker."""
    return study(name="tiny", realizations=6, model={"preset": "LTB", "n_cars": 6},
                 analyses={"modal": {"n_modes": 3}}, run={"block_size": 2})


def _empty_path(tmp_path: Path) -> str:
    """A PATH with nothing on it: no sbatch, no qsub (the script runs Python by its path)."""
    empty = tmp_path / "empty-bin"
    empty.mkdir(exist_ok=True)
    return str(empty)


# ------------------------------------------------------------------ the table
@pytest.mark.parametrize("table, message", [
    ({"system": "lsf"}, "run.cluster.system: Input should be 'slurm' or 'pbs' (got 'lsf')"),
    ({"cores": 4}, "run.cluster.system: required key is missing (allowed: 'slurm', 'pbs')"),
    ({"system": "slurm", "cores": 0}, "run.cluster.cores: Input should be greater than or "
                                      "equal to 1"),
    ({"system": "slurm", "memory": "lots"}, "run.cluster.memory: 'lots' is not an amount of "
                                            "memory per job"),
    ({"system": "pbs", "walltime": "4h"}, "run.cluster.walltime: '4h' is not a walltime"),
    ({"system": "pbs", "queu": "short"}, "run.cluster.queu: unknown key (allowed: system, "
                                         "jobs, cores, memory, walltime, queue, account"),
    ({"system": "slurm", "directives": ["--mem=1G\n--x"]}, "run.cluster.directives: "
                                                           "'--mem=1G\\n--x': each entry is "
                                                           "one non-empty line"),
])
def test_the_cluster_table_errors_name_the_key(tiny: dict[str, Any], table: dict[str, Any],
                                               message: str) -> None:
    with pytest.raises(StudyError) as err:
        parse_study({**tiny, "run": {"cluster": table}})
    assert str(err.value).startswith(message), str(err.value)


def test_the_cluster_table_is_not_part_of_the_identity(tiny: dict[str, Any]) -> None:
    plain = resolve_study(tiny)
    on_queue = resolve_study({**tiny, "run": {"block_size": 2, "cluster": TABLE}})
    assert on_queue.study.run.cluster is not None
    assert on_queue.study.run.cluster.memory == "64GB"
    assert on_queue.study_hash == plain.study_hash


def test_the_command_line_offers_the_systems_of_the_table() -> None:
    assert _CLUSTER_SYSTEMS == CLUSTER_SYSTEMS == tuple(scheduler.SUBMIT_COMMANDS)


# ------------------------------------------------------------------ job scripts
def test_the_slurm_job_script_renders_without_a_queue_system(
        tmp_path: Path, tiny: dict[str, Any], write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    """The script `pipeline run` submits, printed with nothing to submit it with: the
    directives of the table, one single-threaded worker per core with one BLAS thread, this
    environment's Python and package, TLS, and the workers' HTTP servers on 127.0.0.1."""
    path = write_study({**tiny, "run": {"cluster": TABLE}})
    home = tmp_path / "home"
    home.mkdir()
    env = {"PATH": _empty_path(tmp_path), "HOME": str(home)}
    proc = run_cli("job-script", str(path), env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    script = proc.stdout
    lines = script.splitlines()
    assert lines[0] == "#!/usr/bin/env bash"
    for directive in ("#SBATCH -p normal", "#SBATCH -A myproject", "#SBATCH -n 1",
                      "#SBATCH --cpus-per-task=16", "#SBATCH --mem=60G",
                      "#SBATCH -t 04:00:00"):
        assert directive in lines, directive
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        assert f"export {name}=1" in lines, name
    assert f"export PYTHONPATH={ROOT}${{PYTHONPATH:+:$PYTHONPATH}}" in lines
    worker = lines[-1]
    assert worker.startswith(f"{sys.executable} -m distributed.cli.dask_worker tls://")
    for arg in ("--nthreads 1", "--nworkers 16", "--memory-limit 3.73GiB",
                "--dashboard-address 127.0.0.1:0", "--no-dashboard", "--protocol tls://"):
        assert arg in worker, arg
    keys = re.findall(r"--tls-(?:ca-file|cert|key) (\S+)", worker)
    assert len(keys) == 3 and all(k.startswith("~/.dask-jobqueue.worker.") for k in keys)
    assert list(home.glob(".dask-jobqueue.worker.*")) == []  # removed with the scheduler
    # --cluster overrides the table's system
    pbs = run_cli("job-script", str(path), "--cluster", "pbs", env=env, timeout=120)
    assert pbs.returncode == 0, pbs.stderr
    assert "#PBS -l select=1:ncpus=16:mem=60GB" in pbs.stdout.splitlines()
    assert "#PBS -q normal" in pbs.stdout and "#SBATCH" not in pbs.stdout


def test_the_profile_fills_what_the_table_leaves_out(
        tmp_path: Path, tiny: dict[str, Any], write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    """A dask-jobqueue profile (a YAML file of DASK_CONFIG) serves a study without a table;
    the table's keys win over it; the dashboard stays on 127.0.0.1 whatever it says."""
    config = tmp_path / "dask-config"
    config.mkdir()
    (config / "jobqueue.yaml").write_text(
        "jobqueue:\n"
        "  pbs:\n"
        "    cores: 4\n"
        "    memory: 8GiB\n"
        "    queue: short\n"
        "    walltime: '01:00:00'\n"
        "    job-script-prologue: ['module load gcc']\n"
        "    scheduler-options: {dashboard_address: ':8787'}\n")
    env = {"PATH": _empty_path(tmp_path), "DASK_CONFIG": str(config), "HOME": str(tmp_path)}
    bare = write_study(tiny, name="bare.toml")
    proc = run_cli("job-script", str(bare), "--cluster", "pbs", env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "#PBS -l select=1:ncpus=4:mem=8192MB" in lines and "#PBS -q short" in lines
    assert "#PBS -l walltime=01:00:00" in lines
    assert lines.index("module load gcc") < lines.index("export OMP_NUM_THREADS=1")
    assert "--nworkers 4 " in lines[-1] and "--nthreads 1 " in lines[-1]


def test_the_table_wins_over_the_profile(tmp_path: Path, tiny: dict[str, Any]) -> None:
    import dask

    profile = {"jobqueue.pbs.cores": 4, "jobqueue.pbs.memory": "8GiB",
               "jobqueue.pbs.queue": "short",
               "jobqueue.pbs.scheduler-options": {"dashboard_address": ":8787"}}
    table = {"system": "pbs", "memory": "16GiB", "queue": "long", "tls": False,
             "directives": ["-l place=scatter"], "prologue": ["echo starting"]}
    options = resolve_study({**tiny, "run": {"cluster": table}}).study.run.cluster
    assert options is not None
    scheduler._import_jobqueue()  # its defaults, then the profile over them
    with dask.config.set(profile):
        cluster = scheduler.jobqueue_cluster(options)
        try:
            lines = cluster.job_script().splitlines()
            http = cluster.scheduler.http_server
            ips = {s.getsockname()[0] for s in http._sockets.values()}
        finally:
            cluster.close()
    assert "#PBS -l select=1:ncpus=4:mem=16GB" in lines and "#PBS -q long" in lines
    assert "#PBS -l place=scatter" in lines and lines[-2] == "echo starting"
    assert " tcp://" in lines[-1] and "--tls-" not in lines[-1]  # tls = false
    assert ips == {"127.0.0.1"}  # the profile's ':8787' (every interface) overridden
    # without a profile, cores and memory must come from the table
    bare = scheduler.cluster_options(resolve_study(tiny), "slurm")
    assert bare is not None
    with pytest.raises(UsageError) as err:
        scheduler.job_script(bare)
    assert str(err.value) == (
        "run.cluster: give cores and memory per job ([run.cluster] cores and memory, or "
        "jobqueue.slurm.cores in the dask-jobqueue profile, e.g. ~/.config/dask/jobqueue.yaml)")


def test_the_job_script_of_a_study_without_a_table_needs_a_system(
        tiny: dict[str, Any], write_study: Callable[..., Path],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    proc = run_cli("job-script", str(write_study(tiny)), timeout=120)
    assert proc.returncode == 2
    assert "the study has no [run.cluster] table; give the system" in proc.stderr


def test_a_queue_run_is_refused_before_the_store_without_its_submit_command(
        tmp_path: Path, tiny: dict[str, Any], write_study: Callable[..., Path],
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_study({**tiny, "run": {"cluster": TABLE}})
    store = tmp_path / "never" / "tiny.zarr"
    monkeypatch.setenv("PATH", _empty_path(tmp_path))
    for args, message in [
        ((), "--cluster slurm: 'sbatch' is not on PATH, so this machine cannot submit SLURM "
             "jobs"),
        (("--cluster", "pbs"), "--cluster pbs: 'qsub' is not on PATH"),
        (("--cluster", "pbs", "--workers", "1"), "--cluster pbs and --workers: give one"),
        (("--cluster", "pbs", "--scheduler", "tcp://127.0.0.1:9"),
         "--cluster and --scheduler: give one"),
        (("--tls-cert", "x.pem"), "--tls-ca-file, --tls-cert, --tls-key: only with a tls:// "
                                  "--scheduler"),
    ]:
        assert main(["run", str(path), "--store", str(store), *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith(f"pipeline: error: {message}") and err.count("\n") == 1, err
        assert not store.parent.exists()


_SBATCH = """#!/usr/bin/env bash
# A queue of one machine: the job script runs at once, in the background, in a session of its
# own (its id is the job id, for scancel); the script and its output are kept in $FAKE_QUEUE.
set -e
n=$(ls "$FAKE_QUEUE" | grep -c '\\.sh$' || true)
cp "$1" "$FAKE_QUEUE/job$n.sh"
setsid bash "$FAKE_QUEUE/job$n.sh" > "$FAKE_QUEUE/job$n.out" 2>&1 < /dev/null &
echo "$!" > "$FAKE_QUEUE/job$n.id"
echo "Submitted batch job $!"
"""

_SCANCEL = """#!/usr/bin/env bash
# End each job's session (the fake sbatch started it with setsid).
for id in "$@"; do echo "$id" >> "$FAKE_QUEUE/cancelled"; kill -TERM -- "-$id" || true; done
"""


def test_a_study_runs_through_a_fake_slurm_queue(
        tmp_path: Path, tiny: dict[str, Any], write_study: Callable[..., Path],
        science: Callable[[Path], xr.Dataset],
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    """`pipeline run` with a [run.cluster] table: the job submitted with sbatch starts a
    worker that talks TLS to the run's scheduler, the study completes with the values of an
    in-process run, and the job is cancelled at the end."""
    queue, bin_dir = tmp_path / "queue", tmp_path / "bin"
    queue.mkdir()
    bin_dir.mkdir()
    for name, text in (("sbatch", _SBATCH), ("scancel", _SCANCEL)):
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    table = {"system": "slurm", "jobs": 1, "cores": 1, "memory": "2GB", "interface": "lo",
             "shared_directory": str(tmp_path / "shared")}
    (tmp_path / "shared").mkdir()
    spec = {**tiny, "run": {"block_size": 2, "cluster": table}}
    store = tmp_path / "tiny.zarr"
    env = {"PATH": f"{bin_dir}:/usr/bin:/bin", "FAKE_QUEUE": str(queue)}
    try:
        proc = run_cli("run", str(write_study(spec)), "--store", str(store), "--no-progress",
                       env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr + "".join(
            p.read_text() for p in queue.glob("*.out"))
        assert "6/6 realizations" in proc.stdout and "1 worker)" in proc.stdout
        assert re.search(r"^pipeline: submitted 1 SLURM job of 1 worker \(sbatch\); scheduler "
                         r"tls://127\.0\.0\.1:\d+; the run starts when the first job does$",
                         proc.stderr, re.M), proc.stderr
        job = (queue / "job0.id").read_text().strip()
        assert (queue / "cancelled").read_text().split() == [job]
        assert "--tls-key" in (queue / "job0.sh").read_text()
        assert list((tmp_path / "shared").iterdir()) == []  # the workers' keys removed
    finally:
        for pid_file in queue.glob("*.id"):  # a job the run did not cancel: end it here
            pgid = int(pid_file.read_text())
            try:
                for p in psutil.Process(pgid).children(recursive=True)[::-1]:
                    p.kill()
                psutil.Process(pgid).kill()
            except psutil.NoSuchProcess:
                pass
    reference = tmp_path / "local.zarr"
    run_study(resolve_study(tiny), reference, workers=0, progress=False)
    xr.testing.assert_identical(science(store), science(reference))


# ------------------------------------------------------------------ what listens
def _listeners(proc: psutil.Process) -> set[tuple[int, str, int]]:
    """(pid, ip, port) of every listening inet socket of ``proc`` and its descendants."""
    out = set()
    try:
        family = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return out
    for p in family:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN:
                    out.add((p.pid, c.laddr.ip, c.laddr.port))
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def _is_http(port: int) -> bool:
    """Whether 127.0.0.1:port answers an HTTP request as HTTP (a Dask comm port answers with
    its binary handshake, or not at all)."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
            s.sendall(b"GET /health HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n")
            return s.recv(5) == b"HTTP/"
    except OSError:
        return False


def _http_status(port: int, route: str) -> int:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{route}", timeout=5) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


@pytest.mark.parametrize("dashboard", [False, True], ids=["default", "dashboard"])
def test_a_running_study_listens_on_loopback_only(
        tmp_path: Path, study: Callable[..., dict[str, Any]], write_study: Callable[..., Path],
        start_cli: Callable[..., subprocess.Popen[str]], dashboard: bool) -> None:
    """Every listening socket of the client and its worker processes, sampled while the study
    runs, is on 127.0.0.1; without --dashboard the scheduler's HTTP server answers only the
    health check, with it the printed address is one of them."""
    spec = study(name="listen", realizations=24, model={"preset": "LTB", "n_cars": 12},
                 analyses={"modal": {"n_modes": 4}}, run={"block_size": 4})
    args = ["run", str(write_study(spec)), "--store", str(tmp_path / "listen.zarr"),
            "--workers", "2", "--no-progress", *(["--dashboard"] if dashboard else [])]
    proc = start_cli(*args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen: set[tuple[int, str, int]] = set()
    routes: dict[int, tuple[int, int]] = {}
    checked: set[int] = set()
    try:
        client = psutil.Process(proc.pid)
        while proc.poll() is None:
            now = _listeners(client)
            seen |= now
            mine = {port for pid, _, port in now if pid == proc.pid}
            for port in mine - set(routes) - checked:
                checked.add(port)
                if _is_http(port):
                    routes[port] = (_http_status(port, "/health"),
                                    _http_status(port, "/info/main/workers.html"))
            time.sleep(0.2)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "24/24 realizations" in out
    assert {ip for _, ip, _ in seen} == {"127.0.0.1"}, seen
    assert len({pid for pid, _, _ in seen}) >= 3, seen  # the client and its two workers
    assert len(routes) == 1, routes  # one HTTP server in the client: the scheduler's
    (http_port, (health, info)), = routes.items()
    assert health == 200
    found = re.findall(r"^pipeline: dashboard at http://127\.0\.0\.1:(\d+)/status", err, re.M)
    if dashboard:
        assert found == [str(http_port)], err
        assert info == 200
    else:
        assert found == [] and "dashboard" not in err
        assert info == 404  # no page beyond the health check


def test_plain_tcp_to_another_machine_warns_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    for quiet in ("tcp://127.0.0.1:8786", "tcp://localhost:8786", "127.0.0.1:8786",
                  "tcp://[::1]:8786", "tls://192.0.2.10:8786", "tls://node1.example:8786"):
        scheduler._warn_unencrypted(quiet)
        assert capsys.readouterr().err == "", quiet
    for loud in ("tcp://192.0.2.10:8786", "192.0.2.10:8786", "tcp://node1.invalid:8786"):
        scheduler._warn_unencrypted(loud)
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1, err
        assert err[0].startswith(f"pipeline: warning: {loud} is another machine, reached "
                                 "without encryption"), err
        assert "use a tls:// scheduler (docs/cluster.md)" in err[0]


def test_a_tls_scheduler_without_certificates_is_refused_before_the_store(
        tmp_path: Path, tiny: dict[str, Any], write_study: Callable[..., Path],
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("CA_FILE", "CLIENT__CERT", "CLIENT__KEY"):
        monkeypatch.delenv(f"DASK_DISTRIBUTED__COMM__TLS__{name}", raising=False)
    store = tmp_path / "never.zarr"
    path = str(write_study(tiny))
    tls = ["--scheduler", "tls://127.0.0.1:9"]
    assert main(["run", path, "--store", str(store), *tls]) == 2
    assert capsys.readouterr().err.startswith(
        "pipeline: error: --scheduler tls://127.0.0.1:9: TLS needs --tls-ca-file and "
        "--tls-cert")
    missing = tmp_path / "missing.pem"
    assert main(["run", path, "--store", str(store), *tls, "--tls-ca-file", str(missing)]) == 2
    assert capsys.readouterr().err == f"pipeline: error: --tls-ca-file {missing}: no such file\n"
    assert not store.exists()


# ------------------------------------------------------------------ docs/cluster.md
def _blocks(text: str) -> list[tuple[str, str, bool]]:
    """(language, body, marked 'not run') of every fenced block of a Markdown page."""
    out = []
    for m in re.finditer(r"^```(\S*)\n(.*?)^```$", text, re.M | re.S):
        before = text[:m.start()].rstrip("\n").splitlines()
        marked = bool(before) and before[-1].startswith("<!-- shown, not run:")
        out.append((m.group(1), m.group(2), marked))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_docs_cluster_gives_both_routes_and_marks_what_needs_a_queue() -> None:
    text = DOC.read_text(encoding="utf-8")
    for heading in ("## Route 1: batch jobs of a SLURM or PBS queue",
                    "## Route 2: a scheduler and workers started by hand",
                    "## Security: what listens where"):
        assert heading in text, heading
    for key in ClusterOptions.model_fields:  # each key in a row of the table
        assert re.search(rf"^\| (`\w+`, )*`{key}`", text, re.M), key
    for block_lang, body, marked in _blocks(text):
        if block_lang == "sh" and not marked:
            assert "sbatch" not in body and "qsub" not in body and "node1" not in body, body
        if re.search(r"^pipeline run my_study\.toml$", body, re.M):
            assert marked  # submits jobs: needs a queue
    assert "<!-- shown, not run: needs a SLURM/PBS queue -->" in text


@pytest.mark.slow
def test_the_runnable_blocks_of_docs_cluster_run(tmp_path: Path,
                                                 subprocess_env: dict[str, str]) -> None:
    """Every `sh` block of docs/cluster.md not marked 'not run', in order, in one directory
    with the shipped studies: the job scripts printed without a queue, certificates made with
    openssl, a TLS scheduler and two workers started by hand and a study run through them
    (Dask's ports 8786 and 8787 replaced by free ones, so that parallel runs do not meet)."""
    if subprocess.run(["openssl", "version"], capture_output=True).returncode != 0:
        pytest.fail("docs/cluster.md makes its certificates with openssl, which is missing")
    (tmp_path / "studies").symlink_to(ROOT / "studies")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "pipeline").write_text(f'#!/bin/sh\nexec {sys.executable} -m pipeline "$@"\n')
    (bin_dir / "pipeline").chmod(0o755)
    env = {**subprocess_env, "HOME": str(tmp_path),
           "PATH": f"{bin_dir}:{Path(sys.executable).parent}:/usr/bin:/bin"}
    ports = {"8786": str(_free_port()), "8787": str(_free_port())}
    ran = []
    for lang, body, marked in _blocks(DOC.read_text(encoding="utf-8")):
        if lang != "sh" or marked:
            continue
        script = re.sub(r"\b(8786|8787)\b", lambda m: ports[m.group(1)], body)
        proc = subprocess.run(["bash", "-e", "-c", script], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, (script, proc.stdout, proc.stderr[-3000:])
        ran.append((script, proc))
    assert len(ran) == 4, [s for s, _ in ran]
    scripts = ran[0][1].stdout
    assert scripts.count("#!/usr/bin/env bash") == 2
    assert "#SBATCH --cpus-per-task=16" in scripts and "#PBS -l select=1:ncpus=16" in scripts
    assert (tmp_path / "dask-key.pem").stat().st_mode & 0o077 == 0
    run = ran[2][1]
    assert "ltb_ordered: 1/1 realizations (1 grid point) complete" in run.stdout
    assert "2 workers)" in run.stdout and "warning" not in run.stderr
    assert (tmp_path / "results" / "ltb_ordered.zarr").is_dir()
