"""Sweeps on Ray Tune: seeds x search space -> trials, retried from checkpoints, resumable after the driver dies.

The driver expands the sweep itself (``config.expand_trials``: the random draws are seeded and shared
by the seeds of one variant) and hands Tune the explicit list as one ``grid_search``. Each trial is
the function trainable ``runner.run_trial``; it finds or creates its own MLflow child run by
(sweep, trial index), so a retried or restored trial continues its run. A trial that raises or
whose worker is killed is retried from its last checkpoint up to ``max_failures`` times
(``FailureConfig``). After the driver dies, ``resume`` restores the Tune experiment
(``Tuner.restore``, errored and unfinished trials resumed) and finishes the sweep. At the end the
driver settles every trial's MLflow status and puts the thesis-style plot on the parent run.

What differs between a grid, an Optuna study and a pipeline (their trials, Tuner, parent tags, resume checks
and end) is the sweep's kind, ``gcpi.platform.execution.kinds``, whose docstring also lists where each piece of a
sweep's resume state lives.
"""

from __future__ import annotations

import functools
import ipaddress
import json
import logging
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from gcpi.ownership import Ownership
from gcpi.platform import tags as tagname
from gcpi.platform.config.loading import ConfigError, SweepConfig
from gcpi.platform.config.models import NAME_PATTERN
from gcpi.platform.config.pipeline import PipelineConfig
from gcpi.platform.execution import status
from gcpi.platform.execution.kinds import GridSweep, SweepError, kind_of, kind_of_parent
from gcpi.platform.execution.runner import headline_metrics, mark_pruned, run_trial, trial_identity
from gcpi.platform.ledger import rows as ledger
from gcpi.platform.ledger import tracking
from gcpi.platform.records import LedgerRow, SweepSite, TrialPayload
from gcpi.platform.services.context import COMPLETE_METRIC, worker_environment
from gcpi.platform.services.workdir import Workdir

LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
"""What keeps a local Ray on loopback. Ray 2.x binds its gRPC servers (GCS, raylets, workers) and agents
to the node IP, which on Linux is the machine's reachable address; with clusters "disabled" (the flag
Ray sets itself on macOS and Windows) the node IP is 127.0.0.1 and every server listens there only."""


def _init_ray(address: str | None, cpus_per_trial: float) -> None:
    """Start a local Ray on loopback sized to the machine, or join ``address`` / ``RAY_ADDRESS`` (which
    keeps its own network and auth settings: docs/reference.md, "Exposure and trust"); workers get the XLA
    env and the gcpi variables that carry no secret (below): Ray keeps a job's ``runtime_env`` in its state,
    where anyone who can reach the cluster reads it. A secret a trial needs comes from its worker's own environment
    (set on the worker nodes) or a 0600 file there, never from the driver (docker/README.md, "Secrets").

    A cluster joined at a loopback address (``127.0.0.1:PORT``, ``localhost:PORT``: its nodes on this machine,
    listening on loopback only, as in ``tests/test_two_nodes.py``) gets ``LOOPBACK_ENV`` too: Ray would
    otherwise rewrite the address to the machine's routable one before dialling, where nothing listens. A
    joining driver starts no Ray server and takes the node address of the node it attaches to, so the
    flag changes nothing else there."""
    address = address or os.environ.get("RAY_ADDRESS")
    if not address or _is_loopback(address):
        _loopback_ray()
    import ray

    from gcpi.platform.services.workdir import url_credential

    if ray.is_initialized():
        return
    env = worker_environment(cpus_per_trial)
    # The driver's variables a trial honours, none a secret: workdir and compile-cache paths, the Ray
    # storage URI (refused with a credential: workdir.url_credential), the tracking retry deadline, the
    # XLA-defaults switch, JAX's platform. Every other variable (a password, a token) stays in the driver.
    forwarded = ("GCPI_WORKDIR", "GCPI_STORAGE", "GCPI_JAX_CACHE", "GCPI_TRACKING_RETRY_S", "GCPI_XLA_DEFAULTS",
                 "JAX_PLATFORMS")
    env.update({k: os.environ[k] for k in forwarded if k in os.environ and url_credential(os.environ[k]) is None})
    options: dict[str, Any] = {"runtime_env": {"env_vars": env}, "include_dashboard": False,
                               "configure_logging": True, "logging_level": "WARNING"}
    if address:
        ray.init(address=address, **options)
        return
    ray.init(num_cpus=os.cpu_count(), **options)
    node_ip = ray.util.get_node_ip_address()
    if not ipaddress.ip_address(node_ip).is_loopback:
        ray.shutdown()
        raise SweepError(f"the local Ray would listen on {node_ip}, not on loopback only: refusing to run "
                         "(this Ray version ignores RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0)")


