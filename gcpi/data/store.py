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
* Durability: every shard file (``episodes.npy`` included) is fsynced before ``meta.json`` is written,
  the shard directory before its rename, the dataset directory after it and after every manifest.

Integrity on read. Every manifest, ``meta.json`` and (legacy) ``location.json`` is checked for shape
before use (shard names ``shard_NNNNNN`` only, counts that add up, file sizes that match the counts), and
:class:`Dataset` re-hashes the shards it reads (``verify``: every shard on open by default, or each on
its first touch); any damage is one :class:`DatasetCorrupt` naming the file.

One writer at a time: a :class:`DatasetWriter` holds ``<root>/.lock`` (:mod:`gcpi.ownership`) from
before it inspects the directory until :meth:`DatasetWriter.close`; a second writer is refused with
:class:`~gcpi.ownership.OwnedError` naming the holder. The kernel drops the lock when its process dies
(even by SIGKILL), so the next writer recovers the torn shard as before.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import shutil
import time
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np

from gcpi._durable import FileCorrupt, fsync_dir, sha256_file
from gcpi.ownership import Ownership

log = logging.getLogger(__name__)

FORMAT = "gcpi-dataset"
VERSION = 1
MANIFEST = "manifest.json"
LOCK = ".lock"
_PARTIAL = ".partial"
_SHARD = re.compile(r"shard_\d{6}")
_TORN = re.compile(r"shard_\d{6}\.partial")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_MAX_JSON_BYTES = 64 << 20  # a manifest of 10,000 shards is ~10 MB
_MAX_LOCATION_BYTES = 64 << 10


class DatasetCorrupt(FileCorrupt):
    """A dataset file is damaged, inconsistent or not what it should be; ``path`` names it."""

    kind = "dataset file"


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


def _write_json_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def _shard_name(index: int) -> str:
    return f"shard_{index:06d}"


def _recorded_rows(progress: Path) -> int:
    """The rows a torn shard's progress record counts; 0 where the record is missing or incomplete (a
    kill or power loss between creating the file and writing its first 16-byte record)."""
    record = progress.read_bytes() if progress.exists() else b""
    return int(np.frombuffer(record[:8], "<i8")[0]) if len(record) >= 16 else 0


# -- integrity: every file a reader or writer relies on is checked before use ---------------------------


def _is_int(value: Any, low: int = 0) -> bool:
    return type(value) is int and value >= low


def _read_json(path: Path, limit: int = _MAX_JSON_BYTES) -> dict[str, Any]:
    """The JSON object in ``path``; :class:`DatasetCorrupt` if it is missing, too large, not JSON or no object."""
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise DatasetCorrupt(path, "is missing") from None
    except OSError as err:
        raise DatasetCorrupt(path, f"cannot be read ({err.strerror})") from None
    if len(data) > limit:
        raise DatasetCorrupt(path, f"is larger than {limit} bytes")
    try:
        value = json.loads(data)
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        raise DatasetCorrupt(path, "is not valid JSON (truncated or damaged)") from None
    if not isinstance(value, dict):
        raise DatasetCorrupt(path, "does not hold a JSON object")
    return value


def _check_shard_meta(path: Path, meta: Mapping[str, Any], fields: Mapping[str, Any], what: str) -> None:
    """Raise :class:`DatasetCorrupt` (naming ``path``) unless ``meta`` (a manifest entry or meta.json) is well formed."""
    count, episodes = meta.get("count"), meta.get("n_episodes")
    if not (_is_int(count, 1) and _is_int(episodes, 1) and episodes <= count and _is_int(meta.get("first_episode"))):
        raise DatasetCorrupt(path, f"{what}: count, n_episodes and first_episode must be whole numbers "
                                   "(1 <= n_episodes <= count)")
    digests, expected = meta.get("sha256"), {*fields, "episodes.npy"}
    if not (isinstance(digests, dict) and set(digests) == expected
            and all(isinstance(v, str) and _HEX64.fullmatch(v) for v in digests.values())):
        raise DatasetCorrupt(path, f"{what}: sha256 must give the digest of each of {sorted(expected)}")


