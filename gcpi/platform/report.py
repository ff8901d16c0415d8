"""The results a finished run or sweep prints: per-trial success on every evaluation goal, then where to look."""

from __future__ import annotations

import re
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from rich.console import Console
from rich.table import Table

from gcpi.analysis.curves import goal_title
from gcpi.platform import ledger
from gcpi.platform.workdir import Workdir

_GOAL = re.compile(r"^eval/(goal_[^/]+)/success$")


EXPLORE_COLUMNS = {"explore/coverage": "coverage", "explore/cells_reached": "cells", "explore/escapes": "escapes",
                   "explore/flips": "flips", "intrinsic/reward": "intrinsic r", "dataset/transitions": "transitions"}


def exploration_table(rows: Sequence[dict[str, Any]]) -> Table:
    """One row per explore run: seed, variant, steps, then coverage, cells reached, escapes, flips, dataset size."""
    table = Table(title="exploration: free area visited (0.5-unit grid), cells reached, escapes, flips")
    for column in RUN_COLUMNS:
        table.add_column(column)
    for column in EXPLORE_COLUMNS.values():
        table.add_column(column, justify="right")
    for row in _sorted_runs(rows):
        m = row["metrics"]
        values = ["-" if k not in m else f"{m[k]:.3f}" if k in ("explore/coverage", "intrinsic/reward")
                  else f"{m[k]:.0f}" for k in EXPLORE_COLUMNS]
        table.add_row(*_run_cells(row), *values)
    return table


RUN_COLUMNS = ("run", "seed", "variant", "status", "steps")


def _sorted_runs(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(rows, key=lambda r: (r.get("variant") or "", r.get("seed") or 0))


def _run_cells(row: dict[str, Any]) -> tuple[str, ...]:
    """The cells of :data:`RUN_COLUMNS` for one ledger row."""
    return row["run_id"][:8], str(row.get("seed")), row.get("variant") or "-", row["status"], str(row["step"])


def results_table(rows: Sequence[dict[str, Any]]) -> Table:
    """One row per run: seed, variant, steps, then the final success on each evaluation goal."""
    goals: list[str] = []
    for row in rows:
        goals += [m for m in row["metrics"] if _GOAL.match(m) and m not in goals]
    table = Table(title="final evaluation: success per goal (x,y within the success radius)")
    for column in RUN_COLUMNS:
        table.add_column(column)
    for metric in goals:
        table.add_column(goal_title(metric), justify="right")
    table.add_column("mean", justify="right")
    for row in _sorted_runs(rows):
        m = row["metrics"]
        table.add_row(*_run_cells(row), *(f"{m[g]:.2f}" if g in m else "-" for g in goals),
                      f"{m['eval/success']:.2f}" if "eval/success" in m else "-")
    return table


def print_results(workdir: Workdir, rows: Sequence[dict[str, Any]] | None = None,
                  run_ids: Sequence[str] | None = None, out: TextIO = sys.stdout) -> None:
    """Print the results table of ``rows`` (or of ``run_ids``) and the command that opens the MLflow UI."""
    if rows is None:
        wanted = set(run_ids or ())
        rows = [r for r in ledger.ledger_rows(workdir.tracking_uri) if r["run_id"] in wanted]
    console = Console(file=out, width=160)
    explored = [r for r in rows if r.get("phase") == "explore"]
    if explored:
        console.print(exploration_table(explored))
    if len(explored) < len(rows):
        console.print(results_table([r for r in rows if r.get("phase") != "explore"]))
    console.print(ledger.format_totals(ledger.totals(rows)))
    command = sys.argv[0] if Path(sys.argv[0]).name == "gcpi" else "gcpi"
    default = Workdir.resolve().root == workdir.root
    ui = f"{shlex.quote(command)} ui" + ("" if default else f" --workdir {shlex.quote(str(workdir.root))}")
    console.print(f"ledger: {workdir.tracking_uri}\nbrowse it: [bold]{ui}[/bold]  (http://127.0.0.1:5000)")
