"""One owner at a time: an OS lock on a file, held for as long as a process owns a dataset, run or sweep.

The lock is ``flock(LOCK_EX | LOCK_NB)`` on ``<path>``: the kernel releases it when its owner exits,
however it exits (SIGKILL, a crash, power loss), so crash recovery never has to break a stale lock;
a second owner (another process, or a second open in the same one) is refused at once, and the
refusal names the holder (pid, host, since when) as the holder wrote it into the file.
``flock`` locks are local to one machine's kernel (and to NFSv4 clients that map them): two hosts
sharing a workdir over a filesystem without lock support are not kept apart.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Self


class OwnedError(RuntimeError):
    """What a process wanted to own is owned by another; ``holder`` is what the owner recorded."""

    def __init__(self, what: str, path: Path, holder: dict[str, object]) -> None:
        self.what, self.path, self.holder = what, path, holder
        if holder.get("pid"):
            by = f"pid {holder['pid']} on {holder.get('host', '?')} since {holder.get('since', '?')}"
        else:
            by = "another process (it has not recorded itself yet)"
        super().__init__(f"{what} is in use by {by} (lock {path}); wait for it to end, or stop it")


class Ownership:
    """An exclusive lock on ``path`` for ``what`` (a phrase for messages: "dataset /x"); release it with
    :meth:`release` or a ``with`` block. Raises :class:`OwnedError` if another owner holds it."""

    _fd: int | None = None  # set once the lock is held (``__del__`` may run after a refused __init__)

    def __init__(self, path: str | os.PathLike, what: str) -> None:
        self.path, self.what = Path(path), what
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Not inherited across exec (PEP 446); a child forked without exec shares the lock (gcpi forks none).
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise OwnedError(what, self.path, holder) from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        self.holder = {"pid": os.getpid(), "host": socket.gethostname(),
                       "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "what": what}
        record = json.dumps(self.holder).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, record, 0)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give the lock up (the file stays: unlinking it would let a third owner lock a new inode
        while a second still waits on the old one)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            os.close(fd)  # closing the last descriptor releases the flock

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:  # an owner dropped without release() must not keep its lock
        self.release()


def _read_holder(fd: int) -> dict[str, object]:
    """The holder's record, {} while it is being written (or unreadable)."""
    try:
        data = os.pread(fd, 4096, 0)
        holder = json.loads(data) if data else {}
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}