def _is_loopback(address: str) -> bool:
    """Whether a Ray address (``host:port``, ``ray://host:port``) names this machine's loopback."""
    host = address.removeprefix("ray://").rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a name, or "auto"
        return False


def _loopback_ray() -> None:
    """Set ``LOOPBACK_ENV`` for the Ray processes this one starts, and for Ray in this process if it is
    already imported (it reads the flag once, at import)."""
    os.environ.update(LOOPBACK_ENV)
    constants = sys.modules.get("ray._private.ray_constants")
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False


def _quiet_tune() -> None:
    """The classic trial table (with our metric columns), without Tune's checkpoint-frequency warnings."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    # A search's score comes with the phase's evaluations only; the reports between them lack it.
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    logging.getLogger("ray.tune.tune").addFilter(_no_restore_advice)


def _no_restore_advice(record: logging.LogRecord) -> bool:
    """Drop Tune's "Resume experiment with: Tuner.restore(...)": after a stop, gcpi prints its own command."""
    return "Tuner.restore(" not in record.getMessage()


def _trainable(cpu: float, gpu: float) -> Any:
    """``run_trial`` reserving what each trial's spec asks (a pipeline's stages differ), else ``cpu``/``gpu``."""
    from ray import tune

    return tune.with_resources(run_trial, functools.partial(_trial_resources, default={"cpu": cpu, "gpu": gpu}))


def _trial_resources(config: dict[str, Any], default: dict[str, float]) -> Any:
    from ray.tune import PlacementGroupFactory

    wanted = config.get("trial", {}).get("resources") or default
    return PlacementGroupFactory([{"CPU": wanted["cpu"], "GPU": wanted["gpu"]}])


def _run_config(name: str, workdir: Workdir, max_failures: int, stop: dict[str, float]) -> Any:
    from ray import tune

    from gcpi.platform.execution.progress import SweepProgress, duration_cell, number_cell

    columns = [("env_step", "steps", number_cell(".0f")), ("steps_per_s", "steps/s", number_cell(".0f")),
               *((c.metric, c.title, c.cell) for c in ledger.HEADLINE), ("eta_s", "eta", duration_cell)]
    reporter = SweepProgress(columns, workdir.root / "logs" / f"{name}.log")
    return tune.RunConfig(
        name=name, storage_path=workdir.storage, stop=stop or None,
        failure_config=tune.FailureConfig(max_failures=max_failures),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=None),  # trials empty old ones: trial_checkpoints
        progress_reporter=reporter, verbose=1,
    )


def _parent_run(mlflow: Any, experiment: str, name: str) -> str | None:
    return tracking.find_run(mlflow, experiment, {tagname.KIND: "sweep", tagname.SWEEP: name})


def run_sweep(sweep: SweepConfig | PipelineConfig, workdir: Workdir, address: str | None = None) -> list[LedgerRow]:
    """Run every trial of ``sweep`` on Ray Tune; returns the sweep's ledger rows when it ends.

    The driver owns the sweep (``sweep_ownership``) from before it looks for an earlier parent run to
    the end: a second ``gcpi sweep`` or ``gcpi resume`` of the name is refused, naming this process."""
    workdir.create()
    with sweep_ownership(workdir, sweep.name):
        return _start(sweep, workdir, address)


