"""Figure 5.31: the dataset trajectory chosen for a goal (green to red along time), its pruned subgoals
(black, numbered), and a rollout of the guided agent (blue), over the maze's walls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import LinearSegmentedColormap, ListedColormap
from matplotlib.figure import Figure

from gcpi.analysis.maps import WALL_COLOUR, save_figure
from gcpi.envs.layouts import CELL, Layout

TIME_CMAP = LinearSegmentedColormap.from_list("green_red", ["tab:green", "tab:red"])


def plot_subgoal_rollout(maze: str, trajectory: np.ndarray, subgoals: np.ndarray, rollout: np.ndarray,
                         goal: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Draw the figure from x, y arrays: ``trajectory`` (T, 2), ``subgoals`` (K, 2), ``rollout`` (R, 2) and
    ``goal`` (2+,); saves a PNG and returns its path."""
    layout = Layout.get(maze)
    rows, cols = layout.grid.shape
    x0, y0 = layout.cell_centre(0, 0) - CELL / 2
    x1, y1 = layout.cell_centre(rows - 1, cols - 1) + CELL / 2
    fig = Figure(figsize=(1.0 + 0.9 * cols, 0.6 + 0.9 * rows), layout="constrained")
    ax = fig.add_subplot()
    walls = ListedColormap([(1.0, 1.0, 1.0, 0.0), (*WALL_COLOUR, 1.0)])
    ax.imshow(layout.grid, cmap=walls, vmin=0, vmax=1, origin="lower", extent=(x0, x1, y0, y1),
              interpolation="nearest", zorder=0)
    trajectory = np.asarray(trajectory)
    ax.scatter(trajectory[:, 0], trajectory[:, 1], c=np.linspace(0, 1, len(trajectory)), cmap=TIME_CMAP, s=4,
               zorder=1, label="dataset trajectory")
    rollout = np.asarray(rollout)
    ax.plot(rollout[:, 0], rollout[:, 1], color="tab:blue", linewidth=1.2, zorder=2, label="agent")
    subgoals = np.asarray(subgoals)
    ax.scatter(subgoals[:, 0], subgoals[:, 1], color="black", s=18, zorder=3, label="subgoals")
    for i, (x, y) in enumerate(subgoals):
        ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(3, 3), fontsize="x-small", zorder=4)
    ax.scatter([goal[0]], [goal[1]], marker="*", s=140, color="gold", edgecolors="black", zorder=5, label="goal")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(fontsize="x-small", loc="best")
    if title:
        ax.set_title(title, fontsize="medium")
    return save_figure(fig, path)
