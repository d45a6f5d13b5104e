"""Where a study's tasks run: a local Dask cluster, a running scheduler, batch jobs of a
SLURM or PBS queue, or this process.

``dask_client`` starts (or connects to) the cluster with one BLAS thread per worker process.
Nothing it starts listens beyond 127.0.0.1 except what must: the scheduler of a batch-job
cluster (for the workers on the compute nodes, with TLS by default). The scheduler's HTTP
server (the dashboard, off unless asked for) listens on 127.0.0.1. A ``tls://`` scheduler is
reached with distributed's :class:`~distributed.security.Security` (certificates from
:func:`tls_security` or Dask's ``distributed.comm.tls`` configuration); a plain ``tcp://`` one
on another machine is connected to with a warning on stderr.
An :class:`Executor` takes tasks (:meth:`Executor.submit`) and hands back their results as
they complete (:meth:`Executor.next_result`); the engine keeps at most ``limit`` in flight, so
memory does not grow with the number of realizations. :class:`DaskExecutor` runs them on the
client's workers, :class:`LocalExecutor` in this process (``workers=0``), one after the other in
the order submitted. The engine (every sampling algorithm) and ``pipeline verify`` run through
here (:func:`executor`).
"""

from __future__ import annotations

import ipaddress
import logging
import os
import shlex
import shutil
import signal
import socket
import sys
import uuid
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.study.definition.config import ClusterOptions
from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import RunError, UsageError
from pipeline.study.running.kernel import Arrays, BlockTask, PointTask, run_task

if TYPE_CHECKING:
    from dask_jobqueue.core import JobQueueCluster
    from distributed import Client
    from distributed.security import Security

__all__ = [
    "BLAS_ENV",
    "SCHEDULER_TIMEOUT",
    "SUBMIT_COMMANDS",
    "WORKERS_TIMEOUT",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "check_cluster",
    "check_scheduler",
    "check_workers",
    "cluster_options",
    "dask_client",
    "default_workers",
    "executor",
    "job_script",
    "jobqueue_cluster",
    "tls_security",
]


#: times a task is submitted again after its workers died under it (distributed's
#: ``KilledWorker``: each time after its own ``allowed-failures`` deaths)
MAX_LOST = 10
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


SCHEDULER_TIMEOUT = 10.0  # s to reach a --scheduler (and finish its handshake)


WORKERS_TIMEOUT = 120.0  # s for the first worker of a --scheduler to appear


_DASK_LOGGERS = ("distributed", "tornado", "asyncio", "bokeh")


def default_workers() -> int:
    """Dask workers used by default: the CPUs this process may run on.

    Returns
    -------
    int
        ``len(os.sched_getaffinity(0))`` (``os.cpu_count()`` where that is missing), at least 1.
    """
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def check_workers(workers: int | None) -> None:
    """UsageError unless ``workers`` is None, 0 or at most one per available core.

    Parameters
    ----------
    workers : int or None
        Requested local workers.

    Raises
    ------
    UsageError
        Above the cores available to this process (each worker is a process of its own).
    """
    cores = default_workers()
    if workers is not None and workers > cores:
        raise UsageError(f"--workers {workers}: at most {cores} (the cores available to this "
                         "process; each worker is a process of its own); use --scheduler to "
                         "compute on more machines")


#: The command each batch system submits its jobs with (it must be on PATH to run there).
SUBMIT_COMMANDS = {"slurm": "sbatch", "pbs": "qsub"}

#: The HTTP server of every scheduler and worker this module starts: 127.0.0.1, a free port.
_LOCAL_HTTP = "127.0.0.1:0"

#: Its routes while the dashboard is off: only the health check (no task or worker details).
_QUIET_ROUTES = {"distributed.scheduler.http.routes": ["distributed.http.health"],
                 "distributed.worker.http.routes": ["distributed.http.health"]}


