"""The MLflow ledger, write side: experiments, parent and child runs, params, metrics, tags.

Layout (DESIGN.md): one experiment per sweep (single ``gcpi run`` runs go to ``runs``); a parent run
per sweep (tag ``gcpi.kind=sweep``); a child run per trial (``gcpi.kind=trial``, MLflow's
``mlflow.parentRunId``), tagged with phase, seed, sweep, trial id, variant, git commit and host;
params are the flattened config; metrics use the env step as step. Only ``MlflowClient`` is used
(no global mlflow state), so any tracking URI works. The read side is ``gcpi.platform.ledger``.
"""

from __future__ import annotations

import functools
import socket
import subprocess
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar

from mlflow import MlflowClient
from mlflow.entities import Metric, Param, RunTag, ViewType
from mlflow.exceptions import MlflowException

RUNS_EXPERIMENT = "runs"
T = TypeVar("T")


def client(tracking_uri: str) -> MlflowClient:
    """An MLflow client for ``tracking_uri`` (a SQLite store is created on first use)."""
    return MlflowClient(tracking_uri=tracking_uri)


def retrying(fn: Callable[[], T], attempts: int = 5) -> T:
    """Call ``fn``, retrying briefly when SQLite reports a locked database (concurrent trials)."""
    for attempt in range(attempts):
        try:
            return fn()
        except MlflowException as err:
            if "locked" not in str(err).lower() or attempt == attempts - 1:
                raise
            time.sleep(0.2 * 2**attempt)
    raise AssertionError("unreachable")


def experiment_id(mlflow: MlflowClient, name: str, artifact_root: Path | None = None) -> str:
    """The id of experiment ``name``, created (artifacts under ``artifact_root/name``) or restored if needed."""
    found = mlflow.get_experiment_by_name(name)
    if found is not None:
        if found.lifecycle_stage == "deleted":
            mlflow.restore_experiment(found.experiment_id)
        return found.experiment_id
    location = (artifact_root / name).as_uri() if artifact_root is not None else None
    try:
        return mlflow.create_experiment(name, artifact_location=location)
    except MlflowException:  # created concurrently by another process
        return mlflow.get_experiment_by_name(name).experiment_id


def find_run(mlflow: MlflowClient, experiment: str, tags: Mapping[str, str]) -> str | None:
    """The id of the newest run in ``experiment`` carrying all ``tags``, if any."""
    query = " and ".join(f"tags.`{k}` = '{v}'" for k, v in tags.items())
    runs = mlflow.search_runs([experiment], filter_string=query, run_view_type=ViewType.ACTIVE_ONLY,
                              max_results=1, order_by=["attributes.start_time DESC"])
    return runs[0].info.run_id if runs else None


def start_run(mlflow: MlflowClient, experiment: str, name: str, tags: Mapping[str, str],
              parent_id: str | None = None) -> str:
    """Create a run with ``tags`` (a child of ``parent_id`` if given); returns its id."""
    all_tags = {**base_tags(), **tags}
    if parent_id is not None:
        all_tags["mlflow.parentRunId"] = parent_id
    run = mlflow.create_run(experiment, run_name=name, tags=all_tags)
    return run.info.run_id


def reopen(mlflow: MlflowClient, run_id: str) -> None:
    """Mark a run as running again (a resumed trial continues its own run)."""
    mlflow.update_run(run_id, status="RUNNING")


def log_params(mlflow: MlflowClient, run_id: str, params: Mapping[str, str]) -> None:
    """Log params in batches, skipping those already logged (resumed runs log the same config again)."""
    logged = mlflow.get_run(run_id).data.params
    items = [Param(k, str(v)[:6000]) for k, v in params.items() if k not in logged]
    for i in range(0, len(items), 100):
        retrying(lambda chunk=items[i:i + 100]: mlflow.log_batch(run_id, params=chunk))


def log_metrics(mlflow: MlflowClient, run_id: str, metrics: Mapping[str, float], step: int) -> None:
    """Log ``metrics`` at env step ``step`` in one batch."""
    now = int(time.time() * 1000)
    items = [Metric(k, float(v), now, int(step)) for k, v in metrics.items()]
    for i in range(0, len(items), 500):
        retrying(lambda chunk=items[i:i + 500]: mlflow.log_batch(run_id, metrics=chunk))


def set_tags(mlflow: MlflowClient, run_id: str, tags: Mapping[str, str]) -> None:
    """Set string tags on a run."""
    retrying(lambda: mlflow.log_batch(run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()]))


def last_steps(mlflow: MlflowClient, run_id: str) -> dict[str, int]:
    """The last step logged for every metric of a run (what a resumed run must not log again)."""
    names = mlflow.get_run(run_id).data.metrics
    return {name: max(m.step for m in mlflow.get_metric_history(run_id, name)) for name in names}


def terminate(mlflow: MlflowClient, run_id: str, status: str = "FINISHED") -> None:
    """End a run with an MLflow status (FINISHED, FAILED, KILLED)."""
    retrying(lambda: mlflow.set_terminated(run_id, status=status))


@functools.cache
def git_commit() -> str:
    """The commit of the gcpi checkout (with ``-dirty`` for local changes), or ``unknown``."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=False).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def base_tags() -> dict[str, str]:
    """Tags every gcpi run carries: git commit and host."""
    return {"gcpi.git_commit": git_commit(), "gcpi.host": socket.gethostname()}
