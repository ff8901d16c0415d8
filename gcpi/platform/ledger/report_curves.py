"""The learning curves of ``gcpi report``: per evaluation target and per phase's headline metrics, the
mean over seeds of each variant with a band of one standard deviation, drawn from the ledger's histories.

The platform never names a phase: per-goal metrics are found by pattern, headline metrics come from each
phase's :class:`~gcpi.phases.phase.Phase` record.
"""

from __future__ import annotations

import dataclasses
import io
import math
import re
from collections.abc import Callable, Iterable, Sequence

from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from gcpi.analysis.curves import goal_title, mean_std_over_seeds
from gcpi.phases import PHASES
from gcpi.platform.ledger import rows as ledger
from gcpi.platform.records import LedgerRow

# A metric per evaluation target: ``eval/goal_8_0/final_distance`` (the evaluation's naming, docs/architecture.md).
GOAL_METRIC = re.compile(r"(?P<prefix>.+/)goal_(?P<target>[^/]+)/(?P<kind>[^/]+)")
# Those metrics plotted first, in this order (the thesis' figures show the final distance); any other
# follows, by name.
KIND_ORDER = ("final_distance", "success", "min_distance", "final_success")
_DPI = 100


@dataclasses.dataclass
class Plot:
    """One figure of the report: a curve figure drawn here (``figure`` set) or a run's PNG artifact."""

    section: str  # "curves" or "figures"
    title: str
    caption: str
    png: bytes
    figure: Figure | None = None
    group: str = ""  # the artifact path for the runs' figures ("plots/visitation.png")



def png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=_DPI)
    return buffer.getvalue()


def _group_label(row: LedgerRow, several_phases: bool) -> str:
    variant = row["variant"] if row["variant"] and row["variant"] != "default" else ""
    phase = row["phase"] or "-"
    if several_phases or not variant:
        return f"{phase}: {variant}" if variant else phase
    return variant


def _histories(tracking_uri: str, rows: Iterable[LedgerRow],
               wanted: Callable[[str], bool]) -> dict[str, dict[str, ledger.History]]:
    """Each run's history of each of its metrics ``wanted`` accepts."""
    out: dict[str, dict[str, ledger.History]] = {}
    for row in rows:
        names = [m for m in row["metrics"] if wanted(m)]
        if names:
            out[row["run_id"]] = ledger.metric_histories(tracking_uri, [row["run_id"]], names)[row["run_id"]]
    return out


def band_figure(panels: Sequence[tuple[str, dict[str, list[ledger.History]]]], title: str, ylabel: str) -> Figure:
    """One subplot per panel ``(title, {group: [one history per seed]})``: per group the mean over its seeds
    against env steps, with a band of +- one standard deviation (a single point as a marker)."""
    ncols = min(len(panels), 4)
    nrows = math.ceil(len(panels) / ncols)
    rows_of_legend = math.ceil(len({g for _, by_group in panels for g in by_group}) / 3)
    fig = Figure(figsize=(3.2 * ncols + 0.6, 2.6 * nrows + 0.9 + 0.25 * rows_of_legend), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False).ravel()
    groups = list(dict.fromkeys(g for _, by_group in panels for g in by_group))
    for ax, (panel, by_group) in zip(axes, panels, strict=False):
        for group, series in by_group.items():
            steps, mean, std = mean_std_over_seeds(series)
            colour = f"C{groups.index(group) % 10}"
            if len(steps) == 0:
                continue
            n = sum(1 for s in series if len(s))
            ax.plot(steps, mean, color=colour, label=f"{group} (n={n})", marker="o" if len(steps) == 1 else None)
            ax.fill_between(steps, mean - std, mean + std, color=colour, alpha=0.2, linewidth=0)
        ax.set_title(panel, fontsize=10)
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.xaxis.set_tick_params(labelbottom=True)
    for i, ax in enumerate(axes[:len(panels)]):
        if i + ncols >= len(panels):  # the lowest panel of its column
            ax.set_xlabel("env steps")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    handles = {h.get_label(): h for ax in axes for h in ax.get_lines()}
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", fontsize=8,
               ncols=min(len(handles), 3) or 1)
    fig.supylabel(ylabel)
    fig.suptitle(title)
    return fig


