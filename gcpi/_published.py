"""A published directory: data a run wrote outside its artifact store, named in its artifacts by a pointer.

A run publishes a large directory it wrote under its workdir (the explorer's dataset at
``datasets/<run id>``) with ``ctx.log_dataset``; the run's artifact ``<name>/`` then holds a copy of the
directory's ``manifest.json`` (the one file that stands for its content: a dataset's lists every shard's
sha256) and ``location.json``, the location record::

    {"format": "gcpi-location", "version": 2, "name": "dataset", "run_id": "<id>",
     "uri": "datasets/<id>", "sha256": "<sha256 of manifest.json>", "profile": {...}}

``uri`` is relative: to the workdir, and to the remote storage (``--storage`` / ``GCPI_STORAGE``) where the
platform uploads the directory, so the record holds no absolute path and survives a move of the workdir
or a trial on another node. A reader finds the data at ``<workdir>/<uri>`` or at its downloaded copy
``<workdir>/cache/<uri>``, used only when its ``manifest.json`` hashes to ``sha256``.

Every record is checked before use (:func:`read_location`): at most 64 KiB of JSON; ``uri`` must be
``datasets/<run id>[/<name>...]`` of the run that logged it (no absolute path, no ``..``, nothing outside the
workdir); ``sha256`` 64 hex digits, which the pointer's manifest copy must match. Any refusal or mismatch
is one :class:`LocationRefused` / :class:`PublishedCorrupt` naming the file; nothing else is read.
Records of gcpi before version 2 (``{"path": "<absolute path>", "run_id": ...}``) are left to
:func:`gcpi.data.store.dataset_location`, which still opens them (:func:`is_legacy`).

This module is shared by the platform's contexts and :class:`gcpi.phases.context.MemoryContext`; the
remote storage and MLflow side live in :mod:`gcpi.platform.services.storage`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePosixPath
from typing import Any

from gcpi._durable import FileCorrupt, sha256_file

LOCATION = "location.json"
MANIFEST = "manifest.json"
FORMAT, VERSION = "gcpi-location", 2
DATASETS = "datasets"  # the workdir's (and the storage's) folder of published directories
CACHE = "cache"  # <workdir>/cache/<uri>: copies downloaded from the storage
_MAX_BYTES = 64 << 10
_RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,255}")  # MLflow's run-id rule (gcpi.platform.services.context.RUN_ID)
_PART = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,254}")
_HEX64 = re.compile(r"[0-9a-f]{64}")


class LocationRefused(FileCorrupt):
    """A location record that is malformed or points anywhere but its run's published directory."""

    kind = "location record"


class PublishedCorrupt(FileCorrupt):
    """A published directory (local, cached or in the storage) whose manifest is not the one its run logged.

    ``where`` keeps the name as given (a storage URI such as ``s3://b/datasets/x/manifest.json``)."""

    kind = "published file"

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        super().__init__(path, problem)
        self.where = str(path)

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.where, self.problem)


def relative_uri(workdir: Path, path: Path, run_id: str) -> str:
    """The URI of ``path`` relative to the workdir; it must be ``<workdir>/datasets/<run_id>[/...]``."""
    root = Path(os.path.abspath(workdir))  # symlinks kept: datasets/ may be a link to a larger disk
    try:
        relative = Path(os.path.abspath(path)).relative_to(root / DATASETS / run_id)
    except ValueError:
        raise ValueError(f"a run publishes a directory under {root / DATASETS / run_id}, not {path}") from None
    uri = PurePosixPath(DATASETS, run_id, *relative.parts).as_posix()
    check_uri(uri, run_id)
    return uri


def check_uri(uri: Any, run_id: str) -> str | None:
    """Why ``uri`` is not ``datasets/<run_id>[/<name>...]`` (a relative path inside the workdir), or None."""
    if not isinstance(uri, str) or "\\" in uri or "\0" in uri or uri.startswith("/"):
        return "uri must be a relative POSIX path"
    parts = uri.split("/")
    if not all(_PART.fullmatch(p) and p not in (".", "..") for p in parts):
        return f"uri {uri!r} has an empty, '.', '..' or odd component"
    if parts[:2] != [DATASETS, run_id]:
        return f"uri {uri!r} is not inside {DATASETS}/{run_id}, the directory of the run that logged it"
    return None


