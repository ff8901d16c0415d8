"""Mazes in the D4RL frame with full-state goals (AntMaze, PointMaze)."""

from gcpi.envs.goal_conditioned import (
    GoalConditioned,
    representation_reward,
    state_distance_reward,
    uniform_goals,
    xy_distance_reward,
)
from gcpi.envs.layouts import MAZES, Layout, free_cell_centres
from gcpi.envs.maze import (
    ACT_DIM,
    AGENTS,
    EPISODE_STEPS,
    OBS_DIM,
    EnvConfig,
    MazeEnv,
    evaluation_goals,
    goal_state,
    is_flipped,
    make,
    xy,
)

__all__ = [
    "ACT_DIM",
    "AGENTS",
    "EPISODE_STEPS",
    "MAZES",
    "OBS_DIM",
    "EnvConfig",
    "GoalConditioned",
    "Layout",
    "MazeEnv",
    "evaluation_goals",
    "free_cell_centres",
    "goal_state",
    "is_flipped",
    "make",
    "representation_reward",
    "state_distance_reward",
    "uniform_goals",
    "xy",
    "xy_distance_reward",
]
