"""The ``gcpi`` command: run, sweep, resume, ledger, report, ui, defaults.

A bad config stops before anything runs: exit code 2 and one line ``file:line: key: message``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import shlex
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from gcpi.platform.services.workdir import DEFAULT_WORKDIR, Workdir

EXIT_CONFIG = 2


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", default=None,
                        help=f"runs, ledger and Ray storage live here (default ./{DEFAULT_WORKDIR}, or $GCPI_WORKDIR)")
    parser.add_argument("--tracking-uri", default=None,
                        help="an MLflow tracking URI instead of the workdir's SQLite store (or $MLFLOW_TRACKING_URI)")


def _ray_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--storage", default=None,
                        help="Ray Tune storage (a path or s3://...; default <workdir>/tune, or $GCPI_STORAGE)")
    parser.add_argument("--address", default=None, help="join a Ray cluster (`auto`, or $RAY_ADDRESS); default: local Ray")


def _width(text: str) -> int:
    """``--width``: a whole number of characters, at least 40 (the run id and a 30-character column)."""
    try:
        width = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of characters, got {text!r}") from None
    if width < 40:
        raise argparse.ArgumentTypeError(f"{width} is too narrow: the ledger needs at least 40 characters")
    return width


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcpi", description="GC-pi experiments: runs, sweeps, the ledger.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run one experiment in this process",
                         description="Run one experiment YAML in this process, logged to MLflow (experiment `runs`).")
    run.add_argument("file", help="experiment YAML")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config value (typed, YAML syntax), e.g. --set train.total_steps=5000")
    run.add_argument("--threads", type=int, default=0, help="pin XLA and BLAS to this many threads (0: all cores)")
    run.add_argument("--resume", metavar="RUN_ID", default=None, help="continue a crashed run from its checkpoint")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    _common(run)

    sweep = sub.add_parser("sweep", help="run a sweep on Ray Tune",
                           description="Run a sweep YAML (seeds x search space) as Ray Tune trials.")
    sweep.add_argument("file", help="sweep YAML")
    sweep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override a sweep value; experiment.* reaches into the experiment")
    _common(sweep)
    _ray_options(sweep)

    resume = sub.add_parser("resume", help="finish a sweep whose driver died",
                            description="Restore sweep NAME from Ray storage; errored and unfinished trials "
                                        "continue from their last checkpoints in their own MLflow runs.")
    resume.add_argument("name", help="the sweep's name")
    _common(resume)
    _ray_options(resume)

    ledger = sub.add_parser("ledger", help="the runs table and compute totals",
                            description="Every gcpi run in the ledger with phase, status, seed, lineage, key metrics "
                                        "and wall time, then the runs by phase and status and the compute hours "
                                        "per sweep and in total.")
    ledger.add_argument("--format", choices=("table", "json", "csv"), default="table",
                        help="table (default): the runs, then the summary; json: a list of runs; csv: one line a run")
    ledger.add_argument("--summary", action="store_true",
                        help="only the summary: runs by phase and status, hours per sweep, totals "
                             "(json: an object {by_phase, sweeps, total}; csv: one line a sweep, then the total)")
    ledger.add_argument("--sweep", default=None, help="only this sweep's trials")
    ledger.add_argument("--phase", default=None, help="only runs of this phase")
    ledger.add_argument("--status", default=None, type=str.upper,
                        choices=("RUNNING", "SCHEDULED", "FINISHED", "PRUNED", "KILLED", "FAILED", "LOST"),
                        help="only runs of this status (PRUNED: stopped early by the sweep's scheduler; LOST: "
                             "RUNNING in MLflow, its process gone)")
    ledger.add_argument("--width", type=_width, default=None, metavar="N",
                        help="the table's width in characters, at least 40 (default: the terminal's; into a "
                             "pipe or file, as wide as the table needs); the columns that do not fit go to "
                             "further tables, each led by the run id: no value is cut")
    _common(ledger)

    report = sub.add_parser("report", help="one self-contained HTML page (and PDF) of a sweep",
                            description="The sweep's config, learning curves with seed bands, the runs' heatmaps "
                                        "and maps, results tables, lineage and compute hours as one HTML file "
                                        "(figures embedded), logged on its parent run as report/report.html.")
    report.add_argument("name", help="the sweep's name")
    report.add_argument("--out", default=None, metavar="FILE.html", help="where to write it (default ./NAME-report.html)")
    report.add_argument("--pdf", action="store_true", help="also a PDF of the same figures beside it (FILE.pdf)")
    report.add_argument("--max-images", type=int, default=120, metavar="N",
                        help="embed at most N of the runs' PNG artifacts (default 120; the rest are listed)")
    report.add_argument("--no-log", action="store_true", help="do not log it on the sweep's parent run")
    _common(report)

    ui = sub.add_parser("ui", help="the MLflow UI for the workdir's ledger",
                        description="Serve the MLflow UI for the workdir's tracking store.")
    ui.add_argument("--port", type=int, default=5000)
    ui.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    _common(ui)

    defaults = sub.add_parser("defaults", help="print every config key with its default and doc",
                              description="Every experiment config key with its default, as commented YAML: "
                                          "of one phase, or of each phase (one YAML document each).")
    # checked when it runs: the phases (and JAX with them) are not imported to parse a command line
    defaults.add_argument("phase", nargs="?", help="only this phase's keys")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gcpi`` console script."""
    args = _parser().parse_args(argv)
    if args.command == "run" and args.threads:
        from gcpi.platform.services.context import worker_environment

        os.environ.update(worker_environment(args.threads))  # before JAX starts its backend
    from gcpi._durable import FileCorrupt
    from gcpi._fields import ConfigKeyError
    from gcpi.ownership import OwnedError
    from gcpi.platform.config.yaml_source import ConfigError  # not .config: the ledger needs no config models
    from gcpi.platform.execution import status
    from gcpi.platform.services.workdir import WorkdirError

    try:
        if args.command not in ("run", "sweep", "resume"):
            return _dispatch(args)
        with status.stop_on_signals():  # SIGINT or SIGTERM: runs closed KILLED, the command to continue printed
            return _dispatch(args)
    except status.Stopped as err:  # a run or sweep stopped by SIGINT or SIGTERM: what to type to continue it
        print(f"gcpi: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:  # stopped before anything was made that could continue
        print(f"gcpi: stopped by {signal.Signals(status.last_signal()).name}", file=sys.stderr)
        return 128 + status.last_signal()
    except ConfigError as err:
        print(f"gcpi: {err}", file=sys.stderr)
        return EXIT_CONFIG
    except ConfigKeyError as err:  # an input a run found bad once it read it (an encoder of another state size)
        print(f"gcpi: {getattr(args, 'file', args.command)}: {'.'.join(map(str, err.key))}: {err}", file=sys.stderr)
        return EXIT_CONFIG
    # another live process owns the run, dataset or sweep (nothing touched); a damaged file, named; a
    # workdir missing, read-only or on a full disk
    except (OwnedError, FileCorrupt, WorkdirError) as err:
        print(f"gcpi: {err}", file=sys.stderr)
        return 1
    except Exception as err:
        if not _is_mlflow_error(err):
            raise
        print(f"gcpi: {err.message}", file=sys.stderr)  # an unknown run id, a store that stayed unreachable
        return 1


def _is_mlflow_error(err: BaseException) -> bool:
    """``err`` is an ``MlflowException``, told without importing MLflow (seconds): only a command that imported
    it can raise one, and a config is validated (``gcpi run bad.yaml``, ``gcpi defaults``) without it."""
    exceptions = sys.modules.get("mlflow.exceptions")
    return exceptions is not None and isinstance(err, exceptions.MlflowException)


def _resume_command(args: argparse.Namespace, run_id: str) -> str:
    """The ``gcpi run`` command line that continues run ``run_id`` of ``args`` (same file, overrides, workdir)."""
    words = ["gcpi", "run", args.file, *(w for o in args.overrides for w in ("--set", o)), "--resume", run_id]
    words += [w for flag in ("workdir", "tracking_uri") if getattr(args, flag)
              for w in (f"--{flag.replace('_', '-')}", getattr(args, flag))]
    return shlex.join(words)


def _workdir(args: argparse.Namespace) -> Workdir:
    return Workdir.resolve(args.workdir, args.tracking_uri, getattr(args, "storage", None))


def _dispatch(args: argparse.Namespace) -> int:
    # each command imports what it needs: the config models are not the ledger's (half a second), and JAX,
    # Ray and MLflow load only after a config is validated
    if args.command == "defaults":
        from gcpi.phases import PHASES
        from gcpi.platform.config import loading as cfg

        if args.phase is not None and args.phase not in PHASES:
            print(f"gcpi: defaults: unknown phase {args.phase!r} (expected one of: {', '.join(PHASES)})",
                  file=sys.stderr)
            return EXIT_CONFIG
        print(cfg.defaults_yaml(args.phase), end="")
        return 0
    if args.command == "run":
        from gcpi.platform.config import loading as cfg
        from gcpi.platform.config.references import LedgerCheck

        workdir = _workdir(args)
        config = cfg.load_run(args.file, args.overrides, check=LedgerCheck(workdir))
        # the runner (JAX, MLflow) loads once the config is good: a bad one is told in well under a second
        from gcpi.platform.execution.runner import ResumeError, run_local
        from gcpi.platform.ledger.report import print_results

        try:
            run_id, _ = run_local(config, workdir, show_progress=not args.no_progress, resume_run=args.resume,
                                  resume_command=functools.partial(_resume_command, args))
        except ResumeError as err:
            print(f"gcpi: {err}", file=sys.stderr)
            return 1
        print_results(workdir, run_ids=[run_id])
        return 0
    if args.command in ("sweep", "resume"):
        workdir = _workdir(args)
        if args.command == "sweep":  # validated before Ray, MLflow and JAX load, as a run is
            from gcpi.platform.config import loading as cfg
            from gcpi.platform.config.references import LedgerCheck

            sweep = cfg.load_sweep(args.file, args.overrides, check=LedgerCheck(workdir))
        from gcpi.platform.execution.sweep import SweepError, resume_sweep, run_sweep
        from gcpi.platform.ledger.report import print_results

        try:
            if args.command == "sweep":
                rows = run_sweep(sweep, workdir, address=args.address)
            else:
                rows = resume_sweep(args.name, workdir, address=args.address)
        except SweepError as err:
            print(f"gcpi: {err}", file=sys.stderr)
            return 1
        print_results(workdir, rows=rows)
        if all(r["status"] in ("FINISHED", "PRUNED") for r in rows):  # pruned: stopped on purpose
            return 0
        name = rows[0]["sweep"] if rows else getattr(args, "name", None)
        if any(r["status"] == "FAILED" for r in rows):
            print(f"gcpi: sweep {name} ended with failed trials: `gcpi resume {name}` retries them from their "
                  "last checkpoints", file=sys.stderr)
        return 1
    if args.command == "ledger":
        from gcpi.platform.ledger import rows as ledger

        # a workdir or ledger that is not there is named, never made (MLflow would create both)
        rows = ledger.ledger_rows(_workdir(args).require_ledger().tracking_uri, sweep=args.sweep, phase=args.phase,
                                  status=args.status)
        # a terminal's width, where it prints to one; into a pipe or a file as wide as the table needs
        width = args.width or (shutil.get_terminal_size().columns if sys.stdout.isatty() else None)
        formatter = ledger.format_summary if args.summary else ledger.format_rows
        print(formatter(rows, args.format, width=width).rstrip("\n"))
        return 0
    if args.command == "report":
        from gcpi.platform.ledger.sweep_report import ReportError, describe, write_report

        workdir = _workdir(args).require_ledger()  # never made by a report
        if not args.no_log:  # before the figures are drawn: logging the report on its sweep writes the ledger
            workdir.check_writable("logging the report on its sweep (--no-log only writes the file)")
        try:
            made = write_report(workdir, args.name, args.out, pdf=args.pdf, log=not args.no_log,
                                max_images=args.max_images)
        except ReportError as err:
            print(f"gcpi: {err}", file=sys.stderr)
            return 1
        print(describe(made))
        return 0
    if args.command == "ui":
        return _ui(_workdir(args), args.host, args.port)
    raise AssertionError(args.command)


def _newest_views(workdir: Workdir, base: str, count: int = 5) -> list[tuple[str, str]]:
    """The ``count`` most recently changed experiments, each with the URL of its runs and headline columns (those
    made before gcpi kept a view have none: the list above finds them)."""
    from gcpi.platform import tags as tagname
    from gcpi.platform.ledger import tracking

    database = workdir.sqlite_path
    if database is None or not database.exists():
        return []  # nothing run yet (reading would create the store), or a database server: the list is enough
    experiments = tracking.client(workdir.tracking_uri).search_experiments(
        max_results=count, order_by=["last_update_time DESC"])
    return [(e.name, tracking.view_url(base, e.experiment_id)) for e in experiments if tagname.SHARED_VIEW in e.tags]


def _ui(workdir: Workdir, host: str, port: int) -> int:
    """``mlflow ui`` for the workdir's store, bound to 127.0.0.1 unless told otherwise; a tracking server
    (``http(s)://``) is its own UI, which ``mlflow ui`` cannot open: say where it is."""
    if workdir.tracking_uri.startswith(("http://", "https://")):
        print(f"the tracking store is an MLflow server: its UI is {workdir.tracking_uri} (gcpi ui serves a "
              "database store: sqlite:// or postgresql://)")
        return 0
    command = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", workdir.tracking_uri,
               "--host", host, "--port", str(port), "--workers", "1"]
    # Browsing needs neither several workers nor MLflow's background job consumers (a process each).
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    if workdir.tracking_uri.startswith("sqlite:"):
        command += ["--default-artifact-root", workdir.artifacts.as_uri()]
    # the model-training view of the experiments (MLflow 3 may open on its GenAI view, with traces and no runs)
    base = f"http://{host}:{port}"
    print(f"MLflow UI for {workdir.tracking_uri} on {base}/#/experiments?workflowType=machine_learning"
          "  (Ctrl-C stops it)", flush=True)
    for name, url in _newest_views(workdir, base):
        print(f"  {name}: {url}", flush=True)
    # The server runs in a process group of its own, and SIGTERM, SIGINT and SIGHUP to gcpi (a
    # supervisor, `docker stop`, Ctrl-C) are passed on to the whole group: mlflow ui and its uvicorn
    # worker stop with gcpi instead of living on, orphaned, on the port.
    server = subprocess.Popen(command, env=env, cwd=Path(workdir.root) if workdir.root.exists() else None,
                              process_group=0)
    stopping: list[int] = []

    def forward(signum: int, _frame: object) -> None:
        stopping.append(signum)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signum)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
    try:
        code = server.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if server.poll() is None or stopping:  # make sure nothing of the group is left
            _stop_group(server)
    return 0 if stopping else code


def _stop_group(server: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM the server's process group, then SIGKILL whatever is left of it after ``grace_s``."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(server.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        server.wait(timeout=grace_s)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(server.pid, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main())
