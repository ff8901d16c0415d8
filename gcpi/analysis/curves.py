"""Learning curves with seed bands: the thesis' per-goal distance figures (4.1, 4.2).

Pure matplotlib on its Agg canvas (no pyplot, no global state, nothing shown); inputs are the
``(step, value)`` histories that :func:`gcpi.platform.ledger.rows.sweep_goal_histories` returns.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

Series = Sequence[tuple[int, float]]


def mean_std_over_seeds(series: Sequence[Series]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on the union of their steps: each seed is linearly interpolated within
    its own step range only, so a step outside a seed's range averages the seeds that cover it."""
    curves = [np.asarray(sorted(s), dtype=float).reshape(-1, 2) for s in series if len(s)]
    if not curves:
        return np.empty(0), np.empty(0), np.empty(0)
    steps = np.unique(np.concatenate([c[:, 0] for c in curves]))
    values = np.full((len(curves), len(steps)), np.nan)
    for row, curve in zip(values, curves, strict=True):
        inside = (steps >= curve[0, 0]) & (steps <= curve[-1, 0])
        row[inside] = np.interp(steps[inside], curve[:, 0], curve[:, 1])
    return steps, np.nanmean(values, axis=0), np.nanstd(values, axis=0)


def goal_title(metric: str) -> str:
    """``eval/goal_8_0/final_distance`` -> ``(8, 0)``; ``goal_m4p5_8`` -> ``(-4.5, 8)``."""
    match = re.search(r"goal_([^/]+)", metric)
    if match is None:
        return metric
    parts = match.group(1).replace("m", "-").replace("p", ".").split("_")
    return f"({', '.join(parts)})"


def goal_column_title(metric: str) -> str:
    """:func:`goal_title`, with the start cell's goal (0, 0) marked: it is shown in the tables, never counted."""
    title = goal_title(metric)
    return f"{title} start" if title == "(0, 0)" else title


def plot_goal_distances(
    histories: dict[str, list[dict[str, Series]]], path: str | Path, title: str = ""
) -> Path:
    """One subplot per evaluation goal: per variant, the mean final x, y distance over seeds against
    env steps, with a ± std band; saves a PNG (dpi 100) and returns its path."""
    # matplotlib here, not at the top: the phases' tables title goals with goal_title, and a config is
    # validated (gcpi run bad.yaml) without loading matplotlib
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    from gcpi.analysis.maps import save_figure

    goals = list(dict.fromkeys(m for runs in histories.values() for run in runs for m in run))
    if not goals:
        raise ValueError("no goal histories to plot")
    ncols = min(len(goals), 4)
    nrows = math.ceil(len(goals) / ncols)
    fig = Figure(figsize=(3.2 * ncols, 2.6 * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False).ravel()
    for ax, goal in zip(axes, goals, strict=False):
        for i, (variant, runs) in enumerate(histories.items()):
            steps, mean, std = mean_std_over_seeds([run[goal] for run in runs if goal in run])
            if len(steps):
                ax.plot(steps, mean, color=f"C{i}", label=variant)
                ax.fill_between(steps, mean - std, mean + std, color=f"C{i}", alpha=0.2, linewidth=0)
        ax.set_title(goal_title(goal))
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 500k, 1M
        ax.xaxis.set_tick_params(labelbottom=True)  # also above a hidden axis of an incomplete last row
    for ax in axes[len(goals) :]:
        ax.set_visible(False)
    handles = {h.get_label(): h for ax in axes for h in ax.get_lines()}
    fig.legend(list(handles.values()), list(handles), loc="outside right upper")
    fig.supxlabel("env steps")
    fig.supylabel("distance to goal")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
