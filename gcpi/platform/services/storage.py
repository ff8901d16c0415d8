"""Where published data and artifacts live, beyond one machine's filesystem; lineage as MLflow datasets.

Three things the contexts (``gcpi.platform.services.context``) build on:

* **Remote storage** for directories a run publishes (``ctx.log_dataset``, :mod:`gcpi._published`):
  when the workdir's storage (``--storage`` / ``GCPI_STORAGE``) is a URI (``s3://``, ``gs://``,
  ``file://``...; any filesystem ``pyarrow.fs`` opens), :func:`upload` copies the directory to
  ``<storage>/<uri>`` (``uri`` = ``datasets/<run id>``), its ``manifest.json`` last; :func:`locate` finds the
  data of a location record at ``<workdir>/<uri>``, else at ``<workdir>/cache/<uri>``, else downloads it
  there: the manifest first, checked against the record's sha256 (a mismatch is a
  :class:`~gcpi._published.PublishedCorrupt` naming the storage file, and nothing more is fetched), then
  the rest; the copy is renamed into place whole, so a second resolve uses it without a download.
  (The per-file sha256 a manifest lists are the reader's to check: ``Dataset(verify=True)``.)
* **Artifact URIs after a move**: the embedded SQLite store records absolute ``file://`` artifact URIs.
  :func:`artifact_uri` maps a run's URI of the shape ``<old>/artifacts/<experiment>/<run id>/artifacts``
  to ``<workdir>/artifacts/<experiment>/<run id>/artifacts`` when the old one is gone or the new one
  exists, so reads and writes of a moved (or copied) workdir stay inside it.
* **MLflow datasets**: :func:`dataset_entity` (a published directory: digest = the first 36 hex digits of
  its manifest's sha256, MLflow's longest digest; source ``{"uri": ...}``; the phase's schema as MLflow's
  tensor spec; its profile) and :func:`artifact_entity` (an artifact whose producer logged none: an
  encoder, a GMM; digest from its ``manifest.json`` or its files; source ``run:<id>/<artifact>``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

from mlflow.entities import Dataset as MlflowDataset

from gcpi._durable import sha256_file
from gcpi._published import CACHE, MANIFEST, PublishedCorrupt, local_copy, mismatch
from gcpi.platform import tags as tagname
from gcpi.platform.services.workdir import Workdir, redacted

DIGEST_CHARS = 36  # MLflow's limit on a dataset digest (mlflow.utils.validation.MAX_DATASET_DIGEST_SIZE)
PRODUCED, TRAINING = "produced", "training"  # mlflow.data.context of the producer's and a consumer's input


def is_remote(storage: str) -> bool:
    """Whether ``storage`` is a URI (published data is uploaded there) rather than a local path."""
    return "://" in storage


def _filesystem(uri: str) -> tuple[Any, str]:
    import pyarrow.fs

    return pyarrow.fs.FileSystem.from_uri(uri)


def _files(directory: Path) -> list[str]:
    """The regular files under ``directory`` as relative POSIX paths, hidden ones (a lock, a temp file)
    and symlinks left out."""
    found = []
    for parent, dirs, files in os.walk(directory):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not os.path.islink(os.path.join(parent, d)))
        for name in sorted(files):
            path = Path(parent, name)
            if not name.startswith(".") and path.is_file() and not path.is_symlink():
                found.append(path.relative_to(directory).as_posix())
    return found


def upload(storage: str, uri: str, directory: Path) -> str:
    """Copy ``directory`` to ``<storage>/<uri>`` (overwriting), ``manifest.json`` last; returns that URI."""
    import pyarrow.fs

    target = f"{storage.rstrip('/')}/{uri}"
    fs, base = _filesystem(target)
    local = pyarrow.fs.LocalFileSystem()
    files = _files(directory)
    if MANIFEST not in files:
        raise FileNotFoundError(f"{directory} holds no {MANIFEST}: nothing to publish")
    for rel in [f for f in files if f != MANIFEST] + [MANIFEST]:
        parent = f"{base}/{rel}".rsplit("/", 1)[0]
        fs.create_dir(parent, recursive=True)
        pyarrow.fs.copy_files(str(directory / rel), f"{base}/{rel}", source_filesystem=local, destination_filesystem=fs)
    return target


def locate(workdir: Workdir, record: Mapping[str, Any]) -> Path:
    """The local directory of a checked location record (:func:`gcpi._published.read_location`): the
    workdir's own copy or the cached one if its manifest matches, else a copy downloaded from the storage."""
    found = local_copy(workdir.root, record)
    if found is not None:
        return found
    if not is_remote(workdir.storage):
        err = mismatch(workdir.root, record)
        if isinstance(err, FileNotFoundError):
            err = FileNotFoundError(f"{err}, and this workdir's storage {redacted(workdir.storage)!r} is no remote to "
                                    "download it from (--storage / GCPI_STORAGE: the URI its run stored it under)")
        raise err
    return _download(workdir, record)


