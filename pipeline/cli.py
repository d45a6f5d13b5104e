"""Command line: ``pipeline run | info | validate | report | verify | table2 | regime-map``.

Errors in a study file, in the train parameters or with the store print one line naming the
key (or the store) to stderr and exit with status 2, without a traceback; everything is
validated before the store is touched. A task that fails while running exits with status 1
(completed blocks stay; run again to resume); Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from pipeline._version import __version__

if TYPE_CHECKING:
    from pipeline.report.build import ReportResult
    from pipeline.study.definition.resolve import ResolvedStudy
    from pipeline.study.verify.verify import VerifyReport

__all__ = ["EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_INVALID", "EXIT_OK", "build_parser",
           "format_rare_info", "main"]

EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_INTERRUPTED = 0, 1, 2, 130

#: ``--cluster`` choices: :data:`pipeline.study.definition.config.CLUSTER_SYSTEMS`, spelled out
#: so that the parser imports nothing heavy (a test keeps the two equal)
_CLUSTER_SYSTEMS = ("slurm", "pbs")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``argparse`` parser of the ``pipeline`` command and its subcommands.

    Returns
    -------
    argparse.ArgumentParser
        With subcommands run, info, validate, report, verify, table2 and regime-map.
    """
    parser = argparse.ArgumentParser(
        prog="pipeline",
        description="Monte Carlo studies of mode localization and flutter in disordered trains.")
    parser.add_argument("--version", action="version",
                        version=f"pipeline {__version__}", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="what to do ('pipeline COMMAND --help' for its options)")

    run = sub.add_parser(
        "run", help="run (or resume) a study file into a Zarr store",
        description="Run a study file into a Zarr store, or resume it: only the blocks the "
                    "store's ledger lacks are computed, and the resumed store is bitwise the "
                    "one an uninterrupted run writes.",
        epilog="examples:\n"
               "  pipeline run studies/demo.toml                  # store: results/demo.zarr\n"
               "  pipeline run studies/regime_map_ltb.toml --store results/regime_map_ltb.zarr "
               "--workers 2",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("study", metavar="STUDY", help="study file (TOML), e.g. studies/demo.toml")
    run.add_argument("--store", metavar="PATH",
                     help="Zarr store to write (default: results/<study name>.zarr)")
    run.add_argument("--workers", type=_non_negative, metavar="N",
                     help="local Dask workers, one thread each (default: one per core, or "
                          "this process for a study of a few CPU seconds; 0: no Dask, run in "
                          "this process)")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="use the dask.distributed scheduler at ADDRESS (e.g. "
                          "tcp://127.0.0.1:8786) instead of a local cluster")
    run.add_argument("--cluster", choices=_CLUSTER_SYSTEMS,
                     help="submit the workers as SLURM or PBS batch jobs (dask-jobqueue), "
                          "with the study's [run.cluster] settings (default: that table's "
                          "system, when it has one)")
    run.add_argument("--dashboard", action="store_true",
                     help="serve the Dask dashboard on 127.0.0.1 and print its address "
                          "(default: off)")
    _tls_flags(run)
    run.add_argument("--overwrite", action="store_true",
                     help="replace an existing store (of any study) instead of resuming it")
    run.add_argument("--block-size", type=_positive, metavar="N",
                     help="realizations per task (default: the study's run.block_size)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--yes", action="store_true",
                     help="run a study beyond its [run] max_realizations (realizations x "
                          "grid points; default 10000000)")

    info = sub.add_parser("info", help="what a store holds and how complete it is")
    info.add_argument("store", metavar="STORE", help="the Zarr store written by 'pipeline run'")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")

    val = sub.add_parser("validate", help="check a study file without running it")
    val.add_argument("study", metavar="STUDY", help="study file (TOML) to check")

    rep = sub.add_parser("report", help="build the report of a store")
    rep.add_argument("store", metavar="STORE", help="the Zarr store to report on")
    rep.add_argument("--out", metavar="DIR",
                     help="output directory (default: reports/<store name>)")

    ver = sub.add_parser("verify", help="check every chunk of a store and recompute a sample "
                                        "of realizations bit for bit")
    ver.add_argument("store", metavar="STORE", help="the Zarr store to check (read-only)")
    ver.add_argument("--sample", type=_non_negative, default=None, metavar="K",
                     help="number of realizations to recompute (default 5; as many as the "
                          "store holds for a full check)")
    ver.add_argument("--workers", type=_non_negative, metavar="N",
                     help="local Dask workers for the recomputation, as for 'run' (default: "
                          "in this process up to one block's worth, else one per core)")
    ver.add_argument("--scheduler", metavar="ADDRESS",
                     help="recompute on the dask.distributed scheduler at ADDRESS")
    _tls_flags(ver)

    js = sub.add_parser("job-script", help="print the batch job script 'pipeline run' "
                                           "submits for a study's [run.cluster] (nothing "
                                           "is submitted)")
    js.add_argument("study", metavar="STUDY", help="study file (TOML) with a [run.cluster] table")
    js.add_argument("--cluster", choices=_CLUSTER_SYSTEMS,
                    help="the batch system (default: the study's run.cluster.system)")

    t2 = sub.add_parser("table2", help="run the ten Table 2 studies (u = 0) and print the table")
    t2.add_argument("--realizations", type=_positive, metavar="N",
                    help="realizations per distributed cell (default: the study files', 5000)")
    t2.add_argument("--workers", type=_non_negative, default=0, metavar="N",
                    help="local Dask workers for all ten studies (default 0: in this process)")
    t2.add_argument("--store-dir", default="results/table2", metavar="DIR",
                    help="directory of the ten stores (default: results/table2)")

    rm = sub.add_parser("regime-map",
                        help="print the weak/strong regime map of a (disorder x coupling) "
                             "sweep store, and draw it with --png")
    rm.add_argument("store", metavar="STORE",
                    help="store of a study with two sweep dims: a disorder width and a coupling")
    rm.add_argument("--png", metavar="PATH", help="also save the two-panel figure here")
    rm.add_argument("--no-chain", action="store_true",
                    help="skip the infinite-chain gamma (faster)")
    return parser