def _check_manifest(path: Path, manifest: Mapping[str, Any]) -> None:
    """Raise :class:`DatasetCorrupt` naming ``path`` unless ``manifest`` is a consistent gcpi dataset manifest."""
    if manifest.get("format") != FORMAT:
        raise DatasetCorrupt(path, f"is not a {FORMAT} manifest")
    if manifest.get("version") != VERSION:
        raise DatasetCorrupt(path, f"has version {manifest.get('version')!r}; this gcpi reads version {VERSION}")
    obs, act = manifest.get("obs_dim"), manifest.get("act_dim")
    if not (_is_int(obs, 1) and _is_int(act, 1) and obs <= 1 << 16 and act <= 1 << 16):
        raise DatasetCorrupt(path, "obs_dim and act_dim must be whole numbers in 1..65536")
    fields = {k: [d, list(s)] for k, (d, s) in schema(obs, act).items()}
    if manifest.get("schema") != fields:
        raise DatasetCorrupt(path, f"schema is not the {FORMAT} version {VERSION} schema of its obs_dim and act_dim")
    totals = [manifest.get(k) for k in ("n_transitions", "n_episodes")]
    if not (_is_int(manifest.get("shard_size"), 1) and all(_is_int(t) for t in totals)):
        raise DatasetCorrupt(path, "shard_size, n_transitions and n_episodes must be whole numbers")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise DatasetCorrupt(path, "shards must be a list")
    names: set[str] = set()
    rows = episodes = 0
    for i, entry in enumerate(shards):
        name = entry.get("name") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not _SHARD.fullmatch(name) or name in names:
            raise DatasetCorrupt(path, f"shard entry {i} names {name!r}, not a distinct shard_NNNNNN directory "
                                       "of the dataset")
        _check_shard_meta(path, entry, fields, f"shard entry {i} ({name})")
        if entry["first_episode"] != episodes:
            raise DatasetCorrupt(path, f"shard entry {i} ({name}) starts at episode {entry['first_episode']}, "
                                       f"but the shards before it hold {episodes}")
        names.add(name)
        rows, episodes = rows + entry["count"], episodes + entry["n_episodes"]
    if [rows, episodes] != totals:
        raise DatasetCorrupt(path, f"counts {totals[0]} transitions in {totals[1]} episodes, but its shards "
                                   f"hold {rows} in {episodes}")


def _read_manifest(path: Path) -> dict[str, Any]:
    """The checked manifest at ``path`` (:class:`DatasetCorrupt` if it is damaged or inconsistent)."""
    manifest = _read_json(path)
    _check_manifest(path, manifest)
    return manifest


def _file_name(field_name: str) -> str:
    """The file of a shard that a ``sha256`` key names (fields are ``<name>.bin``)."""
    return field_name if field_name.endswith(".npy") else f"{field_name}.bin"


def _check_sizes(directory: Path, count: int, fields: Mapping[str, tuple[Any, tuple[int, ...]]]) -> None:
    """Every field file of a shard holds exactly ``count`` rows (a torn or truncated file is an error, not
    a memory-map crash)."""
    for k, (dtype, shape) in fields.items():
        path = directory / f"{k}.bin"
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise DatasetCorrupt(path, "is missing") from None
        expected = count * np.dtype(dtype).itemsize * int(np.prod(shape, dtype=np.int64))
        if size != expected:
            raise DatasetCorrupt(path, f"holds {size} bytes; the {count} rows its shard counts need {expected}")


def _episode_lengths(path: Path, n_episodes: int, count: int) -> np.ndarray:
    """A shard's episode lengths, checked against its counts."""
    try:
        lengths = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, OSError) as err:
        raise DatasetCorrupt(path, f"is not a plain .npy array ({err})") from None
    if not isinstance(lengths, np.ndarray):  # an .npz archive
        raise DatasetCorrupt(path, "is not a plain .npy array")
    if lengths.dtype != np.int64 or lengths.shape != (n_episodes,) or (lengths < 1).any() or lengths.sum() != count:
        raise DatasetCorrupt(path, f"does not hold {n_episodes} episode lengths adding up to {count} rows")
    return lengths


def _check_digests(files: list[tuple[Path, str]], workers: int = 1) -> None:
    """Hash each ``(path, sha256)`` (on ``workers`` threads); :class:`DatasetCorrupt` names the first mismatch."""
    if workers > 1 and len(files) > 1:
        with ThreadPoolExecutor(min(workers, len(files))) as pool:  # hashlib and reads release the GIL
            digests = list(pool.map(lambda item: sha256_file(item[0]), files))
    else:
        digests = [sha256_file(path) for path, _ in files]
    for (path, expected), digest in zip(files, digests, strict=True):
        if digest != expected:
            raise DatasetCorrupt(path, "checksum mismatch: its content is not what was sealed")


def _shard_digests(directory: Path, shard: Mapping[str, Any]) -> list[tuple[Path, str]]:
    return [(directory / _file_name(k), digest) for k, digest in shard["sha256"].items()]


