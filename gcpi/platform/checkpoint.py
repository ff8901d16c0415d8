"""Checkpoint files: a nested dict of arrays and numbers as msgpack + ``.npy``, never pickle.

A checkpoint is a directory: ``state.msgpack`` holds the tree (flax's msgpack encoding: dicts, numbers,
strings, small arrays) and every array larger than ``NPY_MIN_BYTES`` lives in ``arrays/<n>.npy``
(the tree keeps a ``{"__npy__": n}`` stub in its place). Loading uses ``allow_pickle=False`` and
msgpack's plain types only, so a checkpoint from an untrusted path cannot execute code. Saving
writes into a temporary sibling and renames it into place, so a crash never leaves half a checkpoint.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

NPY_MIN_BYTES = 1 << 20
_STUB = "__npy__"


def save(directory: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` as a checkpoint directory (replacing one that exists); returns its path."""
    final = Path(directory)
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "arrays").mkdir(parents=True)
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

    try:
        tree = split(state)
    except TypeError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for i, value in enumerate(arrays):
        np.save(tmp / "arrays" / f"{i}.npy", value, allow_pickle=False)
    (tmp / "state.msgpack").write_bytes(flax.serialization.msgpack_serialize(tree))
    old = final.with_name(final.name + ".old")
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _complete(directory: str | os.PathLike) -> Path | None:
    """The checkpoint to read: ``directory``, or its ``.old`` twin if a save died between the two renames."""
    for path in (Path(directory), Path(directory).with_name(Path(directory).name + ".old")):
        if (path / "state.msgpack").is_file():
            return path
    return None


def load(directory: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint directory written by :func:`save`."""
    root = _complete(directory)
    if root is None:
        raise FileNotFoundError(f"no checkpoint at {directory}")
    tree = flax.serialization.msgpack_restore((root / "state.msgpack").read_bytes())

    def join(node: Any) -> Any:
        if isinstance(node, dict):
            if set(node) == {_STUB}:
                return np.load(root / "arrays" / f"{int(node[_STUB])}.npy", allow_pickle=False)
            return {k: join(v) for k, v in node.items()}
        return node

    return join(tree)


def exists(directory: str | os.PathLike) -> bool:
    """True if ``directory`` holds a complete checkpoint."""
    return _complete(directory) is not None