def _tls_flags(parser: argparse.ArgumentParser) -> None:
    for flag, what in (("--tls-ca-file", "the CA certificate(s) to trust"),
                       ("--tls-cert", "this client's certificate"),
                       ("--tls-key", "this client's private key")):
        parser.add_argument(flag, metavar="PEM",
                            help=f"with a tls:// --scheduler: {what} (default: Dask's "
                                 "distributed.comm.tls configuration)")


def _security(args: argparse.Namespace) -> Any:
    """The client's Security of --tls-ca-file, --tls-cert, --tls-key (None when none is
    given: Dask's configuration alone)."""
    from pipeline.study.errors import UsageError
    from pipeline.study.running.scheduler import tls_security

    files = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if all(f is None for f in files):
        return None
    if not args.scheduler:
        raise UsageError("--tls-ca-file, --tls-cert, --tls-key: only with a tls:// "
                         "--scheduler")
    return tls_security(*files)


def _error(message: str) -> None:
    first = str(message).strip().splitlines()[0] if str(message).strip() else "error"
    print(f"pipeline: error: {first}", file=sys.stderr)


def _load_study(path: str) -> ResolvedStudy:
    """``load_study``, with a study file that is not UTF-8 text refused in one line."""
    from pipeline.study import load_study
    from pipeline.study.definition.config import StudyError

    try:
        return load_study(path)
    except UnicodeDecodeError as exc:
        raise StudyError(f"{path}: not a text study file (not UTF-8: byte {exc.start} is "
                         f"{exc.object[exc.start:exc.start + 1]!r})") from None


