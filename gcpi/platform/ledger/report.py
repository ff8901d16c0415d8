"""The results a finished run or sweep prints: a table per phase (its own columns), then where to look."""

from __future__ import annotations

import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from rich.console import Console
from rich.table import Table

from gcpi.phases import PHASES, Phase
from gcpi.platform.ledger import rows as ledger
from gcpi.platform.records import LedgerRow
from gcpi.platform.services.workdir import Workdir

RUN_COLUMNS = ("run", "seed", "variant", "status", "steps")


def _sorted_runs(rows: Sequence[LedgerRow]) -> list[LedgerRow]:
    return sorted(rows, key=lambda r: (r.get("variant") or "", r.get("seed") or 0))


def _run_cells(row: LedgerRow) -> tuple[str, ...]:
    """The cells of :data:`RUN_COLUMNS` for one ledger row."""
    return row["run_id"][:8], str(row.get("seed")), row.get("variant") or "-", row["status"], str(row["step"])


def results_table(phase: Phase, rows: Sequence[LedgerRow]) -> Table:
    """One row per run of ``phase``: seed, variant, status, steps, then the phase's metric columns."""
    names = [m for row in rows for m in row["metrics"]]
    columns = [(column, metric, title) for column in phase.columns for metric, title in column.expand(names)]
    table = Table(title=phase.title)
    for title in RUN_COLUMNS:
        table.add_column(title)
    for _, _, title in columns:
        table.add_column(title, justify="right")
    for row in _sorted_runs(rows):
        table.add_row(*_run_cells(row), *(column.cell(row["metrics"].get(metric)) for column, metric, _ in columns))
    return table


def print_results(workdir: Workdir, rows: Sequence[LedgerRow] | None = None,
                  run_ids: Sequence[str] | None = None, out: TextIO | None = None) -> None:
    """Print the results table of ``rows`` (or of ``run_ids``) and the command that opens the MLflow UI."""
    if rows is None:
        wanted = set(run_ids or ())
        rows = [r for r in ledger.ledger_rows(workdir.tracking_uri) if r["run_id"] in wanted]
    out = out or sys.stdout  # sys.stdout now, not at import (a redirect)
    # a terminal's width; into a log or a pipe as wide as the tables need, so that no column is cut
    console = Console(file=out, width=shutil.get_terminal_size().columns if out.isatty() else 100_000)
    for name, phase in PHASES.items():
        if mine := [r for r in rows if r.get("phase") == name]:
            console.print(results_table(phase, mine))
    console.print(ledger.format_totals(ledger.totals(rows)))
    command = sys.argv[0] if Path(sys.argv[0]).name == "gcpi" else "gcpi"
    default = Workdir.resolve().root == workdir.root
    ui = f"{shlex.quote(command)} ui" + ("" if default else f" --workdir {shlex.quote(str(workdir.root))}")
    console.print(f"ledger: {workdir.tracking_uri}\nbrowse it: [bold]{ui}[/bold]  (http://127.0.0.1:5000)")
    if len(sweeps := {r.get("sweep") for r in rows} - {None, ""}) == 1:  # one sweep's trials: its own page
        [name] = sweeps
        where = "" if default else f" --workdir {shlex.quote(str(workdir.root))}"
        console.print(f"report: [bold]{shlex.quote(command)} report {shlex.quote(name)}{where}[/bold]  "
                      f"(one HTML page: its curves, plots and tables)")