def cluster_options(rs: ResolvedStudy, cluster: ClusterOptions | str | bool | None
                    ) -> ClusterOptions | None:
    """The batch-job cluster a run starts, if any.

    Parameters
    ----------
    rs : ResolvedStudy
        The study (its ``[run.cluster]`` table).
    cluster : ClusterOptions, str, bool or None
        None: the study's ``[run.cluster]`` (None without one); ``"slurm"`` or ``"pbs"``: that
        system, with the table's other keys (or the dask-jobqueue profile's); False: none
        (a local cluster, or this process); a ClusterOptions: those.

    Returns
    -------
    ClusterOptions or None

    Raises
    ------
    UsageError
        For a system that is not one of :data:`SUBMIT_COMMANDS`.
    """
    if cluster is False:
        return None
    table = rs.study.run.cluster
    if cluster is None or cluster is True:
        if cluster is True and table is None:
            raise UsageError("--cluster: the study has no [run.cluster] table; give the "
                             "system (--cluster slurm or --cluster pbs)")
        return table
    if isinstance(cluster, ClusterOptions):
        return cluster
    if cluster not in SUBMIT_COMMANDS:
        raise UsageError(f"--cluster {cluster}: allowed: {', '.join(SUBMIT_COMMANDS)}")
    if table is None:
        return ClusterOptions(system=cluster)  # type: ignore[arg-type]
    return table.model_copy(update={"system": cluster})


def _profile(options: ClusterOptions, key: str, default: Any = None) -> Any:
    """``jobqueue.<system>.<key>`` of Dask's configuration (the dask-jobqueue profile)."""
    import dask

    return dask.config.get(f"jobqueue.{options.system}.{key}", default=default)


def _import_jobqueue() -> Any:
    try:
        import dask_jobqueue
    except ImportError:
        raise UsageError("run.cluster (--cluster): needs the dask-jobqueue package, which is "
                         "not installed (pip install dask-jobqueue)") from None
    return dask_jobqueue


def _cores_memory(options: ClusterOptions) -> tuple[int, str]:
    _import_jobqueue()  # loads the jobqueue.* defaults into Dask's configuration
    cores = options.cores if options.cores is not None else _profile(options, "cores")
    memory = options.memory if options.memory is not None else _profile(options, "memory")
    missing = [k for k, v in (("cores", cores), ("memory", memory)) if v is None]
    if missing:
        keys = " and ".join(missing)
        raise UsageError(f"run.cluster: give {keys} per job ([run.cluster] {keys}, or "
                         f"jobqueue.{options.system}.{missing[0]} in the dask-jobqueue profile, "
                         "e.g. ~/.config/dask/jobqueue.yaml)")
    try:
        n = int(cores)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise UsageError(f"jobqueue.{options.system}.cores: {cores!r} is not a number of cores "
                         ">= 1")
    return n, str(memory)


def check_cluster(options: ClusterOptions, submit: bool = True) -> None:
    """UsageError unless a batch-job cluster of ``options`` can be started here.

    Parameters
    ----------
    options : ClusterOptions
        The cluster.
    submit : bool, default True
        Also require the system's submit command (``sbatch``, ``qsub``) on PATH; False to
        only render its job script (:func:`job_script`).

    Raises
    ------
    UsageError
        dask-jobqueue missing, no cores or memory per job, the submit command not on PATH, or
        TLS asked for without the cryptography package.
    """
    _cores_memory(options)
    command = SUBMIT_COMMANDS[options.system]
    if submit and shutil.which(command) is None:
        raise UsageError(f"--cluster {options.system}: '{command}' is not on PATH, so this "
                         f"machine cannot submit {options.system.upper()} jobs; run on the "
                         "cluster's login node, print the job script with 'pipeline "
                         "job-script', or compute here with --workers N")
    if options.tls:
        try:
            import cryptography  # noqa: F401
        except ImportError:
            raise UsageError("run.cluster.tls: the temporary TLS certificates need the "
                             "cryptography package, which is not installed (pip install "
                             "cryptography), or set tls = false (the scheduler and the workers "
                             "then talk unencrypted)") from None


def _package_root() -> str | None:
    """The directory this process imports ``pipeline`` from, when it is not a site directory
    (a checkout): the workers must import the same code."""
    import site

    import pipeline

    root = Path(pipeline.__file__).resolve().parents[1]
    sites = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    return None if root in sites else str(root)


