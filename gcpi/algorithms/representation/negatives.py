"""The thesis' negative states for the temporal distance (section 5.2, figures 5.15-5.21): states the
learner should put far (a target distance of 1000 steps) from every dataset state.

(a) ``cheated_negatives`` — PRIVILEGED, for diagnosis only: x, y uniform in the maze's blocked cells
    (by default the interior walls, the thesis' "blocked middle part"; the outer ring optionally),
    every other dimension from random dataset states. It uses the layout, which a learner from data
    alone does not have: runs using it must be tagged privileged (``PRIVILEGED``).
(b) ``dataset_negatives``: random dataset states (the thesis' figure 5.17, after Mendonca et al.).
(c) ``uniform_negatives``: uniform per dimension over the dataset's ``[min, max]`` box widened by
    ``widen`` (10%) of its range on each side (:func:`widened_box`). The thesis says "an additional 10
    percent of the min and max values is added"; read here as 10% of each dimension's range, which
    stays meaningful for dimensions whose min or max is near 0.
(d) ``gmm_negatives``: a pool of uniform samples as (c), of which the ``keep`` (20%) least likely under
    the best GMM are kept (figures 5.19-5.21): ``ceil(n / keep)`` candidates give ``n`` negatives.

All are numpy with a seeded ``np.random.Generator`` and vectorised over samples; ``states`` is an array
of dataset states (a memory map is fine) or anything with ``sample_states(rng, n)``, such as
``gcpi.data.store.Dataset``. The x, y position is the states' first two dimensions (the mazes' order).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from gcpi.envs.layouts import CELL, START, Layout

PRIVILEGED = ("cheated",)
"""Samplers that read the maze's layout (not the data): runs using them get a ``privileged`` tag."""

LogLikelihood = Callable[[np.ndarray], np.ndarray]
"""States ``(N, D)`` -> log-likelihood ``(N,)``, e.g. ``GaussianMixtureArrays.log_likelihood``."""


def _draw_states(rng: np.random.Generator, n: int, states: Any) -> np.ndarray:
    """``n`` dataset states drawn uniformly with replacement: ``(n, D)``."""
    if hasattr(states, "sample_states"):
        return np.asarray(states.sample_states(rng, n))
    return np.asarray(states[rng.integers(0, len(states), size=n)])


def blocked_cells(layout: Layout, include_border: bool = False) -> np.ndarray:
    """``(M, 2)`` (row, col) of the layout's wall cells: the interior ones, or all with the outer ring."""
    walls = layout.grid == 1
    if not include_border:
        walls = walls.copy()
        walls[[0, -1], :] = False
        walls[:, [0, -1]] = False
    return np.argwhere(walls)


def cheated_negatives(rng: np.random.Generator, n: int, states: Any, layout: Layout,
                      include_border: bool = False) -> np.ndarray:
    """PRIVILEGED (reads the layout): ``n`` states with x, y uniform over the blocked cells' area and
    the other dimensions of random dataset states: ``(n, D)``."""
    out = _draw_states(rng, n, states).copy()
    out[:, :2] = blocked_xy(rng, n, layout, include_border, out.dtype)
    return out


def blocked_xy(rng: np.random.Generator, n: int, layout: Layout, include_border: bool = False,
               dtype: Any = np.float32) -> np.ndarray:
    """PRIVILEGED: ``n`` x, y positions uniform over the blocked cells' area: ``(n, 2)`` in ``dtype``."""
    cells = blocked_cells(layout, include_border)
    if len(cells) == 0:
        raise ValueError(f"maze {layout.name!r} has no blocked cells to sample (include_border={include_border})")
    pick = cells[rng.integers(0, len(cells), size=n)]  # (n, 2) equal-area cells, uniform
    centre = CELL * (pick[:, ::-1] - np.array(START[::-1]))  # (n, 2): the cells' centres, x, y (D4RL frame)
    xy = centre + CELL * (rng.random((n, 2)) - 0.5)  # uniform in [centre - 2, centre + 2)
    top = np.nextafter((centre + CELL / 2).astype(dtype), -np.inf)  # stay inside the half-open cell
    return np.clip(xy.astype(dtype), (centre - CELL / 2).astype(dtype), top)


def dataset_negatives(rng: np.random.Generator, n: int, states: Any) -> np.ndarray:
    """``n`` random dataset states: ``(n, D)``."""
    return _draw_states(rng, n, states).copy()


@dataclasses.dataclass(frozen=True)
class Box:
    """Per-dimension bounds ``low <= s <= high`` of uniform negatives: ``(D,)`` each."""

    low: np.ndarray
    high: np.ndarray


def widened_box(states: np.ndarray, widen: float = 0.1) -> Box:
    """The states' per-dimension ``[min, max]`` widened by ``widen`` of the range on each side."""
    return widen_bounds(np.min(states, axis=0), np.max(states, axis=0), widen)


def widen_bounds(low: np.ndarray, high: np.ndarray, widen: float = 0.1) -> Box:
    """``[low, high]`` (D,) widened by ``widen`` of the range on each side (e.g. a dataset's min and max)."""
    margin = widen * (high - low)
    return Box(low - margin, high + margin)


def uniform_negatives(rng: np.random.Generator, n: int, box: Box) -> np.ndarray:
    """``n`` states uniform in ``box``, independently per dimension: ``(n, D)``, in the box's dtype."""
    low, high = np.asarray(box.low), np.asarray(box.high)
    sample = low + (high - low) * rng.random((n, len(low)))  # (n, D) float64
    return np.clip(sample.astype(low.dtype), low, high)


def lowest_likelihood(candidates: np.ndarray, log_likelihood: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` candidates of lowest log-likelihood (ties by position), in their pool order."""
    order = np.argsort(log_likelihood, kind="stable")[:n]
    return candidates[np.sort(order)]


def pool_size(n: int, keep: float) -> int:
    """Candidates drawn for ``n`` negatives keeping the share ``keep``: ``ceil(n / keep)``."""
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must lie in (0, 1], got {keep}")
    return math.ceil(round(n / keep, 9))


def gmm_negatives(rng: np.random.Generator, n: int, box: Box, log_likelihood: LogLikelihood,
                  keep: float = 0.2) -> np.ndarray:
    """``n`` states: the ``keep`` share least likely (under e.g. the best GMM) of ``ceil(n / keep)``
    uniform samples in ``box``: ``(n, D)``."""
    candidates = uniform_negatives(rng, pool_size(n, keep), box)
    return lowest_likelihood(candidates, np.asarray(log_likelihood(candidates)), n)
