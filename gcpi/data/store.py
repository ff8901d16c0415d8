"""The transition dataset store: append-only shards of whole episodes, memory-mapped for reading.

Layout of a dataset directory::

    manifest.json              schema, dims, counts, per-shard sha256, env spec, creating run
    shard_000000/              one sealed shard: a raw little-endian file per field + meta.json
        obs.bin action.bin next_obs.bin reward.bin episode.bin step.bin
        terminated.bin truncated.bin escaped.bin flipped.bin episodes.npy meta.json
    shard_000001.partial/      the shard being written (never read; dropped after a crash), with a
        progress                 16-byte (rows, episodes) record that counts what a crash loses

Rules that make it crash-safe and cheap:

* Episodes are written whole and contiguously (a writer keeps each env's running episode in memory
  and appends it when it ends), so an episode never spans shards and ``(s_t, s_{t+k})`` is an index
  offset.
* A shard is sealed atomically: its files are flushed and fsynced, ``meta.json`` (counts, sha256 of
  every file) is written last, then the directory is renamed from ``.partial`` and the manifest is
  replaced (temp file + rename). A sealed shard is self-describing, so a crash between the rename and
  the manifest update loses nothing.
* Reading memory-maps every field (``np.memmap``): 100M transitions (~26 GB) never enter the heap.
  x, y are ``obs[..., :2]`` in the mazes; they are read from ``obs``, not stored twice.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

log = logging.getLogger(__name__)

FORMAT = "gcpi-dataset"
VERSION = 1
MANIFEST = "manifest.json"
_PARTIAL = ".partial"


def schema(obs_dim: int, act_dim: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Field name -> (numpy dtype, per-row shape) of a dataset's rows."""
    return {
        "obs": ("float32", (obs_dim,)),
        "action": ("float32", (act_dim,)),
        "next_obs": ("float32", (obs_dim,)),
        "reward": ("float32", ()),
        "episode": ("int64", ()),
        "step": ("int32", ()),
        "terminated": ("bool", ()),
        "truncated": ("bool", ()),
        "escaped": ("bool", ()),
        "flipped": ("bool", ()),
    }


# Fields a writer fills in itself; the rest must come with every transition (flags default to False).
_DERIVED = ("episode", "step")
_OPTIONAL_FLAGS = ("escaped", "flipped", "terminated", "truncated")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _shard_name(index: int) -> str:
    return f"shard_{index:06d}"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def _recorded_rows(progress: Path) -> int:
    """The rows a torn shard's progress record counts; 0 where the record is missing or incomplete (a
    kill or power loss between creating the file and writing its first 16-byte record)."""
    record = progress.read_bytes() if progress.exists() else b""
    return int(np.frombuffer(record[:8], "<i8")[0]) if len(record) >= 16 else 0


@dataclass
class Recovery:
    """What reopening a dataset after a crash found: the torn shard it dropped and what was lost."""

    dropped_shard: str | None = None
    lost_transitions: int = 0
    adopted_shards: list[str] = field(default_factory=list)
    rolled_back_shards: list[str] = field(default_factory=list)
    rolled_back_transitions: int = 0

    def __str__(self) -> str:
        if self.dropped_shard is None and not self.adopted_shards and not self.rolled_back_shards:
            return "clean"
        parts = []
        if self.dropped_shard:
            parts.append(f"dropped torn shard {self.dropped_shard} ({self.lost_transitions} transitions lost)")
        if self.adopted_shards:
            parts.append(f"adopted sealed shards missing from the manifest: {', '.join(self.adopted_shards)}")
        if self.rolled_back_shards:
            parts.append(f"rolled back {len(self.rolled_back_shards)} shard(s) written after the checkpoint "
                         f"({self.rolled_back_transitions} transitions, to be collected again)")
        return "; ".join(parts)


