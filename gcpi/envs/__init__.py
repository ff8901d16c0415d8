"""Mazes in the D4RL frame with full-state goals (AntMaze, PointMaze).

The config (``EnvConfig``), the agents' dimensions and the layouts import neither MuJoCo nor gymnasium
and load with the package; the envs themselves (``make``, ``MazeEnv``, ``GoalConditioned``, the goal
states...) load on first use, so validating an experiment file does not start the physics.
"""

from __future__ import annotations

import importlib
from typing import Any

from gcpi.envs.configs import (
    ACT_DIM,
    AGENTS,
    ANT_MODELS,
    DEFAULT_ANT_MODEL,
    EPISODE_STEPS,
    OBS_DIM,
    POSITION_DIMS,
    EnvConfig,
)
from gcpi.envs.layouts import MAZES, Layout, free_cell_centres

_LAZY = {
    **dict.fromkeys(("GoalConditioned", "representation_reward", "state_distance_reward", "uniform_goals",
                     "xy_distance_reward"), "gcpi.envs.goal_conditioned"),
    **dict.fromkeys(("MazeEnv", "SettledPose", "ant_xml", "at_rest", "evaluation_goals", "goal_state",
                     "is_flipped", "make", "settled_pose", "xy"), "gcpi.envs.maze"),
}
"""The names that import MuJoCo or gymnasium: each from its module, on first use."""

__all__ = [
    "ACT_DIM",
    "AGENTS",
    "ANT_MODELS",
    "DEFAULT_ANT_MODEL",
    "EPISODE_STEPS",
    "MAZES",
    "OBS_DIM",
    "POSITION_DIMS",
    "EnvConfig",
    "GoalConditioned",
    "Layout",
    "MazeEnv",
    "SettledPose",
    "ant_xml",
    "at_rest",
    "evaluation_goals",
    "free_cell_centres",
    "goal_state",
    "is_flipped",
    "make",
    "representation_reward",
    "settled_pose",
    "state_distance_reward",
    "uniform_goals",
    "xy",
    "xy_distance_reward",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