def _preflight(rs: ResolvedStudy, workers: int | None = None, store: str | None = None,
               yes: bool | None = None) -> tuple[str, Callable[[], None]]:
    """The study's estimate line and a function printing its warnings to stderr; with ``yes``
    given (run), the ceiling checked, unless the store will not fit on its disk (the run's
    own check then refuses it in one line)."""
    from pipeline.study.running import preflight as pf

    est = pf.estimate(rs, workers)
    if yes is not None and pf.store_fits(est, pf.store_path(rs, store)):
        pf.check_ceiling(rs, est, yes)

    def warn() -> None:
        for warning in pf.advice(rs, est, store):
            print(f"pipeline: warning: {warning}", file=sys.stderr)

    return est.line(), warn


def _cmd_run(args: argparse.Namespace) -> int:
    from pipeline.study import run_study

    rs = _load_study(args.study)
    if args.block_size is not None:
        rs = rs.with_block_size(args.block_size)
    if args.cluster and args.workers is not None:
        from pipeline.study.errors import UsageError

        raise UsageError(f"--cluster {args.cluster} and --workers: give one (the batch jobs' "
                         "workers are run.cluster.jobs x run.cluster.cores)")
    cluster = args.cluster or (False if args.workers is not None else None)
    _, warn = _preflight(rs, args.workers, args.store, yes=args.yes)
    summary = run_study(rs, args.store, workers=args.workers, scheduler=args.scheduler,
                        overwrite=args.overwrite, progress=not args.no_progress,
                        cluster=cluster, security=_security(args), dashboard=args.dashboard,
                        on_ready=warn)
    print(summary.line())
    return EXIT_OK


def _cmd_validate(args: argparse.Namespace) -> int:
    from pipeline.study.sampling.plain import plural

    rs = _load_study(args.study)
    size, warn = _preflight(rs)
    warn()
    re = rs.study.rare_event
    if re is not None:
        from pipeline.study.sampling.subset import subset_options

        o = subset_options(rs)
        if re.active:
            print(f"{rs.name}: valid rare-event study; P[u_cr < {o.threshold:.6g}] by active "
                  f"learning in {o.dim} standard-normal variables: at most "
                  f"{re.max_evaluations} critical-speed searches, {re.initial_samples} "
                  f"initial, rounds of {re.learning_batch}, {re.correction} kept for the "
                  f"correction stage, target CoV {re.cov_goal:g}; blocks of {rs.block_size}, "
                  f"study hash {rs.study_hash[:12]}; {size}")
            return EXIT_OK
        print(f"{rs.name}: valid rare-event study; P[u_cr < {o.threshold:.6g}] by subset "
              f"simulation in {o.dim} standard-normal variables: p0 = {o.p0}, "
              f"{o.samples_per_level} samples per level, at most {o.max_levels} levels, "
              f"proposal {o.proposal}"
              + (f", then {re.importance_samples} importance samples"
                 if re.importance_samples else "")
              + f", blocks of {rs.block_size}, study hash "
              f"{rs.study_hash[:12]}; {size}")
        return EXIT_OK
    an = rs.study.analyses
    parts = [name for name in ("modal", "critical_speed", "loci") if getattr(an, name)]
    sweep = " x ".join(f"{d}[{len(v)}]" for d, v in zip(rs.sweep_dims, rs.sweep_values,
                                                          strict=True)) or "none"
    print(f"{rs.name}: valid; {plural(rs.realizations, 'realization')} x "
          f"{plural(len(rs.points), 'grid point')} "
          f"(sweep: {sweep}), blocks of {rs.block_size}, analyses: {', '.join(parts)}, "
          f"study hash {rs.study_hash[:12]}; {size}")
    rule = rs.study.stopping
    if rule is not None:
        what = rule.statistic + (f" (mode {rule.mode})" if rule.mode is not None else "")
        print(f"stopping rule: each grid point stops at the first multiple of "
              f"{rule.check_every} realizations (>= {rule.min_realizations or rule.check_every})"
              f" where the {rule.confidence:.0%} CI half-width of {what} is <= {rule.target:g}"
              f"{' x |estimate|' if rule.relative else ''}; at most {rs.realizations}")
    return EXIT_OK