def _start(sweep: SweepConfig | PipelineConfig, workdir: Workdir, address: str | None) -> list[LedgerRow]:
    from ray import tune

    _quiet_tune()
    kind = kind_of(sweep)
    _check_cores(kind.largest["cpu"], address)
    mlflow = tracking.client(workdir.tracking_uri)
    kind.check(mlflow, workdir)  # a bad input or an unset storage variable stops here, nothing made
    experiment = tracking.experiment_id(mlflow, sweep.name, workdir.artifact_root, _description(kind))
    earlier = _parent_run(mlflow, experiment, sweep.name)
    if earlier is not None:
        if tune.Tuner.can_restore(_tune_path(workdir, sweep.name)):
            raise SweepError(f"sweep {sweep.name!r} already exists in {workdir.tracking_uri}: "
                             f"`gcpi resume {sweep.name}` continues it, or choose another name")
        tracking.terminate(mlflow, earlier, "FAILED")  # it died before Tune started: nothing to resume
    parent = tracking.start_run(mlflow, experiment, sweep.name, {
        tagname.KIND: "sweep", tagname.SWEEP: sweep.name, tagname.PHASE: ">".join(kind.phases),
        **status.process_tags(), tagname.RESOURCES: json.dumps(kind.largest),
        tagname.MAX_CONCURRENT: str(sweep.max_concurrent), **kind.parent_tags()})
    tracking.set_run_view(mlflow, experiment, headline_metrics(kind.phases))
    site = SweepSite(sweep=sweep.name, experiment_id=experiment, parent_run_id=parent, workdir=str(workdir.root),
                     tracking_uri=workdir.tracking_uri, storage=workdir.storage)
    try:
        tuner = _tuner(kind, site, workdir, address)
        results, interrupted = status.graceful_fit(tuner)
    except KeyboardInterrupt as err:
        _stopped(mlflow, experiment, parent, sweep.name, workdir, getattr(err, "signum", None))
    return _finish(results, mlflow, experiment, parent, sweep.name, workdir, interrupted)


def _description(kind: GridSweep) -> str:
    """What the sweep's experiment says of itself in the MLflow UI."""
    sweep = kind.sweep
    return (f"`gcpi sweep` {sweep.name}, {kind.NOUN} of {' > '.join(kind.phases)}: {kind.trial_count} trials, seeds "
            f"{', '.join(map(str, sweep.seeds))}, from {Path(sweep.source).name}. The parent run ({tagname.KIND} = "
            f"sweep) holds the sweep file and its plots; `gcpi report {sweep.name}` builds its report.")


def _tuner(kind: GridSweep, site: SweepSite, workdir: Workdir, address: str | None) -> Any:
    """The parent run's params and sweep file, the local Ray (or the cluster joined), and the kind's Tuner."""
    sweep = kind.sweep
    mlflow = tracking.client(workdir.tracking_uri)
    tracking.log_params(mlflow, site.parent_run_id, {"seeds": json.dumps(sweep.seeds), "trials": str(kind.trial_count),
                                                     "search": json.dumps(kind.searched())})
    mlflow.log_artifact(site.parent_run_id, sweep.source)
    _init_ray(address, kind.largest["cpu"])
    names = {"trial_name_creator": _trial_name, "trial_dirname_creator": _trial_name}
    return kind.tuner(_trainable(kind.largest["cpu"], kind.largest["gpu"]),
                      _run_config(sweep.name, workdir, sweep.max_failures, dict(sweep.stop)), site, workdir, names)