def _kinds(names: Iterable[str]) -> list[str]:
    found = {m.group("kind") for n in names if (m := GOAL_METRIC.fullmatch(n))}
    return [k for k in KIND_ORDER if k in found] + sorted(found - set(KIND_ORDER))


def curve_plots(tracking_uri: str, name: str, rows: list[LedgerRow], phases: Sequence[str]) -> list[Plot]:
    """The per-goal curves (a figure per per-goal metric, a panel per goal) and each phase's headline
    curves (a figure per phase, a panel per headline metric with two or more points)."""
    plots: list[Plot] = []
    goal_rows = [r for r in rows if any(GOAL_METRIC.fullmatch(m) for m in r["metrics"])]
    several = len({r["phase"] for r in goal_rows}) > 1
    histories = _histories(tracking_uri, goal_rows, lambda m: GOAL_METRIC.fullmatch(m) is not None)
    for kind in _kinds(m for r in goal_rows for m in r["metrics"]):
        metrics = list(dict.fromkeys(m for r in goal_rows for m in r["metrics"]
                                     if (g := GOAL_METRIC.fullmatch(m)) and g.group("kind") == kind))
        panels = []
        for metric in metrics:
            by_group: dict[str, list[ledger.History]] = {}
            for row in goal_rows:
                if metric in histories.get(row["run_id"], {}):
                    by_group.setdefault(_group_label(row, several), []).append(histories[row["run_id"]][metric])
            panels.append((goal_title(metric), by_group))  # "(8, 0)": where the evaluation aims
        if not any(len(h) for _, g in panels for series in g.values() for h in series):
            continue
        prefix = GOAL_METRIC.fullmatch(metrics[0]).group("prefix")
        fig = band_figure(panels, f"{name}: {kind.replace('_', ' ')} per evaluation target (x, y)", kind)
        seeds = _seed_counts(panels)
        plots.append(Plot("curves", f"{prefix}goal_*/{kind}",
                          f"{prefix}goal_*/{kind} against env steps, one panel per evaluation target (x, y): the mean over "
                          f"seeds of each variant ({seeds}), the band +- one standard deviation.", png(fig), fig))
    for phase_name in phases:
        phase = PHASES.get(phase_name)
        mine = [r for r in rows if r["phase"] == phase_name]
        if phase is None or not mine:
            continue
        headline = [c for c in phase.headline if any(c.metric in r["metrics"] for r in mine)]
        histories = _histories(tracking_uri, mine, lambda m, names={c.metric for c in headline}: m in names)
        panels = []
        for column in headline:
            by_group: dict[str, list[ledger.History]] = {}
            for row in mine:
                if column.metric in histories.get(row["run_id"], {}):
                    by_group.setdefault(_group_label(row, False), []).append(histories[row["run_id"]][column.metric])
            if any(len(h) >= 2 for series in by_group.values() for h in series):
                panels.append((f"{column.title} ({column.metric})", by_group))
        if panels:
            fig = band_figure(panels, f"{name}: {phase_name}, headline metrics", "value")
            plots.append(Plot("curves", f"{phase_name}: headline metrics",
                              f"The {phase_name} phase's headline metrics against env steps: the mean over seeds of "
                              f"each variant ({_seed_counts(panels)}), the band +- one standard deviation.",
                              png(fig), fig))
    return plots


def _seed_counts(panels: Sequence[tuple[str, dict[str, list[ledger.History]]]]) -> str:
    counts: dict[str, int] = {}
    for _, by_group in panels:
        for group, series in by_group.items():
            counts[group] = max(counts.get(group, 0), sum(1 for s in series if len(s)))
    return ", ".join(f"{g}: {n} seed{'s' if n != 1 else ''}" for g, n in counts.items())
