"""AntMaze and PointMaze in the D4RL frame with full-state observations (docs/architecture.md, environment contract).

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
* No task reward and no termination (unless ``terminate_on_flip``, below): tasks (goals, intrinsic
  rewards) are layered on top. The base reward is 0. A 1000-step time limit is added by :func:`make`.
* ``info``: ``xy``, ``escaped`` (x, y outside every free cell: gymnasium-robotics' ant can pass
  through walls), ``flipped`` (torso upside down). With ``terminate_on_flip`` an episode ends
  (``terminated``) at the first flipped step; off by default (thesis: early ends are a design choice).
* Ant model (``ant_model``): ``"gymnasium"`` is gymnasium's ant (motor gear 150, timestep 0.01 s);
  ``"d4rl"`` is D4RL's (30 N m motors, timestep 0.02 s, softer contacts), written out in
  ``assets/ant_d4rl.xml``. Both keep the 29-d observation, the [-1, 1] actions and frame_skip 5.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.resources
import io
import sys
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from gcpi.envs.configs import (  # noqa: F401 (re-exported: the config and the dimensions live there)
    ACT_DIM,
    AGENTS,
    ANT_MODELS,
    DEFAULT_ANT_MODEL,
    EPISODE_STEPS,
    OBS_DIM,
    POSITION_DIMS,
    AntModel,
    EnvConfig,
    _check_agent,
    _check_ant_model,
)
from gcpi.envs.layouts import CELL, START, Layout

POINT_SCALE = CELL  # gymnasium-robotics' PointMaze cell is 1 unit; ours are 4.
FRAME_SKIP = 5  # physics steps per agent step, for both ant models (gymnasium's AntEnv default)


@cache
def ant_xml(ant_model: str = DEFAULT_ANT_MODEL) -> Path:
    """The MJCF file of an ant model: gymnasium's own ``ant.xml`` or our ``assets/ant_d4rl.xml``."""
    _check_ant_model(ant_model)
    if ant_model == "gymnasium":
        from gymnasium.envs.mujoco.ant_v5 import AntEnv

        return Path(sys.modules[AntEnv.__module__].__file__).parent / "assets" / "ant.xml"
    path = Path(str(importlib.resources.files("gcpi.envs") / "assets" / "ant_d4rl.xml"))
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: reinstall gcpi (it is package data)")
    return path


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


def _remove_maze_file(inner: gym.Env) -> None:
    """Delete the maze MJCF gymnasium-robotics wrote for ``inner``: it writes one new file per env into the
    temp directory and never deletes it (seen: 13,741 files after a day of sweeps), and MuJoCo has read it."""
    path = getattr(inner, "tmp_xml_file_path", None)
    if path:
        Path(path).unlink(missing_ok=True)