class _ShardFiles:
    """The open files of the shard being written, with running sha256 digests."""

    def __init__(self, directory: Path, fields: Mapping[str, tuple[str, tuple[int, ...]]]) -> None:
        directory.mkdir(parents=True)
        self.directory = directory
        self.fields = fields
        # open until the shard is sealed (``seal`` closes them)
        self.files = {k: open(directory / f"{k}.bin", "wb", buffering=1 << 20) for k in fields}  # noqa: SIM115
        self.hashes = {k: hashlib.sha256() for k in fields}
        self.count = 0
        self.episode_lengths: list[int] = []
        # A 16-byte progress record (rows, episodes) rewritten after every episode: after a crash it
        # tells how many transitions the torn shard held, even though its buffered files are torn.
        self._progress = os.open(directory / "progress", os.O_CREAT | os.O_WRONLY, 0o644)

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        n = len(rows["episode"])
        for k, (dtype, shape) in self.fields.items():
            data = np.ascontiguousarray(rows[k], dtype=np.dtype(dtype).newbyteorder("<"))
            if data.shape != (n, *shape):
                raise ValueError(f"field {k!r}: expected shape {(n, *shape)}, got {data.shape}")
            buf = memoryview(data).cast("B")
            self.files[k].write(buf)
            self.hashes[k].update(buf)
        self.count += n
        self.episode_lengths.append(n)
        os.pwrite(self._progress, np.array([self.count, len(self.episode_lengths)], "<i8").tobytes(), 0)

    def seal(self, first_episode: int) -> dict[str, Any]:
        """Flush, fsync and describe the shard; returns its meta (also written as meta.json)."""
        for f in self.files.values():
            f.flush()
            os.fsync(f.fileno())
            f.close()
        os.close(self._progress)
        os.unlink(self.directory / "progress")
        lengths = np.asarray(self.episode_lengths, dtype=np.int64)
        np.save(self.directory / "episodes.npy", lengths, allow_pickle=False)
        meta = {
            "count": self.count,
            "first_episode": first_episode,
            "n_episodes": len(lengths),
            "sha256": {**{k: h.hexdigest() for k, h in self.hashes.items()},
                       "episodes.npy": _sha256(self.directory / "episodes.npy")},
        }
        _write_json_atomic(self.directory / "meta.json", meta)
        return meta