def write_pointer(directory: Path, *, name: str, run_id: str, uri: str, sha256: str, source: Path,
                  profile: Mapping[str, Any] | None = None) -> Path:
    """Fill ``directory`` (the artifact ``<name>/`` to log) with the manifest copy and the location record."""
    if not _PART.fullmatch(name):
        raise ValueError(f"a published directory's name is one path component of letters, digits, _ . -, not {name!r}")
    directory.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source / MANIFEST, directory / MANIFEST)
    if sha256_file(directory / MANIFEST) != sha256:
        raise PublishedCorrupt(source / MANIFEST, "changed while it was being published; log it again")
    record = {"format": FORMAT, "version": VERSION, "name": name, "run_id": run_id, "uri": uri,
              "sha256": sha256, "profile": dict(profile or {})}
    (directory / LOCATION).write_text(json.dumps(record, indent=1))
    return directory


@contextlib.contextmanager
def staged_pointer(workdir: Path, path: Path, run_id: str, name: str,
                   profile: Mapping[str, Any] | None) -> Iterator[tuple[Path, str, str]]:
    """(pointer directory to log as artifact ``name``, the data's relative URI, its manifest's sha256) for
    publishing ``path``; the directory lives until the block ends."""
    uri = relative_uri(workdir, path, run_id)
    sha = sha256_file(path / MANIFEST)
    with tempfile.TemporaryDirectory(prefix="gcpi-publish-") as tmp:
        yield write_pointer(Path(tmp) / name, name=name, run_id=run_id, uri=uri, sha256=sha, source=path,
                            profile=profile), uri, sha


def is_legacy(directory: Path) -> bool:
    """Whether ``directory`` holds a location record of gcpi before version 2 (an absolute ``path``)."""
    location = Path(directory) / LOCATION
    if not location.is_file() or location.stat().st_size > _MAX_BYTES:
        return False
    try:
        record = json.loads(location.read_bytes())
    except ValueError:
        return False
    return isinstance(record, dict) and "format" not in record and "path" in record


def read_location(directory: Path, run_id: str | None = None) -> dict[str, Any] | None:
    """The checked version-2 location record in ``directory`` (a downloaded ``<name>/`` artifact), or None
    where there is none or it is a legacy one. ``run_id``: the run the reference named, which it must be of."""
    location = Path(directory) / LOCATION
    if not (location.exists() or location.is_symlink()) or is_legacy(directory):
        return None
    try:
        if location.stat().st_size > _MAX_BYTES:
            raise LocationRefused(location, f"is larger than {_MAX_BYTES} bytes")
        record = json.loads(location.read_bytes())
    except (OSError, ValueError) as err:
        raise LocationRefused(location, f"is not a readable JSON record ({err})") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise LocationRefused(location, f"is not a {FORMAT} record")
    if record.get("version") != VERSION:
        raise LocationRefused(location, f"has version {record.get('version')!r}; this gcpi reads version {VERSION}")
    owner = record.get("run_id")
    if not isinstance(owner, str) or not _RUN_ID.fullmatch(owner):
        raise LocationRefused(location, "run_id must be a run id")
    if run_id is not None and owner != run_id:
        raise LocationRefused(location, f"names run {owner!r}, but it is an artifact of run {run_id!r}")
    if problem := check_uri(record.get("uri"), owner):
        raise LocationRefused(location, f"{problem}: refused (a record may only name its own run's data)")
    if not isinstance(record.get("sha256"), str) or not _HEX64.fullmatch(record["sha256"]):
        raise LocationRefused(location, "sha256 must be the 64 hex digits of the data's manifest.json")
    if not isinstance(record.get("name"), str) or not isinstance(record.get("profile", {}), dict):
        raise LocationRefused(location, "name must be a string and profile an object")
    copy = Path(directory) / MANIFEST
    if not copy.is_file() or sha256_file(copy) != record["sha256"]:
        raise LocationRefused(copy, f"is not the manifest whose sha256 {location} records")
    return record


def local_copy(workdir: Path, record: Mapping[str, Any]) -> Path | None:
    """``<workdir>/<uri>``, else ``<workdir>/cache/<uri>``, whichever's manifest hashes to the record's
    sha256; None if neither does."""
    for directory in (Path(workdir) / record["uri"], Path(workdir) / CACHE / record["uri"]):
        manifest = directory / MANIFEST
        if manifest.is_file() and sha256_file(manifest) == record["sha256"]:
            return directory
    return None


def mismatch(workdir: Path, record: Mapping[str, Any]) -> PublishedCorrupt | FileNotFoundError:
    """The error for a record whose data is not in the workdir (and no storage could supply it)."""
    manifest = Path(workdir) / record["uri"] / MANIFEST
    if manifest.is_file():
        return PublishedCorrupt(manifest, f"has sha256 {sha256_file(manifest)}, but run {record['run_id']} "
                                          f"published {record['sha256']}: the data changed since; not used")
    return FileNotFoundError(f"run {record['run_id']}'s {record['name']} is not at {manifest.parent}")
