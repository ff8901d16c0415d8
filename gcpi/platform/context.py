"""The RunContext a phase talks to, in two implementations: in-process (``gcpi run``) and in a Ray Tune trial.

Both log to MLflow through ``tracking``. Reports carry the env step as the MLflow step, plus
``env_step`` and ``wall_s`` (seconds of compute of this run, summed over restarts). A resumed run
re-reports the steps between its checkpoint and its crash; the context drops metrics at steps
already logged, so a run's metric history has no gap and no duplicate (the values kept for those
steps are the first attempt's).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gcpi.platform import checkpoint, tracking
from gcpi.platform.config import RunConfig, flatten, to_yaml
from gcpi.platform.workdir import Workdir


class MlflowContext:
    """A RunContext writing to one MLflow run; subclasses decide where checkpoints live."""

    def __init__(self, workdir: Workdir, run_id: str, seed: int, name: str) -> None:
        self.workdir, self.run_id, self.seed, self.name = workdir.root, run_id, seed, name
        self._workdir = workdir
        self._mlflow = tracking.client(workdir.tracking_uri)
        self._logged = tracking.last_steps(self._mlflow, run_id)
        previous = self._mlflow.get_run(run_id).data.metrics.get("wall_s", 0.0)
        self._wall_base, self._started = float(previous), time.monotonic()
        self.latest: dict[str, float] = {}
        self.total_steps = 0  # the phase's step budget, as its last progress call said

    # -- metrics ----------------------------------------------------------------------------------
    def report(self, metrics: Mapping[str, float], step: int) -> None:
        """Log metrics at ``step`` to MLflow, dropping the ones this run already logged at that step or later."""
        values = {**metrics, "env_step": float(step), "wall_s": self.wall_s()}
        fresh = {k: float(v) for k, v in values.items() if step > self._logged.get(k, -1)}
        if fresh:
            tracking.log_metrics(self._mlflow, self.run_id, fresh, step)
            self._logged.update(dict.fromkeys(fresh, step))
        self.latest.update({k: float(v) for k, v in values.items()})

    def wall_s(self) -> float:
        return self._wall_base + time.monotonic() - self._started

    def progress(self, step: int, total: int, metrics: Mapping[str, float]) -> None:
        self.total_steps = total

    # -- artifacts ---------------------------------------------------------------------------------
    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        path = Path(path)
        if path.is_dir():
            self._mlflow.log_artifacts(self.run_id, str(path), artifact_path or path.name)
        else:
            self._mlflow.log_artifact(self.run_id, str(path), artifact_path)

    def log_model(self, state: Mapping[str, Any], name: str) -> None:
        with tempfile.TemporaryDirectory(prefix="gcpi-model-") as tmp:
            self.log_artifact(checkpoint.save(Path(tmp) / name, state))

    def log_config(self, config: RunConfig) -> None:
        """Params = the flattened config; the resolved YAML as an artifact."""
        tracking.log_params(self._mlflow, self.run_id, flatten(config))
        with tempfile.TemporaryDirectory(prefix="gcpi-config-") as tmp:
            path = Path(tmp) / "config.yaml"
            path.write_text(to_yaml(config))
            self.log_artifact(path)

    def resolve(self, reference: str) -> Path:
        """``run:<run_id>/<artifact path>`` is downloaded into the workdir; anything else is a local path."""
        if reference.startswith("run:"):
            run_id, artifact = _run_reference(reference)
            self._mlflow.get_run(run_id)  # an unknown run fails here, nothing made
            target = self._workdir.root / "resolved" / run_id
            target.mkdir(parents=True, exist_ok=True)
            return Path(self._mlflow.download_artifacts(run_id, artifact, str(target)))
        path = Path(reference).expanduser()
        if not path.exists():
            raise FileNotFoundError(f"reference {reference!r} is neither run:<id>/<path> nor an existing path")
        return path

    def finish(self, status: str = "FINISHED") -> None:
        tracking.terminate(self._mlflow, self.run_id, status)


RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,255}")  # MLflow's own run-id rule


def _run_reference(reference: str) -> tuple[str, str]:
    """(run id, artifact path) of ``run:<id>/<path>``, checked before anything touches the disk: the id
    names one directory of ``resolved/`` and the path stays inside the run's artifacts."""
    run_id, _, artifact = reference.removeprefix("run:").partition("/")
    if not RUN_ID.fullmatch(run_id):
        raise ValueError(f"reference {reference!r}: {run_id!r} is not a run id")
    parts = Path(artifact).parts
    if not artifact or Path(artifact).is_absolute() or ".." in parts or "\\" in artifact:
        raise ValueError(f"reference {reference!r}: expected run:<run id>/<artifact path inside the run>")
    return run_id, artifact