def _own(root: Path) -> Ownership:
    """The lock on the dataset at ``root`` (a second writer, in any process, is refused naming the holder)."""
    return Ownership(root / LOCK, f"dataset {root}")


@contextlib.contextmanager
def _released_on_error(owner: Ownership) -> Iterator[None]:
    try:
        yield
    except BaseException:
        owner.release()
        raise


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

    def abandon(self) -> None:
        """Close the files as they are (the shard stays torn, as after a crash)."""
        for f in self.files.values():
            f.close()
        os.close(self._progress)

    def seal(self, first_episode: int) -> dict[str, Any]:
        """Flush, fsync and describe the shard; returns its meta (also written as meta.json)."""
        for f in self.files.values():
            f.flush()
            os.fsync(f.fileno())
            f.close()
        os.close(self._progress)
        os.unlink(self.directory / "progress")
        lengths = np.asarray(self.episode_lengths, dtype=np.int64)
        with open(self.directory / "episodes.npy", "wb") as f:
            np.save(f, lengths, allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())  # before meta.json, which promises it
        meta = {
            "count": self.count,
            "first_episode": first_episode,
            "n_episodes": len(lengths),
            "sha256": {**{k: h.hexdigest() for k, h in self.hashes.items()},
                       "episodes.npy": sha256_file(self.directory / "episodes.npy")},
        }
        _write_json_atomic(self.directory / "meta.json", meta)  # and fsyncs the shard directory (before its rename)
        return meta


def _stack(rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


class DatasetWriter:
    """Appends transitions of one or more envs to a dataset, sealing a shard every ``shard_size`` rows.

    ``add`` takes one row per env (the vector env's step); each env's running episode is kept in
    memory and written when it terminates or is truncated. ``close`` writes unfinished episodes too,
    marked truncated at their last step, and gives up the dataset's lock (taken before anything is read).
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
        if shard_size < 1:
            raise ValueError("shard_size must be positive")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._owner = _own(self.root)
        with _released_on_error(self._owner):
            if (self.root / MANIFEST).exists() or any(self.root.glob("shard_*")):
                raise FileExistsError(f"{self.root} already holds a dataset; reopen it with DatasetWriter.open()")
            self._create(obs_dim, act_dim, shard_size, env_spec, run)

    def _create(self, obs_dim: int, act_dim: int, shard_size: int, env_spec: Mapping[str, Any] | None,
                run: Mapping[str, Any] | None) -> None:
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
        resumed run takes those steps again (no duplicates). Raises :class:`~gcpi.ownership.OwnedError`
        while another writer holds the dataset (nothing is touched), :class:`DatasetCorrupt` if the
        manifest, a shard's sizes or an adopted shard's hashes are wrong (nothing is deleted).
        """
        self = cls.__new__(cls)
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"no dataset at {self.root} (missing {MANIFEST})")
        self._owner = _own(self.root)
        with _released_on_error(self._owner):
            self._recover(keep_shards)
        return self

    def _recover(self, keep_shards: int | None) -> None:
        manifest_path = self.root / MANIFEST
        if not manifest_path.exists():
            raise FileNotFoundError(f"no dataset at {self.root} (missing {MANIFEST})")
        self.manifest = _read_manifest(manifest_path)
        fields = {k: (d, tuple(s)) for k, (d, s) in self.manifest["schema"].items()}
        kept = self.manifest["shards"][:keep_shards]  # before anything is deleted: the shards it keeps are whole
        for shard in kept:
            _check_sizes(self.root / shard["name"], shard["count"], fields)
        self.recovery = Recovery()
        listed = {s["name"] for s in self.manifest["shards"]}
        for shard in sorted(p for p in self.root.iterdir()
                            if _SHARD.fullmatch(p.name) and p.is_dir() and p.name not in listed):
            if not (shard / "meta.json").exists():  # renamed without meta cannot happen; treat as torn
                shutil.rmtree(shard)
                continue
            self._adopt(shard, fields)
        for partial in sorted(p for p in self.root.iterdir() if _TORN.fullmatch(p.name) and p.is_dir()):
            lost = _recorded_rows(partial / "progress")
            self.recovery = Recovery(partial.name.removesuffix(_PARTIAL), lost, self.recovery.adopted_shards)
            shutil.rmtree(partial)
        if keep_shards is not None:
            self._roll_back(keep_shards)
        self._init_state()
        self._write_manifest()
        if self.recovery.dropped_shard or self.recovery.adopted_shards or self.recovery.rolled_back_shards:
            log.warning("reopened dataset %s after a crash: %s", self.root, self.recovery)

    def _adopt(self, shard: Path, fields: Mapping[str, tuple[str, tuple[int, ...]]]) -> None:
        """Register a sealed shard the manifest does not list yet (a crash before the manifest update),
        after checking it whole: its meta, sizes and every hash."""
        meta_path = shard / "meta.json"
        meta = _read_json(meta_path)
        _check_shard_meta(meta_path, meta, fields, "meta")
        expected = _shard_name(len(self.manifest["shards"]))
        if shard.name != expected or meta["first_episode"] != self.manifest["n_episodes"]:
            raise DatasetCorrupt(meta_path, f"describes a sealed shard the manifest does not list, but not the "
                                            f"one after its last ({expected}, from episode "
                                            f"{self.manifest['n_episodes']})")
        _check_sizes(shard, meta["count"], fields)
        _check_digests(_shard_digests(shard, meta))
        _episode_lengths(shard / "episodes.npy", meta["n_episodes"], meta["count"])
        self._register(shard.name, {k: meta[k] for k in ("count", "first_episode", "n_episodes", "sha256")})
        self.recovery.adopted_shards.append(shard.name)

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
        if not self._owner.held:
            raise RuntimeError(f"the writer of {self.root} is closed")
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
        fsync_dir(self.root)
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
        """Write every unfinished episode, its last step marked truncated (the data stops there), seal, and
        release the dataset's lock."""
        if not self._owner.held:
            return
        try:
            for i in sorted(self._running):
                if self._running[i]:
                    self._running[i][-1]["truncated"] = np.asarray(True)
                self._commit_running(i)
            self._seal()
        finally:
            self._owner.release()

    def abandon(self) -> None:
        """Release the dataset without writing what is still buffered, as a crash would (the next open
        drops the torn shard): for a run that failed, whose resume rolls back to its checkpoint anyway."""
        if not self._owner.held:
            return
        try:
            if self._current is not None:
                self._current.abandon()
                self._current = None
            self._running = {}
        finally:
            self._owner.release()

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
"""Beside a logged copy of the manifest: where the data itself lives. Since gcpi's location records of
version 2 (:mod:`gcpi._published`) a URI relative to the workdir, which ``ctx.resolve`` turns into the
data directory; before, an absolute path (``{"path": ..., "run_id": ...}``), which this module reads."""