def _cmd_info(args: argparse.Namespace) -> int:
    from pipeline.study import store_info
    from pipeline.study.store.lock import lock_holder

    info = store_info(args.store)
    info["running_pid"] = lock_holder(args.store)
    if info.get("store_kind") == "rare_event":
        print(json.dumps(info, indent=2, default=str) if args.json else format_rare_info(info))
        return EXIT_OK
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return EXIT_OK
    dims = " ".join(f"{k}={v}" for k, v in info["dims"].items())
    state = "complete" if info["complete"] else "incomplete (run the study again to resume)"
    if info["damage"]:
        state = "DAMAGED (see below)"
    if info["running_pid"] is not None:
        state = f"being written by 'pipeline run' (pid {info['running_pid']})"
    lines = [
        f"store       {info['path']}",
        f"study       {info['study_name']} (hash {str(info['study_hash'])[:12]}), seed "
        f"{info['seed']}, pipeline {info['pipeline_version']}, schema {info['schema_version']}",
        f"dims        {dims}",
        f"variables   {', '.join(info['variables'])}",
        f"progress    {info['blocks_done']}/{info['blocks']} blocks of {info['block_size']}, "
        f"{info['realizations_done']}/{info['realizations']} realizations, "
        f"{info['points_done']}/{info['points']} reference tasks: {state}",
    ]
    failed = info.get("realizations_failed")
    if failed:
        lines.append(f"failed      {failed} realization{'s' if failed != 1 else ''} without a "
                     "valid critical speed (search failed or rejected by the guards; "
                     "instability_kind 3 = failed, not stable): left out of every u_cr "
                     "statistic")
    stop = info.get("stopping") or []
    if stop:
        rule = info["study"].get("stopping") or {}
        what = rule.get("statistic", "?") + (f" mode {rule['mode']}" if rule.get("mode") else "")
        lines.append(f"stopping    {what}, CI half-width target {rule.get('target')}"
                     f"{' x |estimate|' if rule.get('relative') else ''}, checked every "
                     f"{rule.get('check_every')} realizations")
        for s in stop[:10]:
            if s["realizations"] is None:
                lines.append(f"  point {s['point']}: not decided yet")
                continue
            how = "target met" if s["target_met"] else "target NOT met"
            lines.append(f"  point {s['point']}: {s['realizations']} realizations, estimate "
                         f"{s['estimate']:.6g} +- {s['halfwidth']:.3g} ({how})")
        if len(stop) > 10:
            lines.append(f"  ... {len(stop) - 10} more points (pipeline info --json)")
    if info["damage"]:
        fix = ("run the study again to recompute them" if info["recomputable"] else
               "recompute the store with 'pipeline run --overwrite'")
        lines.append(f"damaged     {info['damage']}; not counted as done: {fix} ('pipeline "
                     "verify' lists every chunk)")
    if not info["checksums"]:
        lines.append(f"note        schema {info['schema_version']} store: its chunks carry no "
                     "checksums, so only missing chunks are found")
    if info["rewritten_blocks"]:
        n = info["rewritten_blocks"]
        lines.append(f"warning     {n} block{'s were' if n != 1 else ' was'} written more than "
                     "once")
    print("\n".join(lines))
    return EXIT_OK