def jobqueue_cluster(options: ClusterOptions, *, dashboard: bool = False
                     ) -> JobQueueCluster:
    """The dask-jobqueue cluster of ``options``: its scheduler started here, no job submitted
    (``cluster.scale(jobs=n)`` submits them; ``cluster.job_script()`` is their script).

    Each job runs ``cores`` single-threaded worker processes (``processes = cores``) with
    this process's Python (``sys.executable``), this checkout on ``PYTHONPATH`` when the
    package is not installed in a site directory, and one BLAS thread per process
    (:data:`BLAS_ENV` exported). Keys not in ``options`` come from the dask-jobqueue profile
    (``jobqueue.<system>.*``); its prologue lines, job directives and worker arguments come
    first. With ``options.tls`` (default) scheduler and workers talk TLS with temporary
    certificates (``Security.temporary()``), the workers' copies written, readable only by the
    user, to ``options.shared_directory`` (default: the profile's
    ``shared-temp-directory``, else the home directory), which the compute nodes must see.
    The scheduler's HTTP server and the workers' listen on 127.0.0.1 only.

    Parameters
    ----------
    options : ClusterOptions
        The cluster (``[run.cluster]``).
    dashboard : bool, default False
        Serve the dashboard (on 127.0.0.1).

    Returns
    -------
    dask_jobqueue.core.JobQueueCluster
        A SLURMCluster or a PBSCluster; close it.

    Raises
    ------
    UsageError
        As :func:`check_cluster` (without the submit command).
    """
    check_cluster(options, submit=False)
    jq = _import_jobqueue()
    cores, memory = _cores_memory(options)
    exports = {**BLAS_ENV}
    root = _package_root()
    if root is not None:
        exports["PYTHONPATH"] = root + "${PYTHONPATH:+:$PYTHONPATH}"
    prologue = [*(_profile(options, "job-script-prologue") or []),
                *(f"export {k}={shlex.quote(v) if k != 'PYTHONPATH' else v}"
                  for k, v in exports.items()),
                *options.prologue]
    kwargs: dict[str, Any] = {
        "cores": cores, "memory": memory, "processes": cores, "python": sys.executable,
        "job_script_prologue": prologue,
        "job_extra_directives": [*(_profile(options, "job-extra-directives") or []),
                                 *options.directives],
        "worker_extra_args": [*(_profile(options, "worker-extra-args") or []),
                              "--dashboard-address", _LOCAL_HTTP,
                              "--dashboard" if dashboard else "--no-dashboard"],
        "scheduler_options": {**(_profile(options, "scheduler-options") or {}),
                              "dashboard_address": _LOCAL_HTTP, "dashboard": dashboard},
    }
    for key in ("walltime", "queue", "account", "interface"):
        value = getattr(options, key)
        if value is not None:
            kwargs[key] = value
    if options.tls:
        from distributed.security import Security

        shared = options.shared_directory or _profile(options, "shared-temp-directory") or "~"
        kwargs["security"] = Security.temporary()
        kwargs["shared_temp_directory"] = shared
    else:
        kwargs["protocol"] = "tcp://"
    cls = {"slurm": jq.SLURMCluster, "pbs": jq.PBSCluster}[options.system]
    import dask

    routes = {} if dashboard else _QUIET_ROUTES
    try:
        with dask.config.set(routes):
            return cls(**kwargs)
    except (ValueError, OSError) as exc:
        raise UsageError(f"run.cluster: {exc}") from None


def job_script(options: ClusterOptions, *, dashboard: bool = False) -> str:
    """The batch job script a run of ``options`` submits (``jobs`` times).

    A scheduler is started for it and stopped again (nothing is submitted), so its address
    and its TLS certificate files are those of that scheduler: the script shows what
    ``pipeline run`` submits, it is not meant to be submitted by hand.

    Parameters
    ----------
    options : ClusterOptions
        The cluster (``[run.cluster]``).
    dashboard : bool, default False
        As for :func:`jobqueue_cluster`.

    Returns
    -------
    str
        The script (``#SBATCH`` or ``#PBS`` directives, the exports, the worker command).
    """
    cluster = jobqueue_cluster(options, dashboard=dashboard)
    try:
        return str(cluster.job_script())
    finally:
        cluster.close()


