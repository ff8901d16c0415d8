"""Checkpoint files: a nested dict of arrays and numbers as msgpack + ``.npy``, never pickle.

A checkpoint is a directory: ``state.msgpack`` holds the tree (flax's msgpack encoding: dicts, numbers,
strings, small arrays), every array larger than ``NPY_MIN_BYTES`` lives in ``arrays/<n>.npy`` (the tree
keeps a ``{"__npy__": n}`` stub in its place) and ``manifest.json`` lists every file with its size and
sha256. Loading uses ``allow_pickle=False`` and msgpack's plain types only, so a checkpoint from an
untrusted path cannot execute code.

Saving writes into a temporary sibling, fsyncs every file and both directories, renames the previous
checkpoint to ``<name>.old``, renames the new one into place and fsyncs the parent directory: once
:func:`save` returns the checkpoint survives a power loss, and a crash at any point leaves the new or
the previous checkpoint complete. :func:`load` and :func:`exists` choose by content: the checkpoint
whose manifest parses and whose every file matches its size and hash, else its complete ``.old`` twin
(with a warning), else :class:`CheckpointCorrupt` naming the file that is wrong. Checkpoints written
before manifests existed (no ``manifest.json``) are refused with a message saying so: start the run
again, or load them with an older gcpi.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import flax.serialization
import jax
import numpy as np

from gcpi._durable import FileCorrupt, check_file, fsync_dir, sha256_file

log = logging.getLogger(__name__)

NPY_MIN_BYTES = 1 << 20
MANIFEST = "manifest.json"
FORMAT = "gcpi-checkpoint"
VERSION = 1
_STUB = "__npy__"
_FILE_NAME = re.compile(r"state\.msgpack|arrays/\d{1,9}\.npy")
_MAX_MANIFEST_BYTES = 16 << 20


class CheckpointCorrupt(FileCorrupt):
    """A checkpoint is present but incomplete, damaged or of an older format; ``path`` is the file at fault."""

    kind = "checkpoint file"


def _write_synced(path: Path, write: Callable[[IO[bytes]], object]) -> dict[str, Any]:
    """Write ``path`` with ``write(file)``, fsync it; returns its manifest entry (size, sha256)."""
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    return {"size": path.stat().st_size, "sha256": sha256_file(path)}


def _split(state: Mapping[str, Any]) -> tuple[Any, list[np.ndarray]]:
    """The msgpack tree of ``state`` and the large arrays its stubs refer to."""
    arrays: list[np.ndarray] = []

    def split(node: Any) -> Any:
        if isinstance(node, Mapping):
            return {str(k): split(v) for k, v in node.items()}
        if isinstance(node, (np.ndarray, jax.Array)):
            value = np.asarray(node)
            if value.nbytes >= NPY_MIN_BYTES:
                arrays.append(value)
                return {_STUB: len(arrays) - 1}
            return value
        if isinstance(node, (bool, int, float, str)) or node is None:
            return node
        if isinstance(node, np.generic):
            return node.item()
        raise TypeError(f"cannot checkpoint a {type(node).__name__}; use arrays, numbers, strings and dicts")

    return split(state), arrays


def _twin(directory: Path, suffix: str) -> Path:
    return directory.with_name(directory.name + suffix)


def save(directory: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` as a checkpoint directory (replacing one that exists), durably; returns its path."""
    final = Path(directory)
    tree, arrays = _split(state)  # before touching the disk: an unsupported leaf leaves everything as it was
    tmp, old = _twin(final, ".tmp"), _twin(final, ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "arrays").mkdir(parents=True)
    files = {}
    for i, value in enumerate(arrays):
        files[f"arrays/{i}.npy"] = _write_synced(tmp / "arrays" / f"{i}.npy",
                                                 lambda f, v=value: np.save(f, v, allow_pickle=False))
    packed = flax.serialization.msgpack_serialize(tree)
    files["state.msgpack"] = _write_synced(tmp / "state.msgpack", lambda f: f.write(packed))
    manifest = json.dumps({"format": FORMAT, "version": VERSION, "files": files}, indent=1).encode()
    _write_synced(tmp / MANIFEST, lambda f: f.write(manifest))
    fsync_dir(tmp / "arrays")
    fsync_dir(tmp)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    fsync_dir(final.parent)  # the renames are durable: from here on the new checkpoint survives a power loss
    shutil.rmtree(old, ignore_errors=True)
    return final