def _download(workdir: Workdir, record: Mapping[str, Any]) -> Path:
    import pyarrow.fs

    source = f"{workdir.storage.rstrip('/')}/{record['uri']}"
    fs, base = _filesystem(source)
    target = workdir.root / CACHE / record["uri"]
    incoming = workdir.root / CACHE / f".incoming-{uuid.uuid4().hex}"
    incoming.mkdir(parents=True)
    local = pyarrow.fs.LocalFileSystem()
    try:
        if fs.get_file_info(f"{base}/{MANIFEST}").type != pyarrow.fs.FileType.File:
            raise FileNotFoundError(f"run {record['run_id']}'s {record['name']} is neither in the workdir "
                                    f"({workdir.root / record['uri']}) nor in the storage "
                                    f"({redacted(f'{source}/{MANIFEST}')})")
        pyarrow.fs.copy_files(f"{base}/{MANIFEST}", str(incoming / MANIFEST), source_filesystem=fs,
                              destination_filesystem=local)
        actual = sha256_file(incoming / MANIFEST)
        if actual != record["sha256"]:
            raise PublishedCorrupt(redacted(f"{source}/{MANIFEST}"), f"has sha256 {actual}, but run {record['run_id']} "
                                                          f"published {record['sha256']}: not downloaded, not used")
        for info in fs.get_file_info(pyarrow.fs.FileSelector(base, recursive=True)):
            rel = info.path[len(base):].lstrip("/")
            parts = rel.split("/")
            if info.type != pyarrow.fs.FileType.File or rel == MANIFEST or any(p in ("", ".", "..") for p in parts):
                continue
            (incoming / rel).parent.mkdir(parents=True, exist_ok=True)
            pyarrow.fs.copy_files(info.path, str(incoming / rel), source_filesystem=fs, destination_filesystem=local)
        if target.exists():  # a copy of other data (its manifest did not match): replaced
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(incoming, target)
        except OSError:  # another process put its copy there first: use it if it is the right one
            if local_copy(workdir.root, record) != target:
                raise
    finally:
        shutil.rmtree(incoming, ignore_errors=True)
    return target


# -- artifact URIs after a move of the workdir -----------------------------------------------------------


def artifact_uri(workdir: Workdir, uri: str) -> str | None:
    """The ``file://`` URI under this workdir for a run's artifact URI the embedded store recorded
    elsewhere (the workdir was moved or copied), or None to use ``uri`` as it is.

    Only for the workdir's own SQLite store, and only a URI ``<old>/artifacts/<experiment>/<run>/artifacts``:
    mapped to ``<workdir>/artifacts/<experiment>/<run>/artifacts`` when the old path is gone or the new
    one exists."""
    if workdir.tracking_uri != f"sqlite:///{workdir.root / 'mlflow.db'}" or not uri.startswith("file:"):
        return None
    path = Path(unquote(urlparse(uri).path))
    parts = path.parts
    if len(parts) < 5 or parts[-1] != "artifacts" or parts[-4] != "artifacts":
        return None
    here = workdir.artifacts / parts[-3] / parts[-2] / "artifacts"
    if path == here or (path.exists() and not here.exists()):
        return None
    return here.as_uri()


# -- MLflow datasets ------------------------------------------------------------------------------------


def _source_type(uri: str) -> str:
    scheme = urlparse(uri).scheme
    return "local" if scheme in ("", "file") else scheme


def tensor_schema(schema: Mapping[str, tuple[str, Sequence[int]]]) -> str:
    """``{column: (numpy dtype, per-row shape)}`` as MLflow's tensor-spec schema (what the UI shows)."""
    features = [{"name": name, "type": "tensor", "tensor-spec": {"dtype": str(dtype), "shape": [-1, *map(int, shape)]}}
                for name, (dtype, shape) in schema.items()]
    return json.dumps({"mlflow_tensorspec": {"features": json.dumps(features), "targets": None}})


def dataset_entity(name: str, sha256: str, source: str, schema: Mapping[str, tuple[str, Sequence[int]]] | None,
                   profile: Mapping[str, Any] | None) -> MlflowDataset:
    """The MLflow dataset of a published directory: its manifest's sha256 (cut to MLflow's 36 digits; the
    profile keeps it whole), ``source`` (a URI, redacted: MLflow records it) as ``{"uri": ...}``, the schema
    and profile."""
    return MlflowDataset(name=name, digest=sha256[:DIGEST_CHARS], source_type=_source_type(source),
                         source=json.dumps({"uri": redacted(source)}),
                         schema=tensor_schema(schema) if schema else None,
                         profile=json.dumps({**dict(profile or {}), "sha256": sha256}))


def artifact_entity(reference: str, name: str, local: Path) -> MlflowDataset:
    """An MLflow dataset for an artifact whose producer logged none: digest from the sha256 of its
    ``manifest.json`` (or of its files), source ``reference`` (``run:<id>/<artifact>``)."""
    if local.is_file():
        sha, files = sha256_file(local), [local]
    elif (local / MANIFEST).is_file():
        sha, files = sha256_file(local / MANIFEST), [p for p in local.rglob("*") if p.is_file()]
    else:
        files = sorted(p for p in local.rglob("*") if p.is_file())
        listing = [[p.relative_to(local).as_posix(), sha256_file(p)] for p in files]
        sha = hashlib.sha256(json.dumps(listing).encode()).hexdigest()
    profile = {"files": len(files), "bytes": sum(p.stat().st_size for p in files), "sha256": sha}
    return MlflowDataset(name=name, digest=sha[:DIGEST_CHARS], source_type="run_artifact",
                         source=json.dumps({"uri": reference}), profile=json.dumps(profile))


def produced_entity(inputs: Sequence[Any], name: str, sha256: str) -> MlflowDataset | None:
    """The dataset a producer run logged as ``produced`` under ``name`` (or ``<run name>/<name>``) with this
    sha256, if it did."""
    with contextlib.suppress(AttributeError, TypeError):
        for item in inputs:
            tags = {t.key: t.value for t in item.tags}
            named = item.dataset.name == name or item.dataset.name.endswith(f"/{name}")
            if (tags.get(tagname.DATASET_CONTEXT) == PRODUCED and named
                    and item.dataset.digest == sha256[:DIGEST_CHARS]):
                return item.dataset
    return None