def tls_security(ca_file: str | None = None, cert: str | None = None,
                 key: str | None = None) -> Security:
    """distributed's Security of a client: the files given, the rest from Dask's
    configuration (``distributed.comm.tls.ca-file``, ``distributed.comm.tls.client.cert``,
    ``distributed.comm.tls.client.key``: a YAML profile in ``~/.config/dask/`` or
    ``DASK_CONFIG``, or the ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``,
    ``DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT``, ``DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY``
    environment variables).

    Parameters
    ----------
    ca_file, cert, key : str, optional
        The CA certificate(s), the client's certificate and its private key (PEM files; the
        key may be in the certificate's file).

    Returns
    -------
    distributed.security.Security

    Raises
    ------
    UsageError
        A file given that cannot be read.
    """
    from distributed.security import Security

    given = {"tls_ca_file": ca_file, "tls_client_cert": cert, "tls_client_key": key}
    for flag, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), given.values(),
                          strict=True):
        if path is not None and not os.access(path, os.R_OK):
            why = "no such file" if not os.path.exists(path) else "not readable"
            raise UsageError(f"{flag} {path}: {why}")
    return Security(**{k: v for k, v in given.items() if v is not None})


def _host(address: str) -> str:
    from distributed.comm import parse_address, parse_host_port

    _, loc = parse_address(address)
    host, _ = parse_host_port(loc, 0)
    return str(host)