def _read_manifest(root: Path) -> dict[str, Any]:
    """The ``files`` table of ``root``'s manifest, checked for shape (not yet against the files)."""
    path = root / MANIFEST
    if not path.is_file():
        if (root / "state.msgpack").exists():
            raise CheckpointCorrupt(path, "is missing: the checkpoint was written by an older gcpi (before "
                                          "checkpoints had manifests) and is refused; start the run again")
        raise CheckpointCorrupt(path, "is missing: the checkpoint is incomplete")
    if path.stat().st_size > _MAX_MANIFEST_BYTES:
        raise CheckpointCorrupt(path, f"is larger than {_MAX_MANIFEST_BYTES} bytes: not a checkpoint manifest")
    try:
        manifest = json.loads(path.read_bytes())
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        raise CheckpointCorrupt(path, "is not valid JSON (truncated or damaged)") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise CheckpointCorrupt(path, f"is not a {FORMAT} version {VERSION} manifest")
    files = manifest.get("files")
    if not isinstance(files, dict) or "state.msgpack" not in files:
        raise CheckpointCorrupt(path, "lists no state.msgpack")
    for name, entry in files.items():
        if not _FILE_NAME.fullmatch(name):
            raise CheckpointCorrupt(path, f"lists {name!r}, which is not a checkpoint file")
        if not (isinstance(entry, dict) and type(entry.get("size")) is int and isinstance(entry.get("sha256"), str)):
            raise CheckpointCorrupt(path, f"entry {name!r} has no size and sha256")
    return files


def _verify(root: Path) -> dict[str, Any]:
    """Check every file of the checkpoint at ``root`` against its manifest; returns the manifest's files."""
    files = _read_manifest(root)
    for name, entry in files.items():
        check_file(root / name, entry["size"], entry["sha256"], CheckpointCorrupt)
    return files


def _choose(directory: str | os.PathLike) -> tuple[Path, dict[str, Any]]:
    """The complete checkpoint to read (``directory`` or its ``.old`` twin) and its manifest's files."""
    primary = Path(directory)
    errors: list[CheckpointCorrupt] = []
    for candidate in (primary, _twin(primary, ".old")):
        if not candidate.exists():
            continue
        try:
            files = _verify(candidate)
        except CheckpointCorrupt as err:
            errors.append(err)
            continue
        if candidate != primary:
            why = f"{errors[0]}" if errors else "a save was interrupted between its renames"
            log.warning("checkpoint %s: %s; loading the previous checkpoint %s", primary, why, candidate)
        return candidate, files
    if not errors:
        raise FileNotFoundError(f"no checkpoint at {directory}")
    if len(errors) == 2:
        raise CheckpointCorrupt(errors[0].path, f"{errors[0].problem}; the previous checkpoint is damaged too "
                                                f"({errors[1].path}: {errors[1].problem})")
    raise errors[0]


def load(directory: str | os.PathLike) -> dict[str, Any]:
    """Read the checkpoint at ``directory`` (or its complete ``.old`` twin); raises :class:`CheckpointCorrupt`
    if neither is complete, FileNotFoundError if there is none."""
    root, files = _choose(directory)
    try:
        tree = flax.serialization.msgpack_restore((root / "state.msgpack").read_bytes())
    except Exception as err:  # noqa: BLE001 - msgpack raises many kinds; the hash matched a damaged file
        raise CheckpointCorrupt(root / "state.msgpack", f"cannot be decoded: {err}") from None

    def join(node: Any) -> Any:
        if isinstance(node, dict):
            if set(node) == {_STUB}:
                return _load_array(root, files, node[_STUB])
            return {k: join(v) for k, v in node.items()}
        return node

    return join(tree)


def _load_array(root: Path, files: Mapping[str, Any], index: Any) -> np.ndarray:
    name = f"arrays/{index}.npy" if type(index) is int else None
    if name not in files:
        raise CheckpointCorrupt(root / "state.msgpack", f"refers to array {index!r}, which the manifest does not list")
    try:
        return np.load(root / name, allow_pickle=False)
    except (ValueError, EOFError, OSError) as err:
        raise CheckpointCorrupt(root / name, f"is not a plain .npy array: {err}") from None


def exists(directory: str | os.PathLike) -> bool:
    """True if ``directory`` (or its ``.old`` twin) holds a complete checkpoint, False if neither exists;
    raises :class:`CheckpointCorrupt` if one exists but none is complete (never mistaken for "none")."""
    try:
        _choose(directory)
    except FileNotFoundError:
        return False
    return True
