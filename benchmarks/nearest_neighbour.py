"""Exact nearest dataset state (subgoal step 1-2): ``subgoals.NearestNeighbours`` against brute-force peers.

For each ``--sizes`` N: N random normal rows of ``--dim`` (32, a representation's size) float32, queries
of ``--queries`` rows (1 and 64: one goal, a batch of goals) drawn near data rows. Timed, each warmed
up once before its clock starts (``NearestNeighbours``: compiled for the batch shape):

* ``gcpi``: ``NearestNeighbours(data)(query)``: one jitted scan over 65536-row chunks on the device,
  host arrays back (the call the goal phase makes);
* ``numpy``: the same brute force in numpy over the same chunks (the data centred once, squared norms
  precomputed, one BLAS product ``q @ x_c.T`` per chunk (at Q = 1 an ``einsum``, which beats OpenBLAS's
  matrix-vector product on 32-wide rows), in-place scores, a running min and argmin): the strong numpy peer;
* ``numpy 1 thread``: the same with OpenBLAS held to one thread (Q > 1): on a machine with other work
  beside it, OpenBLAS's two threads wait on each other and run several times slower than one;
* ``numpy direct``: the textbook ``((x - q)**2).sum(1).argmin()``, one query at a time (Q = 1 only:
  at Q = 64 it takes a minute a batch at 10M);
* ``sklearn``: ``NearestNeighbors(n_neighbors=1, algorithm="brute").kneighbors`` (fit not timed;
  ``--no-sklearn`` skips it).

Everything takes its turn within each of ``--rounds`` rounds (rotating order), so the machine's drift hits
all alike, with a ``--pause`` before each timed call (OpenBLAS's and OpenMP's idle threads spin for a while
after a call and would take the cores from whoever runs next); the median ms per query batch is printed with each peer's time over gcpi's (> 1: gcpi is
faster), and whether each peer found the same rows as gcpi (random data: no near ties).

    python benchmarks/nearest_neighbour.py                      # N = 1M and 10M, Q = 1 and 64
    python benchmarks/nearest_neighbour.py --sizes 100000 --rounds 3
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from collections.abc import Callable

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # before JAX starts (shared GPU workers)

import jax
import numpy as np
from threadpoolctl import threadpool_limits  # a scikit-learn dependency

from gcpi.algorithms.subgoals import NearestNeighbours

CHUNK = 65536


@dataclasses.dataclass
class Timed:
    """One peer at one batch: ``run(query) -> indices``; seconds per batch, one entry per round."""

    name: str
    run: Callable[[np.ndarray], np.ndarray]
    times: list[float] = dataclasses.field(default_factory=list)
    found: np.ndarray | None = None

    def time_round(self, query: np.ndarray) -> None:
        start = time.perf_counter()
        self.found = self.run(query)
        self.times.append(time.perf_counter() - start)

    @property
    def seconds(self) -> float:
        return statistics.median(self.times)


class NumpyChunked:
    """Brute force in numpy: centred rows, precomputed norms, a BLAS product and running argmin per chunk."""

    def __init__(self, data: np.ndarray) -> None:
        self.centre = data.mean(axis=0, dtype=np.float64).astype(np.float32)
        self.x = data - self.centre
        self.sq = np.einsum("nd,nd->n", self.x, self.x)

    def __call__(self, query: np.ndarray) -> np.ndarray:
        q = query - self.centre
        best = np.full(len(q), np.inf, np.float32)
        arg = np.zeros(len(q), np.int64)
        cols = np.arange(len(q))
        for lo in range(0, len(self.x), CHUNK):
            xc = self.x[lo:lo + CHUNK]
            # (Q, C), argmin along the rows (numpy's argmin across axis 0 is 50x slower); at Q = 1 einsum,
            # which beats OpenBLAS's matrix-vector product on 32-wide rows by 13x (measured)
            score = np.einsum("nd,d->n", xc, q[0])[None] if len(q) == 1 else q @ xc.T
            score *= -2.0
            score += self.sq[None, lo:lo + CHUNK]
            i = score.argmin(axis=1)
            s = score[cols, i]
            better = s < best
            best, arg = np.where(better, s, best), np.where(better, lo + i, arg)
        return arg


def numpy_direct(data: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    return lambda query: np.array([np.square(data - q).sum(axis=1).argmin() for q in query])


def peers(data: np.ndarray, sklearn: bool) -> list[Timed]:
    """The timed things on one dataset, gcpi first (each built once, for every batch size)."""
    nn = NearestNeighbours(data, chunk=CHUNK)
    chunked = NumpyChunked(data)

    def one_thread(query: np.ndarray) -> np.ndarray:
        with threadpool_limits(1):
            return chunked(query)

    out = [Timed("gcpi", lambda query: nn(query)[0]), Timed("numpy", chunked),
           Timed("numpy 1 thread", one_thread), Timed("numpy direct", numpy_direct(data))]
    if sklearn:
        from sklearn.neighbors import NearestNeighbors

        knn = NearestNeighbors(n_neighbors=1, algorithm="brute").fit(data)
        out.append(Timed("sklearn", lambda query: knn.kneighbors(query, return_distance=False)[:, 0]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 10_000_000], help="dataset rows N")
    parser.add_argument("--queries", type=int, nargs="+", default=[1, 64], help="queries Q per batch")
    parser.add_argument("--dim", type=int, default=32, help="representation size d")
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds; the medians are reported")
    parser.add_argument("--pause", type=float, default=0.3, help="seconds idle before each timed call")
    parser.add_argument("--no-sklearn", action="store_true", help="skip scikit-learn's brute force")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__}, {os.cpu_count()} CPUs seen); "
          f"d = {args.dim}, float32, chunk {CHUNK}, {args.rounds} rounds in rotating order (medians)")
    print(f"{'N':>11}{'Q':>5}  {'peer':<14}{'ms/batch':>10}{'peer/gcpi':>11}{'same rows':>11}")
    rng = np.random.default_rng(args.seed)
    for n in args.sizes:
        data = rng.standard_normal((n, args.dim), dtype=np.float32)
        everyone = peers(data, not args.no_sklearn)
        for q in args.queries:
            query = data[rng.integers(0, n, q)] + 0.1 * rng.standard_normal((q, args.dim), dtype=np.float32)
            skip = {"numpy direct"} if q > 1 else {"numpy 1 thread"}  # too slow / no BLAS at Q = 1
            timed = [t for t in everyone if t.name not in skip]
            for t in timed:
                t.times = []
                t.run(query)  # warm-up: compile, first-touch pages
            for r in range(args.rounds):
                for t in timed[r % len(timed):] + timed[: r % len(timed)]:
                    time.sleep(args.pause)
                    t.time_round(query)
            ours = timed[0]
            for t in timed:
                same = np.mean(t.found == ours.found)
                print(f"{n:>11,}{q:>5}  {t.name:<14}{1e3 * t.seconds:>10.2f}{t.seconds / ours.seconds:>11.2f}"
                      f"{100 * same:>10.0f}%", flush=True)
        del everyone
        del data


if __name__ == "__main__":
    main()