def _is_local(host: str) -> bool:
    """True when ``host`` is a loopback address, or a name that resolves only to loopback."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def check_scheduler(address: str, security: Security | None) -> None:
    """UsageError unless ``address`` can be connected to with ``security``.

    A ``tls://`` address needs a CA certificate and a client certificate (given, or from
    Dask's configuration: :func:`tls_security`); a ``tcp://`` one (or one without a scheme)
    takes none.

    Parameters
    ----------
    address : str
        The scheduler (``--scheduler``).
    security : Security or None
        The client's TLS settings (None: from Dask's configuration alone).

    Raises
    ------
    UsageError
        Naming what is missing.
    """
    from distributed.comm import parse_address

    try:
        scheme, _ = parse_address(address)
        _host(address)
    except ValueError as exc:
        raise UsageError(f"--scheduler {address}: not an address ({exc}); e.g. "
                         "tcp://127.0.0.1:8786 or tls://scheduler.example.org:8786") from None
    if scheme == "tls":
        sec = security if security is not None else tls_security()
        missing = [flag for flag, attr in (("--tls-ca-file", "tls_ca_file"),
                                           ("--tls-cert", "tls_client_cert"))
                   if not getattr(sec, attr, None)]
        if missing:
            raise UsageError(f"--scheduler {address}: TLS needs {' and '.join(missing)} (or "
                             "distributed.comm.tls.ca-file and distributed.comm.tls.client.cert"
                             " in Dask's configuration, e.g. DASK_DISTRIBUTED__COMM__TLS__"
                             "CA_FILE and DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT)")
    elif security is not None and security.require_encryption and (
            getattr(security, "tls_client_cert", None) or getattr(security, "tls_ca_file", None)):
        raise UsageError(f"--scheduler {address}: TLS certificates are given but the address "
                         f"is {scheme}://, not tls://")


def _warn_unencrypted(address: str) -> None:
    from distributed.comm import parse_address

    scheme, _ = parse_address(address)
    host = _host(address)
    if scheme == "tcp" and not _is_local(host):
        print(f"pipeline: warning: {address} is another machine, reached without encryption: "
              "anyone on the network between can read the study's tasks and send the workers "
              "code; use a tls:// scheduler (docs/cluster.md)", file=sys.stderr, flush=True)


def _print_dashboard(client: Client) -> None:
    import importlib.util

    note = "" if importlib.util.find_spec("bokeh") else (
        " (the bokeh package is not installed: the page only says so)")
    print(f"pipeline: dashboard at {client.dashboard_link}{note}", file=sys.stderr, flush=True)


def _probe_scheduler(address: str, timeout: float, security: Security | None = None) -> None:
    """RunError unless a Dask server at ``address`` completes its handshake within
    ``timeout`` (a listener that is not Dask, e.g. an HTTP server, never sends one; a TLS
    one that refuses the certificates fails it)."""
    import asyncio

    from distributed.comm import connect

    args = security.get_connection_args("client") if security is not None else {}

    async def handshake() -> None:
        comm = await asyncio.wait_for(connect(address, timeout=timeout, **args), timeout)
        await comm.close()

    try:
        asyncio.run(handshake())
    except (OSError, TimeoutError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}" if str(exc) else (
            "no Dask handshake: something else listens there" if isinstance(
                exc, TimeoutError | asyncio.TimeoutError) else type(exc).__name__)
        raise RunError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                       f"({why}); check the address or start one with 'dask scheduler'"
                       ) from None


@contextmanager
def _quiet_on_interrupt() -> Iterator[None]:
    """On Ctrl-C, silence Dask's loggers while the cluster shuts down (no worker tracebacks:
    the CLI prints one line)."""
    try:
        yield
    except KeyboardInterrupt:
        for name in _DASK_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise


class _HeartbeatAtShutdown(logging.Filter):
    """Drops a local worker's "Failed to communicate with scheduler during heartbeat." record.

    The local cluster's scheduler runs in this process, so a worker fails its heartbeat only
    when the cluster is closing (or this process is stalled: then the client reports it): a
    busy machine makes a heartbeat fall between the scheduler's close and the worker's, and
    distributed logs it with a 29-line ``CommClosedError`` traceback. Every other record of
    the worker passes.
    """

    MESSAGE = "Failed to communicate with scheduler during heartbeat."

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != self.MESSAGE


def dask_setup(worker: Any = None) -> None:
    """Worker preload hook (the local cluster preloads this module in every worker process,
    restarted ones too): `_HeartbeatAtShutdown` on the worker logger, once."""
    logger = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _HeartbeatAtShutdown) for f in logger.filters):
        logger.addFilter(_HeartbeatAtShutdown())


@contextmanager
def _quiet_close() -> Iterator[None]:
    """Dask's loggers of this process silenced while a finished run closes its local cluster
    (the scheduler and the comms close under running heartbeats: nothing the user can act on).
    """
    levels = {name: logging.getLogger(name).level for name in _DASK_LOGGERS}
    for name in _DASK_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while worker processes start: they inherit it, so Ctrl-C in a terminal
    (sent to the whole process group) reaches only this process, which shuts them down."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def dask_client(workers: int | None, scheduler: str | None, *,
                cluster: ClusterOptions | None = None, security: Security | None = None,
                dashboard: bool = False) -> Iterator[tuple[Any, int]]:
    """A distributed Client and its number of worker threads.

    Parameters
    ----------
    workers : int or None
        LocalCluster size (None: one per core); at most one per core.
    scheduler : str or None
        Address of a running scheduler (then ``workers`` is ignored).
    cluster : ClusterOptions, optional
        Batch jobs to submit instead (:func:`jobqueue_cluster`); ``workers`` is ignored.
    security : Security, optional
        The client's TLS settings for a ``tls://`` scheduler (default: Dask's configuration).
    dashboard : bool, default False
        Serve the local cluster's dashboard on 127.0.0.1 (off: only a health check listens
        there) and print its address to stderr; with a scheduler, print its dashboard's.

    Yields
    ------
    tuple
        The client and its number of worker threads.
    """
    if scheduler:
        with _scheduler_client(scheduler, security, dashboard) as out:
            yield out
        return
    if cluster is not None:
        with _jobqueue_client(cluster, dashboard) as out:
            yield out
        return
    import dask
    from distributed import Client, LocalCluster

    check_workers(workers)
    n = workers or default_workers()
    config: dict[str, Any] = {"distributed.nanny.pre-spawn-environ": BLAS_ENV}
    if not dashboard:
        config.update(_QUIET_ROUTES)
    with dask.config.set(config), _sigint_ignored():
        local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                             host="127.0.0.1", dashboard_address=_LOCAL_HTTP,
                             scheduler_kwargs={"dashboard": dashboard},
                             silence_logs=logging.ERROR, env=BLAS_ENV, preload=[__name__])
    try:
        with _quiet_on_interrupt():
            client = Client(local)
            try:
                if dashboard:
                    _print_dashboard(client)
                yield client, n
            finally:
                with _quiet_close():
                    client.close()
    finally:
        with _quiet_close():
            local.close()


@contextmanager
def _scheduler_client(scheduler: str, security: Security | None, dashboard: bool
                      ) -> Iterator[tuple[Any, int]]:
    """The client of a running scheduler (``dask_client``'s ``scheduler``)."""
    from distributed import Client

    check_scheduler(scheduler, security)
    if security is None:
        security = tls_security()
    _warn_unencrypted(scheduler)
    _probe_scheduler(scheduler, SCHEDULER_TIMEOUT, security)
    try:
        client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s", security=security)
    except (OSError, TimeoutError, ValueError) as exc:
        raise RunError(f"cannot reach the Dask scheduler at {scheduler} within "
                       f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: {exc}); check the "
                       "address or start one with 'dask scheduler'") from None
    try:
        with _quiet_on_interrupt():
            try:
                client.wait_for_workers(1, timeout=WORKERS_TIMEOUT)
            except TimeoutError:
                raise RunError(f"the Dask scheduler at {scheduler} has no workers after "
                               f"{WORKERS_TIMEOUT:g} s; start some with 'dask worker "
                               f"{scheduler}'") from None
            if dashboard:
                _print_dashboard(client)
            n = sum(int(v) for v in client.nthreads().values())
            yield client, max(n, 1)
    finally:
        client.close()


