"""``gcpi report NAME``: one self-contained HTML page per sweep, and a PDF of the same figures.

What a researcher puts in a paper draft, read back from the MLflow ledger (nothing is recomputed from
checkpoints): the sweep's resolved config (its YAML as the parent run logged it, and each trial's params:
those its phase's trials share, and those that differ), the learning curves per evaluation goal and of
each phase's headline metrics (mean over seeds with a band of one standard deviation, per variant), the
PNG figures the trials logged (heatmaps, visitation and density maps, subgoal plots, as they are), the
results tables (each phase's own columns, as ``gcpi sweep`` prints them, and their mean and spread over
seeds), the lineage (the run each dataset and encoder came from, the MLflow dataset inputs, the git
commits) and the compute hours (the ledger's wall times, per phase and in total).

The page holds every figure as a base64 PNG ``data:`` URI and needs nothing else: no file beside it, no
network, no script. Every string from the ledger is HTML-escaped. The page (and the PDF) are logged on
the sweep's parent run as ``report/report.html`` (``report/report.pdf``).

The platform never names a phase: metric names are found by pattern among the runs' metrics, and the
tables and headline curves come from each phase's :class:`~gcpi.phases.phase.Phase` record.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import datetime as dt
import html
import io
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from mlflow.entities import Run
from mlflow.exceptions import MlflowException
from rich.console import Console
from rich.table import Table

from gcpi.phases import PHASES, Phase
from gcpi.platform import tags as tagname
from gcpi.platform.ledger import report, tracking
from gcpi.platform.ledger import rows as ledger
from gcpi.platform.ledger.report_curves import Plot, curve_plots
from gcpi.platform.records import LedgerRow
from gcpi.platform.services import storage
from gcpi.platform.services.workdir import Workdir, redacted

REPORT_DIR = "report"
"""Where the report lies among the parent run's artifacts (``report/report.html``, ``report/report.pdf``)."""
MAX_IMAGES = 120
"""How many of the runs' PNG artifacts the page embeds at most by default (the rest are listed by name)."""
_PNG = b"\x89PNG\r\n\x1a\n"
_ARTIFACT_DEPTH = 3  # directories below a run's artifact root searched for PNGs (plots/, subgoals/, ...)


class ReportError(RuntimeError):
    """A report that cannot be made: no such sweep (the known ones are named), no ledger."""


@dataclasses.dataclass
class SweepReport:
    """What :func:`write_report` wrote."""

    name: str
    parent_run_id: str
    html: Path
    pdf: Path | None
    plots: list[Plot]
    pages: int  # of the PDF: a summary page, one a phase's results table, one a figure
    omitted: list[str]  # the runs' PNG artifacts not embedded (over ``max_images``)
    logged: list[str]  # artifact paths on the parent run


@dataclasses.dataclass
class _Sweep:
    """The ledger's view of one sweep."""

    name: str
    parent: Run
    rows: list[LedgerRow]  # ledger rows of its trials, in report order
    runs: dict[str, Run]  # run id -> the trial's MLflow run
    phases: list[str]  # in the sweep's order


# -- the entry point -------------------------------------------------------------------------------------


def write_report(workdir: Workdir, name: str, out: str | Path | None = None, *, pdf: bool = False,
                 log: bool = True, max_images: int = MAX_IMAGES) -> SweepReport:
    """Write the report of sweep ``name`` to ``out`` (default ``./<name>-report.html``), with a PDF of the
    same figures beside it (``.pdf``) if ``pdf``, and log both on the sweep's parent run (unless ``log``
    is false). Raises :class:`ReportError` for a sweep the ledger does not hold, naming those it does."""
    if workdir.tracking_uri.startswith("sqlite:///") and not Path(workdir.tracking_uri[10:]).is_file():
        raise ReportError(f"no ledger at {workdir.tracking_uri[10:]}: is --workdir right?")
    client = tracking.client(workdir.tracking_uri)
    sweep = _load(client, workdir, name)
    html_path = Path(out) if out is not None else Path.cwd() / f"{name}-report.html"
    html_path.parent.mkdir(parents=True, exist_ok=True)
    curves = curve_plots(workdir.tracking_uri, sweep.name, sweep.rows, sweep.phases)
    images, omitted = _artifact_plots(client, workdir, sweep, max_images)
    plots = curves + images
    html_path.write_text(render_html(client, workdir, sweep, plots, omitted), encoding="utf-8")
    pdf_path, pages = None, 0
    if pdf:
        pdf_path = html_path.with_suffix(".pdf")
        pages = _write_pdf(pdf_path, sweep, plots)
    logged = []
    if log:
        repo = _Artifacts(client, workdir, sweep.parent)
        with tempfile.TemporaryDirectory(prefix="gcpi-report-") as tmp:
            for path, artifact in ((html_path, "report.html"), (pdf_path, "report.pdf")):
                if path is not None:
                    shutil.copyfile(path, Path(tmp) / artifact)
                    repo.log(Path(tmp) / artifact, REPORT_DIR)
                    logged.append(f"{REPORT_DIR}/{artifact}")
    return SweepReport(name, sweep.parent.info.run_id, html_path, pdf_path, plots, pages, omitted, logged)


