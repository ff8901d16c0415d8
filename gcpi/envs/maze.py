"""AntMaze and PointMaze in the D4RL frame with full-state observations (DESIGN.md, environment contract).

Built on gymnasium-robotics (AntMaze v5, PointMaze v3). What this module changes:

* Frame: gymnasium-robotics centres the maze on the origin and puts map row 0 at the top. We pass it
  the D4RL layout with its rows reversed, so D4RL rows grow with y, and translate once so that the
  start cell's centre is (0, 0). Only a translation: the physics keeps its handedness.
* Observation: one float32 vector. Ant (29): x, y, z, quaternion (w, x, y, z), 8 joint angles,
  torso linear velocity (3), torso angular velocity (3), 8 joint velocities. Point (4): x, y, vx, vy.
* PointMaze: gymnasium-robotics fixes its cells at 1 unit. We keep its physics and scale the
  observation by 4 in this wrapper (positions and velocities), so cells, goals and radii are those of
  the ant's maze. The point's actions are unchanged.
* Reset noise: uniform +-``reset_noise`` units around (0, 0) (default 0.1, not gymnasium-robotics' +-1).
* No task reward and no termination: tasks (goals, intrinsic rewards) are layered on top. The base
  reward is 0. A 1000-step time limit is added by :func:`make`.
* ``info``: ``xy``, ``escaped`` (x, y outside every free cell: gymnasium-robotics' ant can pass
  through walls), ``flipped`` (torso upside down).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
from functools import cache
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np

from gcpi._fields import option
from gcpi.envs.layouts import CELL, START, Layout

AGENTS = ("ant", "point")
OBS_DIM = {"ant": 29, "point": 4}
ACT_DIM = {"ant": 8, "point": 2}
EPISODE_STEPS = 1000
POINT_SCALE = CELL  # gymnasium-robotics' PointMaze cell is 1 unit; ours are 4.


def _check_agent(agent: str) -> None:
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; expected one of {', '.join(AGENTS)}")


def _gym_offset(layout: Layout) -> np.ndarray:
    """D4RL xy minus gymnasium-robotics xy (in 4-unit cells) for this layout: a pure translation."""
    rows, cols = layout.grid.shape
    gym_row = rows - 1 - START[0]
    gym_x = (START[1] + 0.5) * CELL - cols * CELL / 2
    gym_y = rows * CELL / 2 - (gym_row + 0.5) * CELL
    return -np.array([gym_x, gym_y], dtype=np.float64)


def _robotics(module: str, name: str) -> type:
    """A gymnasium-robotics class, imported without the notice about Adroit envs it prints on import."""
    with contextlib.redirect_stderr(io.StringIO()):  # exceptions still propagate
        return getattr(importlib.import_module(module), name)


def is_flipped(obs: np.ndarray) -> np.ndarray:
    """True where an ant's torso is upside down (its up axis points below the horizon)."""
    q = np.asarray(obs)[..., 3:7]
    up_z = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return up_z < 0.0


