"""The RunContext a phase talks to, in two implementations: in-process (``gcpi run``) and in a Ray Tune trial.

Both log to MLflow through ``tracking``. Reports carry the env step as the MLflow step, plus
``env_step`` and ``wall_s`` (seconds of compute of this run, summed over restarts). A resumed run
re-reports the steps between its checkpoint and its crash; the context drops metrics at steps
already logged, so a run's metric history has no gap and no duplicate (the values kept for those
steps are the first attempt's).

Data and lineage (``gcpi.platform.services.storage``, ``gcpi._published``). ``log_dataset`` publishes a
directory the run wrote under ``<workdir>/datasets/<run id>``: a pointer artifact (the manifest and a
location record with a URI relative to the workdir and the storage), an upload to a remote storage, and
an MLflow dataset input of context ``produced``. ``resolve("run:<id>/<artifact>")`` downloads the
artifact, turns a location record into the local data directory (the workdir's, the cached or a freshly
downloaded copy, each checked against the manifest's sha256), and records lineage on the consuming run:
the tag ``gcpi.upstream.<first path component>`` = the upstream run id, and the upstream's MLflow dataset
(the producer's own entity, or one made from the artifact) as an input of context ``training``, once per
reference. Artifact URIs the embedded store recorded under a workdir since moved are read and written
under the current one.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mlflow.entities import DatasetInput, InputTag

from gcpi import _published
from gcpi._durable import sha256_file
from gcpi.platform import tags as tagname
from gcpi.platform.config.loading import RunConfig, flatten, to_yaml
from gcpi.platform.config.references import parse_run_reference
from gcpi.platform.execution import status, trial_checkpoints
from gcpi.platform.ledger import tracking
from gcpi.platform.services import checkpoint, storage
from gcpi.platform.services.workdir import Workdir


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
        self._lineage: set[str] = set()  # references whose lineage this run logged
        self._artifact_uris: dict[str, str | None] = {}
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
        """Note the step budget; stop here (KeyboardInterrupt) if this process was sent SIGINT or SIGTERM."""
        self.total_steps = total
        status.check_stop()

    # -- artifacts ---------------------------------------------------------------------------------
    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        path = Path(path)
        moved = self._moved_artifacts(self.run_id)
        if moved is not None:  # the embedded store's URI names a workdir since moved: write under this one
            from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

            repo = get_artifact_repository(moved)
            if path.is_dir():
                repo.log_artifacts(str(path), artifact_path or path.name)
            else:
                repo.log_artifact(str(path), artifact_path)
        elif path.is_dir():
            self._mlflow.log_artifacts(self.run_id, str(path), artifact_path or path.name)
        else:
            self._mlflow.log_artifact(self.run_id, str(path), artifact_path)

    def _moved_artifacts(self, run_id: str) -> str | None:
        """This workdir's artifact URI for ``run_id`` where the store recorded one in a moved workdir."""
        if run_id not in self._artifact_uris:
            recorded = self._mlflow.get_run(run_id).info.artifact_uri
            self._artifact_uris[run_id] = storage.artifact_uri(self._workdir, recorded)
        return self._artifact_uris[run_id]

    def _download(self, run_id: str, artifact: str, target: Path) -> Path:
        moved = self._moved_artifacts(run_id)
        if moved is None:
            return Path(self._mlflow.download_artifacts(run_id, artifact, str(target)))
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        return Path(get_artifact_repository(moved).download_artifacts(artifact, str(target)))

    def log_dataset(self, path: str | Path, name: str = "dataset", *,
                    schema: Mapping[str, tuple[str, tuple[int, ...]]] | None = None,
                    profile: Mapping[str, Any] | None = None, final: bool = True) -> None:
        """Publish ``path`` (``<workdir>/datasets/<run id>``, holding a ``manifest.json``): see the protocol."""
        path = Path(path)
        with _published.staged_pointer(self.workdir, path, self.run_id, name, profile) as (pointer, uri, sha):
            remote = storage.is_remote(self._workdir.storage)
            source = storage.upload(self._workdir.storage, uri, path) if final and remote else path.resolve().as_uri()
            self.log_artifact(pointer, name)
        if final:
            # named after the run that made it: the UI's Dataset column then says whose data a run read
            run_name = self._mlflow.get_run(self.run_id).info.run_name
            entity = storage.dataset_entity(f"{run_name}/{name}" if run_name else name, sha, source, schema, profile)
            self._mlflow.log_inputs(self.run_id, [
                DatasetInput(entity, [InputTag(tagname.DATASET_CONTEXT, storage.PRODUCED)])])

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
        """``run:<run_id>/<artifact path>`` is downloaded into ``<workdir>/resolved/<run_id>``; a location
        record there becomes the local data directory (see the protocol) and the lineage is logged. Anything
        else is a local path (a location record in it resolved the same way, without lineage)."""
        if reference.startswith("run:"):
            run_id, artifact = _run_reference(reference)
            upstream = self._mlflow.get_run(run_id)  # an unknown run fails here, nothing made
            target = self._workdir.root / "resolved" / run_id
            target.mkdir(parents=True, exist_ok=True)
            local = self._download(run_id, artifact, target)
            record = _published.read_location(local, run_id) if local.is_dir() else None
            path = storage.locate(self._workdir, record) if record is not None else _legacy(local, self._workdir)
            self._log_lineage(reference, upstream, artifact, local, record)
            return path
        path = Path(reference).expanduser()
        if not path.exists():
            raise FileNotFoundError(f"reference {reference!r} is neither run:<id>/<path> nor an existing path")
        record = _published.read_location(path) if path.is_dir() else None
        return storage.locate(self._workdir, record) if record is not None else path

    def _log_lineage(self, reference: str, upstream: Any, artifact: str, local: Path,
                     record: Mapping[str, Any] | None) -> None:
        """Tag ``gcpi.upstream.<artifact's first component>`` and log the upstream's dataset as an input; a
        privileged upstream (``gcpi.privileged``) makes this run privileged too, naming it (``privileged_via``)."""
        if reference in self._lineage:
            return
        run_id = upstream.info.run_id
        entity = None
        if record is not None:
            inputs = upstream.inputs.dataset_inputs if upstream.inputs is not None else []
            entity = storage.produced_entity(inputs, record["name"], record["sha256"])
        if entity is None:
            named = f"{upstream.info.run_name}/{artifact}" if upstream.info.run_name else artifact
            entity = storage.artifact_entity(reference, named, local)
        tags = {tagname.upstream(artifact): run_id}
        if upstream.data.tags.get(tagname.PRIVILEGED) == "true":  # a cheated encoder makes a cheated policy
            tags |= {tagname.PRIVILEGED: "true", tagname.PRIVILEGED_VIA: run_id}
        tracking.set_tags(self._mlflow, self.run_id, tags)
        self._mlflow.log_inputs(self.run_id, [
            DatasetInput(entity, [InputTag(tagname.DATASET_CONTEXT, storage.TRAINING)])])
        self._lineage.add(reference)

    def finish(self, status: str = "FINISHED") -> None:
        tracking.terminate(self._mlflow, self.run_id, status)


RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,255}")  # MLflow's own run-id rule


def _legacy(local: Path, workdir: Workdir) -> Path:
    """An artifact as downloaded; for a location record of gcpi before version 2 (an absolute ``path``)
    whose path is gone (the workdir moved), ``<workdir>/datasets/<run_id>`` if its manifest is the one the
    artifact holds a copy of. The store reads any other legacy record itself (and refuses a bad one)."""
    if not _published.is_legacy(local):
        return local
    record = json.loads((local / _published.LOCATION).read_text())
    target, run_id = record.get("path"), record.get("run_id")
    if (not isinstance(target, str) or Path(target, _published.MANIFEST).is_file() or not isinstance(run_id, str)
            or not RUN_ID.fullmatch(run_id) or not (local / _published.MANIFEST).is_file()):
        return local
    here = workdir.datasets / run_id
    if (here / _published.MANIFEST).is_file() and \
            sha256_file(here / _published.MANIFEST) == sha256_file(local / _published.MANIFEST):
        return here
    return local


def _run_reference(reference: str) -> tuple[str, str]:
    """(run id, artifact path) of ``run:<id>/<path>``, checked before anything touches the disk: the id
    names one directory of ``resolved/`` and the path stays inside the run's artifacts."""
    return parse_run_reference(reference)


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


COMPLETE_METRIC = "gcpi_complete"
"""In a trial's last Tune result when its phase ran to the end (see ``TuneContext.finish``)."""


class TuneContext(MlflowContext):
    """Inside a Ray Tune trial: checkpoints go to Tune (``tune.report(..., checkpoint=)``), metrics also to Tune."""

    def report(self, metrics: Mapping[str, float], step: int) -> None:
        from ray import tune

        super().report(metrics, step)
        tune.report(self._tune_metrics(step))

    def finish(self, status: str = "FINISHED") -> None:
        """Close the MLflow run; a finished phase also tells Tune so (``COMPLETE_METRIC``): a trial whose last
        result lacks it was stopped early (pruned by a scheduler, or by a stop criterion)."""
        from ray import tune

        super().finish(status)
        if status == "FINISHED":
            step = int(self.latest.get("env_step", 0))
            tune.report({**self._tune_metrics(step), COMPLETE_METRIC: 1.0})

    def _tune_metrics(self, step: int) -> dict[str, float]:
        rate = self.latest.get("steps_per_s", 0.0)
        eta = (self.total_steps - step) / rate if rate > 0 and self.total_steps else float("nan")
        return {**self.latest, "env_step": float(step), "eta_s": eta}

    def save_checkpoint(self, state: Mapping[str, Any], step: int) -> None:
        from ray import tune

        with tempfile.TemporaryDirectory(prefix="gcpi-ckpt-") as tmp:
            path = checkpoint.save(Path(tmp) / "checkpoint", {"step": int(step), "state": dict(state)})
            trial_checkpoints.write_step(path, step)
            tune.report(self._tune_metrics(step), checkpoint=tune.Checkpoint.from_directory(str(path)))
        saved = tune.get_checkpoint()  # the copy Tune persisted to the trial directory
        trial_checkpoints.hollow_older(saved.filesystem, saved.path)

    def load_checkpoint(self) -> dict[str, Any] | None:
        """The newest complete checkpoint of this trial, whichever one Tune's snapshot named."""
        from ray import tune

        found = tune.get_checkpoint()
        if found is None:
            return None
        return trial_checkpoints.load_newest(found)["state"]


def worker_environment(cpus: float) -> dict[str, str]:
    """Env vars for a process that runs one trial on ``cpus`` cores (set before JAX starts)."""
    threads = max(1, int(cpus))
    env = {"XLA_PYTHON_CLIENT_PREALLOCATE": "false", "OMP_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads),
           # a trial fetching its inputs' artifacts drew MLflow's download bars into the sweep's log
           "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false"}
    if threads == 1:
        flags = os.environ.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false".strip()
    return env
