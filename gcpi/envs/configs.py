"""The maze env's config (the ``env`` section) and the agents' dimensions, in a module that imports neither
MuJoCo nor gymnasium: validating an experiment file reads them, and the physics loads when an env is
first built (:meth:`EnvConfig.make`). :mod:`gcpi.envs.maze` and ``gcpi.envs`` re-export all of it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from gcpi._fields import option
from gcpi.envs.layouts import CELL, Layout

if TYPE_CHECKING:
    import gymnasium as gym

AGENTS = ("ant", "point")
OBS_DIM = {"ant": 29, "point": 4}
ACT_DIM = {"ant": 8, "point": 2}
POSITION_DIMS = {"ant": 15, "point": 2}
"""Leading observation dimensions that are positions (x, y, z, quaternion, joint angles; x, y): the rest
are velocities, zero in a goal (:func:`~gcpi.envs.maze.goal_state`)."""
EPISODE_STEPS = 1000
ANT_MODELS = ("gymnasium", "d4rl")
AntModel = Literal["gymnasium", "d4rl"]
# The default ant is D4RL's: under uniform random actions gymnasium's 150-gear ant turned over in
# every one of 20 1000-step episodes (median first flip at step 82) and spent 87% of its steps on its
# back, D4RL's 30 N m ant in none of them, while reaching as far from the start (median 1.5 vs 1.7
# units) (benchmarks/ant_flips.py, 5 seeds x 4 episodes). D4RL's ant is also the thesis' frame of
# reference (its AntMaze).
DEFAULT_ANT_MODEL: AntModel = "d4rl"


def _check_agent(agent: str) -> None:
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; expected one of {', '.join(AGENTS)}")


def _check_ant_model(ant_model: str) -> None:
    if ant_model not in ANT_MODELS:
        raise ValueError(f"unknown ant_model {ant_model!r}; expected one of {', '.join(ANT_MODELS)}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Which maze to build and how; ``make()`` builds it (the platform's ``env`` section).

    ``ant_model`` defaults to D4RL's ant: gymnasium's (gear 150) turns over within tens to hundreds
    of random steps and then spends most of its episode on its back (87% of 20,000 random steps),
    D4RL's never did in the same 20,000 (benchmarks/ant_flips.py), and D4RL's AntMaze is the thesis'
    frame of reference. Goals follow the model: use :meth:`goal_state` and :meth:`evaluation_goals`.
    """

    agent: Literal["ant", "point"] = option("ant", "the agent: ant (29-d state) or point (4-d)")
    maze: Literal["umaze", "medium", "large"] = option("umaze", "the D4RL layout")
    max_episode_steps: int = option(
        EPISODE_STEPS, "time limit of an episode, agent steps", ge=1, le=100 * EPISODE_STEPS)
    reset_noise: float = option(0.1, "uniform start noise around (0, 0), units", ge=0.0, lt=CELL / 2)
    ant_model: Literal["gymnasium", "d4rl"] = option(
        DEFAULT_ANT_MODEL, "the ant's physics: d4rl (30 N m motors, 0.02 s; rarely flips) | gymnasium "
        "(gear 150, 0.01 s; flips within tens of random steps)")
    terminate_on_flip: bool = option(False, "end an episode (terminated) once the ant is upside down")

    def __post_init__(self) -> None:
        _check_agent(self.agent)
        _check_ant_model(self.ant_model)
        Layout.get(self.maze)

    def make(self, **options: Any) -> gym.Env:
        """The env this config describes."""
        from gcpi.envs.maze import make

        return make(self.agent, self.maze, max_episode_steps=self.max_episode_steps,
                    reset_noise=self.reset_noise, ant_model=self.ant_model,
                    terminate_on_flip=self.terminate_on_flip, **options)

    def goal_state(self, x: float, y: float) -> np.ndarray:
        """A full-state goal at (x, y) for this config's agent and ant model (see :func:`~gcpi.envs.maze.goal_state`)."""
        from gcpi.envs.maze import goal_state

        return goal_state(self.agent, x, y, ant_model=self.ant_model)

    def evaluation_goals(self) -> np.ndarray:
        """This config's maze's evaluation goals for its agent and ant model (see :func:`~gcpi.envs.maze.evaluation_goals`)."""
        from gcpi.envs.maze import evaluation_goals

        return evaluation_goals(self.agent, self.maze, ant_model=self.ant_model)