def resume_sweep(name: str, workdir: Workdir, address: str | None = None) -> list[LedgerRow]:
    """Restore sweep ``name`` from Ray storage and finish it: errored and unfinished trials resume."""
    if not re.fullmatch(NAME_PATTERN, name):
        raise ConfigError("gcpi resume", None, "NAME", f"{name!r} is not a sweep name (letters, digits, _ . -, "
                                                       "starting with a letter or digit)")
    if not workdir.root.is_dir():
        raise SweepError(f"no sweep {name!r} to resume: there is no workdir {workdir.root}")
    workdir.create()  # warns of a workdir others can write to, before Tune unpickles its state from it
    with sweep_ownership(workdir, name):
        return _restore(name, workdir, address)


def _restore(name: str, workdir: Workdir, address: str | None) -> list[LedgerRow]:
    from ray import tune

    _quiet_tune()
    mlflow = tracking.client(workdir.tracking_uri)
    found = mlflow.get_experiment_by_name(name)
    parent = _parent_run(mlflow, found.experiment_id, name) if found is not None else None
    path = _tune_path(workdir, name)
    if parent is None or not tune.Tuner.can_restore(path):
        raise SweepError(f"no sweep {name!r} to resume in {workdir.tracking_uri} with Ray storage {path}")
    tags = mlflow.get_run(parent).data.tags
    resources = json.loads(tags[tagname.RESOURCES])
    _check_cores(resources["cpu"], address)
    kind_of_parent(tags).check_restore(tags, workdir)  # e.g. a study storage's variable unset: before Ray
    tracking.reopen(mlflow, parent)
    tracking.set_tags(mlflow, parent, status.process_tags())  # this driver owns it now
    _init_ray(address, resources["cpu"])
    try:
        tuner = tune.Tuner.restore(path, trainable=_trainable(resources["cpu"], resources["gpu"]),
                                   resume_unfinished=True, resume_errored=True)
        results, interrupted = status.graceful_fit(tuner)
    except KeyboardInterrupt as err:
        _stopped(mlflow, found.experiment_id, parent, name, workdir, getattr(err, "signum", None))
    return _finish(results, mlflow, found.experiment_id, parent, name, workdir, interrupted)


def _check_cores(cpu_per_trial: float, address: str | None) -> None:
    """Refuse a trial size the local Ray can never schedule (its trials would wait forever)."""
    cores = os.cpu_count() or 1
    if not (address or os.environ.get("RAY_ADDRESS")) and cpu_per_trial > cores:
        raise SweepError(f"resources.cpu is {cpu_per_trial:g} per trial, but the local Ray has {cores} "
                         "cores: no trial could ever start (lower it, or join a cluster with --address)")


def sweep_ownership(workdir: Workdir, name: str) -> Ownership:
    """The OS lock that makes this process the one driver of sweep ``name`` in ``workdir``."""
    return Ownership(workdir.root / "locks" / f"sweep-{name}.lock", f"sweep {name!r}")


def _tune_path(workdir: Workdir, name: str) -> str:
    return f"{workdir.storage.rstrip('/')}/{name}"


def _trial_name(trial: Any) -> str:
    payload = TrialPayload.from_wire(trial.config["trial"])
    stage = f"-{payload.stage}" if payload.stage else ""
    return f"{payload.site.sweep}-{payload.index:03d}{stage}-s{payload.seed}"


