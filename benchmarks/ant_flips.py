"""How often the ant turns over under uniform random actions, for each ant model (issue 11).

A flipped ant (torso up axis below the horizon, :func:`gcpi.envs.is_flipped`) seldom rights itself and the maze never ends its episode, so an explorer that flips early spends the rest of the
episode on its back. This runs, for each ``ant_model`` and seed, ``--episodes`` episodes of 1000
uniform random actions in [-1, 1] (the U-maze, the default start noise, no termination on flip) and
prints, per model and seed:

* ``flip events / 1k steps``: upright -> flipped transitions per 1000 steps;
* ``eps flipped``: episodes flipped at some step, and ``eps end flipped``: flipped at their last step;
* ``steps flipped``: the share of all steps spent flipped;
* ``first flip``: the median step of an episode's first flip (over the episodes that flipped);
* ``reach``: the median over episodes of the farthest x, y distance from the start (a model that
  never flips because it cannot move would be no better).

Run: ``.venv/bin/python benchmarks/ant_flips.py [--seeds 0 1 2 3 4] [--episodes 2]`` (about 30 s for
the defaults on one core). The same counts for an RND explorer come from the explore phase
(``gcpi run`` with ``explore.method: rnd`` and ``env.ant_model`` set: its ``explore/flips`` metric).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from gcpi import envs
from gcpi.envs.maze import ANT_MODELS


@dataclass
class FlipCounts:
    """Flip counts over the episodes of one model and seed."""

    steps: int = 0
    flip_events: int = 0
    steps_flipped: int = 0
    episodes: int = 0
    episodes_flipped: int = 0
    episodes_end_flipped: int = 0
    first_flips: list[int] | None = None
    reaches: list[float] | None = None


def run_random(ant_model: str, seed: int, episodes: int, steps: int = envs.EPISODE_STEPS) -> FlipCounts:
    """``episodes`` episodes of ``steps`` uniform random actions (seeded) with the ``ant_model`` ant."""
    env = envs.make("ant", "umaze", ant_model=ant_model, max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    counts = FlipCounts(first_flips=[], reaches=[])
    for episode in range(episodes):
        state, info = env.reset(seed=seed * 1000 + episode)
        was_flipped, first, start, reach = bool(info["flipped"]), None, state[:2].copy(), 0.0
        for t in range(1, steps + 1):
            state, _, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, size=8))
            flipped = bool(info["flipped"])
            reach = max(reach, float(np.linalg.norm(state[:2] - start)))
            counts.steps += 1
            counts.steps_flipped += flipped
            if flipped and not was_flipped:
                counts.flip_events += 1
                first = t if first is None else first
            was_flipped = flipped
            if terminated or truncated:
                break
        counts.episodes += 1
        counts.episodes_flipped += first is not None
        counts.episodes_end_flipped += was_flipped
        if first is not None:
            counts.first_flips.append(first)
        counts.reaches.append(reach)
    env.close()
    return counts


def _row(name: str, seed: str, t: FlipCounts) -> str:
    first = f"{np.median(t.first_flips):.0f}" if t.first_flips else "-"
    return (f"| {name:9} | {seed:>4} | {t.steps:6d} | {1000 * t.flip_events / t.steps:8.2f} | "
            f"{t.episodes_flipped:5d}/{t.episodes:<5d} | {t.episodes_end_flipped:7d}/{t.episodes:<7d} | "
            f"{100 * t.steps_flipped / t.steps:12.1f}% | {first:>10} | {np.median(t.reaches):5.2f} |")


def main(argv: list[str] | None = None) -> None:
    """Print the flip table for both ant models."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=4, help="1000-step episodes per seed")
    parser.add_argument("--models", nargs="+", default=list(ANT_MODELS), choices=ANT_MODELS)
    args = parser.parse_args(argv)

    print("uniform random actions, U-maze, 1000-step episodes, no termination on flip")
    print("| ant_model | seed |  steps | flips/1k | eps flipped | eps end flipped | steps flipped | first flip | reach |")
    print("|-----------|------|--------|----------|-------------|-----------------|---------------|------------|-------|")
    for model in args.models:
        start = time.perf_counter()
        total = FlipCounts(first_flips=[], reaches=[])
        for seed in args.seeds:
            t = run_random(model, seed, args.episodes)
            print(_row(model, str(seed), t))
            for field in ("steps", "flip_events", "steps_flipped", "episodes", "episodes_flipped",
                          "episodes_end_flipped"):
                setattr(total, field, getattr(total, field) + getattr(t, field))
            total.first_flips += t.first_flips
            total.reaches += t.reaches
        print(_row(model, "all", total) + f"  ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