def format_rare_info(info: dict[str, Any]) -> str:
    """The text of ``pipeline info`` for a rare-event store.

    Parameters
    ----------
    info : dict[str, Any]
        :func:`pipeline.study.store_info` of the store, with ``running_pid`` (None unless a run
        holds the store's lock) added.

    Returns
    -------
    str
        Multi-line text: store, study, event, progress by level and, when complete, the
        estimate.
    """
    state = "complete" if info["complete"] else "incomplete (run the study again to resume)"
    if info["damage"]:
        state = "DAMAGED (see below)"
    if info.get("running_pid") is not None:
        state = f"being written by 'pipeline run' (pid {info['running_pid']})"
    lines = [
        f"store       {info['path']} (rare-event study)",
        f"study       {info['study_name']} (hash {str(info['study_hash'])[:12]}), seed "
        f"{info['seed']}, pipeline {info['pipeline_version']}, schema {info['schema_version']}",
        f"event       u_cr < {info['threshold']:g}; p0 = {info['p0']}, "
        f"{info['samples_per_level']} samples per level, at most {info['max_levels']} levels",
        f"progress    {info['levels_done']} levels done: {state}",
    ]
    if info.get("method") == "active_learning":
        lines[2] = (f"event       u_cr < {info['threshold']:g}; active learning, "
                    f"{info['learning_batch']} searches per round, at most "
                    f"{info['max_evaluations']}")
        lines[3] = f"progress    {info['levels_done']} rounds done: {state}"
    for lv in info["levels"]:
        if "threshold" not in lv:
            lines.append(f"  round {lv['level']}: P_s = {lv['probability']:.4g}, "
                         f"delta_c {lv['cov_classification']:.3g}")
            continue
        lines.append(f"  level {lv['level']}: threshold {lv['threshold']:.5g}, p = "
                     f"{lv['probability']:.4g}, acceptance {lv['acceptance']:.2f}, "
                     f"{lv['evaluations']} evaluations")
    if info["complete"]:
        lo, hi = info["event_probability_ci"]
        conv = "" if info["converged"] else (f" NOT CONVERGED (max_levels): bound "
                                             f"{info['event_bound']:.3g}")
        if "event_cov_classification" in info:
            conv = (f"; sampling CoV {info['event_cov_sampling']:.3f}, classification "
                    f"{info['event_cov_classification']:.3f}" + (
                        "" if info["converged"] else
                        " NOT CONVERGED (max_evaluations): read the interval"))
        lines.append(f"estimate    P = {info['event_probability']:.4g} [{lo:.3g}, {hi:.3g}], "
                     f"CoV {info['event_cov']:.3f} (interval CoV "
                     f"{info['event_cov_interval']:.3f}), {info['model_evaluations']} "
                     f"evaluations (plain Monte Carlo: {info['plain_mc_evaluations']:.3g})"
                     f"{conv}")
        imp = info.get("importance")
        if imp:
            use = ("its estimate above" if imp["used"] else "not used (fewer than 10 samples "
                   "in the event): the estimate above is the subset one")
            lines.append(f"importance  {imp['samples']} samples after the levels, "
                         f"{imp['hits']:.0f} in the event ({imp['outside']:.0f} outside the "
                         f"surrogate's event, P~ = {imp['surrogate_probability']:.3g}): {use}; "
                         f"subset simulation alone: P = {info['subset_probability']:.4g}")
    if info["damage"]:
        fix = ("run the study again to recompute them" if info["recomputable"] else
               "recompute the store with 'pipeline run --overwrite'")
        lines.append(f"damaged     {info['damage']}; not counted as done: {fix} ('pipeline "
                     "verify' lists every chunk)")
    return "\n".join(lines)


def _outcome(result: ReportResult | VerifyReport) -> int:
    """Print a report's or a verification's summary; exit 0 when it is ok, 1 when not."""
    print(result)
    return EXIT_OK if result.ok else EXIT_FAILED


def _cmd_report(args: argparse.Namespace) -> int:
    from pipeline.report import build_report

    return _outcome(build_report(args.store, args.out))


def _cmd_verify(args: argparse.Namespace) -> int:
    from pipeline.study.verify.verify import verify_store

    return _outcome(verify_store(args.store, args.sample, workers=args.workers,
                                 scheduler=args.scheduler, security=_security(args)))