# -- reading the ledger ----------------------------------------------------------------------------------


def known_sweeps(client: Any) -> list[str]:
    """The names of every sweep (parent run) in the store."""
    experiments = [e.experiment_id for e in ledger.paged(
        lambda token: client.search_experiments(max_results=1000, page_token=token))]
    if not experiments:
        return []
    parents = ledger.search_runs(client, experiments, f"tags.`{tagname.KIND}` = 'sweep'")
    return sorted({r.data.tags.get(tagname.SWEEP, r.info.run_name) for r in parents})


def _load(client: Any, workdir: Workdir, name: str) -> _Sweep:
    experiment = client.get_experiment_by_name(name)
    parent_id = None
    if experiment is not None and "'" not in name:
        parent_id = tracking.find_run(client, experiment.experiment_id, {tagname.KIND: "sweep", tagname.SWEEP: name})
    if parent_id is None:
        known = known_sweeps(client)
        where = redacted(workdir.tracking_uri)
        listed = f"known sweeps: {', '.join(known)}" if known else "it holds no sweep"
        raise ReportError(f"no sweep {name!r} in {where}; {listed}")
    parent = client.get_run(parent_id)
    rows = ledger.ledger_rows(workdir.tracking_uri, sweep=name)
    order = [p for p in parent.data.tags.get(tagname.PHASE, "").split(">") if p]
    phases = list(dict.fromkeys([*order, *(p for p in PHASES if any(r["phase"] == p for r in rows)),
                                 *(r["phase"] for r in rows if r["phase"])]))
    rank = {p: i for i, p in enumerate(phases)}
    rows.sort(key=lambda r: (rank.get(r["phase"], len(rank)), r["variant"] or "", r["seed"] is None,
                             r["seed"] or 0, r["name"] or "", r["run_id"]))
    runs = {r["run_id"]: client.get_run(r["run_id"]) for r in rows}
    return _Sweep(name, parent, rows, runs, [p for p in phases if any(r["phase"] == p for r in rows)])


class _Artifacts:
    """A run's artifacts, read and written under this workdir where the store recorded a moved one."""

    def __init__(self, client: Any, workdir: Workdir, run: Run) -> None:
        self._client, self._run_id = client, run.info.run_id
        moved = storage.artifact_uri(workdir, run.info.artifact_uri)
        self._repo = None
        if moved is not None:
            from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

            self._repo = get_artifact_repository(moved)

    def list(self, path: str | None = None) -> list[Any]:
        if self._repo is not None:
            return self._repo.list_artifacts(path)
        return self._client.list_artifacts(self._run_id, path)

    def read(self, path: str) -> bytes:
        with tempfile.TemporaryDirectory(prefix="gcpi-report-") as tmp, _no_progress_bar():
            if self._repo is not None:
                local = self._repo.download_artifacts(path, tmp)
            else:
                local = self._client.download_artifacts(self._run_id, path, tmp)
            return Path(local).read_bytes()

    def log(self, local: Path, artifact_path: str) -> None:
        if self._repo is not None:
            self._repo.log_artifact(str(local), artifact_path)
        else:
            self._client.log_artifact(self._run_id, str(local), artifact_path)

    def files(self, suffixes: tuple[str, ...], skip: tuple[str, ...] = (), depth: int = _ARTIFACT_DEPTH,
              path: str | None = None) -> list[str]:
        """Artifact paths ending in one of ``suffixes``, directories ``depth`` deep, ``skip`` left out."""
        found: list[str] = []
        try:
            entries = self.list(path)
        except (MlflowException, OSError):  # artifacts gone (a deleted run's, a store out of reach)
            return found
        for entry in sorted(entries, key=lambda e: e.path):
            if entry.path in skip:
                continue
            if entry.is_dir:
                if depth > 0:
                    found += self.files(suffixes, skip, depth - 1, entry.path)
            elif entry.path.lower().endswith(suffixes):
                found.append(entry.path)
        return found


