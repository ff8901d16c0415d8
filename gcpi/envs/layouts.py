"""Maze layouts in the D4RL frame, and the geometry every phase shares (cells, free area, goals).

A layout is a grid of 0 (free) and 1 (wall) indexed ``[row][col]`` where the row index grows with
y and the column index with x, exactly as in D4RL's ``maze_env``. The start cell is ``(1, 1)`` and
its centre is the origin, so the centre of cell ``(r, c)`` is ``(4 (c - 1), 4 (r - 1))``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

CELL = 4.0  # D4RL cell size in maze units, shared by the ant and the point.
START = (1, 1)

# D4RL's layouts (also gymnasium-robotics' maps.U_MAZE / MEDIUM_MAZE / LARGE_MAZE), row index = y.
_LAYOUTS: dict[str, tuple[tuple[int, ...], ...]] = {
    "umaze": (
        (1, 1, 1, 1, 1),
        (1, 0, 0, 0, 1),
        (1, 1, 1, 0, 1),
        (1, 0, 0, 0, 1),
        (1, 1, 1, 1, 1),
    ),
    "medium": (
        (1, 1, 1, 1, 1, 1, 1, 1),
        (1, 0, 0, 1, 1, 0, 0, 1),
        (1, 0, 0, 1, 0, 0, 0, 1),
        (1, 1, 0, 0, 0, 1, 1, 1),
        (1, 0, 0, 1, 0, 0, 0, 1),
        (1, 0, 1, 0, 0, 1, 0, 1),
        (1, 0, 0, 0, 1, 0, 0, 1),
        (1, 1, 1, 1, 1, 1, 1, 1),
    ),
    "large": (
        (1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1),
        (1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1),
        (1, 0, 1, 1, 0, 1, 0, 1, 0, 1, 0, 1),
        (1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1),
        (1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 1),
        (1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 1),
        (1, 1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 1),
        (1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1),
        (1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1),
    ),
}
MAZES = tuple(_LAYOUTS)


@dataclass(frozen=True)
class Layout:
    """One maze's grid with the conversions between cells and D4RL-frame coordinates."""

    name: str
    grid: np.ndarray  # (rows, cols) int8, 1 = wall, row index grows with y

    @classmethod
    def get(cls, maze: str) -> Layout:
        if maze not in _LAYOUTS:
            raise ValueError(f"unknown maze {maze!r}; expected one of {', '.join(MAZES)}")
        return _cached_layout(maze)

    def cell_centre(self, row: int, col: int) -> np.ndarray:
        return np.array([CELL * (col - START[1]), CELL * (row - START[0])], dtype=np.float32)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer arrays of the cells containing positions ``xy[..., 2]``."""
        xy = np.asarray(xy)
        col = np.floor((xy[..., 0] + CELL / 2) / CELL).astype(np.int64) + START[1]
        row = np.floor((xy[..., 1] + CELL / 2) / CELL).astype(np.int64) + START[0]
        return row, col

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """True where a position lies inside a free cell (False outside the grid or in a wall)."""
        row, col = self.cell_of(xy)
        rows, cols = self.grid.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        free = np.zeros(np.shape(row), dtype=bool)
        free[inside] = self.grid[row[inside], col[inside]] == 0
        return free

    @cached_property
    def free_cells(self) -> list[tuple[int, int]]:
        """Every free cell, in corridor (breadth-first) distance order from the start; ties by (row, col)."""
        dist = self.corridor_distance
        cells = [tuple(map(int, rc)) for rc in np.argwhere(self.grid == 0)]
        return sorted(cells, key=lambda rc: (dist[rc], rc))

    @cached_property
    def corridor_distance(self) -> dict[tuple[int, int], int]:
        """Breadth-first cell distance from the start cell through free cells."""
        dist = {START: 0}
        queue = deque([START])
        while queue:
            r, c = queue.popleft()
            for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                nxt = (r + dr, c + dc)
                if self.grid[nxt] == 0 and nxt not in dist:
                    dist[nxt] = dist[(r, c)] + 1
                    queue.append(nxt)
        return dist

    def gym_map(self) -> list[list[int | str]]:
        """The map for gymnasium-robotics, whose row 0 is the top (largest y): rows reversed, 'r' at start."""
        rows = self.grid.shape[0]
        out: list[list[int | str]] = [list(map(int, row)) for row in self.grid[::-1]]
        out[rows - 1 - START[0]][START[1]] = "r"
        return out


@cache
def _cached_layout(maze: str) -> Layout:
    grid = np.array(_LAYOUTS[maze], dtype=np.int8)
    grid.setflags(write=False)
    return Layout(maze, grid)


def free_cell_centres(maze: str) -> np.ndarray:
    """(n_free, 2) centres of every free cell in corridor-distance order from the start."""
    layout = Layout.get(maze)
    return np.stack([layout.cell_centre(r, c) for r, c in layout.free_cells])
