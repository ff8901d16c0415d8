"""Dataset store I/O: write N synthetic 29-d transitions, then sample random batches from the memory maps.

Prints write throughput (MB/s), random batch samples/s for transitions (s, a, s') and for positive
pairs (s_t, s_{t+k}), and the peak anonymous memory (RssAnon: the heap, not the mapped file pages),
sampled by a background thread every 5 ms.

    python benchmarks/dataset_io.py                       # 10M transitions, batch 8192
    python benchmarks/dataset_io.py --transitions 1000000 --root /tmp/ds
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from gcpi.data import Dataset, DatasetWriter

OBS, ACT, EPISODE = 29, 8, 1000


def rss_anon_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class PeakAnon(threading.Thread):
    """Samples RssAnon in the background and keeps the maximum."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.peak, self._done = rss_anon_mb(), threading.Event()

    def run(self) -> None:
        while not self._done.wait(0.005):
            self.peak = max(self.peak, rss_anon_mb())

    def stop(self) -> float:
        self._done.set()
        self.join()
        return max(self.peak, rss_anon_mb())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=10_000_000)
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--max-k", type=int, default=10)
    parser.add_argument("--shard-size", type=int, default=1_000_000)
    parser.add_argument("--root", default=None, help="dataset directory (default: a temporary one, removed)")
    args = parser.parse_args()

    root = Path(args.root) if args.root else Path(tempfile.mkdtemp(prefix="gcpi-dataset-io-"))
    if root.exists() and any(root.iterdir()):
        raise SystemExit(f"{root} is not empty")
    monitor = PeakAnon()
    monitor.start()
    rng = np.random.default_rng(0)
    try:
        # A pool of synthetic episodes, rolled and re-marked so every written episode differs.
        pool = rng.standard_normal((EPISODE + 1, OBS), dtype=np.float32)
        actions = rng.uniform(-1, 1, (EPISODE, ACT)).astype(np.float32)
        start = time.perf_counter()
        with DatasetWriter(root, OBS, ACT, shard_size=args.shard_size, env_spec={"id": "synthetic"}) as writer:
            for i in range(args.transitions // EPISODE):
                states = np.roll(pool, i, axis=0)
                writer.add_episode({"obs": states[:-1], "next_obs": states[1:], "action": actions})
        write_s = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in root.rglob("*.bin")) / 1e6

        ds = Dataset(root)
        sample_rng = np.random.default_rng(1)
        ds.sample_transitions(sample_rng, args.batch)  # touch the maps once
        start = time.perf_counter()
        for _ in range(args.batches):
            ds.sample_transitions(sample_rng, args.batch)
        transitions_per_s = args.batches * args.batch / (time.perf_counter() - start)
        start = time.perf_counter()
        for _ in range(args.batches):
            ds.sample_pairs(sample_rng, args.batch, args.max_k)
        pairs_per_s = args.batches * args.batch / (time.perf_counter() - start)
        peak = monitor.stop()

        print(f"dataset: {len(ds):,} transitions of {OBS}-d states, {ds.n_episodes:,} episodes, "
              f"{len(ds.manifest['shards'])} shards, {size_mb:,.0f} MB on disk")
        print(f"write:          {size_mb / write_s:8.0f} MB/s   ({len(ds) / write_s:,.0f} transitions/s)")
        print(f"sample (s,a,s'): {transitions_per_s:10,.0f} transitions/s  (batch {args.batch})")
        print(f"sample pairs:    {pairs_per_s:10,.0f} pairs/s        (batch {args.batch}, k <= {args.max_k})")
        print(f"peak RssAnon:    {peak:10,.0f} MB")
    finally:
        if not args.root:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
