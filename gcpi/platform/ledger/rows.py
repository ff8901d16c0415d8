"""The MLflow ledger, read side: every gcpi run with its status, seed, lineage, compute time and latest metrics.

Reads any MLflow tracking URI through one ``tracking.client`` (an ``MlflowClient`` that retries while the
store is busy; never the global mlflow state). The tags and metric names are the platform's MLflow
conventions (``gcpi.kind``, ``gcpi.sweep``, ``wall_s``, ...), and:

- ``gcpi.pruned = "true"`` on a trial its sweep's scheduler stopped early (``runner.mark_pruned`` closes it
  KILLED): the ledger's status ``PRUNED`` (also for a FINISHED run so tagged, which gcpi never writes);
- ``gcpi.upstream.<artifact> = <run id>`` for each artifact a run took from an earlier run (``dataset``,
  ``encoder``): the row's ``upstream``;
- ``gcpi.stage``: the pipeline stage a run is, where it is one: the row's ``stage``;
- ``gcpi.host`` and ``gcpi.pid``: a run MLflow has RUNNING whose process on this machine is gone (SIGKILLed,
  out of memory) is ``LOST`` (:func:`gcpi.platform.execution.status.lost`), resumable as a failed one.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
import socket
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Literal, TypeVar

from mlflow import MlflowClient
from mlflow.entities import Run, ViewType
from rich.cells import cell_len
from rich.console import Console
from rich.table import Table

from gcpi.phases import PHASES, Column
from gcpi.platform import tags as tagname
from gcpi.platform.execution.status import LOST, lost
from gcpi.platform.ledger import tracking
from gcpi.platform.records import LEDGER_FIELDS, LedgerRow

PRUNED = "PRUNED"
"""The status of a run tagged ``gcpi.pruned = "true"`` that its sweep stopped (MLflow: KILLED)."""
STATUSES = ("RUNNING", "SCHEDULED", "FINISHED", PRUNED, "KILLED", "FAILED", LOST)
"""Every status a row can have, in the order the summary lists them."""
HEADLINE: tuple[Column, ...] = tuple({c.metric: c for phase in PHASES.values() for c in phase.headline}.values())
"""Every phase's headline metrics, each once: the columns of the table, and of the CSV after the run's own."""
CSV_METRICS = tuple(c.metric for c in HEADLINE)
"""The key metrics that get a column of their own in the CSV output."""
CSV_COLUMNS = ("run_id", "sweep", "phase", "status", "seed", "variant", "wall_s", "step", "name", "stage", "inputs",
               *CSV_METRICS)
"""The CSV header: the run's own columns (``inputs``: ``artifact:<run id>`` each, space-separated), then the
key metrics."""

_PAGE_SIZE = 1000  # MLflow's default page; results beyond it are fetched with page tokens
T = TypeVar("T")
History = list[tuple[int, float]]


def ledger_rows(tracking_uri: str, sweep: str | None = None, *, include_parents: bool = False,
                phase: str | None = None, status: str | None = None) -> list[LedgerRow]:
    """Every gcpi run (kinds ``trial`` and ``run``; ``sweep`` parents on request) in every experiment,
    optionally only one sweep's, one phase's or those of one status (``PRUNED`` included), newest first."""
    client = tracking.client(tracking_uri)
    experiments = paged(lambda token: client.search_experiments(max_results=_PAGE_SIZE, page_token=token))
    experiment_ids = [e.experiment_id for e in experiments]
    if not experiment_ids:
        return []
    runs: list[Run] = []
    for kind in ("sweep", "trial", "run") if include_parents else ("trial", "run"):
        filters = [f"tags.`{tagname.KIND}` = '{kind}'"]
        if sweep is not None and "'" not in sweep:  # a quote cannot be escaped: filter client-side only
            filters.append(f"tags.`{tagname.SWEEP}` = '{sweep}'")
        runs += search_runs(client, experiment_ids, " and ".join(filters))
    if sweep is not None:
        runs = [r for r in runs if r.data.tags.get(tagname.SWEEP) == sweep]
    runs.sort(key=lambda r: (r.info.start_time or 0, r.info.run_id), reverse=True)
    now_ms = time.time() * 1000
    rows = [_row(run, now_ms, socket.gethostname()) for run in runs]
    return [r for r in rows if (phase is None or r["phase"] == phase)
            and (status is None or r["status"] == status.upper())]


def totals(rows: Iterable[LedgerRow]) -> dict:
    """Compute totals as in the thesis (6.1): ``runs``, ``mean_hours``, ``total_hours``, ``total_days``."""
    hours = [row["wall_s"] / 3600 for row in rows]
    total = sum(hours)
    return {
        "runs": len(hours),
        "mean_hours": total / len(hours) if hours else 0.0,
        "total_hours": total,
        "total_days": total / 24,
    }


def summary(rows: Iterable[LedgerRow]) -> dict:
    """Counts by phase and status, compute hours per sweep, and the totals (:func:`totals`)::

        {"by_phase": [{"phase": "explore", "status": "FINISHED", "runs": 4}, ...],
         "sweeps": [{"sweep": "demo", "runs": 2, "mean_hours": ..., "total_hours": ..., "total_days": ...}, ...],
         "total": {"runs": ..., "mean_hours": ..., "total_hours": ..., "total_days": ...}}

    Phases in order of name (runs without one last, as ``null``), statuses in :data:`STATUSES` order;
    sweeps by name, the single runs (``"sweep": null``) last. Pruned runs count: they used the compute."""
    rows = list(rows)
    counts: dict[tuple[str | None, str], int] = {}
    for row in rows:
        counts[row["phase"], row["status"]] = counts.get((row["phase"], row["status"]), 0) + 1
    order = {s: i for i, s in enumerate(STATUSES)}

    def key(group: tuple[str | None, str]) -> tuple:
        phase, status = group
        return phase is None, phase or "", order.get(status, len(order)), status

    by_phase = [{"phase": p, "status": s, "runs": counts[p, s]} for p, s in sorted(counts, key=key)]
    names = sorted({r["sweep"] for r in rows}, key=lambda n: (n is None, n or ""))
    sweeps = [{"sweep": n, **totals(r for r in rows if r["sweep"] == n)} for n in names]
    return {"by_phase": by_phase, "sweeps": sweeps, "total": totals(rows)}


def format_totals(summary: dict) -> str:
    """One line: ``371 runs, 12.18 h mean, 4519.00 h total (188.3 days)``."""
    return (
        f"{summary['runs']} runs, {summary['mean_hours']:.2f} h mean, "
        f"{summary['total_hours']:.2f} h total ({summary['total_days']:.1f} days)"
    )


def format_rows(rows: list[LedgerRow], fmt: Literal["table", "json", "csv"], *, width: int | None = None) -> str:
    """Render ledger rows as a rich table followed by the summary (:func:`format_summary`), a JSON list
    of rows (the ``records.LEDGER_FIELDS`` of each), or CSV (:data:`CSV_COLUMNS`).

    The table fits ``width`` columns (a terminal's) by moving the metric columns that do not fit into
    further tables (:func:`_table`), never by cutting a value; ``None``: as wide as it needs, one line a
    run (for a pipe or a file)."""
    if fmt == "json":
        return json.dumps([_finite({k: row[k] for k in LEDGER_FIELDS}) for row in rows], indent=2, allow_nan=False)
    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for row in rows:
            cells = [_inputs(row["upstream"]) if c == "inputs" else row[c] for c in CSV_COLUMNS[: -len(CSV_METRICS)]]
            cells += [row["metrics"].get(m) for m in CSV_METRICS]
            writer.writerow(["" if c is None else c for c in cells])
        return buffer.getvalue()
    if fmt == "table":
        return _table(rows, width) + format_summary(rows, "table", width=width)
    raise ValueError(f"unknown ledger format {fmt!r}: expected 'table', 'json' or 'csv'")


def format_summary(rows: list[LedgerRow], fmt: Literal["table", "json", "csv"], *,
                   width: int | None = None) -> str:
    """Render :func:`summary`: two small tables (runs by phase and status; compute per sweep) and the
    totals line last, at most ``width`` columns wide (``None``: as wide as they need); the JSON object;
    or CSV, one line per sweep and then ``total`` (``sweep,runs,mean_hours,total_hours,total_days``)."""
    result = summary(rows)
    if fmt == "json":
        return json.dumps(result, indent=2, allow_nan=False)
    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        keys = ("runs", "mean_hours", "total_hours", "total_days")
        writer.writerow(("sweep", *keys))
        for line in result["sweeps"]:
            writer.writerow((line["sweep"] or "-", *(line[k] for k in keys)))
        writer.writerow(("total", *(result["total"][k] for k in keys)))
        return buffer.getvalue()
    if fmt != "table":
        raise ValueError(f"unknown ledger format {fmt!r}: expected 'table', 'json' or 'csv'")
    statuses = [s for s in STATUSES if any(c["status"] == s for c in result["by_phase"])]
    statuses += sorted({c["status"] for c in result["by_phase"]} - set(statuses))
    phases = Table(box=None, pad_edge=False)  # at a narrow width names fold over lines, never cut
    phases.add_column("phase", overflow="fold")
    for status in (*statuses, "all"):
        phases.add_column(status.lower(), justify="right")
    for phase in dict.fromkeys(c["phase"] for c in result["by_phase"]):
        mine = {c["status"]: c["runs"] for c in result["by_phase"] if c["phase"] == phase}
        phases.add_row(phase or "-", *(str(mine.get(s, 0)) for s in statuses), str(sum(mine.values())))
    sweeps = Table(box=None, pad_edge=False)
    sweeps.add_column("sweep", overflow="fold")
    for column in ("runs", "mean h", "total h"):
        sweeps.add_column(column, justify="right")
    for line in result["sweeps"]:
        sweeps.add_row(line["sweep"] or "- (single runs)", str(line["runs"]),
                       f"{line['mean_hours']:.2f}", f"{line['total_hours']:.2f}")
    console = _console(width)
    if rows:  # titles as lines of their own: a table's title would wrap at the narrow table's width
        console.print("\nruns by phase and status")
        console.print(phases)
        console.print("\ncompute by sweep")
        console.print(sweeps)
    console.print(format_totals(result["total"]))
    return console.file.getvalue()


def metric_histories(
    tracking_uri: str, run_ids: Iterable[str], metric_names: Iterable[str]
) -> dict[str, dict[str, History]]:
    """The ``(step, value)`` history of each metric of each run, sorted by step; where a resumed run
    logged a step twice, the later value wins."""
    client = tracking.client(tracking_uri)
    names = list(metric_names)
    return {run_id: {name: _history(client, run_id, name) for name in names} for run_id in run_ids}


def sweep_goal_histories(
    tracking_uri: str, sweep: str, *, metric: str = "final_distance"
) -> dict[str, list[dict[str, History]]]:
    """Per variant (``gcpi.variant``, or the sweep name where empty), one dict per trial (by seed) of
    the histories of its ``eval/goal_*/<metric>`` metrics, in the order the run logged them."""
    client = tracking.client(tracking_uri)
    pattern = re.compile(rf"eval/goal_[^/]+/{re.escape(metric)}")
    rows = ledger_rows(tracking_uri, sweep)
    rows.sort(key=lambda r: (r["variant"] or sweep, r["seed"] is None, r["seed"] or 0, r["run_id"]))
    grouped: dict[str, list[dict[str, History]]] = {}
    for row in rows:
        names = [k for k in row["metrics"] if pattern.fullmatch(k)]
        if names:  # a trial that has not evaluated yet contributes nothing
            histories = {name: _history(client, row["run_id"], name) for name in names}
            grouped.setdefault(row["variant"] or sweep, []).append(histories)
    return grouped


def paged(fetch: Callable[[str | None], Any]) -> Iterator[Any]:
    """Every item of a paginated MLflow search, following page tokens."""
    token = None
    while True:
        page = fetch(token)
        yield from page
        token = page.token
        if not token:
            return


def search_runs(client: MlflowClient, experiment_ids: list[str], filter_string: str) -> list[Run]:
    """All active runs matching a filter, over every page."""
    return list(
        paged(
            lambda token: client.search_runs(
                experiment_ids,
                filter_string,
                run_view_type=ViewType.ACTIVE_ONLY,
                max_results=_PAGE_SIZE,
                order_by=["attributes.start_time DESC"],
                page_token=token,
            )
        )
    )


def _row(run: Run, now_ms: float, host: str) -> LedgerRow:
    """One ledger row from an MLflow run (tags, latest metrics, timing)."""
    tags, metrics = run.data.tags, dict(run.data.metrics)
    start = run.info.start_time or now_ms
    if "wall_s" in metrics:
        wall_s = float(metrics["wall_s"])
    else:
        wall_s = max(0.0, ((run.info.end_time or now_ms) - start) / 1000)
    if "env_step" in metrics and math.isfinite(metrics["env_step"]):
        step = int(metrics["env_step"])
    else:
        step = max((int(m.step) for m in run.data.to_proto().metrics), default=0)
    status = run.info.status
    if tags.get(tagname.PRUNED, "").lower() == "true" and status in ("KILLED", "FINISHED"):
        status = PRUNED
    elif lost(status, tags, host):
        status = LOST
    upstream = {k[len(tagname.UPSTREAM):]: v for k, v in sorted(tags.items()) if k.startswith(tagname.UPSTREAM)}
    return LedgerRow(
        run_id=run.info.run_id,
        sweep=tags.get(tagname.SWEEP),
        stage=tags.get(tagname.STAGE),
        phase=tags.get(tagname.PHASE),
        status=status,
        seed=_int_or_none(tags.get(tagname.SEED)),
        variant=tags.get(tagname.VARIANT),
        name=run.info.run_name,
        upstream=upstream,
        wall_s=wall_s,
        step=step,
        metrics=metrics,
    )


def _inputs(upstream: dict[str, str], short: bool = False) -> str:
    """``dataset:<run id> encoder:<run id>``, the ids cut to 8 characters if ``short``."""
    return " ".join(f"{artifact}:{run_id[:8] if short else run_id}" for artifact, run_id in upstream.items())


def _int_or_none(value: str | None) -> int | None:
    """A tag as an int, or None where it is missing or not an integer."""
    try:
        return int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def _history(client: MlflowClient, run_id: str, key: str) -> History:
    """One metric's history, one value per step (the latest logged), sorted by step."""
    by_step: dict[int, float] = {}
    for m in sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp)):
        by_step[int(m.step)] = float(m.value)
    return sorted(by_step.items())