@contextlib.contextmanager
def _no_progress_bar() -> Any:
    """MLflow's download progress bar off (one bar a figure would fill the terminal)."""
    name = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
    before = os.environ.get(name)
    os.environ[name] = "false"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before


# -- figures ---------------------------------------------------------------------------------------------


def _artifact_plots(client: Any, workdir: Workdir, sweep: _Sweep, max_images: int) -> tuple[list[Plot], list[str]]:
    """The PNG artifacts of the trials (grouped by artifact path, the trials in report order) and of the
    parent run (its ``report/`` left out), up to ``max_images``; the names of those left out."""
    found: list[tuple[str, Run, LedgerRow | None]] = []
    for row in sweep.rows:
        run = sweep.runs[row["run_id"]]
        found += [(path, run, row) for path in _Artifacts(client, workdir, run).files((".png",))]
    found += [(path, sweep.parent, None)
              for path in _Artifacts(client, workdir, sweep.parent).files((".png",), skip=(REPORT_DIR,))]
    paths = list(dict.fromkeys(path for path, _, row in found if row is not None))
    rank = {p: i for i, p in enumerate(paths)}
    found.sort(key=lambda f: (f[2] is None, rank.get(f[0], 0)))  # stable: trials in report order per path
    plots, omitted = [], []
    readers: dict[str, _Artifacts] = {}
    for path, run, row in found:
        who = _who(run, row)
        if len(plots) >= max_images:
            omitted.append(f"{path} of {who}")
            continue
        reader = readers.setdefault(run.info.run_id, _Artifacts(client, workdir, run))
        try:
            data = reader.read(path)
        except (MlflowException, OSError) as err:
            omitted.append(f"{path} of {who} (unreadable: {err})")
            continue
        if not data.startswith(_PNG):
            omitted.append(f"{path} of {who} (not a PNG)")
            continue
        caption = f"{who}, artifact {path}"
        plots.append(Plot("figures", f"{path} - {run.info.run_name or run.info.run_id[:8]}", caption, data,
                          group=path if row is not None else f"sweep run: {path}"))
    return plots, omitted


def _who(run: Run, row: LedgerRow | None) -> str:
    if row is None:
        return f"the sweep's parent run {run.info.run_id[:8]}"
    seed = "" if row["seed"] is None else f", seed {row['seed']}"
    variant = f", {row['variant']}" if row["variant"] and row["variant"] != "default" else ""
    return f"{run.info.run_name or '-'} ({run.info.run_id[:8]}{seed}{variant})"


# -- tables ----------------------------------------------------------------------------------------------


def _cells(table: Table) -> tuple[list[str], list[bool], list[list[str]]]:
    """A rich table's headers, which columns are right-justified, and its rows of cells (as text)."""
    headers = [str(c.header) for c in table.columns]
    right = [c.justify == "right" for c in table.columns]
    columns = [[str(cell) for cell in c.cells] for c in table.columns]
    return headers, right, [list(r) for r in zip(*columns, strict=True)] if columns else []


def _phase_columns(phase: Phase, rows: Sequence[LedgerRow]) -> list[tuple[Any, str, str]]:
    names = [m for row in rows for m in row["metrics"]]
    return [(column, metric, title) for column in phase.columns for metric, title in column.expand(names)]


def _spread_table(phase: Phase, rows: Sequence[LedgerRow]) -> tuple[list[str], list[list[str]]]:
    """Per variant: how many runs, their statuses, and each of the phase's columns as mean +- std over them."""
    columns = _phase_columns(phase, rows)
    groups: dict[str, list[LedgerRow]] = {}
    for row in rows:
        groups.setdefault(row["variant"] or "-", []).append(row)
    body = []
    for variant, mine in groups.items():
        statuses = ", ".join(f"{n} {s.lower()}" for s, n in _count(r["status"] for r in mine).items())
        cells = [variant, str(len(mine)), statuses]
        for column, metric, _ in columns:
            values = [float(r["metrics"][metric]) for r in mine
                      if metric in r["metrics"] and math.isfinite(r["metrics"][metric])]
            if not values:
                cells.append("-")
            elif len(values) == 1:
                cells.append(column.cell(values[0]))
            else:
                cells.append(f"{column.cell(float(np.mean(values)))} ± {column.cell(float(np.std(values)))}")
        body.append(cells)
    return ["variant", "runs", "status", *(title for _, _, title in columns)], body


