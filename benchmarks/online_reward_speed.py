"""The goal phase's steps/s with an encoder trained online (thesis 4.2) against a frozen encoder, side by side.

Each variant is the goal phase itself (``goal.run`` on a memory context, nothing else changed): TQC at the
thesis' batch 512 and 2x256 on AntMaze U (``--agent point`` for PointMaze), one env, one update per env
step, the seven evaluation goals as training goals (no dataset needed), rewarded by -||f(s') - f(g)||^2 in

* ``frozen``: a 3x256 encoder (``z_dim`` 32) loaded from an artifact, never trained -- the GC-pi reward's
  cost on the device (a fresh encoder: the cost does not depend on its weights);
* ``simclr``: the same encoder trained online by SimCLR on each update's batch (thesis 4.2), then rewarding it;
* ``inverse_dynamics``: the same, trained by inverse dynamics;
* ``simclr/k`` (with ``--every k``): SimCLR learning on every k-th update batch only (``goal.repr_every``);
* ``random`` (with ``--with-random``): the thesis' random-net reward, computed on the host only.

A run takes ``--learning-starts`` random steps, then ``--steps`` more; its speed is the median of the
loop's own ``steps_per_s`` reports after the first ``--warmup`` reports of learning (the compile). The
variants take turns for ``--rounds`` rounds (the machine's drift hits all alike); the median over rounds
and each online variant's ratio to ``frozen`` are printed (the issue's target: >= 0.70).

    nice -n 5 python benchmarks/online_reward_speed.py --every 4       # AntMaze, 25 min on 2 cores
    nice -n 5 python benchmarks/online_reward_speed.py --agent point --steps 6000

Measured (2026-12-24, AntMaze U, TQC 2x256 at batch 512, 1 env, utd 1, 4000 steps a run, 3 rounds, alone on the
shared 2-core machine but for ~4 min of unit tests during round 1; median over rounds, per-round ratios in
brackets):

    frozen              62.1 steps/s
    simclr              25.9 steps/s   0.42x  (0.51 0.48 0.40)
    inverse_dynamics    39.1 steps/s   0.63x  (0.70 0.75 0.61)
    simclr/4            47.4 steps/s   0.76x  (0.78 0.78 0.74)

SimCLR learning on every batch, as the thesis' 4.2 ran it, keeps 42% of the frozen run's speed: one update on
512 pairs costs more than the TQC update it rides with (31 ms against 17 ms, timed alone on PointMaze's sizes),
about half of it the 1024 x 1024 similarity matrix and its backward pass, and a CPU has nothing idle to hide it
in. Learning on every 4th batch (``goal.repr_every: 4``) keeps 76%. Inverse dynamics (one small MLP) 63%.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

VARIANTS = ("frozen", "simclr", "inverse_dynamics")


def goal_config(args: argparse.Namespace, reward: str, encoder_dir: Path, every: int = 1):
    """The goal phase's sections of one variant."""
    from gcpi.algorithms.configs import TQCConfig
    from gcpi.envs import EnvConfig
    from gcpi.phases import goal
    from gcpi.phases.configs import EvaluationConfig, OnlineConfig

    report = args.report_every
    return goal.GoalSections(
        env=EnvConfig(agent=args.agent, maze="umaze"),
        tqc=TQCConfig(hidden=(args.hidden,) * 2, batch_size=args.batch),
        train=OnlineConfig(total_steps=args.learning_starts + args.steps, learning_starts=args.learning_starts,
                           report_every=report, checkpoint_every=0, buffer_size=args.learning_starts + args.steps),
        evaluation=EvaluationConfig(every=0, episodes=1, max_episode_steps=2),
        goal=goal.GoalConfig(reward=reward, goals="eval_goals", encoder=str(encoder_dir) if reward == "encoder" else "",
                             repr_every=every),
        data=goal.GoalDataConfig(dataset=""))


def steps_per_s(args: argparse.Namespace, variant: str, encoder_dir: Path, seed: int) -> float:
    """One run of ``variant``: the median of its steps/s reports after the warm-up."""
    from gcpi.phases import goal
    from gcpi.phases.context import MemoryContext

    reward, _, every = ("encoder" if variant == "frozen" else variant).partition("/")
    ctx = MemoryContext(seed=seed)
    goal.run(goal_config(args, reward, encoder_dir, int(every or 1)), ctx)
    rates = [m["steps_per_s"] for step, m in ctx.reports if "steps_per_s" in m and step > args.learning_starts]
    kept = rates[args.warmup:]
    if not kept:
        raise SystemExit(f"{variant}: {len(rates)} reports of learning, none after the {args.warmup} of warm-up; "
                         "raise --steps or lower --report-every")
    return statistics.median(kept)


def frozen_encoder(directory: Path, agent: str) -> Path:
    """A fresh 3x256 encoder (z_dim 32) of the agent's states, saved as the represent phase saves one."""
    import jax
    import numpy as np

    from gcpi.algorithms.representation import encoder
    from gcpi.data.artifacts import save_encoder
    from gcpi.envs import OBS_DIM

    dim = OBS_DIM[agent]
    params = encoder.init(jax.random.PRNGKey(0), np.zeros(dim), np.ones(dim))
    return save_encoder(directory / "encoder", params, {"learner": "benchmark (untrained)"})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agent", choices=["ant", "point"], default="ant")
    parser.add_argument("--steps", type=int, default=4000, help="env steps of learning per run")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--report-every", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=1, help="reports of learning left out (the compile)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--every", type=int, nargs="*", default=[], help="also SimCLR at goal.repr_every k")
    parser.add_argument("--with-random", action="store_true", help="also the random-net reward (host only)")
    args = parser.parse_args()
    variants = VARIANTS + tuple(f"simclr/{k}" for k in args.every) + (("random",) if args.with_random else ())
    rates: dict[str, list[float]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="gcpi-online-speed-") as tmp:
        encoder_dir = frozen_encoder(Path(tmp), args.agent)
        for r in range(args.rounds):
            for variant in variants:
                rates[variant].append(steps_per_s(args, variant, encoder_dir, seed=r))
                print(f"round {r}: {variant:17s} {rates[variant][-1]:7.1f} steps/s", flush=True)
    print(f"\n{args.agent}, TQC 2x{args.hidden} batch {args.batch}, 1 env, utd 1, {args.steps} steps a run, "
          f"{args.rounds} rounds")
    median = {k: statistics.median(v) for k, v in rates.items()}
    for k, v in median.items():
        line = f"{k:17s} {v:7.1f} steps/s"
        if k != "frozen":
            per_round = [a / b for a, b in zip(rates[k], rates["frozen"], strict=True)]
            line += (f"   {v / median['frozen']:.2f}x frozen (per round {' '.join(f'{x:.2f}' for x in per_round)})")
        print(line)


if __name__ == "__main__":
    main()
