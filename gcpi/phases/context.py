"""What a phase may ask of the platform (DESIGN.md, boundaries): the ``RunContext`` protocol.

A phase reports metrics, saves and loads checkpoints, logs artifacts and resolves references to
earlier runs' artifacts, all through ``ctx``; it never imports Ray or MLflow. The platform implements
the protocol in-process (``gcpi run``) and inside a Ray Tune trial; :class:`MemoryContext` is a
recording implementation for tests and notebooks.
"""

from __future__ import annotations

import copy
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable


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

    def resolve(self, reference: str) -> Path:
        """A local path for a reference to another run's artifact (``run:<id>/<path>``) or a plain path."""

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

    def resolve(self, reference: str) -> Path:
        path = Path(reference)
        if not path.exists():
            raise FileNotFoundError(f"cannot resolve {reference!r} without a platform ledger")
        return path

    def progress(self, step: int, total: int, metrics: Mapping[str, float]) -> None:
        pass
