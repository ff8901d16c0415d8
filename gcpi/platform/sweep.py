"""Sweeps on Ray Tune: seeds x search space -> trials, retried from checkpoints, resumable after the driver dies.

The driver expands the sweep itself (``config.expand_trials``: the random draws are seeded and shared
by the seeds of one variant) and hands Tune the explicit list as one ``grid_search``. Each trial is
the function trainable ``runner.run_trial``; it finds or creates its own MLflow child run by
(sweep, trial index), so a retried or restored trial continues its run. A trial that raises or
whose worker is killed is retried from its last checkpoint up to ``max_failures`` times
(``FailureConfig``). After the driver dies, ``resume`` restores the Tune experiment
(``Tuner.restore``, errored and unfinished trials resumed) and finishes the sweep. At the end the
driver settles every trial's MLflow status and puts the thesis-style plot on the parent run.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from gcpi.ownership import Ownership
from gcpi.platform import ledger, tracking
from gcpi.platform.config import ConfigError, SweepConfig, expand_trials, variant_label
from gcpi.platform.context import worker_environment
from gcpi.platform.models import NAME_PATTERN
from gcpi.platform.runner import run_trial, trial_identity
from gcpi.platform.workdir import Workdir

PROGRESS_COLUMNS = {"env_step": "steps", "steps_per_s": "steps/s", **{c.metric: c.title for c in ledger.HEADLINE},
                    "eta_s": "eta s"}
"""The trial table's metric columns: steps, speed, every phase's headline metrics, time left."""


class SweepError(RuntimeError):
    """A sweep that cannot start or resume (no such sweep, nothing to restore)."""


LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
"""What keeps a local Ray on loopback. Ray 2.x binds its gRPC servers (GCS, raylets, workers) and agents
to the node IP, which on Linux is the machine's reachable address; with clusters "disabled" (the flag
Ray sets itself on macOS and Windows) the node IP is 127.0.0.1 and every server listens there only."""


def _init_ray(address: str | None, cpus_per_trial: float) -> None:
    """Start a local Ray on loopback sized to the machine, or join ``address`` / ``RAY_ADDRESS`` (which
    keeps its own network and auth settings, see the README); workers get the XLA env."""
    address = address or os.environ.get("RAY_ADDRESS")
    if not address:
        _loopback_ray()
    import ray

    if ray.is_initialized():
        return
    env = worker_environment(cpus_per_trial)
    env.update({k: v for k, v in os.environ.items() if k.startswith("GCPI_") or k == "JAX_PLATFORMS"})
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


def _trainable(cpu: float, gpu: float) -> Any:
    from ray import tune

    return tune.with_resources(run_trial, {"cpu": cpu, "gpu": gpu})


def _run_config(name: str, workdir: Workdir, max_failures: int, stop: dict[str, float]) -> Any:
    from ray import tune

    reporter = tune.CLIReporter(metric_columns=PROGRESS_COLUMNS, max_report_frequency=20,
                                parameter_columns={"trial/seed": "seed", "trial/variant": "variant"},
                                max_progress_rows=50)
    return tune.RunConfig(
        name=name, storage_path=workdir.storage, stop=stop or None,
        failure_config=tune.FailureConfig(max_failures=max_failures),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
        progress_reporter=reporter, verbose=1,
    )


def _parent_run(mlflow: Any, experiment: str, name: str) -> str | None:
    return tracking.find_run(mlflow, experiment, {"gcpi.kind": "sweep", "gcpi.sweep": name})


def run_sweep(sweep: SweepConfig, workdir: Workdir, address: str | None = None) -> list[dict[str, Any]]:
    """Run every trial of ``sweep`` on Ray Tune; returns the sweep's ledger rows when it ends.

    The driver owns the sweep (``sweep_ownership``) from before it looks for an earlier parent run to
    the end: a second ``gcpi sweep`` or ``gcpi resume`` of the name is refused, naming this process."""
    workdir.create()
    with sweep_ownership(workdir, sweep.name):
        return _start(sweep, workdir, address)


def _start(sweep: SweepConfig, workdir: Workdir, address: str | None) -> list[dict[str, Any]]:
    from ray import tune

    _quiet_tune()
    _check_cores(sweep.resources.cpu, address)
    trials = expand_trials(sweep)
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, sweep.name, workdir.artifact_root)
    earlier = _parent_run(mlflow, experiment, sweep.name)
    if earlier is not None:
        if tune.Tuner.can_restore(_tune_path(workdir, sweep.name)):
            raise SweepError(f"sweep {sweep.name!r} already exists in {workdir.tracking_uri}: "
                             f"`gcpi resume {sweep.name}` continues it, or choose another name")
        tracking.terminate(mlflow, earlier, "FAILED")  # it died before Tune started: nothing to resume
    phase = sweep.experiment_config.phase
    parent = tracking.start_run(mlflow, experiment, sweep.name, {
        "gcpi.kind": "sweep", "gcpi.sweep": sweep.name, "gcpi.phase": phase,
        "gcpi.resources": json.dumps({"cpu": sweep.resources.cpu, "gpu": sweep.resources.gpu}),
        "gcpi.max_concurrent": str(sweep.max_concurrent),
    })
    tracking.log_params(mlflow, parent, {"seeds": json.dumps(sweep.seeds), "trials": str(len(trials)),
                                         "search": json.dumps({k: v.model_dump(exclude_none=True)
                                                               for k, v in sweep.search.items()})})
    mlflow.log_artifact(parent, sweep.source)
    payloads = [{
        "index": t.index, "seed": t.seed, "variant": variant_label(t.variant), "sweep": sweep.name,
        "config": t.config.model_dump(mode="json"), "experiment_id": experiment, "parent_run_id": parent,
        "workdir": str(workdir.root), "tracking_uri": workdir.tracking_uri, "storage": workdir.storage,
    } for t in trials]

    _init_ray(address, sweep.resources.cpu)
    tuner = tune.Tuner(
        _trainable(sweep.resources.cpu, sweep.resources.gpu),
        param_space={"trial": tune.grid_search(payloads)},
        tune_config=tune.TuneConfig(max_concurrent_trials=sweep.max_concurrent or None,
                                    trial_name_creator=_trial_name, trial_dirname_creator=_trial_name),
        run_config=_run_config(sweep.name, workdir, sweep.max_failures, dict(sweep.stop)),
    )
    return _finish(tuner.fit(), mlflow, experiment, parent, sweep.name, workdir)


def resume_sweep(name: str, workdir: Workdir, address: str | None = None) -> list[dict[str, Any]]:
    """Restore sweep ``name`` from Ray storage and finish it: errored and unfinished trials resume."""
    if not re.fullmatch(NAME_PATTERN, name):
        raise ConfigError("gcpi resume", None, "NAME", f"{name!r} is not a sweep name (letters, digits, _ . -, "
                                                       "starting with a letter or digit)")
    if not workdir.root.is_dir():
        raise SweepError(f"no sweep {name!r} to resume: there is no workdir {workdir.root}")
    workdir.create()  # warns of a workdir others can write to, before Tune unpickles its state from it
    with sweep_ownership(workdir, name):
        return _restore(name, workdir, address)


def _restore(name: str, workdir: Workdir, address: str | None) -> list[dict[str, Any]]:
    from ray import tune

    _quiet_tune()
    mlflow = tracking.client(workdir.tracking_uri)
    found = mlflow.get_experiment_by_name(name)
    parent = _parent_run(mlflow, found.experiment_id, name) if found is not None else None
    path = _tune_path(workdir, name)
    if parent is None or not tune.Tuner.can_restore(path):
        raise SweepError(f"no sweep {name!r} to resume in {workdir.tracking_uri} with Ray storage {path}")
    tags = mlflow.get_run(parent).data.tags
    resources = json.loads(tags["gcpi.resources"])
    _check_cores(resources["cpu"], address)
    tracking.reopen(mlflow, parent)
    _init_ray(address, resources["cpu"])
    tuner = tune.Tuner.restore(path, trainable=_trainable(resources["cpu"], resources["gpu"]),
                               resume_unfinished=True, resume_errored=True)
    return _finish(tuner.fit(), mlflow, found.experiment_id, parent, name, workdir)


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
    spec = trial.config["trial"]
    return f"{spec['sweep']}-{spec['index']:03d}-s{spec['seed']}"


def _finish(results: Any, mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir) -> list[dict]:
    """Settle trial statuses in MLflow, plot the seed bands on the parent run, close the parent."""
    failed = 0
    for result in results:
        spec = result.config["trial"]
        run_id = tracking.find_run(mlflow, experiment, trial_identity(name, spec["index"], parent))
        if result.error is not None:
            failed += 1
        if run_id is not None:  # a trial stopped by the sweep's stop criteria ended without closing its run
            tracking.terminate(mlflow, run_id, "FAILED" if result.error is not None else "FINISHED")
    plot_sweep(mlflow, workdir.tracking_uri, parent, name)
    tracking.terminate(mlflow, parent, "FAILED" if failed else "FINISHED")
    return ledger.ledger_rows(workdir.tracking_uri, sweep=name)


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
