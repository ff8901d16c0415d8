"""Goal-reaching evaluation on a maze's evaluation goals (thesis chapter 4; docs/architecture.md, metrics naming).

Any policy is evaluated by the same code: the evaluator takes a :data:`Policy`, a callable from a batch
of observations (state, goal) to actions in [-1, 1]; :func:`tqc_policy` wraps TQC's deterministic actor,
and any other learner passes its own. Every evaluation goal gets ``episodes`` episodes,
all stepped together: one policy call per step for the G x E envs.

Success follows OGBench: x, y within ``success_radius`` of the goal at any step from the first action
on (t >= 1; the start state does not count, else the start cell would succeed for free). Per goal:
``success`` (at any step t >= 1), ``final_success`` (at the last step), ``min_distance`` (over t >= 1)
and ``final_distance`` (the thesis' plots), each the mean over the goal's episodes.

The headline ``success`` and ``final_success`` are the means over the goals other than the start cell:
an idle policy stays within the radius of its start, so counting the start cell's goal would give it
1/G for doing nothing. The start cell's goal is the one within ``success_radius`` of the start
position (0, 0), found by position, not by index. ``success_all_goals`` averages every goal, the start
cell's included; ``final_distance`` is the mean over all goals. Escapes (x, y outside every free cell at
any step t >= 1) and flips (ant only) are counted over all episodes.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from gcpi.algorithms import tqc
from gcpi.envs import EnvConfig, is_flipped
from gcpi.phases.configs import EvaluationConfig
from gcpi.phases.online import scale_action

Policy = Callable[[np.ndarray], np.ndarray]
"""``policy(obs) -> action``: obs is an (N, obs_dim + goal_dim) float32 host array (state, then goal),
action an (N, act_dim) host array in [-1, 1] (mapped onto the env's action box by the evaluator)."""

START_XY = np.zeros(2, dtype=np.float32)
"""Where every episode starts (up to the reset noise): the centre of the maze's first cell, (0, 0)."""


def goal_label(goal: np.ndarray) -> str:
    """A metric-name-safe label for a goal's x, y: ``goal_8_0`` for (8, 0)."""
    x, y = (float(v) for v in np.asarray(goal)[:2])
    return "goal_" + "_".join(f"{v:g}".replace("-", "m").replace(".", "p") for v in (x, y))


def tqc_policy(agent: tqc.TQCState) -> Policy:
    """TQC's deterministic policy (the tanh of the actor's mean) as a :data:`Policy`: one ``tqc.act``
    dispatch per call, the host observations passed straight into the jit."""
    key = jax.random.PRNGKey(0)  # unused by the deterministic action; act's signature wants one

    def policy(obs: np.ndarray) -> np.ndarray:
        return np.asarray(tqc.act(agent, obs, key, deterministic=True))

    return policy


class GoalEvaluator:
    """Runs a policy on every evaluation goal; builds its envs once.

    Episode ``e`` of goal ``g`` runs in env ``g * episodes + e``, reset with seed
    ``seed * 100_003 + g * episodes + e``: the same episodes on every call.
    """

    def __init__(self, env: EnvConfig, goals: np.ndarray, config: EvaluationConfig, seed: int = 0) -> None:
        self.goals = np.asarray(goals, dtype=np.float32)
        self.config, self.seed = config, seed
        self.steps = config.max_episode_steps or env.max_episode_steps
        self.labels = [goal_label(goal) for goal in self.goals]
        # Per goal: whether it lies within the success radius of the start (left out of the headline).
        self.is_start_cell = np.linalg.norm(self.goals[:, :2] - START_XY, axis=1) <= config.success_radius
        if self.is_start_cell.all():
            raise ValueError(f"every evaluation goal lies within {config.success_radius} of the start "
                             f"{tuple(START_XY.tolist())}: the headline success would average no goal")
        self._ant = env.agent == "ant"
        # Plain maze envs (no time limit, no goal wrapper): the evaluator owns the horizon and the goal.
        self._envs = [env.make().unwrapped for _ in range(len(self.goals) * config.episodes)]
        self._goal_of = np.repeat(np.arange(len(self.goals)), config.episodes)

    def __call__(self, policy: Policy) -> dict[str, float]:
        """Evaluate ``policy``; returns per-goal and aggregate metrics (names without an ``eval/`` prefix)."""
        if not callable(policy):
            raise TypeError(f"GoalEvaluator takes a policy(obs) -> action, got {type(policy).__name__}; "
                            "for a TQC agent pass tqc_policy(agent)")
        goals = self.goals[self._goal_of]
        states = np.stack([env.reset(seed=self.seed * 100_003 + i)[0] for i, env in enumerate(self._envs)])
        n, space = len(states), self._envs[0].action_space
        min_distance = np.full(n, np.inf, dtype=np.float32)  # over t >= 1: the start state does not count
        escaped, flipped = np.zeros(n, bool), np.zeros(n, bool)
        for _ in range(self.steps):
            action = np.asarray(policy(np.concatenate([states, goals], axis=1)))
            if action.shape != (n, *space.shape):
                raise ValueError(f"the policy returned actions of shape {action.shape}, expected {(n, *space.shape)}")
            action = scale_action(action, space)
            for i, env in enumerate(self._envs):
                states[i], _, _, _, info = env.step(action[i])
                escaped[i] |= info["escaped"]
            if self._ant:
                flipped |= is_flipped(states)
            min_distance = np.minimum(min_distance, np.linalg.norm(states[:, :2] - goals[:, :2], axis=1))
        final_distance = np.linalg.norm(states[:, :2] - goals[:, :2], axis=1)
        success = min_distance <= self.config.success_radius
        final_success = final_distance <= self.config.success_radius

        metrics: dict[str, float] = {}
        success_of_goal, final_success_of_goal = [], []
        for g, label in enumerate(self.labels):
            mine = self._goal_of == g
            metrics[f"{label}/final_distance"] = float(final_distance[mine].mean())
            metrics[f"{label}/min_distance"] = float(min_distance[mine].mean())
            metrics[f"{label}/success"] = float(success[mine].mean())
            metrics[f"{label}/final_success"] = float(final_success[mine].mean())
            success_of_goal.append(metrics[f"{label}/success"])
            final_success_of_goal.append(metrics[f"{label}/final_success"])
        headline = ~self.is_start_cell
        metrics.update({
            "success": float(np.mean(np.array(success_of_goal)[headline])),
            "final_success": float(np.mean(np.array(final_success_of_goal)[headline])),
            "success_all_goals": float(np.mean(success_of_goal)),
            "final_distance": float(final_distance.mean()),
            "escapes": float(escaped.sum()),
            "flips": float(flipped.sum()),
        })
        return metrics

    def close(self) -> None:
        for env in self._envs:
            env.close()
