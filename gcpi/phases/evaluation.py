"""Goal-reaching evaluation on a maze's evaluation goals (thesis chapter 4; DESIGN.md, metrics per goal).

Every evaluation goal gets ``episodes`` episodes of the deterministic policy, all stepped together:
one batched ``act`` per step for the G x E envs. Per goal: the final x, y distance (the thesis' plots),
the minimum distance, and success (x, y within ``success_radius`` at any step, OGBench's criterion).
Escapes (x, y outside every free cell at any step) and flips are counted over all episodes.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from gcpi._fields import option
from gcpi.algorithms import tqc
from gcpi.envs import EnvConfig, is_flipped
from gcpi.phases.online import scale_action


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """When and how the goal policy is evaluated (the platform's ``evaluation`` section)."""

    every: int = option(100_000, "env steps between evaluations; 0 = only at the end", ge=0)
    episodes: int = option(10, "episodes per evaluation goal", ge=1)
    success_radius: float = option(0.5, "success: x, y within this distance at any step", gt=0.0)
    max_episode_steps: int = option(0, "steps per evaluation episode; 0 = the env's time limit", ge=0)


def goal_label(goal: np.ndarray) -> str:
    """A metric-name-safe label for a goal's x, y: ``goal_8_0`` for (8, 0)."""
    x, y = (float(v) for v in np.asarray(goal)[:2])
    return "goal_" + "_".join(f"{v:g}".replace("-", "m").replace(".", "p") for v in (x, y))


class GoalEvaluator:
    """Runs the deterministic goal policy on every evaluation goal; builds its envs once."""

    def __init__(self, env: EnvConfig, goals: np.ndarray, config: EvaluationConfig, seed: int = 0) -> None:
        self.goals = np.asarray(goals, dtype=np.float32)
        self.config, self.seed = config, seed
        self.steps = config.max_episode_steps or env.max_episode_steps
        self._ant = env.agent == "ant"
        # Plain maze envs (no time limit, no goal wrapper): the evaluator owns the horizon and the goal.
        self._envs = [env.make().unwrapped for _ in range(len(self.goals) * config.episodes)]
        self._goal_of = np.repeat(np.arange(len(self.goals)), config.episodes)

    def __call__(self, agent: tqc.TQCState) -> dict[str, float]:
        """Evaluate ``agent``; returns per-goal and aggregate metrics (names without an ``eval/`` prefix)."""
        goals = self.goals[self._goal_of]
        states = np.stack([env.reset(seed=self.seed * 100_003 + i)[0] for i, env in enumerate(self._envs)])
        start = np.linalg.norm(states[:, :2] - goals[:, :2], axis=1)
        min_dist, escaped, flipped = start.copy(), np.zeros(len(states), bool), np.zeros(len(states), bool)
        key, space = jax.random.PRNGKey(0), self._envs[0].action_space
        for _ in range(self.steps):
            obs = np.concatenate([states, goals], axis=1)
            action = scale_action(np.asarray(tqc.act(agent, obs, key, deterministic=True)), space)
            for i, env in enumerate(self._envs):
                states[i], _, _, _, info = env.step(action[i])
                escaped[i] |= info["escaped"]
            if self._ant:
                flipped |= is_flipped(states)
            min_dist = np.minimum(min_dist, np.linalg.norm(states[:, :2] - goals[:, :2], axis=1))
        final = np.linalg.norm(states[:, :2] - goals[:, :2], axis=1)
        success = min_dist <= self.config.success_radius

        metrics: dict[str, float] = {}
        for g, goal in enumerate(self.goals):
            mine = self._goal_of == g
            label = goal_label(goal)
            metrics[f"{label}/final_distance"] = float(final[mine].mean())
            metrics[f"{label}/min_distance"] = float(min_dist[mine].mean())
            metrics[f"{label}/success"] = float(success[mine].mean())
        metrics.update({
            "final_distance": float(final.mean()),
            "success": float(success.mean()),
            "escapes": float(escaped.sum()),
            "flips": float(flipped.sum()),
        })
        return metrics

    def close(self) -> None:
        for env in self._envs:
            env.close()
