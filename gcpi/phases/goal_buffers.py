"""DISCERN's goal buffers (Warde-Farley et al. 2018, "Unsupervised Control Through Non-Parametric
Discriminative Rewards"; thesis 4.3): training goals drawn uniformly from a small buffer of visited states.

Every visited state is a candidate. While the buffer is not full, it is added. Once full:

* ``random``: a random goal is replaced by the candidate with probability ``p_replace``;
* ``diverse``: a random goal is replaced by the candidate with probability ``p_replace`` if the candidate
  lies farther from the buffer's mean than that goal, else with probability ``p_add_non_diverse`` (so the
  buffer drifts towards a wider spread of states).

Distances are Euclidean in the full state, as the thesis words it ("the distance of the new state to the
mean of the buffer"); the mean is the buffer's exact mean at the candidate (recomputed, float64). Each
candidate draws, in order, the index of the goal it may replace and one uniform number, from the buffer's
own generator, so a run replays the same buffer and a checkpoint carries the generator's state.
"""

from __future__ import annotations

import json
from typing import Any, Literal

import numpy as np

from gcpi.analysis.coverage import Coverage


class DiscernBuffer:
    """A DISCERN goal buffer of ``capacity`` states (the thesis: 1024, both probabilities 0.001)."""

    def __init__(self, capacity: int, state_dim: int, mode: Literal["random", "diverse"], p_replace: float,
                 p_add_non_diverse: float, rng: np.random.Generator) -> None:
        if mode not in ("random", "diverse"):
            raise ValueError(f"a DISCERN buffer is random or diverse, not {mode!r}")
        self.states = np.zeros((capacity, state_dim), np.float32)
        self.size, self.seen, self.replaced = 0, 0, 0
        self.mode, self.p_replace, self.p_add_non_diverse, self.rng = mode, p_replace, p_add_non_diverse, rng

    def add(self, states: np.ndarray) -> None:
        """Offer each of ``states`` ``(N, D)`` to the buffer, in order."""
        for state in np.asarray(states, np.float32):
            self.seen += 1
            if self.size < len(self.states):
                self.states[self.size] = state
                self.size += 1
                continue
            index, u = int(self.rng.integers(len(self.states))), float(self.rng.random())
            if u >= max(self.p_replace, self.p_add_non_diverse):
                continue  # no rule replaces at this draw: the mean need not be computed
            if self.mode == "random":
                replace = u < self.p_replace
            else:
                mean = self.states.mean(axis=0, dtype=np.float64)
                farther = np.linalg.norm(state - mean) > np.linalg.norm(self.states[index] - mean)
                replace = u < (self.p_replace if farther else self.p_add_non_diverse)
            if replace:
                self.states[index] = state
                self.replaced += 1

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A goal drawn uniformly from the buffer (it holds at least one state)."""
        return self.states[rng.integers(self.size)].copy()

    def metrics(self, maze: str) -> dict[str, float]:
        """The buffer's size, replacements and its coverage of the maze (the explorer's coverage metric, 0.5-unit
        bins) and cells reached."""
        coverage = Coverage(maze)
        coverage.add(self.states[: self.size, :2], 0)
        return {"goal_buffer/size": float(self.size), "goal_buffer/replaced": float(self.replaced),
                "goal_buffer/coverage": coverage.coverage(), "goal_buffer/cells": float(coverage.cells_reached())}

    def state_dict(self) -> dict[str, Any]:
        return {"states": self.states[: self.size].copy(), "seen": self.seen, "replaced": self.replaced,
                "rng": json.dumps(self.rng.bit_generator.state)}

    def load(self, state: dict[str, Any]) -> None:
        kept = np.asarray(state["states"])
        self.states[: len(kept)] = kept
        self.size, self.seen, self.replaced = len(kept), int(state["seen"]), int(state["replaced"])
        self.rng.bit_generator.state = json.loads(state["rng"])


class GoalDistances:
    """The x, y distance to its goal at the start and at the end of every training episode (thesis figure 4.7),
    averaged over the episodes between two reports."""

    def __init__(self, n_envs: int, state_dim: int) -> None:
        self.fresh = np.ones(n_envs, bool)  # every env begins an episode when the loop starts (a resume resets them)
        self.state_dim, self.start, self.final = state_dim, [], []

    def add(self, batch: dict[str, np.ndarray]) -> None:
        """One step of every env: ``obs`` and ``next_obs`` are ``[state, goal]``."""
        obs, next_obs, d = batch["obs"], batch["next_obs"], self.state_dim
        goal = obs[:, d:d + 2]
        self.start.extend(np.linalg.norm(obs[self.fresh, :2] - goal[self.fresh], axis=1).tolist())
        done = np.asarray(batch["terminated"]) | np.asarray(batch["truncated"])
        self.final.extend(np.linalg.norm(next_obs[done, :2] - goal[done], axis=1).tolist())
        self.fresh = done

    def metrics(self) -> dict[str, float]:
        """The means since the last call (none where no episode started or ended), then forgotten."""
        out = {f"train/goal_{name}_distance": float(np.mean(values))
               for name, values in (("start", self.start), ("final", self.final)) if values}
        self.start, self.final = [], []
        return out
