"""Exploration maps: the visitation map by episode of first visit (thesis figures 5.1-5.5), the state
density map (figure 5.6), and the coverage curve.

Pure matplotlib on its Agg canvas (no pyplot, no global state, nothing shown). Inputs are a
:class:`~gcpi.analysis.coverage.Coverage`; the maps are drawn in maze units (D4RL frame) with the
layout's walls as grey blocks underneath, so visits inside walls (the ant can pass through them) stay
visible. As in the thesis, lighter means earlier (visitation) and more often (density).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colorbar import Colorbar
from matplotlib.colors import ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, MaxNLocator

from gcpi.analysis.coverage import Coverage

WALL_COLOUR = (0.55, 0.55, 0.55)
VISITATION_CMAP = "viridis_r"  # light = early, as in the thesis' figures 5.1-5.5
DENSITY_CMAP = "hot"  # white/yellow = often, dark red = rarely, as in figure 5.6


def _map_axes(coverage: Coverage, title: str) -> tuple[Figure, Axes]:
    rows, cols = coverage.layout.grid.shape
    fig = Figure(figsize=(1.0 + 0.75 * cols, 0.5 + 0.7 * rows), layout="constrained")
    ax = fig.add_subplot()
    walls = ListedColormap([(1.0, 1.0, 1.0, 0.0), (*WALL_COLOUR, 1.0)])
    ax.imshow(
        coverage.layout.grid,
        cmap=walls,
        vmin=0,
        vmax=1,
        origin="lower",
        extent=coverage.extent,
        interpolation="nearest",
        zorder=0,
    )
    ax.set_xlim(coverage.x0, coverage.x1)
    ax.set_ylim(coverage.y0, coverage.y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    n = coverage.outside
    suffix = f"  ({n} point{'s' * (n != 1)} outside the map)" if n else ""
    if title or suffix:
        ax.set_title(title + suffix, fontsize="medium")
    return fig, ax


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG at ``path`` (its directory made if missing); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, format="png")
    return path


def _bins(fig: Figure, ax: Axes, coverage: Coverage, values: np.ma.MaskedArray, cmap: Any, norm: Any,
          label: str) -> Colorbar:
    """Draw per-bin ``values`` (masked where unvisited) over the maze and add a labelled colour bar."""
    image = ax.imshow(values, cmap=cmap, norm=norm, origin="lower", extent=coverage.extent,
                      interpolation="nearest", zorder=1)
    bar = fig.colorbar(image, ax=ax, shrink=0.85)
    bar.set_label(label)
    return bar


def plot_visitation(coverage: Coverage, path: str | Path, title: str = "") -> Path:
    """Each visited bin coloured by the episode of its first visit; unvisited bins blank; walls grey."""
    fig, ax = _map_axes(coverage, title)
    first = coverage.first_episode
    seen = first >= 0
    vmax = int(first.max()) if seen.any() else 0
    bar = _bins(fig, ax, coverage, np.ma.masked_where(~seen, first), VISITATION_CMAP, Normalize(0, max(vmax, 1)),
                "episode of first visit")
    bar.locator = MaxNLocator(integer=True)
    bar.update_ticks()
    return save_figure(fig, path)


def plot_density(coverage: Coverage, path: str | Path, title: str = "") -> Path:
    """Visits per bin on a log colour scale; unvisited bins blank; walls grey."""
    fig, ax = _map_axes(coverage, title)
    counts = coverage.counts
    vmax = int(counts.max()) if counts.size else 0
    _bins(fig, ax, coverage, np.ma.masked_where(counts <= 0, counts), DENSITY_CMAP, LogNorm(1, max(vmax, 10)),
          "visits")
    return save_figure(fig, path)


def coverage_curve(
    steps: Sequence[float],
    coverage: Sequence[float],
    cells: Sequence[float],
    path: str | Path,
    cells_total: int | None = None,
    title: str = "",
) -> Path:
    """Coverage (left axis, 0-1) and cells reached (right axis) against env steps."""
    steps, coverage, cells = (np.asarray(a, dtype=float) for a in (steps, coverage, cells))
    if not (steps.shape == coverage.shape == cells.shape):
        raise ValueError(
            f"steps, coverage and cells differ in length: {steps.shape, coverage.shape, cells.shape}"
        )
    fig = Figure(figsize=(5.5, 3.2), layout="constrained")
    ax = fig.add_subplot()
    right = ax.twinx()
    (a,) = ax.plot(steps, coverage, color="C0", label="coverage")
    (b,) = right.plot(steps, cells, color="C1", drawstyle="steps-post", label="cells reached")
    ax.set_ylim(0, 1.02)
    top = cells_total if cells_total is not None else (cells.max() if cells.size else 1)
    right.set_ylim(0, max(top, 1) * 1.02)
    right.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("env steps")
    ax.set_ylabel("coverage (free area visited)", color="C0")
    right.set_ylabel("cells reached", color="C1")
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.grid(alpha=0.3)
    ax.legend([a, b], [a.get_label(), b.get_label()], loc="lower right")
    if title:
        ax.set_title(title, fontsize="medium")
    return save_figure(fig, path)