@contextmanager
def _jobqueue_client(options: ClusterOptions, dashboard: bool) -> Iterator[tuple[Any, int]]:
    """The client of a batch-job cluster (``dask_client``'s ``cluster``): ``jobs`` jobs
    submitted, the first worker waited for (the jobs may queue), ``jobs x cores`` workers."""
    from distributed import Client

    check_cluster(options)
    cores, _ = _cores_memory(options)
    cluster = jobqueue_cluster(options, dashboard=dashboard)
    try:
        with _quiet_on_interrupt():
            client = Client(cluster)
            try:
                cluster.scale(jobs=options.jobs)
                print(f"pipeline: submitted {options.jobs} {options.system.upper()} job"
                      f"{'s' if options.jobs != 1 else ''} of {cores} worker"
                      f"{'s' if cores != 1 else ''} ({SUBMIT_COMMANDS[options.system]}); "
                      f"scheduler {cluster.scheduler_address}; the run starts when the first "
                      "job does", file=sys.stderr, flush=True)
                if dashboard:
                    _print_dashboard(client)
                client.wait_for_workers(1)
                yield client, options.jobs * cores
            finally:
                with _quiet_close():
                    client.close()
    finally:
        with _quiet_close():
            cluster.close()


Task = BlockTask | PointTask


def _describe(task: Task) -> str:
    where = f"point {task.point.index}"
    if isinstance(task, BlockTask):
        if task.normal is not None:
            return f"block {task.block} ({task.stop - task.start} samples) of the rare-event study"
        return f"block {task.block} (realizations {task.start}-{task.stop - 1}) of {where}"
    return f"reference task (ordered train, loci) of {where}"


class Executor:
    """Tasks in, results out as they complete (the interface; see the module docstring).

    ``workers``: Dask worker threads (0 in this process); ``limit``: tasks the engine keeps in
    flight; ``pending``: tasks submitted whose results have not been handed back.
    """

    workers: int = 0
    limit: int = 1

    @property
    def pending(self) -> int:
        raise NotImplementedError

    def submit(self, task: Task) -> None:
        """Start a task (its result comes back from :meth:`next_result`)."""
        raise NotImplementedError

    def next_result(self) -> tuple[Task, Arrays]:
        """The next completed task and its result (RunError if the task failed)."""
        raise NotImplementedError


