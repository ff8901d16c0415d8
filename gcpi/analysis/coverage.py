"""Exploration bookkeeping on an x, y grid: coverage, cells reached, density and first-visit maps.

The explore phase's coverage metric (thesis 5.1): the fraction of the maze's free area visited, measured
on a square grid of ``resolution``-unit bins (0.5 by default) over the whole layout, outer walls
included, in the D4RL frame. The grid starts at a cell edge (the centre of cell ``(0, 0)`` minus half a
cell) and ``CELL / resolution`` must be a whole number, so bins tile the 4-unit cells exactly and a bin
is either wholly free or wholly wall. Bins are half-open, ``[x0 + i r, x0 + (i+1) r)``, like
:meth:`Layout.cell_of`: a point on a cell edge belongs to the cell above / right of it.

Visits to wall bins (the ant can pass through walls in gymnasium-robotics) stay in the count and
first-visit maps, so the plots show them, but never count towards coverage; points beyond the layout
(escapes over the outer wall) and non-finite points are only counted in :attr:`Coverage.outside`.
numpy only, no I/O; :meth:`Coverage.state_dict` / :meth:`Coverage.from_state` carry it through
checkpoints exactly.
"""

from __future__ import annotations

import numpy as np

from gcpi.envs.layouts import CELL, Layout

_NEVER = np.iinfo(np.int64).max  # internal "not visited" sentinel for np.minimum.at; exposed as -1