def _finish(results: Any, mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir,
            interrupted: int | None = None) -> list[LedgerRow]:
    """Settle trial statuses in MLflow, add what the sweep's kind adds at its end (an Optuna study's best trial,
    a pipeline's chains), plot the seed bands on the parent run, close it; returns the sweep's ledger rows.

    A trial's run that its own process left RUNNING is settled by ``status.settled``: FINISHED only if its
    last result says its phase reached its end, FAILED if it raised, else KILLED (the sweep was interrupted,
    or a stop criterion ended it). A trial a pruning scheduler stopped early is KILLED and tagged pruned,
    unless the sweep was interrupted (``interrupted``: the signal that stopped ``Tuner.fit``): then it may have
    been stopped by the interrupt instead, and the next ``_finish`` settles it. An interrupted sweep's parent
    is KILLED and ``status.Stopped`` raised, naming ``gcpi resume``. Child runs still RUNNING once Tune is done
    are KILLED (``_kill_orphans``)."""
    failed = 0
    tags = mlflow.get_run(parent).data.tags
    kind = kind_of_parent(tags)
    pruning = kind.pruning(tags)
    for result in results:
        index = TrialPayload.from_wire(result.config["trial"]).index
        run_id = tracking.find_run(mlflow, experiment, trial_identity(name, index, parent))
        complete = bool((result.metrics or {}).get(COMPLETE_METRIC))
        if result.error is not None:
            failed += 1
        if run_id is None:
            continue
        if result.error is None and not complete and pruning and interrupted is None:
            mark_pruned(mlflow, run_id)
        elif mlflow.get_run(run_id).info.status == "RUNNING":  # its process was stopped or killed
            tracking.terminate(mlflow, run_id, status.settled(reached_end=complete, failed=result.error is not None))
    if interrupted is not None:
        _stopped(mlflow, experiment, parent, name, workdir, interrupted)
    _kill_orphans(mlflow, experiment, parent, name)
    kind.finish(tags, mlflow, experiment, parent, name, workdir)
    plot_sweep(mlflow, workdir.tracking_uri, parent, name)
    tracking.terminate(mlflow, parent, "FAILED" if failed else "FINISHED")
    return ledger.ledger_rows(workdir.tracking_uri, sweep=name)


def _stopped(mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir,
             signum: int | None = None) -> NoReturn:
    """The sweep was stopped by a signal: its trials' runs still RUNNING and its parent run are KILLED (their
    checkpoints kept), and ``status.Stopped`` names the command that continues it."""
    from ray import tune

    _kill_orphans(mlflow, experiment, parent, name)
    tracking.terminate(mlflow, parent, status.KILLED)
    if tune.Tuner.can_restore(_tune_path(workdir, name)):
        hint = f"closed KILLED; `gcpi resume {name}{_where(workdir)}` continues it from its trials' last checkpoints"
    else:  # stopped before Tune saved anything: a new `gcpi sweep` of the name starts it again
        hint = "closed KILLED before any trial ran; `gcpi sweep` of the same file starts it again"
    raise status.Stopped(f"sweep {name}", hint, signum)


def _where(workdir: Workdir) -> str:
    """`` --workdir DIR`` where the workdir is not the default one (what a printed command must add)."""
    return "" if Workdir.resolve().root == workdir.root else f" --workdir {shlex.quote(str(workdir.root))}"


def _kill_orphans(mlflow: Any, experiment: str, parent: str, name: str) -> None:
    """Child runs still RUNNING once Tune is done (started after the driver's last snapshot, then forgotten
    by the restore) are KILLED: nothing will ever finish them."""
    query = (f"tags.`{tagname.SWEEP}` = '{name}' and tags.`{tagname.PARENT_RUN}` = '{parent}'"
             " and attributes.status = 'RUNNING'")
    for run in mlflow.search_runs([experiment], query, max_results=50_000):
        tracking.terminate(mlflow, run.info.run_id, "KILLED")


def plot_sweep(mlflow: Any, tracking_uri: str, parent: str, name: str) -> Path | None:
    """The thesis-style figure (distance to each evaluation goal vs env steps, mean +- std over seeds)."""
    from gcpi.analysis.curves import plot_goal_distances

    histories = ledger.sweep_goal_histories(tracking_uri, name)
    if not histories:
        return None
    with tempfile.TemporaryDirectory(prefix="gcpi-plot-") as tmp:
        path = plot_goal_distances(histories, Path(tmp) / "goal_distances.png", title=name)
        mlflow.log_artifact(parent, str(path), "plots")
    return path
