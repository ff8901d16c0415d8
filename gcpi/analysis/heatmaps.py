"""Distance heatmaps as in the thesis' figures 5.7-5.17: the representation distance from a reference
position to every point of an x, y grid over the maze, normalised to a maximum of 10.

As in thesis 5.2: only x, y vary; every other dimension is the goal pose's (the evaluation goals' standing
pose with zero velocities), for the grid points and the reference alike. The grid is
:class:`~gcpi.analysis.geodesic.MazeGrid` (bin centres over the area inside the outer walls, 0.5 units by
default; the thesis drew the same 0.5-unit spacing over [-2, 10]). Normalisation (:func:`normalise`):
each map is divided by its maximum over the *free* bins and multiplied by 10, so the farthest free point
is exactly 10; wall bins are NaN and drawn grey (a representation's values inside walls, where the
dataset has no states, would otherwise set the scale: negatives pushed to 1000 live there). Leakage
through a wall shows as low values just beyond it; :func:`gcpi.analysis.geodesic.leakage` counts it.

Pure matplotlib on its Agg canvas (no pyplot, no global state, nothing shown), like ``maps.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from gcpi.analysis.geodesic import REFERENCES, Distance, MazeGrid
from gcpi.analysis.maps import WALL_COLOUR, save_figure

HEATMAP_CMAP = "viridis"  # dark = near the reference, light = far
SCALE = 10.0  # the thesis' normalised maximum


def normalise(distance: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``distance / max(distance over free) * 10`` with NaN outside ``free``; all zeros if that max is 0.

    ``distance`` and ``free`` are (..., ny, nx); each leading index is normalised on its own. Non-finite
    values inside ``free`` stay as they are (and are ignored for the maximum).
    """
    d = np.where(free, np.asarray(distance, dtype=np.float64), np.nan)
    finite = np.where(np.isfinite(d), d, -np.inf)
    peak = finite.reshape(*d.shape[:-2], -1).max(axis=-1, initial=-np.inf)[..., None, None]  # (..., 1, 1)
    safe = np.where(peak > 0, peak, 1.0)
    return np.where(peak > 0, d / safe * SCALE, np.where(np.isnan(d), np.nan, 0.0))


def heatmap_fields(
    distance: Distance,
    goal_state: np.ndarray,
    maze: str = "umaze",
    references: Sequence[Sequence[float]] = REFERENCES,
    resolution: float = 0.5,
    xy_dims: tuple[int, int] = (0, 1),
) -> tuple[np.ndarray, MazeGrid]:
    """(K, ny, nx) normalised distance maps from each reference, and their grid; NaN in walls."""
    grid = MazeGrid(maze, resolution)
    goal = np.asarray(goal_state, dtype=np.float64).reshape(-1)
    refs = np.asarray(references, dtype=np.float64).reshape(-1, 2)
    dims = list(xy_dims)
    states = np.tile(goal, (grid.free.size, 1))  # every bin, walls included: the net accepts any input
    states[:, dims] = grid.xy.reshape(-1, 2)
    ref_states = np.tile(goal, (len(refs), 1))
    ref_states[:, dims] = refs
    d = np.asarray(distance(ref_states, states), dtype=np.float64).reshape(len(refs), *grid.free.shape)
    return normalise(d, grid.free), grid


def plot_heatmaps(
    fields: np.ndarray,
    grid: MazeGrid,
    path: str | Path,
    references: Sequence[Sequence[float]] = REFERENCES,
    title: str = "",
    annotate: bool = False,
) -> Path:
    """One figure, a panel per reference (2 columns): the normalised map, walls grey, the reference
    marked; ``annotate`` writes each bin's value as the thesis' figures do."""
    refs = np.asarray(references, dtype=np.float64).reshape(-1, 2)
    n = len(refs)
    ncols = min(2, n)
    nrows = -(-n // ncols)
    size = 4.2 if not annotate else 7.5
    fig = Figure(figsize=(size * ncols + 0.8, size * nrows + 0.4 * bool(title)), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    walls = ListedColormap([(*WALL_COLOUR, 1.0)])
    image = None
    for ax, field, (rx, ry) in zip(axes, fields, refs, strict=False):
        ax.imshow(np.where(grid.free, np.nan, 1.0), cmap=walls, origin="lower", extent=grid.extent,
                  interpolation="nearest")
        image = ax.imshow(field, cmap=HEATMAP_CMAP, vmin=0, vmax=SCALE, origin="lower", extent=grid.extent,
                          interpolation="nearest")
        ax.plot([rx], [ry], marker="*", color="red", markersize=12, markeredgecolor="white")
        if annotate:
            for (iy, ix), v in np.ndenumerate(field):
                if np.isfinite(v):
                    ax.text(grid.x[ix], grid.y[iy], f"{v:.1f}", ha="center", va="center", fontsize=4.5,
                            color="white" if v < SCALE / 2 else "black")
        ax.set_title(f"distance from ({rx:g}, {ry:g})", fontsize="medium")
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    for ax in axes[n:]:
        ax.set_axis_off()
    if image is not None:
        fig.colorbar(image, ax=list(axes[:n]), shrink=0.8, label="normalised distance (max 10)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def distance_heatmaps(
    distance: Distance,
    goal_state: np.ndarray,
    path: str | Path,
    maze: str = "umaze",
    references: Sequence[Sequence[float]] = REFERENCES,
    resolution: float = 0.5,
    title: str = "",
) -> tuple[Path, np.ndarray]:
    """:func:`heatmap_fields` then :func:`plot_heatmaps`: the figure's path and the (K, ny, nx) maps."""
    fields, grid = heatmap_fields(distance, goal_state, maze, references, resolution)
    return plot_heatmaps(fields, grid, path, references, title), fields