class MazeEnv(gym.Env):
    """A maze with the ant or the point, observed as one float32 state in the D4RL frame.

    ``ant_model`` picks the ant's MJCF (ignored for the point); ``terminate_on_flip`` ends an episode
    (``terminated=True``) at the first step the ant is flipped (never for the point, which cannot flip).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        agent: str = "ant",
        maze: str = "umaze",
        reset_noise: float = 0.1,
        render_mode: str | None = None,
        ant_model: str = DEFAULT_ANT_MODEL,
        terminate_on_flip: bool = False,
        **robotics_kwargs: Any,
    ) -> None:
        _check_agent(agent)
        _check_ant_model(ant_model)
        if reset_noise < 0 or reset_noise >= CELL / 2:
            raise ValueError(f"reset_noise must lie in [0, {CELL / 2}), got {reset_noise}")
        self.agent, self.maze, self.reset_noise = agent, maze, float(reset_noise)
        self.ant_model = ant_model if agent == "ant" else None
        self.terminate_on_flip = bool(terminate_on_flip)
        self.layout = Layout.get(maze)
        self.render_mode = render_mode
        if agent == "ant":
            if "xml_file" in robotics_kwargs:
                raise TypeError("choose the ant with ant_model, not xml_file (goal poses are computed per model)")
            AntMazeEnv = _robotics("gymnasium_robotics.envs.maze.ant_maze_v5", "AntMazeEnv")
            robotics_kwargs.setdefault("include_cfrc_ext_in_observation", False)
            robotics_kwargs.setdefault("frame_skip", FRAME_SKIP)
            self._inner = AntMazeEnv(maze_map=self.layout.gym_map(), render_mode=render_mode,
                                     xml_file=str(ant_xml(ant_model)), **robotics_kwargs)
            self._scale = 1.0
            # 20 agent steps a second for gymnasium's ant, 10 for D4RL's (its timestep is twice as long)
            self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self._inner.ant_env.dt)}
        else:
            PointMazeEnv = _robotics("gymnasium_robotics.envs.maze.point_maze", "PointMazeEnv")
            self._inner = PointMazeEnv(maze_map=self.layout.gym_map(), render_mode=render_mode, **robotics_kwargs)
            self._scale = POINT_SCALE
        _remove_maze_file(self._inner)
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
        info = self._info(state)
        return state, 0.0, self.terminate_on_flip and info["flipped"], False, info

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
    ant_model: str = DEFAULT_ANT_MODEL,
    terminate_on_flip: bool = False,
    **options: Any,
) -> gym.Env:
    """Build a maze env in the D4RL frame with 1000-step episodes (``options`` go to gymnasium-robotics)."""
    env = MazeEnv(agent=agent, maze=maze, reset_noise=reset_noise, ant_model=ant_model,
                  terminate_on_flip=terminate_on_flip, **options)
    return gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)


SETTLE_TOLERANCE = 1e-8  # max |qvel| (m/s, rad/s) below which the ant counts as at rest
SETTLE_MAX_STEPS = 5000  # agent steps (5 physics steps each) allowed to get there
LIMIT_MARGIN = 1e-6  # rad: goal joint angles are clipped this far inside their ranges


@dataclasses.dataclass(frozen=True)
class SettledPose:
    """Where an ant comes to rest from its initial pose under zero action (see :func:`settled_pose`)."""

    pose: np.ndarray  # (13,) z, quaternion (w, x, y, z), 8 joint angles, as the goal carries them
    raw: np.ndarray  # (13,) the same before the joint angles were clipped into their ranges
    steps: int  # agent steps (frame_skip 5) until every |qvel| < SETTLE_TOLERANCE
    seconds: float  # simulated time of those steps


@cache
def settled_pose(ant_model: str = DEFAULT_ANT_MODEL) -> SettledPose:
    """The ant's rest pose: released from its initial pose and settled under zero action.

    How: the ant's MJCF alone (torso, legs and the floor; no maze) is loaded, the state set to the
    model's initial pose ``qpos0`` (torso at z 0.75, identity orientation, every joint at 0, which is
    outside the ankles' ranges) with zero velocity and zero control, and stepped 5 physics steps at a
    time (one agent step) until every velocity is below ``SETTLE_TOLERANCE`` (1e-8). The joints have
    damping but no stiffness, so the legs fold under the torso's weight until the ankles rest on their
    limits (30 degrees); the hips stay at 0 and the torso level, by symmetry:

    ==========  ==========================  ======  ============================================
    ant_model   settles in (agent steps)    z       joint angles (hip, ankle) x 4, rad
    ==========  ==========================  ======  ============================================
    gymnasium   292 (14.6 s simulated)      0.3825  hips 0; ankles +-0.52356 (4e-5 past the limit)
    d4rl        95 (9.5 s simulated)        0.3799  hips 0; ankles +-0.52344 (1.6e-4 past it)
    ==========  ==========================  ======  ============================================

    with the quaternion (1, 0, 0, 0) to 1e-16. (``steps`` and ``seconds`` hold the figures.) Soft joint
    limits let the ankles rest slightly past their limits; the pose clips the joint angles to
    ``LIMIT_MARGIN`` (1e-6 rad) inside the model's ranges (``raw`` keeps the unclipped values), so every
    goal joint angle lies inside its range, at most 1.6e-4 rad from where the ant rests. Held under
    zero action, an ant set to this pose stays within 1.5e-6 of it in squared distance over the
    non-x,y dimensions for 100 steps (tests/test_envs.py), where ``qpos0`` was 1.23 away. MuJoCo is
    deterministic on one machine, so the pose is computed once per model and cached.
    """
    _check_ant_model(ant_model)
    model = mujoco.MjModel.from_xml_path(str(ant_xml(ant_model)))
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)  # qpos = qpos0, qvel = 0, ctrl = 0
    for step in range(1, SETTLE_MAX_STEPS + 1):
        mujoco.mj_step(model, data, nstep=FRAME_SKIP)
        if np.abs(data.qvel).max() < SETTLE_TOLERANCE:
            break
    else:
        raise RuntimeError(f"the {ant_model} ant did not come to rest within {SETTLE_MAX_STEPS} steps")
    raw = np.array(data.qpos[2:15], dtype=np.float64)
    pose = raw.copy()
    pose[1:5] /= np.linalg.norm(pose[1:5])
    hinge_ranges = model.jnt_range[1:9]  # joint 0 is the torso's free joint
    # LIMIT_MARGIN inside the limits, so that rounding to float32 cannot put an angle back outside
    pose[5:] = np.clip(pose[5:], hinge_ranges[:, 0] + LIMIT_MARGIN, hinge_ranges[:, 1] - LIMIT_MARGIN)
    pose32, raw32 = pose.astype(np.float32), raw.astype(np.float32)
    pose32.setflags(write=False)
    raw32.setflags(write=False)
    return SettledPose(pose32, raw32, step, step * FRAME_SKIP * float(model.opt.timestep))


def goal_state(agent: str, x: float, y: float, ant_model: str = DEFAULT_ANT_MODEL) -> np.ndarray:
    """A full-state goal at (x, y) with zero velocities (thesis 3.2: "an upright standing position
    of the ant with minimal velocity").

    The ant's goal pose is the rest pose of :func:`settled_pose` for ``ant_model`` (z, quaternion and
    joint angles): a pose it can hold under zero action, every joint inside its range. The point's
    goal is (x, y) at rest.
    """
    _check_agent(agent)
    _check_ant_model(ant_model)
    goal = np.zeros(OBS_DIM[agent], dtype=np.float32)
    goal[:2] = (x, y)
    if agent == "ant":
        goal[2:15] = settled_pose(ant_model).pose
    return goal


def at_rest(agent: str, states: np.ndarray) -> np.ndarray:
    """``states`` (..., obs_dim) with every velocity set to zero: the pose held still, as a goal has it."""
    _check_agent(agent)
    rest = np.array(states, dtype=np.float32)
    rest[..., POSITION_DIMS[agent]:] = 0.0
    return rest


def evaluation_goals(agent: str, maze: str, ant_model: str = DEFAULT_ANT_MODEL) -> np.ndarray:
    """(G, obs_dim) evaluation goals: every free-cell centre in corridor order from the start.

    For the U-maze these are the thesis' seven goals (0,0) (4,0) (8,0) (8,4) (8,8) (4,8) (0,8).
    Each is :func:`goal_state` at the centre (the ant's settled pose of ``ant_model``).
    """
    from gcpi.envs.layouts import free_cell_centres

    return np.stack([goal_state(agent, float(x), float(y), ant_model) for x, y in free_cell_centres(maze)])


def xy(obs: np.ndarray) -> np.ndarray:
    """The x, y positions of states (or goals) ``obs[..., obs_dim]``."""
    return np.asarray(obs)[..., :2]
