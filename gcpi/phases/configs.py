"""The sections the phases share, the online loop's (``train``, :mod:`gcpi.phases.online`) and the goal
evaluation's (``evaluation``, :mod:`gcpi.phases.evaluation`), in a module that imports no JAX: validating an
experiment file reads them. ``online`` and ``evaluation`` re-export them.
"""

from __future__ import annotations

import dataclasses

from gcpi._fields import MAX_STEPS, option


@dataclasses.dataclass(frozen=True)
class OnlineConfig:
    """Loop settings; the defaults are the thesis' single-env setup."""

    total_steps: int = option(1_000_000, "env steps to train, summed over envs", ge=0, le=MAX_STEPS)
    n_envs: int = option(1, "parallel envs (gymnasium vector env)", ge=1, le=1024)
    learning_starts: int = option(
        5_000, "env steps of uniform random actions before the first update", ge=0, le=MAX_STEPS)
    utd: float = option(1.0, "gradient updates per env step", ge=0.0, le=1024.0)
    # 10^8 transitions of the goal-conditioned agent (2 x 58 + 8 + 3 float32: t included) are 51 GB of device memory
    buffer_size: int = option(1_000_000, "replay buffer capacity, transitions", ge=1, le=100_000_000)
    report_every: int = option(1_000, "env steps between reports", ge=1, le=MAX_STEPS)
    checkpoint_every: int = option(0, "env steps between checkpoints; 0 = never", ge=0, le=MAX_STEPS)

    def __post_init__(self) -> None:
        if self.n_envs < 1 or self.total_steps < 0 or self.learning_starts < 0 or self.utd < 0:
            raise ValueError("need n_envs >= 1 and non-negative total_steps, learning_starts, utd")

    @property
    def n_updates(self) -> int:
        """Gradient updates the run makes: ``utd`` per env step from ``learning_starts`` on."""
        return int(max(0, self.total_steps - self.learning_starts) * self.utd)



@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """When and how the goal policy is evaluated (the platform's ``evaluation`` section)."""

    every: int = option(100_000, "env steps between evaluations; 0 = only at the end", ge=0, le=MAX_STEPS)
    # goals x episodes envs are built at once: 10 per goal in the thesis
    episodes: int = option(10, "episodes per evaluation goal", ge=1, le=100)
    # under a cell (4 units): a neighbouring cell's goal never lies within it of the start
    success_radius: float = option(
        0.5, "success: x, y within this distance at any step from the first action on", gt=0.0, lt=4.0)
    max_episode_steps: int = option(
        0, "steps per evaluation episode; 0 = the env's time limit", ge=0, le=100_000)

