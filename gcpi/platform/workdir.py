"""The workdir: gcpi's embedded defaults, no server to start (DESIGN.md, platform conventions).

``./gcpi-runs`` (``--workdir``) holds ``mlflow.db`` (the SQLite tracking store), ``artifacts/``
(MLflow artifact roots), ``tune/`` (Ray Tune storage, an absolute path), ``datasets/`` (directories
runs publish, ``ctx.log_dataset``), ``cache/`` (published directories downloaded from the storage) and
``jax-cache/`` (JAX's persistent compilation cache, shared by every trial and resumed run; or the
directory ``GCPI_JAX_CACHE`` names, one cache for every workdir).
Any MLflow tracking URI (``--tracking-uri`` / ``MLFLOW_TRACKING_URI``: an ``mlflow server``,
Postgres) and any Ray storage URI (``--storage`` / ``GCPI_STORAGE``: ``s3://...``) replace the
embedded ones; a storage URI also receives published directories under ``<storage>/datasets/``
(:mod:`gcpi.platform.storage`), so a trial on a node without this filesystem can download them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import stat
import warnings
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
        """The workdir at ``root`` (default ``./gcpi-runs``), with tracking/storage overrides or env vars (a
        relative ``$GCPI_JAX_CACHE`` is made absolute in the environment)."""
        path = Path(root or os.environ.get("GCPI_WORKDIR") or DEFAULT_WORKDIR).expanduser().resolve()
        uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{path / 'mlflow.db'}"
        store = storage or os.environ.get("GCPI_STORAGE") or str(path / "tune")
        shared_cache = os.environ.get("GCPI_JAX_CACHE")
        if shared_cache:  # made absolute here: the trials inherit it and run in Ray's working directories
            os.environ["GCPI_JAX_CACHE"] = str(Path(shared_cache).expanduser().resolve())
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
        """``jax-cache/``, or ``$GCPI_JAX_CACHE`` (a cache shared across workdirs: each compiles once)."""
        shared = os.environ.get("GCPI_JAX_CACHE")
        return Path(shared).expanduser().resolve() if shared else self.root / "jax-cache"

    @property
    def runs(self) -> Path:
        """Local state of in-process runs (their checkpoints)."""
        return self.root / "runs"

    def create(self) -> Workdir:
        """Make the local directories, the workdir (and a local Ray storage) private to this user (0700);
        warns if an existing one is another user's, or group- or world-writable. Why: ``gcpi resume`` unpickles Tune's
        state from the storage and every trial runs compiled code from ``jax-cache/``, so whoever can
        write there can run code as the next user of the workdir."""
        roots = [self.root] + ([Path(self.storage)] if "://" not in self.storage else [])
        roots += [self.jax_cache] if not self.jax_cache.is_relative_to(self.root) else []
        for root in roots:
            _private_dir(root)
        for path in (self.artifacts, self.datasets, self.jax_cache, self.runs):
            path.mkdir(parents=True, exist_ok=True)
        return self

    def environment(self) -> dict[str, str]:
        """Env vars that point a worker process at this workdir."""
        return {"GCPI_WORKDIR": str(self.root), "MLFLOW_TRACKING_URI": self.tracking_uri,
                "GCPI_STORAGE": self.storage}


class UnsafeWorkdirWarning(UserWarning):
    """A workdir (or Ray storage) that other users can write to."""


def _private_dir(path: Path) -> None:
    """Create ``path`` 0700 (its missing parents too, with the umask's mode); warn when an existing one is
    group- or world-writable."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):  # made concurrently by another trial
            path.mkdir(mode=0o700)
        return
    info = path.stat()
    if info.st_uid != os.getuid():
        warnings.warn(f"{path} belongs to uid {info.st_uid}, not to you: its owner can run code in your runs "
                      "(Tune's pickled state, jax-cache/); use a workdir of your own unless you trust them",
                      UnsafeWorkdirWarning, stacklevel=3)
    mode = info.st_mode
    if mode & (stat.S_IWGRP | stat.S_IWOTH):
        warnings.warn(f"{path} is writable by other users (mode {stat.filemode(mode)}): anyone who can write "
                      "there can run code in your runs (Tune's pickled state, jax-cache/); chmod 700 it "
                      "unless you trust them all", UnsafeWorkdirWarning, stacklevel=3)


def enable_compilation_cache(path: Path) -> None:
    """Turn on JAX's persistent compilation cache at ``path`` (every compile of >= 0.5 s is kept)."""
    import jax

    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