def dataset_location(path: str | os.PathLike) -> Path:
    """The dataset directory ``path`` stands for: itself, or the one its legacy ``location.json`` names.

    A run's ``dataset/`` artifact holds the manifest and ``location.json``; the shards stay where the
    explorer wrote them (and in its storage). ``ctx.resolve("run:<id>/dataset")`` returns the data
    directory itself for a current record (a URI relative to the workdir, :mod:`gcpi._published`); such a
    record given here is a :class:`DatasetCorrupt` saying so. A legacy ``location.json`` must hold a JSON
    object (at most 64 KiB) whose ``path`` is the absolute path of a directory holding a gcpi dataset
    manifest, of the run its ``run_id`` names if it names one; anything else is a :class:`DatasetCorrupt`
    naming the location file, and nothing else is read.
    """
    path = Path(path)
    location = path / LOCATION
    if location.exists() or location.is_symlink():
        return _read_location(location)
    return path


def _read_location(location: Path) -> Path:
    record = _read_json(location, _MAX_LOCATION_BYTES)
    if "format" in record and "path" not in record:  # gcpi._published: a URI relative to a workdir
        raise DatasetCorrupt(location, f"names the data by a URI relative to its workdir ({record.get('uri')!r}): "
                                       "open it with ctx.resolve('run:<id>/dataset'), which finds and checks it")
    target = record.get("path")
    if not isinstance(target, str) or not target or "\0" in target or not Path(target).is_absolute():
        raise DatasetCorrupt(location, 'must hold {"path": "<absolute path of the dataset directory>", ...}')
    directory = Path(target)
    if not (directory / MANIFEST).is_file():
        raise DatasetCorrupt(location, f"points at {target}, which holds no {MANIFEST} here: not a gcpi dataset "
                                       "(the data stays where its explorer wrote it)")
    manifest = _read_json(directory / MANIFEST)
    if manifest.get("format") != FORMAT:
        raise DatasetCorrupt(location, f"points at {target}, whose {MANIFEST} is not a {FORMAT} manifest")
    run_id, holder = record.get("run_id"), manifest.get("run")
    holder = holder.get("run_id") if isinstance(holder, dict) else None
    if run_id is not None and holder is not None and run_id != holder:
        raise DatasetCorrupt(location, f"names run {run_id!r}, but {target} holds the dataset of run {holder!r}")
    return directory