def _finite(value: Any) -> Any:
    """NaN and infinities as None, recursively, so that the JSON output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def hms(seconds: float) -> str:
    """Seconds as ``h:mm:ss`` (hours unbounded)."""
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


_GAP = 2  # between two columns of a table: one space of padding each side (no box, no padding at the edges)
_UNBOUNDED = 100_000  # the console width of "as wide as it needs": a table never grows past its widest row


@dataclasses.dataclass
class _Column:
    """One column of the ledger table: its header and cells (plain text, lines split at ``\\n``)."""

    header: str
    cells: list[str]
    number: bool = False  # right-justified, never wrapped (step, the metrics, wall time); else left, folding
    no_wrap: bool = False
    floor: int | None = None  # the narrowest it may fold to; None: its natural width (it reads whole)

    @property
    def natural(self) -> int:
        """The width of its widest line, header included: what it takes on one line per row."""
        return max(cell_len(line) for text in (self.header, *self.cells) for line in text.split("\n"))


def _columns(rows: list[LedgerRow]) -> list[_Column]:
    """The table's columns, ``run`` first: the run's own (text), then step, the headline metrics some row has
    and wall time (numbers); ``stage`` and ``inputs`` (lineage, short ids) only where a row has them."""
    lineage = [c for c in ("stage", "inputs") if any(r["stage" if c == "stage" else "upstream"] for r in rows)]
    headline = [c for c in HEADLINE if any(c.metric in r["metrics"] for r in rows)]
    text: dict[str, list[str]] = {
        "run": [r["run_id"][:8] for r in rows],
        "name": [r["name"] or "-" for r in rows],
        "sweep": [r["sweep"] or "-" for r in rows],
        "stage": [r["stage"] or "-" for r in rows],
        "inputs": [_inputs(r["upstream"], short=True).replace(" ", "\n") or "-" for r in rows],
        "phase": [r["phase"] or "-" for r in rows],
        "status": [r["status"] for r in rows],
        "seed": ["-" if r["seed"] is None else str(r["seed"]) for r in rows],
        "variant": [r["variant"] or "-" for r in rows],
    }
    # a run's name reads whole up to 40 characters, folding over lines beyond; every other value reads whole
    name_floor = min(40, max((len(r["name"] or "-") for r in rows), default=4))
    columns = [_Column(c, text[c], no_wrap=c in ("run", "inputs", "phase", "status", "seed"),
                       floor=name_floor if c == "name" else None)
               for c in ("run", "name", "sweep", *lineage, "phase", "status", "seed", "variant")]
    columns.append(_Column("step", [str(r["step"]) for r in rows], number=True, no_wrap=True))
    columns += [_Column(c.title, [c.cell(r["metrics"].get(c.metric)) for r in rows], number=True,
                        no_wrap=True) for c in headline]
    columns.append(_Column("wall time", [hms(r["wall_s"]) for r in rows], number=True, no_wrap=True))
    return columns


def _split(columns: list[_Column], width: int) -> list[list[tuple[_Column, int | None]]]:
    """The columns packed, in order, into tables of at most ``width`` characters, each led by ``run``, with
    the width each column gets (None: its natural one). A column narrows only down to its floor: the name
    to 40 characters, any other never, save one too wide to fit beside ``run`` at all (it folds)."""
    run, rest = columns[0], columns[1:]
    room = max(1, width - run.natural - _GAP)  # the widest a column beside ``run`` can be

    def floor(column: _Column) -> int:
        return min(column.natural if column.floor is None else min(column.floor, column.natural), room)

    tables = [[run]]
    for column in rest:
        used = sum(floor(c) for c in tables[-1]) + _GAP * len(tables[-1])
        if len(tables[-1]) > 1 and used + floor(column) > width:
            tables.append([run])
        tables[-1].append(column)
    laid_out = []
    for table in tables:
        excess = sum(c.natural for c in table) + _GAP * (len(table) - 1) - width
        widths: list[int | None] = []
        for column in table:  # too wide: the foldable columns (the name first) give up what they can
            cut = min(max(excess, 0), column.natural - floor(column))
            widths.append(column.natural - cut if cut > 0 else None)
            excess -= cut
        laid_out.append(list(zip(table, widths, strict=True)))
    return laid_out


def _table(rows: list[LedgerRow], width: int | None) -> str:
    """The rows as plain-text rich tables (:func:`_columns`): one table where ``width`` allows (always
    where it is None); else the run's own columns and the metrics that fit beside them, then the other
    metrics in further tables, each led by the run id, so that no value is cut or squeezed."""
    columns = _columns(rows)
    tables = _split(columns, width) if width is not None else [[(c, None) for c in columns]]
    console = _console(width)
    for index, layout in enumerate(tables):
        table = Table(box=None, pad_edge=False)
        for column, fixed in layout:
            folds = fixed is not None and fixed < column.natural
            table.add_column(column.header, justify="right" if column.number else "left",
                             overflow="fold", no_wrap=column.no_wrap and not folds, width=fixed,
                             min_width=column.floor if fixed is None else None)
        for i in range(len(rows)):
            table.add_row(*(column.cells[i] for column, _ in layout))
        if index:
            console.print()
        console.print(table)
    return console.file.getvalue()


def _console(width: int | None) -> Console:
    """A plain-text console into a string, ``width`` columns wide (None: unbounded)."""
    return Console(file=io.StringIO(), width=width or _UNBOUNDED, no_color=True, highlight=False,
                   force_terminal=False)