def _count(items: Iterable[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts


def _compute(sweep: _Sweep) -> tuple[list[str], list[list[str]], str]:
    """Per phase: runs by status, mean and total hours (the ledger's wall times); the ledger's total line."""
    statuses = [s for s in ledger.STATUSES if any(r["status"] == s for r in sweep.rows)]
    body = []
    for phase in [*sweep.phases, *([None] if any(r["phase"] is None for r in sweep.rows) else [])]:
        mine = [r for r in sweep.rows if r["phase"] == phase]
        counts = _count(r["status"] for r in mine)
        totals = ledger.totals(mine)
        body.append([phase or "-", *(str(counts.get(s, 0)) for s in statuses), str(totals["runs"]),
                     f"{totals['mean_hours']:.2f}", f"{totals['total_hours']:.2f}",
                     ledger.hms(sum(r["wall_s"] for r in mine))])
    totals = ledger.totals(sweep.rows)
    all_counts = _count(r["status"] for r in sweep.rows)
    body.append(["all", *(str(all_counts.get(s, 0)) for s in statuses), str(totals["runs"]),
                 f"{totals['mean_hours']:.2f}", f"{totals['total_hours']:.2f}",
                 ledger.hms(sum(r["wall_s"] for r in sweep.rows))])
    return (["phase", *(s.lower() for s in statuses), "runs", "mean h", "total h", "total h:mm:ss"], body,
            ledger.format_totals(totals))


def _upstream_name(client: Any, cache: dict[str, str], run_id: str) -> str:
    if run_id not in cache:
        try:
            run = client.get_run(run_id)
            sweep = run.data.tags.get(tagname.SWEEP)
            cache[run_id] = (run.info.run_name or "-") + (f", sweep {sweep}" if sweep else "")
        except MlflowException:
            cache[run_id] = "not in this store"
    return cache[run_id]


def _lineage(client: Any, sweep: _Sweep) -> tuple[list[str], list[list[str]]]:
    """Per trial: its stage and chain, each input artifact with the run it came from, the MLflow dataset
    inputs it logged, its git commit."""
    names = {r["run_id"]: r["name"] or "-" for r in sweep.rows}
    cache: dict[str, str] = {}
    body = []
    for row in sweep.rows:
        run = sweep.runs[row["run_id"]]
        inputs = []
        for artifact, upstream in row["upstream"].items():
            who = names.get(upstream) or _upstream_name(client, cache, upstream)
            inputs.append(f"{artifact} ← {who} ({upstream[:8]})")
        datasets = []
        for item in (run.inputs.dataset_inputs if run.inputs else []) or []:
            context = {t.key: t.value for t in item.tags}.get(tagname.DATASET_CONTEXT, "")
            datasets.append(f"{item.dataset.name} @ {item.dataset.digest[:12]}" + (f" ({context})" if context else ""))
        tags = run.data.tags
        body.append([row["run_id"][:8], row["name"] or "-", row["phase"] or "-", row["stage"] or "-",
                     tags.get(tagname.CHAIN, "-"), "-" if row["seed"] is None else str(row["seed"]),
                     row["variant"] or "-", "\n".join(inputs) or "-", "\n".join(datasets) or "-",
                     tags.get(tagname.GIT_COMMIT, "-")[:12] + ("-dirty" if tags.get(tagname.GIT_COMMIT, "")
                                                              .endswith("-dirty") else "")])
    return (["run", "name", "phase", "stage", "chain", "seed", "variant", "inputs (artifact ← run)",
             "MLflow datasets", "git commit"], body)


def _params(sweep: _Sweep) -> list[tuple[str, list[tuple[str, str]], list[str], list[list[str]]]]:
    """Per phase: the params every one of its runs has with one value, and a table of those that differ."""
    out = []
    for phase in sweep.phases:
        runs = [(r, sweep.runs[r["run_id"]].data.params) for r in sweep.rows if r["phase"] == phase]
        keys = list(dict.fromkeys(k for _, params in runs for k in sorted(params)))
        common = [(k, runs[0][1][k]) for k in keys
                  if all(k in p for _, p in runs) and len({p[k] for _, p in runs}) == 1]
        shared = {k for k, _ in common}
        varying = [k for k in keys if k not in shared]
        body = [[r["name"] or r["run_id"][:8], *(p.get(k, "-") for k in varying)] for r, p in runs] if varying else []
        out.append((phase, common, ["run", *varying] if varying else [], body))
    return out


# -- HTML ------------------------------------------------------------------------------------------------


_CSS = """
body{font-family:"DejaVu Sans",system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:1.5em auto;
max-width:1200px;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin:0 0 .2em}h2{font-size:1.25em;border-bottom:1px solid #bbb;padding-bottom:.15em;
margin-top:2em}h3{font-size:1.05em;margin:1.4em 0 .4em}
table{border-collapse:collapse;margin:.4em 0 1em;font-size:.82em}
th,td{border:1px solid #d4d4d4;padding:.2em .5em;text-align:left;vertical-align:top;white-space:pre-line}
th{background:#eee}td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
td.key{font-family:"DejaVu Sans Mono",monospace;font-size:.95em}
table.meta td:first-child{font-weight:bold;background:#f6f6f6}
pre{background:#f6f6f6;border:1px solid #d4d4d4;padding:.6em;overflow:auto;font-size:.78em;line-height:1.3}
figure{margin:.8em 0 1.4em}figure img{max-width:100%;height:auto;border:1px solid #e4e4e4}
figcaption{font-size:.82em;color:#555;margin-top:.2em}
.gallery{display:grid;grid-template-columns:repeat(auto-fill,minmax(520px,1fr));gap:.4em 1em}
.scroll{overflow-x:auto;max-width:100%}
.gallery figure{margin:.2em 0 .8em}nav ol{columns:2;font-size:.9em}
.note{color:#555;font-size:.88em}a{color:#333}
@media print{body{max-width:none}h2{break-before:auto}figure{break-inside:avoid}}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _table_html(headers: Sequence[str], body: Sequence[Sequence[str]], right: Sequence[bool] | None = None,
                key_column: bool = False) -> str:
    right = list(right) if right is not None else [False] * len(headers)
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    lines = []
    for cells in body:
        tds = []
        for i, cell in enumerate(cells):
            cls = "num" if i < len(right) and right[i] else "key" if key_column and i == 0 else ""
            tds.append(f'<td class="{cls}">{_e(cell)}</td>' if cls else f"<td>{_e(cell)}</td>")
        lines.append("<tr>" + "".join(tds) + "</tr>")
    return f'<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{"".join(lines)}</tbody></table></div>'


def _img(plot: Plot) -> str:
    data = base64.b64encode(plot.png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{_e(plot.title)}">'
            f"<figcaption>{_e(plot.caption)}</figcaption></figure>")


def _time(ms: int | None) -> str:
    if not ms:
        return "-"
    return dt.datetime.fromtimestamp(ms / 1000, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _sweep_files(client: Any, workdir: Workdir, sweep: _Sweep) -> list[tuple[str, str]]:
    """The sweep's YAML (and any other text file at the top of the parent run's artifacts, ``.yaml``/``.yml``)."""
    repo = _Artifacts(client, workdir, sweep.parent)
    out = []
    for path in repo.files((".yaml", ".yml"), depth=0):
        try:
            out.append((path, repo.read(path).decode("utf-8", errors="replace")))
        except (MlflowException, OSError) as err:
            out.append((path, f"(unreadable: {err})"))
    return out


def render_html(client: Any, workdir: Workdir, sweep: _Sweep, plots: Sequence[Plot], omitted: Sequence[str]) -> str:
    """The whole page: header, results, curves, the runs' figures, lineage, compute, config."""
    parent = sweep.parent
    tags, params = parent.data.tags, parent.data.params
    status_counts = ", ".join(f"{n} {s.lower()}" for s, n in _count(r["status"] for r in sweep.rows).items())
    commits = sorted({sweep.runs[r["run_id"]].data.tags.get(tagname.GIT_COMMIT, "unknown") for r in sweep.rows}
                     | {tags.get(tagname.GIT_COMMIT, "unknown")})
    totals_line = _compute(sweep)[2]
    meta = [
        ("sweep", sweep.name), ("phases", tags.get(tagname.PHASE, "-")),
        ("status", parent.info.status), ("trials", f"{len(sweep.rows)} ({status_counts or 'none yet'})"),
        ("seeds", params.get("seeds", "-")), ("searched", params.get("search", "-")),
        ("compute", totals_line),
        ("started", _time(parent.info.start_time)), ("ended", _time(parent.info.end_time)),
        ("parent run", parent.info.run_id), ("git commits", "\n".join(commits)),
        ("tracking store", redacted(workdir.tracking_uri)),
        ("report made", dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")),
    ]
    parts = [f"<h1>Sweep {_e(sweep.name)}</h1>",
             "<table class=\"meta\"><tbody>" + "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in meta)
             + "</tbody></table>"]
    sections = [("results", "Results"), ("curves", "Learning curves"), ("figures", "Heatmaps, maps and other figures"),
                ("lineage", "Lineage"), ("compute", "Compute"), ("config", "Configuration")]
    parts.append("<nav><ol>" + "".join(f'<li><a href="#{k}">{_e(t)}</a></li>' for k, t in sections) + "</ol></nav>")

    parts.append('<h2 id="results">Results</h2>')
    if not sweep.rows:
        parts.append('<p class="note">No trial has logged anything yet.</p>')
    for name in sweep.phases:
        phase = PHASES.get(name)
        mine = [r for r in sweep.rows if r["phase"] == name]
        if phase is None or not mine:
            continue
        parts.append(f"<h3>{_e(name)}: {_e(phase.title)}</h3>")
        headers, body = _spread_table(phase, mine)
        parts.append('<p class="note">Per variant: the final value of each run, mean ± std over its runs.</p>')
        parts.append(_table_html(headers, body, [False, True, False] + [True] * (len(headers) - 3)))
        headers, right, body = _cells(report.results_table(phase, mine))
        parts.append('<p class="note">Per run (as <code>gcpi sweep</code> prints it).</p>')
        parts.append(_table_html(headers, body, right))

    parts.append('<h2 id="curves">Learning curves</h2>')
    curves = [p for p in plots if p.section == "curves"]
    parts += [_img(p) for p in curves] or ['<p class="note">No run has logged a curve to plot.</p>']

    parts.append('<h2 id="figures">Heatmaps, maps and other figures</h2>')
    figures = [p for p in plots if p.section == "figures"]
    if not figures:
        parts.append('<p class="note">No run logged a PNG artifact.</p>')
    for group in dict.fromkeys(p.group for p in figures):
        parts.append(f"<h3>{_e(group)}</h3><div class=\"gallery\">")
        parts += [_img(p) for p in figures if p.group == group]
        parts.append("</div>")
    if omitted:
        parts.append(f'<p class="note">{len(omitted)} more PNG artifacts not embedded (<code>--max-images</code>):</p>')
        parts.append("<pre>" + _e("\n".join(omitted)) + "</pre>")

    parts.append('<h2 id="lineage">Lineage</h2>')
    parts.append('<p class="note">Which dataset and encoder each trial consumed (the run they came from, '
                 f'<code>{tagname.UPSTREAM}*</code>), the MLflow dataset inputs it logged and the code it ran.</p>')
    headers, body = _lineage(client, sweep)
    parts.append(_table_html(headers, body))

    parts.append('<h2 id="compute">Compute</h2>')
    headers, body, line = _compute(sweep)
    parts.append('<p class="note">The sum of the runs\' wall times, as <code>gcpi ledger</code> counts them '
                 '(pruned and failed runs count: they used the compute).</p>')
    parts.append(_table_html(headers, body, [False] + [True] * (len(headers) - 1)))
    parts.append(f"<p><b>{_e(line)}</b></p>")
    if parent.info.start_time and parent.info.end_time:
        hours = (parent.info.end_time - parent.info.start_time) / 3_600_000
        parts.append(f'<p class="note">The sweep took {hours:.2f} h by the clock, start to end.</p>')

    parts.append('<h2 id="config">Configuration</h2>')
    files = _sweep_files(client, workdir, sweep)
    for path, text in files:
        parts.append(f"<h3>The sweep file, as logged: {_e(path)}</h3><pre>{_e(text)}</pre>")
    if params:
        parts.append("<h3>The sweep's parameters</h3>")
        parts.append(_table_html(["key", "value"], sorted(params.items()), key_column=True))
    for phase, common, headers, body in _params(sweep):
        parts.append(f"<h3>{_e(phase)}: each trial's resolved config</h3>")
        if body:
            parts.append('<p class="note">The values that differ between its trials:</p>')
            parts.append(_table_html(headers, body))
        parts.append(f"<details><summary>The {len(common)} values its trials share</summary>"
                     + _table_html(["key", "value"], common, key_column=True) + "</details>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>gcpi report: {_e(sweep.name)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")


# -- PDF -------------------------------------------------------------------------------------------------


_PAGE = (11.69, 8.27)  # A4 landscape, inches


def _text_page(title: str, text: str) -> Figure:
    fig = Figure(figsize=_PAGE)
    fig.text(0.04, 0.95, title, fontsize=14, weight="bold", va="top")
    width = max((len(line) for line in text.splitlines()), default=1)
    lines = max(len(text.splitlines()), 1)
    size = max(3.0, min(9.0, 0.92 * _PAGE[0] * 72 / (0.6 * width), 0.85 * _PAGE[1] * 72 / (1.25 * lines)))
    fig.text(0.04, 0.89, text, family="monospace", fontsize=size, va="top")
    return fig


def _rich_text(table: Table) -> str:
    console = Console(file=io.StringIO(), width=240, no_color=True, highlight=False, force_terminal=False)
    console.print(table)
    return console.file.getvalue()


def _plain(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """A table as aligned plain text."""
    widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(headers)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in [headers, *body])


def _image_page(plot: Plot) -> Figure:
    from matplotlib.image import imread

    image = imread(io.BytesIO(plot.png), format="png")
    fig = Figure(figsize=_PAGE, layout="constrained")
    ax = fig.add_subplot()
    ax.imshow(image)
    ax.set_axis_off()
    ax.set_title(plot.caption, fontsize=9)
    return fig


def _write_pdf(path: Path, sweep: _Sweep, plots: Sequence[Plot]) -> int:
    """A summary page (the compute and lineage in short), one page a phase's results table, then every
    figure of the page: the curves as drawn, the runs' PNGs as they are. Returns the page count."""
    from matplotlib.backends.backend_pdf import PdfPages

    headers, body, line = _compute(sweep)
    compute = _plain(headers, body)
    lineage = "\n".join(f"{r['run_id'][:8]}  {r['name'] or '-'}: " + (", ".join(
        f"{a} <- {u[:8]}" for a, u in r["upstream"].items()) or "-") for r in sweep.rows)
    summary = (f"phases {sweep.parent.data.tags.get(tagname.PHASE, '-')}, status {sweep.parent.info.status}, "
               f"{len(sweep.rows)} trials, seeds {sweep.parent.data.params.get('seeds', '-')}\n"
               f"parent run {sweep.parent.info.run_id}\n\ncompute\n{compute}\n{line}\n\nlineage\n{lineage}")
    pages = 0
    with PdfPages(path, metadata={"Title": f"gcpi report: {sweep.name}", "Creator": "gcpi report"}) as pdf:
        pdf.savefig(_text_page(f"Sweep {sweep.name}", summary))
        pages += 1
        for name in sweep.phases:
            phase = PHASES.get(name)
            mine = [r for r in sweep.rows if r["phase"] == name]
            if phase is not None and mine:
                spread = _plain(*_spread_table(phase, mine))
                text = f"{_rich_text(report.results_table(phase, mine))}\nper variant: mean ± std over its runs\n{spread}"
                pdf.savefig(_text_page(f"{name}: results", text))
                pages += 1
        for plot in plots:
            pdf.savefig(plot.figure if plot.figure is not None else _image_page(plot))
            pages += 1
    return pages


def describe(result: SweepReport) -> str:
    """The lines ``gcpi report`` prints."""
    size = result.html.stat().st_size / 1e6
    curves = sum(p.section == "curves" for p in result.plots)
    left_out = f", {len(result.omitted)} left out" if result.omitted else ""
    lines = [(f"report: {result.html} ({size:.1f} MB; {curves} curve figures, "
              f"{len(result.plots) - curves} run figures{left_out})")]
    if result.pdf is not None:
        lines.append(f"pdf: {result.pdf} ({result.pages} pages)")
    if result.logged:
        lines.append(f"logged on the parent run {result.parent_run_id} as {', '.join(result.logged)}")
    return "\n".join(lines)