class Dataset:
    """A read-only, memory-mapped view of a dataset's sealed shards, with vectorised samplers.

    ``root`` is a dataset directory or a directory with a ``location.json`` (a run's ``dataset/`` artifact).
    The manifest, every shard's sizes and episode lengths are always checked on open. ``verify``: True
    (the default, for a phase opening a dataset by reference) hashes every shard file on open; "lazy"
    hashes a shard when it is first read; False trusts the shard contents (a writer reading back its
    own data). Damage is a :class:`DatasetCorrupt` naming the file.
    """

    def __init__(self, root: str | os.PathLike, verify: bool | Literal["lazy"] = True) -> None:
        if verify not in (True, False, "lazy"):
            raise ValueError(f"verify must be True, False or 'lazy', not {verify!r}")
        self.root = dataset_location(root)
        path = self.root / MANIFEST
        if not path.exists():
            raise FileNotFoundError(f"no dataset at {self.root} (missing {MANIFEST})")
        self.manifest = _read_manifest(path)
        self.fields = {k: (np.dtype(d).newbyteorder("<"), tuple(s)) for k, (d, s) in self.manifest["schema"].items()}
        self.obs_dim, self.act_dim = self.manifest["obs_dim"], self.manifest["act_dim"]
        self._maps: list[dict[str, np.memmap]] = []
        counts, lengths = [], []
        for shard in self.manifest["shards"]:
            directory = self.root / shard["name"]
            count = shard["count"]
            _check_sizes(directory, count, self.fields)
            if verify:
                _check_digests([(directory / "episodes.npy", shard["sha256"]["episodes.npy"])])
            lengths.append(_episode_lengths(directory / "episodes.npy", shard["n_episodes"], count))
            self._maps.append({
                k: np.memmap(directory / f"{k}.bin", dtype=dtype, mode="r", shape=(count, *shape))
                for k, (dtype, shape) in self.fields.items()
            })
            counts.append(count)
        self._unverified = set(range(len(self._maps))) if verify else set()
        if verify is True:
            self.verify()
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
            self._touch(int(s))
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
        index = rng.integers(0, len(self), size=batch_size)
        positive, k, episode = self.pair_rows(rng, index, max_k)
        return {"anchor": self.gather("obs", index), "positive": self.gather("next_obs", positive), "k": k,
                "episode": episode}

    def pair_rows(self, rng: np.random.Generator, index: np.ndarray, max_k: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For anchors at rows ``index``: the rows whose ``next_obs`` is ``s_{t+k}``, ``k`` and the episodes
        (``k`` uniform in 1..min(max_k, steps left), as :meth:`sample_pairs`)."""
        if max_k < 1:
            raise ValueError("max_k must be >= 1")
        index = np.asarray(index, np.int64)
        episode = self.episode_of(index)
        left = self.episode_starts[episode] + self.episode_lengths[episode] - index  # states after s_t
        k = 1 + np.floor(rng.random(len(index)) * np.minimum(left, max_k)).astype(np.int64)
        return index + k - 1, k, episode

    def sample_states(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """States drawn uniformly from the dataset, e.g. as training goals."""
        return self.gather("obs", rng.integers(0, len(self), size=batch_size))

    def episode(self, position: int) -> dict[str, np.ndarray]:
        """One whole episode as memory-mapped slices (no copy)."""
        start, length = int(self.episode_starts[position]), int(self.episode_lengths[position])
        s = int(np.searchsorted(self.shard_offsets, start, side="right") - 1)
        local = start - int(self.shard_offsets[s])
        self._touch(s)
        return {k: m[local : local + length] for k, m in self._maps[s].items()}

    def sample_episodes(self, rng: np.random.Generator, n: int) -> Iterator[dict[str, np.ndarray]]:
        """``n`` whole episodes drawn uniformly (with replacement)."""
        for position in rng.integers(0, self.n_episodes, size=n):
            yield self.episode(int(position))

    def verify(self, workers: int | None = None) -> None:
        """Re-hash every shard file against the manifest (on ``workers`` threads, default up to 4); raises
        :class:`DatasetCorrupt` naming the first file that differs."""
        files = [f for shard in self.manifest["shards"] for f in _shard_digests(self.root / shard["name"], shard)]
        _check_digests(files, workers or min(4, os.cpu_count() or 1))
        self._unverified.clear()

    def _touch(self, s: int) -> None:
        """Hash shard ``s`` before its first read (``verify="lazy"``)."""
        if s in self._unverified:
            shard = self.manifest["shards"][s]
            _check_digests(_shard_digests(self.root / shard["name"], shard), min(4, os.cpu_count() or 1))
            self._unverified.discard(s)
