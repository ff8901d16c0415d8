"""What verifying a dataset's hashes costs: eager (every shard on open) and lazy (each shard on first touch).

Writes a synthetic AntMaze-shaped dataset (29-d states, 8-d actions, ~284 bytes a transition) into a
temporary directory, then times opening it with ``verify=False`` (structural checks only), ``True`` (every
shard hashed, serially and on threads) and ``"lazy"``, with the files in the page cache (warm) and evicted
from it (cold: ``posix_fadvise(DONTNEED)``, which needs no privileges for clean pages), and prints MB/s and
seconds per GB. ``python benchmarks/verify_cost.py --transitions 1000000`` (~284 MB) takes ~1 min.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gcpi.data import Dataset, DatasetWriter

OBS, ACT, EPISODE = 29, 8, 1000


def write(root: Path, transitions: int, shard_size: int) -> float:
    """The synthetic dataset at ``root``; returns its size in MB (the hashed files)."""
    rng = np.random.default_rng(0)
    pool = rng.standard_normal((EPISODE + 1, OBS), dtype=np.float32)
    actions = rng.uniform(-1, 1, (EPISODE, ACT)).astype(np.float32)
    with DatasetWriter(root, OBS, ACT, shard_size=shard_size, env_spec={"id": "synthetic"}) as writer:
        for i in range(transitions // EPISODE):
            states = np.roll(pool, i, axis=0)
            writer.add_episode({"obs": states[:-1], "next_obs": states[1:], "action": actions})
    return sum(p.stat().st_size for p in root.glob("shard_*/*") if p.suffix in (".bin", ".npy")) / 1e6


def evict(root: Path) -> None:
    """Drop the dataset's pages from the page cache (the next read comes from the disk)."""
    for path in root.glob("shard_*/*"):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def timed(fn: Callable[[], object], repeat: int, before: Callable[[], None] | None = None) -> float:
    """The best of ``repeat`` wall times of ``fn`` (``before`` runs untimed ahead of each)."""
    best = float("inf")
    for _ in range(repeat):
        if before is not None:
            before()
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def hashlib_rate() -> float:
    """sha256 of an in-memory buffer, MB/s (the CPU bound)."""
    data = np.random.default_rng(1).integers(0, 255, 64 << 20, dtype=np.uint8).tobytes()
    seconds = timed(lambda: hashlib.sha256(data).hexdigest(), 3)
    return len(data) / 1e6 / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--shard-size", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--root", help="directory to create the dataset in (default: a temporary one)")
    args = parser.parse_args()
    root = Path(args.root or tempfile.mkdtemp(prefix="gcpi-verify-cost-")) / "dataset"
    try:
        mb = write(root, args.transitions, args.shard_size)
        shards = len(Dataset(root, verify=False).manifest["shards"])
        print(f"dataset: {args.transitions:,} transitions, {shards} shards, {mb:,.0f} MB hashed; "
              f"{os.cpu_count()} CPUs; hashlib sha256 alone: {hashlib_rate():,.0f} MB/s")
        rng = np.random.default_rng(2)
        cases: list[tuple[str, Callable[[], object], float]] = [
            ("open, verify=False (structure only)", lambda: Dataset(root, verify=False), 0.0),
            ("open, verify=True, 1 thread", lambda: Dataset(root, verify=False).verify(workers=1), mb),
            ("open, verify=True (default threads)", lambda: Dataset(root, verify=True), mb),
            ("lazy: open + one batch of 256 (all shards)",
             lambda: Dataset(root, verify="lazy").sample_transitions(rng, 256), mb),
            ("lazy: open + episode 0 (one shard)", lambda: Dataset(root, verify="lazy").episode(0), mb / shards),
        ]
        print(f"{'':46s} {'warm cache':>22s}   {'cold cache':>22s}")
        for name, fn, hashed in cases:
            row = [timed(fn, args.repeat), timed(fn, args.repeat, before=lambda: evict(root))]
            cells = [f"{s:6.3f} s" + (f" {hashed / s:6,.0f} MB/s" if hashed else " " * 12) for s in row]
            per_gb = "   " + "  ".join(f"{s / hashed * 1000:5.2f} s/GB" for s in row) if hashed else ""
            print(f"{name:46s} {cells[0]:>22s}   {cells[1]:>22s}{per_gb}")
    finally:
        shutil.rmtree(root.parent if not args.root else root, ignore_errors=True)


if __name__ == "__main__":
    main()