class LocalContext(MlflowContext):
    """In-process runs (``gcpi run``): checkpoints in ``<workdir>/runs/<run_id>/checkpoint``; a rich progress bar."""

    def __init__(self, workdir: Workdir, run_id: str, seed: int, name: str, show_progress: bool = True) -> None:
        super().__init__(workdir, run_id, seed, name)
        self._ckpt = workdir.runs / run_id / "checkpoint"
        self._bar = None
        if show_progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[rate]} steps/s"), TimeElapsedColumn(), TextColumn("eta"),
                                 TimeRemainingColumn(), transient=False)
            self._task = None

    def save_checkpoint(self, state: Mapping[str, Any], step: int) -> None:
        checkpoint.save(self._ckpt, {"step": int(step), "state": dict(state)})

    def load_checkpoint(self) -> dict[str, Any] | None:
        try:  # one read: load checks every file's hash (exists() would hash them all again)
            return checkpoint.load(self._ckpt)["state"]
        except FileNotFoundError:
            return None

    def progress(self, step: int, total: int, metrics: Mapping[str, float]) -> None:
        super().progress(step, total, metrics)
        if self._bar is None:
            return
        if self._task is None:
            self._bar.start()
            self._task = self._bar.add_task("training", total=total, rate="-")
        self._bar.update(self._task, completed=step, rate=f"{metrics.get('steps_per_s', 0.0):.0f}")

    def finish(self, status: str = "FINISHED") -> None:
        if self._bar is not None and self._task is not None:
            self._bar.stop()
        super().finish(status)
        if status == "FINISHED":
            shutil.rmtree(self._ckpt.parent, ignore_errors=True)


class TuneContext(MlflowContext):
    """Inside a Ray Tune trial: checkpoints go to Tune (``tune.report(..., checkpoint=)``), metrics also to Tune."""

    def report(self, metrics: Mapping[str, float], step: int) -> None:
        from ray import tune

        super().report(metrics, step)
        tune.report(self._tune_metrics(step))

    def _tune_metrics(self, step: int) -> dict[str, float]:
        rate = self.latest.get("steps_per_s", 0.0)
        eta = (self.total_steps - step) / rate if rate > 0 and self.total_steps else float("nan")
        return {**self.latest, "env_step": float(step), "eta_s": eta}

    def save_checkpoint(self, state: Mapping[str, Any], step: int) -> None:
        from ray import tune

        with tempfile.TemporaryDirectory(prefix="gcpi-ckpt-") as tmp:
            path = checkpoint.save(Path(tmp) / "checkpoint", {"step": int(step), "state": dict(state)})
            tune.report(self._tune_metrics(step), checkpoint=tune.Checkpoint.from_directory(str(path)))

    def load_checkpoint(self) -> dict[str, Any] | None:
        from ray import tune

        found = tune.get_checkpoint()
        if found is None:
            return None
        with found.as_directory() as directory:
            return checkpoint.load(directory)["state"]


def worker_environment(cpus: float) -> dict[str, str]:
    """Env vars for a process that runs one trial on ``cpus`` cores (set before JAX starts)."""
    threads = max(1, int(cpus))
    env = {"XLA_PYTHON_CLIENT_PREALLOCATE": "false", "OMP_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads)}
    if threads == 1:
        flags = os.environ.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false".strip()
    return env