class LocalExecutor(Executor):
    """The tasks in this process, one after the other in the order submitted."""

    def __init__(self) -> None:
        self._todo: deque[Task] = deque()

    @property
    def pending(self) -> int:
        return len(self._todo)

    def submit(self, task: Task) -> None:
        self._todo.append(task)

    def next_result(self) -> tuple[Task, Arrays]:
        task = self._todo.popleft()
        try:
            arrays = run_task(task)
        except Exception as exc:
            raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}") from exc
        return task, arrays


class DaskExecutor(Executor):
    """The tasks on a distributed client's workers (``2 x workers`` in flight)."""

    def __init__(self, client: Client, workers: int, prefix: str, tag: str) -> None:
        from distributed import as_completed

        self.client, self.workers, self.limit = client, workers, 2 * workers
        self.prefix, self.tag = prefix, tag
        self._running: dict[object, Task] = {}
        self._lost: dict[int, int] = {}  # id(task) -> times its workers died under it
        self._ac = as_completed()
        self._n = 0

    @property
    def pending(self) -> int:
        return len(self._running)

    def submit(self, task: Task) -> None:
        kind = "block" if isinstance(task, BlockTask) else "point"
        key = f"{self.prefix}-{kind}-{self.tag}-{self._n}"  # e.g. pipeline-block-<study>-<run>-7
        self._n += 1
        fut = self.client.submit(run_task, task, key=key, pure=False, retries=1)
        self._running[fut.key] = task
        self._ac.add(fut)

    def next_result(self) -> tuple[Task, Arrays]:
        from distributed import KilledWorker

        while True:
            fut = next(self._ac)
            task = self._running.pop(fut.key)
            try:
                arrays = fut.result()
            except KilledWorker as exc:
                # the workers died under it (killed, out of memory): the task is deterministic,
                # so it is submitted again, up to MAX_LOST times
                lost = self._lost[id(task)] = self._lost.get(id(task), 0) + 1
                fut.release()
                if lost > MAX_LOST:
                    raise RunError(f"{_describe(task)}: its workers died {lost} times under "
                                   f"it ({exc}); completed blocks are kept, rerun to resume "
                                   "(with fewer workers if memory runs out)") from exc
                self.submit(task)
                continue
            except Exception as exc:
                raise RunError(f"{_describe(task)} failed: {type(exc).__name__}: {exc}; "
                               "completed blocks are kept, rerun to resume") from exc
            fut.release()
            self._lost.pop(id(task), None)
            return task, arrays

    def close(self) -> None:
        """Cancel whatever is still in flight."""
        for fut in list(self._ac.futures):
            fut.cancel()


@contextmanager
def executor(rs: ResolvedStudy, workers: int | None, scheduler: str | None,
             prefix: str = "pipeline", *, cluster: ClusterOptions | None = None,
             security: Security | None = None, dashboard: bool = False
             ) -> Iterator[Executor]:
    """The executor of a run or a verification: in this process (``workers == 0`` and no
    scheduler) or on a Dask client (a local cluster of ``workers``, or the scheduler at
    ``scheduler``).

    Parameters
    ----------
    rs : ResolvedStudy
        The study (names the task keys).
    workers : int or None
        Local workers (None: one per core; 0: in this process).
    scheduler : str or None
        Address of a running scheduler.
    prefix : str
        Start of the task keys (``pipeline`` for runs, ``verify`` for pipeline verify).
    cluster, security, dashboard
        As for :func:`dask_client`.

    Yields
    ------
    Executor
    """
    if workers == 0 and not scheduler and cluster is None:
        yield LocalExecutor()
        return
    with dask_client(workers, scheduler, cluster=cluster, security=security,
                     dashboard=dashboard) as (client, n):
        ex = DaskExecutor(client, n, prefix, f"{rs.study_hash[:10]}-{uuid.uuid4().hex[:8]}")
        try:
            yield ex
        finally:
            ex.close()