def _stack(rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


class DatasetWriter:
    """Appends transitions of one or more envs to a dataset, sealing a shard every ``shard_size`` rows.

    ``add`` takes one row per env (the vector env's step); each env's running episode is kept in
    memory and written when it terminates or is truncated. ``close`` writes unfinished episodes too,
    marked truncated at their last step.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        obs_dim: int,
        act_dim: int,
        *,
        shard_size: int = 1_000_000,
        env_spec: Mapping[str, Any] | None = None,
        run: Mapping[str, Any] | None = None,
    ) -> None:
        self.root = Path(root)
        if (self.root / MANIFEST).exists() or any(self.root.glob("shard_*")):
            raise FileExistsError(f"{self.root} already holds a dataset; reopen it with DatasetWriter.open()")
        if shard_size < 1:
            raise ValueError("shard_size must be positive")
        self.root.mkdir(parents=True, exist_ok=True)
        self.manifest: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "obs_dim": int(obs_dim),
            "act_dim": int(act_dim),
            "schema": {k: [d, list(s)] for k, (d, s) in schema(obs_dim, act_dim).items()},
            "shard_size": int(shard_size),
            "n_transitions": 0,
            "n_episodes": 0,
            "shards": [],
            "env": dict(env_spec or {}),
            "run": dict(run or {}),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self.recovery = Recovery()
        self._init_state()
        self._write_manifest()

    def _init_state(self) -> None:
        self.fields = {k: (d, tuple(s)) for k, (d, s) in self.manifest["schema"].items()}
        self.shard_size = self.manifest["shard_size"]
        self._next_episode = self.manifest["n_episodes"]
        self._current: _ShardFiles | None = None
        self._current_first_episode = self._next_episode
        self._running: dict[int, list[dict[str, np.ndarray]]] = {}

    @classmethod
    def open(cls, root: str | os.PathLike, keep_shards: int | None = None) -> DatasetWriter:
        """Reopen a dataset for appending: keeps every sealed shard, drops a torn one (see ``.recovery``).

        ``keep_shards`` rolls the dataset back to its first ``keep_shards`` sealed shards (the position a
        checkpoint recorded, see :meth:`position`): the shards sealed after it are deleted, since the
        resumed run takes those steps again (no duplicates).
        """
        self = cls.__new__(cls)
        self.root = Path(root)
        manifest_path = self.root / MANIFEST
        if not manifest_path.exists():
            raise FileNotFoundError(f"no dataset at {self.root} (missing {MANIFEST})")
        self.manifest = json.loads(manifest_path.read_text())
        self.recovery = Recovery()
        listed = {s["name"] for s in self.manifest["shards"]}
        for partial in sorted(self.root.glob(f"shard_*{_PARTIAL}")):
            lost = _recorded_rows(partial / "progress")
            self.recovery = Recovery(partial.name.removesuffix(_PARTIAL), lost, self.recovery.adopted_shards)
            shutil.rmtree(partial)
        for shard in sorted(p for p in self.root.glob("shard_*") if p.is_dir() and p.name not in listed):
            meta_path = shard / "meta.json"
            if not meta_path.exists():  # renamed without meta cannot happen; treat as torn
                shutil.rmtree(shard)
                continue
            self._register(shard.name, json.loads(meta_path.read_text()))
            self.recovery.adopted_shards.append(shard.name)
        if keep_shards is not None:
            self._roll_back(keep_shards)
        self._init_state()
        self._write_manifest()
        if self.recovery.dropped_shard or self.recovery.adopted_shards or self.recovery.rolled_back_shards:
            log.warning("reopened dataset %s after a crash: %s", self.root, self.recovery)
        return self

    def _roll_back(self, keep_shards: int) -> None:
        shards = self.manifest["shards"]
        if keep_shards > len(shards):
            raise ValueError(f"{self.root} has {len(shards)} sealed shards, fewer than the {keep_shards} to keep: "
                             "the dataset is older than the checkpoint that refers to it")
        for shard in shards[keep_shards:]:
            self.manifest["n_transitions"] -= shard["count"]
            self.manifest["n_episodes"] -= shard["n_episodes"]
            self.recovery.rolled_back_shards.append(shard["name"])
            self.recovery.rolled_back_transitions += shard["count"]
        self.manifest["shards"] = shards[:keep_shards]
        self._write_manifest()  # first forget the shards, then delete them: a crash in between is harmless
        for name in self.recovery.rolled_back_shards:
            shutil.rmtree(self.root / name)

    def position(self) -> dict[str, int]:
        """Where the sealed data ends: what a checkpoint records to reopen with ``open(keep_shards=...)``."""
        return {"shards": len(self.manifest["shards"]), "transitions": self.manifest["n_transitions"],
                "episodes": self.manifest["n_episodes"]}

    def running_episodes(self) -> dict[int, dict[str, np.ndarray]]:
        """Each env's unfinished episode so far (env index -> field -> stacked rows), e.g. for a checkpoint."""
        return {i: _stack(rows) for i, rows in self._running.items() if rows}

    # -- appending ----------------------------------------------------------------------------------
    def add(self, transitions: Mapping[str, np.ndarray]) -> None:
        """Append one step of N envs: arrays with a leading axis N (row i belongs to env i)."""
        n = len(transitions["obs"])
        done = np.logical_or(transitions["terminated"], transitions["truncated"])
        for i in range(n):
            row = {k: np.asarray(transitions[k][i]) for k in self.fields if k not in _DERIVED and k in transitions}
            self._running.setdefault(i, []).append(row)
            if done[i]:
                self._commit_running(i)

    def add_episode(self, episode: Mapping[str, np.ndarray]) -> int:
        """Append one whole episode (arrays of equal length L); returns its episode id."""
        length = len(episode["obs"])
        if length == 0:
            raise ValueError("an episode needs at least one transition")
        rows = {}
        for k, (dtype, shape) in self.fields.items():
            if k == "episode":
                rows[k] = np.full(length, self._next_episode, np.int64)
            elif k == "step":
                rows[k] = np.arange(length, dtype=np.int32)
            elif k in episode:
                rows[k] = np.asarray(episode[k], dtype)
            elif k in _OPTIONAL_FLAGS or k == "reward":
                rows[k] = np.zeros((length, *shape), dtype)
            else:
                raise KeyError(f"episode is missing field {k!r}")
        if self._current is None:
            self._current = _ShardFiles(self.root / (_shard_name(len(self.manifest["shards"])) + _PARTIAL), self.fields)
            self._current_first_episode = self._next_episode
        self._current.append(rows)
        episode_id = self._next_episode
        self._next_episode += 1
        if self._current.count >= self.shard_size:
            self._seal()
        return episode_id

    def _commit_running(self, env_index: int) -> None:
        rows = self._running.pop(env_index, [])
        if rows:
            self.add_episode(_stack(rows))

    def _seal(self) -> None:
        shard, self._current = self._current, None
        if shard is None or shard.count == 0:
            return
        meta = shard.seal(self._current_first_episode)
        final = self.root / shard.directory.name.removesuffix(_PARTIAL)
        os.replace(shard.directory, final)
        _fsync_dir(self.root)
        self._register(final.name, meta)
        self._write_manifest()

    def _register(self, name: str, meta: Mapping[str, Any]) -> None:
        self.manifest["shards"].append({"name": name, **meta})
        self.manifest["n_transitions"] += meta["count"]
        self.manifest["n_episodes"] += meta["n_episodes"]

    def _write_manifest(self) -> None:
        self.manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _write_json_atomic(self.root / MANIFEST, self.manifest)

    def flush(self) -> None:
        """Seal the current shard now, even if short (unfinished episodes stay in memory)."""
        self._seal()

    def close(self) -> None:
        """Write every unfinished episode, its last step marked truncated (the data stops there), and seal."""
        for i in sorted(self._running):
            if self._running[i]:
                self._running[i][-1]["truncated"] = np.asarray(True)
            self._commit_running(i)
        self._seal()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def n_transitions(self) -> int:
        """Transitions in sealed shards plus the shard being written (not the running episodes)."""
        return self.manifest["n_transitions"] + (self._current.count if self._current else 0)

    @property
    def n_running(self) -> int:
        """Transitions held in unfinished episodes (written when they end, or by ``close``)."""
        return sum(len(rows) for rows in self._running.values())


LOCATION = "location.json"
"""Beside a logged copy of the manifest: where the data itself lives (``{"path": ..., "run_id": ...}``)."""


def dataset_location(path: str | os.PathLike) -> Path:
    """The dataset directory ``path`` stands for: itself, or the one its ``location.json`` names.

    A run's ``dataset/`` artifact (what ``ctx.resolve("run:<id>/dataset")`` downloads) holds the
    manifest and ``location.json``; the shards stay where the explorer wrote them.
    """
    path = Path(path)
    if (path / LOCATION).exists():
        return Path(json.loads((path / LOCATION).read_text())["path"])
    return path


class Dataset:
    """A read-only, memory-mapped view of a dataset's sealed shards, with vectorised samplers.

    ``root`` is a dataset directory or a directory with a ``location.json`` (a run's ``dataset/`` artifact).
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = dataset_location(root)
        path = self.root / MANIFEST
        if not path.exists():
            raise FileNotFoundError(f"no dataset at {self.root} (missing {MANIFEST})")
        self.manifest = json.loads(path.read_text())
        if self.manifest.get("format") != FORMAT:
            raise ValueError(f"{path} is not a {FORMAT} manifest")
        self.fields = {k: (np.dtype(d).newbyteorder("<"), tuple(s)) for k, (d, s) in self.manifest["schema"].items()}
        self.obs_dim, self.act_dim = self.manifest["obs_dim"], self.manifest["act_dim"]
        self._maps: list[dict[str, np.memmap]] = []
        counts, lengths = [], []
        for shard in self.manifest["shards"]:
            directory = self.root / shard["name"]
            count = shard["count"]
            self._maps.append({
                k: np.memmap(directory / f"{k}.bin", dtype=dtype, mode="r", shape=(count, *shape))
                for k, (dtype, shape) in self.fields.items()
            })
            counts.append(count)
            lengths.append(np.load(directory / "episodes.npy", allow_pickle=False))
        self.shard_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.episode_lengths = np.concatenate(lengths) if lengths else np.zeros(0, np.int64)
        self.episode_starts = np.concatenate([[0], np.cumsum(self.episode_lengths)[:-1]]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.shard_offsets[-1])

    @property
    def n_episodes(self) -> int:
        return len(self.episode_lengths)

    # -- gathering ----------------------------------------------------------------------------------
    def gather(self, name: str, index: np.ndarray) -> np.ndarray:
        """Rows ``index`` (global, any order) of one field, copied out of the memory maps."""
        index = np.asarray(index, dtype=np.int64)
        if index.size and (index.min() < 0 or index.max() >= len(self)):
            raise IndexError(f"index out of range for a dataset of {len(self)} transitions")
        dtype, shape = self.fields[name]
        out = np.empty((len(index), *shape), dtype)
        shard = np.searchsorted(self.shard_offsets, index, side="right") - 1
        for s in np.unique(shard):  # a loop over shards, never over rows
            rows = shard == s
            out[rows] = self._maps[s][name][index[rows] - self.shard_offsets[s]]
        return out

    def xy(self, index: np.ndarray) -> np.ndarray:
        """x, y of the states at ``index`` (the mazes' first two observation dimensions)."""
        return self.gather("obs", index)[:, :2]

    def episode_of(self, index: np.ndarray) -> np.ndarray:
        """Position (0..n_episodes-1) of the episode holding each global row index."""
        return np.searchsorted(self.episode_starts, np.asarray(index, np.int64), side="right") - 1

    # -- samplers -----------------------------------------------------------------------------------
    def sample_transitions(self, rng: np.random.Generator, batch_size: int,
                           fields: tuple[str, ...] = ("obs", "action", "next_obs")) -> dict[str, np.ndarray]:
        """A uniform batch of transitions (s, a, s') (with replacement)."""
        index = rng.integers(0, len(self), size=batch_size)
        return {k: self.gather(k, index) for k in fields}

    def sample_pairs(self, rng: np.random.Generator, batch_size: int, max_k: int) -> dict[str, np.ndarray]:
        """Positive pairs (s_t, s_{t+k}) from one episode, k uniform in 1..min(max_k, steps left).

        ``s_{t+k}`` is ``next_obs`` of row ``t + k - 1``, so the episode's last state counts too.
        """
        if max_k < 1:
            raise ValueError("max_k must be >= 1")
        index = rng.integers(0, len(self), size=batch_size)
        episode = self.episode_of(index)
        left = self.episode_starts[episode] + self.episode_lengths[episode] - index  # states after s_t
        k = 1 + np.floor(rng.random(batch_size) * np.minimum(left, max_k)).astype(np.int64)
        return {
            "anchor": self.gather("obs", index),
            "positive": self.gather("next_obs", index + k - 1),
            "k": k,
            "episode": episode,
        }

    def sample_states(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """States drawn uniformly from the dataset, e.g. as training goals."""
        return self.gather("obs", rng.integers(0, len(self), size=batch_size))

    def episode(self, position: int) -> dict[str, np.ndarray]:
        """One whole episode as memory-mapped slices (no copy)."""
        start, length = int(self.episode_starts[position]), int(self.episode_lengths[position])
        s = int(np.searchsorted(self.shard_offsets, start, side="right") - 1)
        local = start - int(self.shard_offsets[s])
        return {k: m[local : local + length] for k, m in self._maps[s].items()}

    def sample_episodes(self, rng: np.random.Generator, n: int) -> Iterator[dict[str, np.ndarray]]:
        """``n`` whole episodes drawn uniformly (with replacement)."""
        for position in rng.integers(0, self.n_episodes, size=n):
            yield self.episode(int(position))

    def verify(self) -> None:
        """Re-hash every shard file against the manifest; raises ValueError on the first mismatch."""
        for shard in self.manifest["shards"]:
            for name, digest in shard["sha256"].items():
                path = self.root / shard["name"] / (name if name.endswith(".npy") else f"{name}.bin")
                if _sha256(path) != digest:
                    raise ValueError(f"checksum mismatch in {path}")