class Coverage:
    """Visit counts and first-visit episodes per bin for one run on one maze."""

    def __init__(self, maze: str, resolution: float = 0.5):
        self.maze = maze
        self.layout = Layout.get(maze)
        per_cell = CELL / resolution if resolution > 0 else 0.5
        if abs(per_cell - round(per_cell)) > 1e-9 or round(per_cell) < 1:
            raise ValueError(f"resolution {resolution} must divide the {CELL:g}-unit cell into whole bins")
        self.resolution = float(resolution)
        self.per_cell = round(per_cell)  # bins per cell side
        rows, cols = self.layout.grid.shape
        origin = self.layout.cell_centre(0, 0).astype(np.float64) - CELL / 2  # lower-left cell edge
        self.x0, self.y0 = float(origin[0]), float(origin[1])
        self.shape = (rows * self.per_cell, cols * self.per_cell)  # (ny, nx): rows = y, cols = x
        self.x1 = self.x0 + self.shape[1] * self.resolution
        self.y1 = self.y0 + self.shape[0] * self.resolution
        # Bin (i, j) lies in cell (i // per_cell, j // per_cell): free iff that cell is free.
        self.bin_row = np.arange(self.shape[0]) // self.per_cell
        self.bin_col = np.arange(self.shape[1]) // self.per_cell
        self.free = self.layout.grid[np.ix_(self.bin_row, self.bin_col)] == 0
        self.free.setflags(write=False)
        self._counts = np.zeros(self.shape, dtype=np.int64)
        self._first = np.full(self.shape, _NEVER, dtype=np.int64)
        self.outside = 0

    # -- recording ----------------------------------------------------------------------------------

    def bins_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) for positions ``xy[..., 2]``; row/col are only meaningful where inside."""
        xy = np.asarray(xy, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            fx = np.floor((xy[..., 0] - self.x0) / self.resolution)
            fy = np.floor((xy[..., 1] - self.y0) / self.resolution)
            inside = (fx >= 0) & (fx < self.shape[1]) & (fy >= 0) & (fy < self.shape[0])  # False on NaN
        col = np.where(inside, fx, 0).astype(np.int64)
        row = np.where(inside, fy, 0).astype(np.int64)
        return row, col, inside

    def add(self, xy: np.ndarray, episode: np.ndarray | int) -> None:
        """Record visits at positions ``xy`` (N, 2) made in episodes ``episode`` (N,) (or one int)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        episode = np.broadcast_to(np.asarray(episode, dtype=np.int64), (len(xy),))
        if np.any(episode < 0):
            raise ValueError("episode ids must be non-negative")
        row, col, inside = self.bins_of(xy)
        self.outside += int(len(xy) - np.count_nonzero(inside))
        row, col, episode = row[inside], col[inside], episode[inside]
        np.add.at(self._counts, (row, col), 1)
        np.minimum.at(self._first, (row, col), episode)

    # -- metrics ------------------------------------------------------------------------------------

    @property
    def counts(self) -> np.ndarray:
        """(ny, nx) visits per bin, rows = y (from y0 up), cols = x (from x0 right)."""
        return self._counts

    @property
    def first_episode(self) -> np.ndarray:
        """(ny, nx) episode of the first visit per bin, -1 where never visited (a copy)."""
        return np.where(self._first == _NEVER, -1, self._first)

    @property
    def visited(self) -> np.ndarray:
        return self._counts > 0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) of the grid, for ``imshow(..., origin="lower", extent=...)``."""
        return (self.x0, self.x1, self.y0, self.y1)

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Bin edges along x and y (as for ``np.histogram2d``)."""
        xe = self.x0 + self.resolution * np.arange(self.shape[1] + 1)
        ye = self.y0 + self.resolution * np.arange(self.shape[0] + 1)
        return xe, ye

    def free_bins(self) -> int:
        return int(np.count_nonzero(self.free))

    def coverage(self) -> float:
        """Visited free bins / free bins, in [0, 1]."""
        return np.count_nonzero(self.visited & self.free) / self.free_bins()

    def cells_reached(self) -> int:
        """Free cells of the maze with at least one visited bin."""
        return int(np.count_nonzero(self._cell_visited() & (self.layout.grid == 0)))

    def cells_total(self) -> int:
        return int(np.count_nonzero(self.layout.grid == 0))

    def reached_cells(self) -> list[tuple[int, int]]:
        """The reached free cells (row, col), in the layout's corridor order."""
        hit = self._cell_visited()
        return [rc for rc in self.layout.free_cells if hit[rc]]

    def wall_visits(self) -> int:
        """Visits recorded in wall bins inside the layout (escapes beyond it are in ``outside``)."""
        return int(self._counts[~self.free].sum())

    def summary(self) -> dict[str, float]:
        """The metrics the explore phase reports."""
        return {
            "coverage": self.coverage(),
            "cells_reached": float(self.cells_reached()),
            "cells_total": float(self.cells_total()),
            "wall_visits": float(self.wall_visits()),
            "outside_visits": float(self.outside),
        }

    def _cell_visited(self) -> np.ndarray:
        k = self.per_cell
        rows, cols = self.layout.grid.shape
        return self.visited.reshape(rows, k, cols, k).any(axis=(1, 3))

    # -- checkpoints --------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, np.ndarray | int | float]:
        return {
            "resolution": self.resolution,
            "counts": self._counts.copy(),
            "first_episode": self.first_episode,
            "outside": int(self.outside),
        }

    @classmethod
    def from_state(cls, maze: str, state: dict) -> Coverage:
        cov = cls(maze, float(state["resolution"]))
        counts = np.asarray(state["counts"], dtype=np.int64)
        first = np.asarray(state["first_episode"], dtype=np.int64)
        if counts.shape != cov.shape or first.shape != cov.shape:
            raise ValueError(
                f"coverage state of shape {counts.shape} does not fit maze {maze!r} at "
                f"resolution {cov.resolution} (expected {cov.shape})"
            )
        if np.any((counts > 0) != (first >= 0)):
            raise ValueError("coverage state is inconsistent: visited bins and first episodes disagree")
        cov._counts[...] = counts
        cov._first[...] = np.where(first < 0, _NEVER, first)
        cov.outside = int(state["outside"])
        return cov

    def __repr__(self) -> str:
        return (
            f"Coverage({self.maze!r}, resolution={self.resolution:g}: coverage {self.coverage():.3f}, "
            f"cells {self.cells_reached()}/{self.cells_total()}, outside {self.outside})"
        )
