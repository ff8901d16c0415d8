"""TQC update time at each ``matmul_precision`` (``float32``, ``tensorfloat32``, ``bfloat16``), side by side.

AntMaze sizes: observations 58 (state + goal), actions 8, batch 512, hidden (256, 256), 2 critics x 25
quantiles. Two ways to run an update are timed:

* ``update``: one jitted ``tqc.update`` call per update on a fixed batch (one dispatch each, as a caller
  looping in Python does);
* ``train``:  ``online.train_and_act`` with ``--chunk`` updates fused in one dispatch, batches sampled
  from a device replay buffer (the online loop's path; no per-update dispatch hides the device time).

The precisions take turns within each of ``--rounds`` rounds (in a rotating order), so the machine's
drift hits all alike; the median ms per update and its ratio to ``float32`` (of the medians, and the
median of the per-round ratios) are printed, with the largest parameter difference an update makes
against ``float32`` (what the precision costs in accuracy).

On a CPU the three are the same program (XLA's CPU backend computes float32 dots in float32 whatever the
precision attribute): expect ratios of 1.00 within noise and a difference of exactly 0. The benchmark is
for a GPU worker, where ``tensorfloat32`` and ``bfloat16`` let cuBLAS use TF32 tensor cores; it runs on
whatever device JAX finds (CUDA where jax[cuda] is installed) and prints it.

    python benchmarks/matmul_precision.py
    python benchmarks/matmul_precision.py --rounds 11 --updates 400
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import typing

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # before JAX starts (shared GPU workers)

import jax
import jax.numpy as jnp
import numpy as np

from gcpi.algorithms import replay, tqc
from gcpi.phases import online

OBS, ACT, BATCH, HIDDEN, CRITICS, QUANTILES = 58, 8, 512, (256, 256), 2, 25
BUFFER = 100_000


def _config(precision: str) -> tqc.TQCConfig:
    return tqc.TQCConfig(hidden=HIDDEN, n_critics=CRITICS, n_quantiles=QUANTILES, batch_size=BATCH,
                         matmul_precision=precision)


def _data(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {"obs": rng.normal(size=(n, OBS)), "action": rng.uniform(-1, 1, (n, ACT)), "reward": rng.normal(size=n),
            "next_obs": rng.normal(size=(n, OBS)), "done": (rng.random(n) < 0.01).astype(np.float64)}


class Learner:
    """One precision's learner, its fixed batch and buffer, compiled and warmed up."""

    def __init__(self, precision: str, seed: int, chunk: int) -> None:
        self.precision, self.chunk = precision, chunk
        rng = np.random.default_rng(seed)
        self.batch = {k: jnp.asarray(v, jnp.float32) for k, v in _data(rng, BATCH).items()}
        self.buffer = replay.add(replay.init(BUFFER, OBS, ACT), _data(rng, BUFFER))
        self.state = tqc.init(jax.random.PRNGKey(seed), OBS, ACT, _config(precision))
        self.key = jax.random.PRNGKey(seed + 1)
        self.first, _ = tqc.update(self.state, self.batch, False)  # compiles; kept for the accuracy column
        jax.block_until_ready(self.first)
        self.run_update(2)
        self.run_train(1)

    def run_update(self, n: int) -> float:
        """Seconds for ``n`` single-update calls."""
        state = self.state
        start = time.perf_counter()
        for _ in range(n):
            state, _ = tqc.update(state, self.batch, False)
        jax.block_until_ready(state)
        elapsed = time.perf_counter() - start
        self.state = state
        return elapsed

    def run_train(self, n_chunks: int) -> float:
        """Seconds for ``n_chunks`` fused ``train_and_act`` calls of ``chunk`` updates each."""
        state = self.state
        start = time.perf_counter()
        for _ in range(n_chunks):
            state, _, self.buffer, _, _, self.key = online.train_and_act(
                state, None, self.buffer, transitions=None, obs=self.batch["obs"][:1], key=self.key,
                n_updates=self.chunk)
        jax.block_until_ready(state)
        elapsed = time.perf_counter() - start
        self.state = state
        return elapsed


def _max_difference(a: tqc.TQCState, b: tqc.TQCState) -> float:
    """Largest absolute difference between the parameters of two learner states."""
    diffs = jax.tree.map(lambda x, y: float(jnp.max(jnp.abs(x - y))),
                         (a.actor_params, a.critic_params), (b.actor_params, b.critic_params))
    return max(jax.tree.leaves(diffs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--updates", type=int, default=200, help="updates per precision per round and mode")
    parser.add_argument("--chunk", type=int, default=50, help="updates fused in one train_and_act call")
    parser.add_argument("--precisions", default=",".join(typing.get_args(tqc.MatmulPrecision)),
                        help="comma-separated; the first is the ratios' baseline")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    precisions = args.precisions.split(",")
    for p in precisions:
        tqc.check_matmul_precision(p)
    n_chunks = max(1, args.updates // args.chunk)

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__}, backend {jax.default_backend()})")
    print(f"TQC update, obs {OBS}, act {ACT}, batch {BATCH}, hidden {HIDDEN}, {CRITICS} critics x {QUANTILES} "
          f"quantiles; {args.rounds} rounds x {args.updates} updates per mode")
    if device.platform == "cpu":
        print("on a CPU the precisions compile to the same program: expect equal times (ratio 1.00 within noise)")

    learners = [Learner(p, args.seed, args.chunk) for p in precisions]
    times: dict[tuple[str, str], list[float]] = {(mode, p): [] for mode in ("update", "train") for p in precisions}
    for r in range(args.rounds):
        order = learners[r % len(learners):] + learners[: r % len(learners)]
        for learner in order:
            times["update", learner.precision].append(1e3 * learner.run_update(args.updates) / args.updates)
            times["train", learner.precision].append(
                1e3 * learner.run_train(n_chunks) / (n_chunks * args.chunk))

    base = precisions[0]
    print(f"\n{'mode':<8}{'precision':<16}{'ms/update':>10}{'ratio':>8}{'per-round':>11}{'max |dparam|':>14}")
    for mode in ("update", "train"):
        for learner in learners:
            p = learner.precision
            median = statistics.median(times[mode, p])
            ratio = median / statistics.median(times[mode, base])
            per_round = statistics.median(a / b for a, b in zip(times[mode, p], times[mode, base], strict=True))
            diff = _max_difference(learner.first, learners[0].first)
            print(f"{mode:<8}{p:<16}{median:>10.3f}{ratio:>8.2f}{per_round:>11.2f}{diff:>14.2e}")
    print(f"\nratio: ms per update against {base} (< 1 is faster); max |dparam|: largest parameter difference "
          f"after one update from the same state and batch, against {base}")


if __name__ == "__main__":
    main()
