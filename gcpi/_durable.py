"""What the checkpoint, dataset and artifact files share: an fsync of a directory, a file's sha256, the
check of a file against its manifest entry, and the error of a damaged file (one line naming it)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any


class FileCorrupt(ValueError):
    """A file is present but incomplete, damaged or not what it should be; ``path`` names it."""

    kind = "file"  # what the message calls it: "checkpoint file", "dataset file"

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path, self.problem = Path(path), problem
        super().__init__(f"{self.kind} {path}: {problem}")

    def __reduce__(self) -> tuple[Any, ...]:  # picklable (Ray ships exceptions between processes)
        return type(self), (self.path, self.problem)


def fsync_dir(path: Path) -> None:
    """Make the entries of directory ``path`` (files created, renamed into it) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sha256_file(path: Path) -> str:
    """The hex sha256 of a file, read in 4 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def check_file(path: Path, size: int, sha256: str, error: type[FileCorrupt]) -> None:
    """``path`` exists with the ``size`` and ``sha256`` its manifest recorded, else ``error`` naming it."""
    if not path.is_file():
        raise error(path, "is missing")
    actual = path.stat().st_size
    if actual != size:
        raise error(path, f"holds {actual} bytes, the manifest says {size} (torn write?)")
    if sha256_file(path) != sha256:
        raise error(path, "checksum mismatch: the file changed after it was saved")