class MazeEnv(gym.Env):
    """A maze with the ant or the point, observed as one float32 state in the D4RL frame."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        agent: str = "ant",
        maze: str = "umaze",
        reset_noise: float = 0.1,
        render_mode: str | None = None,
        **robotics_kwargs: Any,
    ) -> None:
        _check_agent(agent)
        if reset_noise < 0 or reset_noise >= CELL / 2:
            raise ValueError(f"reset_noise must lie in [0, {CELL / 2}), got {reset_noise}")
        self.agent, self.maze, self.reset_noise = agent, maze, float(reset_noise)
        self.layout = Layout.get(maze)
        self.render_mode = render_mode
        if agent == "ant":
            AntMazeEnv = _robotics("gymnasium_robotics.envs.maze.ant_maze_v5", "AntMazeEnv")
            robotics_kwargs.setdefault("include_cfrc_ext_in_observation", False)
            self._inner = AntMazeEnv(maze_map=self.layout.gym_map(), render_mode=render_mode, **robotics_kwargs)
            self._scale = 1.0
        else:
            PointMazeEnv = _robotics("gymnasium_robotics.envs.maze.point_maze", "PointMazeEnv")
            self._inner = PointMazeEnv(maze_map=self.layout.gym_map(), render_mode=render_mode, **robotics_kwargs)
            self._scale = POINT_SCALE
        # gymnasium-robotics draws reset noise as U(-range, range) * its cell size; its cell is 4 / scale.
        self._inner.position_noise_range = self.reset_noise / CELL
        self._offset = _gym_offset(self.layout)
        dim = OBS_DIM[agent]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.action_space = self._inner.action_space

    # -- conversion -------------------------------------------------------------------------------
    def _state(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        xy = obs["achieved_goal"] * self._scale + self._offset
        if self.agent == "ant":
            rest = obs["observation"]
        else:
            rest = obs["observation"][2:] * self._scale
        return np.concatenate([xy, rest]).astype(np.float32)

    def _info(self, state: np.ndarray) -> dict[str, Any]:
        xy = state[:2]
        escaped = not bool(self.layout.is_free(xy))
        flipped = bool(is_flipped(state)) if self.agent == "ant" else False
        return {"xy": xy.copy(), "escaped": escaped, "flipped": flipped}

    # -- gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self._inner.reset(seed=seed)
        state = self._state(obs)
        return state, self._info(state)

    def step(self, action):
        obs, _, _, _, _ = self._inner.step(np.asarray(action, dtype=np.float64))
        state = self._state(obs)
        return state, 0.0, False, False, self._info(state)

    def render(self):
        return self._inner.render()

    def close(self) -> None:
        self._inner.close()


def make(
    agent: str = "ant",
    maze: str = "umaze",
    *,
    max_episode_steps: int = EPISODE_STEPS,
    reset_noise: float = 0.1,
    **options: Any,
) -> gym.Env:
    """Build a maze env in the D4RL frame with 1000-step episodes (``options`` go to gymnasium-robotics)."""
    env = MazeEnv(agent=agent, maze=maze, reset_noise=reset_noise, **options)
    return gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Which maze to build and how; ``make()`` builds it (the platform's ``env`` section)."""

    agent: Literal["ant", "point"] = option("ant", "the agent: ant (29-d state) or point (4-d)")
    maze: Literal["umaze", "medium", "large"] = option("umaze", "the D4RL layout")
    max_episode_steps: int = option(EPISODE_STEPS, "time limit of an episode, agent steps", ge=1)
    reset_noise: float = option(0.1, "uniform start noise around (0, 0), units", ge=0.0, lt=CELL / 2)

    def __post_init__(self) -> None:
        _check_agent(self.agent)
        Layout.get(self.maze)

    def make(self, **options: Any) -> gym.Env:
        """The env this config describes."""
        return make(self.agent, self.maze, max_episode_steps=self.max_episode_steps,
                    reset_noise=self.reset_noise, **options)


@cache
def _standing_pose(agent: str) -> np.ndarray:
    """The ant's initial pose (model qpos0): z, quaternion and joint angles, as a read-only array."""
    if agent == "point":
        return np.zeros(0, dtype=np.float32)
    env = MazeEnv("ant", "umaze")
    qpos0 = np.asarray(env._inner.ant_env.init_qpos, dtype=np.float32)
    env.close()
    pose = qpos0[2:].copy()
    pose.setflags(write=False)
    return pose


def goal_state(agent: str, x: float, y: float) -> np.ndarray:
    """A full-state goal at (x, y): the agent's upright initial pose with zero velocities (thesis 3.2)."""
    _check_agent(agent)
    goal = np.zeros(OBS_DIM[agent], dtype=np.float32)
    goal[:2] = (x, y)
    pose = _standing_pose(agent)
    goal[2 : 2 + pose.size] = pose
    return goal


def evaluation_goals(agent: str, maze: str) -> np.ndarray:
    """(G, obs_dim) evaluation goals: every free-cell centre in corridor order from the start.

    For the U-maze these are the thesis' seven goals (0,0) (4,0) (8,0) (8,4) (8,8) (4,8) (0,8).
    """
    from gcpi.envs.layouts import free_cell_centres

    return np.stack([goal_state(agent, float(x), float(y)) for x, y in free_cell_centres(maze)])


def xy(obs: np.ndarray) -> np.ndarray:
    """The x, y positions of states (or goals) ``obs[..., obs_dim]``."""
    return np.asarray(obs)[..., :2]
