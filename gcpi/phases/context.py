"""What a phase may ask of the platform (docs/architecture.md, layers): the ``RunContext`` protocol.

A phase reports metrics, saves and loads checkpoints, logs artifacts, publishes large directories
(``log_dataset``) and resolves references to earlier runs' artifacts, all through ``ctx``; it never
imports Ray or MLflow. The platform implements the protocol in-process (``gcpi run``) and inside a Ray
Tune trial; :class:`MemoryContext` is a recording implementation for tests and notebooks.
"""

from __future__ import annotations

import copy
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from gcpi import _published


@runtime_checkable
class RunContext(Protocol):
    """The platform as a phase sees it."""

    seed: int
    workdir: Path
    run_id: str  # stable across restarts of the same run (names its dataset, for one)
    name: str  # the run's name (the experiment's ``name``): titles, manifests

    def report(self, metrics: Mapping[str, float], step: int) -> None:
        """Record metrics at env step ``step`` (the MLflow step)."""

    def save_checkpoint(self, state: Mapping[str, Any], step: int) -> None:
        """Persist ``state`` (nested dicts of arrays, numbers, strings) as the run's latest checkpoint."""

    def load_checkpoint(self) -> dict[str, Any] | None:
        """The latest checkpoint of this run (after a crash or a retry), or None on a fresh start."""

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """Attach a file or directory (a plot, a manifest) to the run."""

    def log_model(self, state: Mapping[str, Any], name: str) -> None:
        """Attach a checkpoint-format ``state`` (e.g. the final agent) to the run as artifact ``name``."""

    def log_dataset(self, path: str | Path, name: str = "dataset", *,
                    schema: Mapping[str, tuple[str, tuple[int, ...]]] | None = None,
                    profile: Mapping[str, Any] | None = None, final: bool = True) -> None:
        """Publish a directory the run wrote outside the artifact store (:mod:`gcpi._published`).

        ``path`` is ``<workdir>/datasets/<run_id>`` (or a folder inside it) and holds a ``manifest.json``,
        the file whose sha256 stands for the whole content (it should list every other file's hash). The
        run's artifact ``<name>/`` gets a copy of the manifest and ``location.json`` (the URI relative to
        the workdir, the run id, the manifest's sha256, ``profile``); a later run reaches the data with
        ``resolve("run:<run_id>/<name>")``. With ``final`` (the directory is complete) the platform also
        uploads it to a remote storage (``--storage s3://...``; hidden files left out) and logs it as the
        run's MLflow dataset (context ``produced``: ``schema`` = column -> (numpy dtype, per-row shape),
        ``profile`` = counts, both the phase's to give). ``final=False`` is a snapshot of a directory still
        being written: the pointer only (a later call replaces it)."""

    def resolve(self, reference: str) -> Path:
        """A local path for a reference to another run's artifact (``run:<id>/<path>``) or a plain path.

        A published directory (an artifact holding a location record) resolves to its data: in the
        workdir, or downloaded from the storage into ``<workdir>/cache/`` (used only while its manifest
        hashes as the record says; a mismatch is an error naming the file). The platform records the
        lineage on this run: tag ``gcpi.upstream.<first path component>`` = the upstream run id, and the
        upstream's dataset as an MLflow input."""

    def progress(self, step: int, total: int, metrics: Mapping[str, float]) -> None:
        """Show progress of long work (a bar, a trial table); may do nothing."""


class MemoryContext:
    """A RunContext that keeps everything in memory: reports, checkpoints (deep copies) and artifacts."""

    def __init__(self, seed: int = 0, workdir: str | Path | None = None, run_id: str = "memory",
                 name: str = "memory") -> None:
        self.seed, self.run_id, self.name = seed, run_id, name
        self.workdir = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="gcpi-"))
        self.reports: list[tuple[int, dict[str, float]]] = []
        self.checkpoints: list[tuple[int, dict[str, Any]]] = []
        self.artifacts: list[Path] = []
        self.models: dict[str, dict[str, Any]] = {}
        self.datasets: list[dict[str, Any]] = []  # log_dataset calls: path, name, uri, sha256, schema, profile, final

    def report(self, metrics: Mapping[str, float], step: int) -> None:
        self.reports.append((step, dict(metrics)))

    def save_checkpoint(self, state: Mapping[str, Any], step: int) -> None:
        self.checkpoints.append((step, copy.deepcopy(dict(state))))

    def load_checkpoint(self) -> dict[str, Any] | None:
        return copy.deepcopy(self.checkpoints[-1][1]) if self.checkpoints else None

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        target = self.workdir / "artifacts" / (artifact_path or "") / Path(path).name
        target.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if Path(path).is_dir() else shutil.copy)(path, target)
        self.artifacts.append(target)

    def log_model(self, state: Mapping[str, Any], name: str) -> None:
        self.models[name] = copy.deepcopy(dict(state))

    def log_dataset(self, path: str | Path, name: str = "dataset", *,
                    schema: Mapping[str, tuple[str, tuple[int, ...]]] | None = None,
                    profile: Mapping[str, Any] | None = None, final: bool = True) -> None:
        """Records the call and leaves the pointer under ``artifacts/<name>/`` (no storage, no ledger)."""
        path = Path(path)
        with _published.staged_pointer(self.workdir, path, self.run_id, name, profile) as (pointer, uri, sha):
            for file in sorted(pointer.iterdir()):
                self.log_artifact(file, name)
        self.datasets.append({"path": path, "name": name, "uri": uri, "sha256": sha, "final": final,
                              "schema": dict(schema or {}), "profile": dict(profile or {})})

    def resolve(self, reference: str) -> Path:
        """A plain path; a directory with a location record (a logged pointer) resolves to its data in
        this context's workdir, checked against the record's sha256."""
        path = Path(reference)
        if not path.exists():
            raise FileNotFoundError(f"cannot resolve {reference!r} without a platform ledger")
        record = _published.read_location(path) if path.is_dir() else None
        if record is None:
            return path
        found = _published.local_copy(self.workdir, record)
        if found is None:
            raise _published.mismatch(self.workdir, record)
        return found

    def progress(self, step: int, total: int, metrics: Mapping[str, float]) -> None:
        pass
