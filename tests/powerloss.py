"""Fault injection for tests: a power loss that drops whatever was not fsynced.

:class:`PowerLoss` watches a directory tree while an action runs. It records what ``os.fsync`` made
durable (a file's content, a directory's entries: inode numbers, resolved through ``/proc/self/fd``),
can cut the power before the n-th durability-relevant call (``os.fsync``, ``os.rename``, ``os.replace``)
and then rewrites the tree as the disk would hold it after the power came back:

* every regular file holds what it held at its last fsync, or nothing (ext4 delayed allocation's
  zero-length file) if it was never fsynced while watched;
* ``keep_metadata=True``: the directory entries are as they are now (the journal committed every
  rename and create, but no data: the ext4 delalloc case); ``keep_metadata=False``: each directory
  holds the entries of its last fsync (renames, creates and deletes since then are undone).

Everything under the root when watching starts counts as durable. The watcher keeps a descriptor on
every inode it has recorded, so the kernel cannot reuse an inode number while the test runs.
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self


class PowerCut(BaseException):  # a BaseException: no `except Exception` of the code under test stops it
    """Raised in place of the n-th watched call: the power went off there."""


@dataclass
class PowerLoss:
    """Watches ``root``; ``crash_at`` cuts the power before that watched call (0-based), None never.
    ``honour_fsync=False`` makes fsync a no-op that records nothing (code that never fsyncs)."""

    root: Path
    crash_at: int | None = None
    honour_fsync: bool = True
    calls: list[tuple[str, str]] = field(default_factory=list)  # (what, path) of every watched call
    _files: dict[int, bytes] = field(default_factory=dict)  # inode -> durable content
    _dirs: dict[int, dict[str, int]] = field(default_factory=dict)  # inode -> durable entries
    _held: dict[int, int] = field(default_factory=dict)  # inode -> fd keeping it alive
    _saved: dict[str, Callable[..., Any]] = field(default_factory=dict)

    # -- watching -----------------------------------------------------------------------------------
    def __enter__(self) -> Self:
        self.root = Path(self.root).resolve()
        for directory, _, names in os.walk(self.root):
            self._record_dir(Path(directory))
            for name in names:
                self._record_file(Path(directory) / name)
        self._saved = {"fsync": os.fsync, "rename": os.rename, "replace": os.replace}
        os.fsync, os.rename, os.replace = self._fsync, self._renamer("rename"), self._renamer("replace")
        return self

    def __exit__(self, *exc: object) -> bool:
        for name, fn in self._saved.items():
            setattr(os, name, fn)
        self._saved = {}
        return exc[0] is PowerCut  # the power cut ends the action, nothing else is swallowed

    def _tick(self, what: str, path: str) -> None:
        if self.crash_at is not None and len(self.calls) >= self.crash_at:
            raise PowerCut(f"before {what} {path}")
        self.calls.append((what, path))

    def _fsync(self, fd: int) -> None:
        path = os.readlink(f"/proc/self/fd/{fd}").removesuffix(" (deleted)")
        if not path.startswith(str(self.root)):
            return self._saved["fsync"](fd)
        self._tick("fsync", path)
        if not self.honour_fsync:
            return None
        self._saved["fsync"](fd)
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            self._record_dir(Path(f"/proc/self/fd/{fd}"))
        else:
            self._record_file(Path(f"/proc/self/fd/{fd}"))
        return None

    def _renamer(self, what: str) -> Callable[..., None]:
        def call(src: Any, dst: Any, *args: Any, **kwargs: Any) -> None:
            self._tick(what, f"{src} -> {dst}")
            self._saved[what](src, dst, *args, **kwargs)
        return call

    def _hold(self, path: Path, ino: int) -> None:
        if ino not in self._held:
            self._held[ino] = os.open(path, os.O_RDONLY)

    def _record_file(self, path: Path) -> None:
        ino = os.stat(path).st_ino
        self._files[ino] = path.read_bytes()
        self._hold(path, ino)

    def _record_dir(self, path: Path) -> None:
        ino = os.stat(path).st_ino
        entries = {}
        for entry in os.scandir(path):
            entries[entry.name] = entry.inode()
            self._hold(Path(entry.path), entry.inode())
        self._dirs[ino] = entries
        self._hold(path, ino)

    # -- the power loss -------------------------------------------------------------------------------
    def cut(self, keep_metadata: bool) -> None:
        """Rewrite the tree as a power loss leaves it (see the module docstring); ends the watch."""
        self.__exit__(None, None, None)
        tree = self._current(self.root) if keep_metadata else self._durable(os.stat(self.root).st_ino)
        for fd in self._held.values():
            os.close(fd)
        self._held = {}
        for child in self.root.iterdir():
            shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        _write_tree(self.root, tree)

    def _current(self, directory: Path) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for entry in os.scandir(directory):
            if entry.is_dir(follow_symlinks=False):
                out[entry.name] = self._current(Path(entry.path))
            else:
                out[entry.name] = self._files.get(entry.inode(), b"")
        return out

    def _durable(self, ino: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, child in self._dirs.get(ino, {}).items():
            is_dir = child in self._dirs or stat.S_ISDIR(os.fstat(self._held[child]).st_mode)
            out[name] = self._durable(child) if is_dir else self._files.get(child, b"")
        return out


def _write_tree(directory: Path, tree: dict[str, Any]) -> None:
    for name, node in tree.items():
        if isinstance(node, dict):
            (directory / name).mkdir()
            _write_tree(directory / name, node)
        else:
            (directory / name).write_bytes(node)


def tree_digest(root: Path) -> dict[str, bytes]:
    """Relative path -> content of every file under ``root`` (to compare trees)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def crash_points(setup: Callable[[Path], Any], action: Callable[[Any], Any], root: Path) -> int:
    """How many watched calls ``action(setup(root))`` makes (so a test can cut the power before each)."""
    state = setup(root)
    with PowerLoss(root) as watch:
        action(state)
    return len(watch.calls)
