"""TQC training throughput on AntMaze U-maze: gcpi against sbx and sb3-contrib, side by side.

Same hyper-parameters for all (batch 512, 2x256, 2 critics, 25 quantiles, 2 dropped per critic, one
gradient update per env step), the same env (``gcpi.envs.make("ant", "umaze")``), one process.
After ``--learning-starts`` random steps and a compile warm-up, the learners take turns for
``--rounds`` rounds of ``--steps`` env steps each, so the machine's drift hits all of them alike;
the median steps/s of the rounds and the ratios (of the medians, and per round: neighbours in time
share the machine's state) are printed.

    python benchmarks/tqc_throughput.py                 # the headline: 1 env, utd 1
    python benchmarks/tqc_throughput.py --envs 4 --utd 0.25
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
import warnings

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
warnings.filterwarnings("ignore")

import jax

from gcpi import envs
from gcpi.algorithms import tqc
from gcpi.phases import online

BATCH, HIDDEN, CRITICS, QUANTILES, DROP = 512, (256, 256), 2, 25, 2


class Gcpi:
    name = "gcpi"

    def __init__(self, args: argparse.Namespace) -> None:
        self.envs = online.make_vector_env([lambda: envs.make("ant", "umaze") for _ in range(args.envs)])
        config = tqc.TQCConfig(hidden=HIDDEN, n_critics=CRITICS, n_quantiles=QUANTILES, drop_per_critic=DROP,
                               batch_size=BATCH)
        self.config = online.OnlineConfig(
            total_steps=0, n_envs=args.envs, learning_starts=args.learning_starts, utd=args.utd,
            buffer_size=args.buffer, report_every=10**9,
        )
        self.result = online.run_online(self.envs, tqc.init(jax.random.PRNGKey(args.seed), 29, 8, config),
                                        self.config, seed=args.seed)

    def run(self, steps: int) -> float:
        cfg = dataclasses.replace(self.config, total_steps=self.result.step + steps)
        start = time.perf_counter()
        self.result = online.run_online(self.envs, self.result.agent, cfg, resume=self.result.snapshot)
        return time.perf_counter() - start


class _SB3Like:
    """sbx and sb3-contrib share stable-baselines3's surface."""

    name = ""

    def __init__(self, cls, args: argparse.Namespace) -> None:
        from stable_baselines3.common.env_util import make_vec_env

        env = make_vec_env(lambda: envs.make("ant", "umaze"), n_envs=args.envs, seed=args.seed)
        self.model = cls(
            "MlpPolicy", env, batch_size=BATCH, learning_starts=args.learning_starts, buffer_size=args.buffer,
            train_freq=1, gradient_steps=max(1, round(args.utd * args.envs)), top_quantiles_to_drop_per_net=DROP,
            policy_kwargs=dict(net_arch=list(HIDDEN), n_critics=CRITICS, n_quantiles=QUANTILES),
            seed=args.seed, verbose=0,
        )
        self.model.learn(0)

    def run(self, steps: int) -> float:
        start = time.perf_counter()
        self.model.learn(steps, reset_num_timesteps=False)
        return time.perf_counter() - start


class Sbx(_SB3Like):
    name = "sbx"

    def __init__(self, args):
        from sbx import TQC

        super().__init__(TQC, args)


class SB3(_SB3Like):
    name = "sb3-contrib"

    def __init__(self, args):
        import torch
        from sb3_contrib import TQC

        torch.set_num_threads(os.cpu_count() or 1)
        super().__init__(TQC, args)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="env steps per learner per round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=200, help="training steps before measuring (compiles)")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--buffer", type=int, default=1_000_000)
    parser.add_argument("--envs", type=int, default=1)
    parser.add_argument("--utd", type=float, default=1.0, help="gradient updates per env step")
    parser.add_argument("--peers", default="sbx,sb3-contrib")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    makers = {"gcpi": Gcpi, "sbx": Sbx, "sb3-contrib": SB3}
    learners = []
    for name in ["gcpi", *[p for p in args.peers.split(",") if p]]:
        try:
            learners.append(makers[name](args))
        except ImportError as err:
            print(f"skipping {name}: {err} (make bench installs the peers)")
    print(f"AntMaze U-maze, {args.envs} env(s), utd {args.utd}, batch {BATCH}, {HIDDEN}, {CRITICS} critics x "
          f"{QUANTILES} quantiles; {os.cpu_count()} CPU cores; jax {jax.__version__} on {jax.default_backend()}")
    for learner in learners:  # random steps, then compile and warm up
        learner.run(args.learning_starts + args.warmup)
    rates: dict[str, list[float]] = {learner.name: [] for learner in learners}
    for r in range(args.rounds):
        for learner in learners:
            rates[learner.name].append(args.steps / learner.run(args.steps))
        print(f"round {r + 1}: " + "  ".join(f"{k} {v[-1]:.1f}" for k, v in rates.items()), flush=True)
    median = {k: statistics.median(v) for k, v in rates.items()}
    print("\nlearner        steps/s (median of rounds)")
    for k, v in median.items():
        print(f"{k:14s} {v:8.1f}")
    for k, v in rates.items():
        if k != "gcpi":
            per_round = [g / p for g, p in zip(rates["gcpi"], v)]
            print(f"ratio gcpi / {k}: {median['gcpi'] / median[k]:.2f}x of the medians; per round "
                  f"{' '.join(f'{r:.2f}' for r in per_round)} (median {statistics.median(per_round):.2f}x)")


if __name__ == "__main__":
    main()