def _cmd_job_script(args: argparse.Namespace) -> int:
    from pipeline.study.running.scheduler import cluster_options, job_script

    options = cluster_options(_load_study(args.study), args.cluster or True)
    assert options is not None
    print(job_script(options), end="")
    return EXIT_OK


def _cmd_table2(args: argparse.Namespace) -> int:
    from pipeline.cases.table2 import format_table2, run_table2

    cells = run_table2(args.realizations, workers=args.workers, store_dir=args.store_dir)
    print(format_table2(cells))
    return EXIT_OK


def _cmd_regime_map(args: argparse.Namespace) -> int:
    from pipeline import results
    from pipeline.cases.regime_map import format_regime_map, regime_table

    try:
        ds, _ = results.open_store(args.store)
        table = regime_table(ds, chain=not args.no_chain)
    except results.DataUnavailable as exc:  # not a 2-D sweep
        _error(str(exc))
        return EXIT_INVALID
    print(format_regime_map(table))
    if args.png:
        from pipeline.report import fig_regime_map_marked

        fig_regime_map_marked(table, results.summarize(ds), path=args.png)
        print(f"figure: {args.png}")
    return EXIT_OK


def _drop_echoes_of_a_full_disk(record: logging.LogRecord) -> bool:
    """Logging filter: drop asyncio's "Task exception was never retrieved" for a full disk.

    zarr writes a store's chunks as concurrent tasks; when the disk fills, the first failure
    is reported as one line and the sibling tasks' identical errors are never awaited, so
    asyncio would print each with its traceback at garbage collection. So would a sibling
    write into the temporary directory of a store whose creation failed, which is deleted
    before that write ends (FileNotFoundError inside ``.<name>.tmp~<pid>``).
    """
    from pipeline.study.store.lock import TMP_SUFFIX
    from pipeline.study.store.replace import disk_full

    exc = record.exc_info[1] if record.exc_info else None
    if disk_full(exc):
        return False
    names = (str(getattr(exc, "filename", "") or ""), str(getattr(exc, "filename2", "") or ""))
    return not (isinstance(exc, FileNotFoundError) and any(TMP_SUFFIX in n for n in names))


_COMMANDS = {"run": _cmd_run, "info": _cmd_info, "validate": _cmd_validate,
             "report": _cmd_report, "verify": _cmd_verify, "table2": _cmd_table2,
             "regime-map": _cmd_regime_map, "job-script": _cmd_job_script}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pipeline`` console script; returns the exit status.

    Parameters
    ----------
    argv : Sequence[str] or None, default None
        The arguments after the program name; None reads ``sys.argv[1:]``.

    Returns
    -------
    int
        0 (success), 1 (a run failed, or the file system refused something), 2 (invalid study,
        parameters, store or usage) or 130 (interrupted); the error is printed to stderr.
        ``argparse`` itself exits with status 2 on bad arguments.
    """
    args = build_parser().parse_args(argv)
    asyncio_log = logging.getLogger("asyncio")
    if _drop_echoes_of_a_full_disk not in asyncio_log.filters:
        asyncio_log.addFilter(_drop_echoes_of_a_full_disk)
    from pipeline.model.parameters import ParameterError
    from pipeline.study.definition.config import StudyError
    from pipeline.study.errors import RunError, StoreError, UsageError

    try:
        return _COMMANDS[args.command](args)
    except (StudyError, ParameterError, StoreError, UsageError) as exc:
        _error(str(exc))
        return EXIT_INVALID
    except RunError as exc:
        _error(str(exc))
        return EXIT_FAILED
    except KeyboardInterrupt:
        _error("interrupted; completed blocks are kept in the store, run again to resume"
               if args.command in ("run", "table2") else "interrupted")
        return EXIT_INTERRUPTED
    except OSError as exc:  # the file system refused something no check foresaw
        where = f"{exc.filename}: " if exc.filename else ""
        _error(f"{where}{exc.strerror or exc}")
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
