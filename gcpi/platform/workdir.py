"""The workdir: gcpi's embedded defaults, no server to start (DESIGN.md, platform conventions).

``./gcpi-runs`` (``--workdir``) holds ``mlflow.db`` (the SQLite tracking store), ``artifacts/``
(MLflow artifact roots), ``tune/`` (Ray Tune storage, an absolute path), ``datasets/`` and
``jax-cache/`` (JAX's persistent compilation cache, shared by every trial and resumed run).
Any MLflow tracking URI (``--tracking-uri`` / ``MLFLOW_TRACKING_URI``: an ``mlflow server``,
Postgres) and any Ray storage URI (``--storage`` / ``GCPI_STORAGE``: ``s3://...``) replace the
embedded ones.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

DEFAULT_WORKDIR = "gcpi-runs"


@dataclasses.dataclass(frozen=True)
class Workdir:
    """Where a run's ledger, artifacts, Ray storage, datasets and compile cache live."""

    root: Path
    tracking_uri: str
    storage: str

    @classmethod
    def resolve(cls, root: str | os.PathLike | None = None, tracking_uri: str | None = None,
                storage: str | None = None) -> Workdir:
        """The workdir at ``root`` (default ``./gcpi-runs``), with tracking/storage overrides or env vars."""
        path = Path(root or os.environ.get("GCPI_WORKDIR") or DEFAULT_WORKDIR).expanduser().resolve()
        uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{path / 'mlflow.db'}"
        store = storage or os.environ.get("GCPI_STORAGE") or str(path / "tune")
        return cls(root=path, tracking_uri=uri, storage=store)

    @property
    def artifacts(self) -> Path:
        return self.root / "artifacts"

    @property
    def artifact_root(self) -> Path | None:
        """Where new MLflow experiments keep artifacts: the workdir's for the embedded store, else the server's."""
        return self.artifacts if self.tracking_uri.startswith("sqlite:") else None

    @property
    def datasets(self) -> Path:
        return self.root / "datasets"

    @property
    def jax_cache(self) -> Path:
        return self.root / "jax-cache"

    @property
    def runs(self) -> Path:
        """Local state of in-process runs (their checkpoints)."""
        return self.root / "runs"

    def create(self) -> Workdir:
        """Make the local directories; returns self."""
        for path in (self.root, self.artifacts, self.datasets, self.jax_cache, self.runs):
            path.mkdir(parents=True, exist_ok=True)
        if "://" not in self.storage:
            Path(self.storage).mkdir(parents=True, exist_ok=True)
        return self

    def environment(self) -> dict[str, str]:
        """Env vars that point a worker process at this workdir."""
        return {"GCPI_WORKDIR": str(self.root), "MLFLOW_TRACKING_URI": self.tracking_uri,
                "GCPI_STORAGE": self.storage}


def enable_compilation_cache(path: Path) -> None:
    """Turn on JAX's persistent compilation cache at ``path`` (every compile of >= 0.5 s is kept)."""
    import jax

    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
