"""Goal-conditioned wrapper: observation = concat(state, goal), reward from a pluggable distance.

Rewards follow thesis eq. 2.10 / 2.11: ``r = -||f(s') - f(g)||^2`` for a map ``f`` (x, y; the full
state; later a learned representation). Reward functions take batched arrays ``(..., obs_dim)``, so
the same function serves one env, a vector env and a replay batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
GoalSampler = Callable[[np.random.Generator], np.ndarray]


def xy_distance_reward(next_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Negative squared x, y distance between states and goals (eq. 2.10 in x, y space)."""
    diff = np.asarray(next_state)[..., :2] - np.asarray(goal)[..., :2]
    return -np.sum(diff * diff, axis=-1)


def state_distance_reward(next_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Negative squared distance in the full state space (eq. 2.10)."""
    diff = np.asarray(next_state) - np.asarray(goal)
    return -np.sum(diff * diff, axis=-1)


def representation_reward(encode: Callable[[np.ndarray], np.ndarray]) -> RewardFn:
    """Negative squared distance in a representation ``z = encode(s)`` (eq. 2.11)."""

    def reward(next_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        diff = np.asarray(encode(next_state)) - np.asarray(encode(goal))
        return -np.sum(diff * diff, axis=-1)

    return reward


def uniform_goals(goals: np.ndarray) -> GoalSampler:
    """A sampler drawing one of ``goals`` (G, obs_dim) uniformly at every reset."""
    goals = np.asarray(goals, dtype=np.float32)
    if goals.ndim != 2 or len(goals) == 0:
        raise ValueError(f"goals must be a non-empty (G, obs_dim) array, got shape {goals.shape}")
    return lambda rng: goals[rng.integers(len(goals))]


class GoalConditioned(gym.Wrapper):
    """Condition a maze env on a goal drawn at every reset; the reward is ``reward_fn(s', g)``.

    ``info`` gains ``goal`` and ``distance_xy`` (the x, y distance to the goal, for evaluation).
    A goal can be fixed for one episode with ``reset(options={"goal": g})``. ``goal`` is the one
    observed and rewarded: the one drawn at the reset, until a guide sets it to a subgoal
    (``vector_env.set_attr("goal", ...)``).
    """

    def __init__(self, env: gym.Env, goal_sampler: GoalSampler, reward_fn: RewardFn = xy_distance_reward):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise TypeError(f"GoalConditioned needs a flat Box observation space, got {space}")
        self.state_dim = space.shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2 * self.state_dim,), dtype=np.float32)
        self.goal_sampler, self.reward_fn = goal_sampler, reward_fn
        self.goal = np.zeros(self.state_dim, dtype=np.float32)

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return np.concatenate([state, self.goal]).astype(np.float32)

    def _annotate(self, state: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        info["goal"] = self.goal.copy()
        info["distance_xy"] = float(np.linalg.norm(state[:2] - self.goal[:2]))
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        state, info = self.env.reset(seed=seed, options=options)
        if options and "goal" in options:
            goal = np.array(options["goal"], dtype=np.float32)
        else:
            goal = np.array(self.goal_sampler(self.np_random), dtype=np.float32)  # a copy: samplers may share
        if goal.shape != (self.state_dim,):
            raise ValueError(f"a goal must have shape ({self.state_dim},), got {goal.shape}")
        self.goal = goal
        return self._observe(state), self._annotate(state, info)

    def step(self, action):
        state, _, terminated, truncated, info = self.env.step(action)
        reward = float(self.reward_fn(state, self.goal))
        return self._observe(state), reward, terminated, truncated, self._annotate(state, info)
