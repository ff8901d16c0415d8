"""``gcpi report SWEEP``: the self-contained HTML page (and PDF) of a sweep, on a ledger written by hand.

The ledger: a sweep ``toy`` (explore -> goal) with a parent run holding the sweep's YAML, two explore
trials (seeds 0, 1) with a visitation map each, and four goal trials (2 variants x 2 seeds) that read
their seed's dataset, with per-goal histories, 0.5 h and 1 h of wall time, and hostile strings (a run
name with markup, a ``<script>`` param, an ``<img onerror>`` in the sweep's YAML).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.colors
import numpy as np
import pytest
from matplotlib.figure import Figure
from mlflow.entities import Dataset, DatasetInput, InputTag, Param
from PIL import Image

from gcpi.platform.cli import main
from gcpi.platform.ledger import tracking
from gcpi.platform.ledger.sweep_report import write_report
from gcpi.platform.services.workdir import Workdir

SWEEP = "toy"
T0 = 1_700_000_000_000
STEPS = (0, 100, 200)
GOALS = ("0_0", "8_0")
SUCCESS = {("xy", 0): 0.25, ("xy", 1): 0.75, ("state", 0): 0.1, ("state", 1): 0.3}  # final eval/goal_8_0/success
SCRIPT = "<script>alert(1)</script>"
YAML = f"name: {SWEEP}\nseeds: [0, 1]\nnote: \"<img src=x onerror=alert(1)>\"\n"


def _distance(reward: str, seed: int, goal: str, i: int) -> float:
    return 10.0 - i * (2.0 if reward == "xy" else 1.0) - seed - (goal == "8_0")


def _png(path, colour_map: str) -> None:
    fig = Figure(figsize=(3, 2))
    fig.add_subplot().imshow(np.arange(48).reshape(6, 8), cmap=colour_map)
    fig.savefig(path, format="png", dpi=80)


def _trial(client, experiment, parent, index, phase, seed, variant, name, params, upstream=None):
    tags = {"gcpi.kind": "trial", "gcpi.phase": phase, "gcpi.seed": str(seed), "gcpi.sweep": SWEEP,
            "gcpi.trial_index": str(index), "gcpi.variant": variant, "gcpi.stage": phase,
            "gcpi.chain": f"s{seed}", **{f"gcpi.upstream.{k}": v for k, v in (upstream or {}).items()}}
    run_id = tracking.start_run(client, experiment, name, tags, parent_id=parent)
    client.log_batch(run_id, params=[Param(k, v) for k, v in params.items()])
    return run_id


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("report") / "runs"
    workdir = Workdir.resolve(root).create()
    client = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(client, SWEEP, workdir.artifact_root)
    parent = tracking.start_run(client, experiment, SWEEP, {"gcpi.kind": "sweep", "gcpi.sweep": SWEEP,
                                                            "gcpi.phase": "explore>goal"})
    tracking.log_params(client, parent, {"seeds": "[0, 1]", "trials": "6",
                                         "search": json.dumps({"goal": {"goal.reward": {"grid": ["xy", "state"]}}})})
    files = tmp_path_factory.mktemp("files")
    (files / f"{SWEEP}.yaml").write_text(YAML)
    client.log_artifact(parent, str(files / f"{SWEEP}.yaml"))
    explore = {}
    for seed in (0, 1):
        run_id = _trial(client, experiment, parent, seed, "explore", seed, "default", f"explore-rnd-s{seed}",
                        {"phase": "explore", "seed": str(seed), "explore.method": "rnd"})
        for i, step in enumerate(STEPS):
            tracking.log_metrics(client, run_id, {"explore/coverage": 0.2 + 0.3 * i + 0.01 * seed,
                                                  "explore/cells_reached": 2.0 + 2 * i, "env_step": step,
                                                  "wall_s": 1800.0 * (i + 1) / len(STEPS)}, step)
        _png(files / "visitation.png", "viridis")
        client.log_artifact(run_id, str(files / "visitation.png"), "plots")
        (files / "manifest.json").write_text("{}")
        client.log_artifact(run_id, str(files / "manifest.json"), "dataset")
        client.set_terminated(run_id, "FINISHED")
        explore[seed] = run_id
    goal = {}
    for index, (reward, seed) in enumerate(SUCCESS, start=2):
        name = f"goal-{reward}-s{seed}" + (" <b>bold</b>" if (reward, seed) == ("xy", 0) else "")
        params = {"phase": "goal", "seed": str(seed), "goal.reward": reward,
                  "data.dataset": f"run:{explore[seed]}/dataset", "goal.note": SCRIPT if reward == "xy" else "-"}
        run_id = _trial(client, experiment, parent, index, "goal", seed, f"goal.reward={reward}", name, params,
                        upstream={"dataset": explore[seed]})
        for i, step in enumerate(STEPS):
            last = i == len(STEPS) - 1
            metrics = {f"eval/goal_{g}/final_distance": _distance(reward, seed, g, i) for g in GOALS}
            metrics |= {"eval/goal_0_0/success": 1.0, "eval/goal_8_0/success": SUCCESS[reward, seed] if last else 0.0,
                        "eval/success": SUCCESS[reward, seed] * i / 2, "eval/final_distance": 5.0 - i,
                        "env_step": step, "wall_s": 3600.0 * (i + 1) / len(STEPS)}
            tracking.log_metrics(client, run_id, metrics, step)
        client.log_inputs(run_id, [DatasetInput(
            Dataset(name=f"explore-rnd-s{seed}/dataset", digest="0123456789abcdef", source_type="local",
                    source='{"uri": "datasets/x"}'), tags=[InputTag("mlflow.data.context", "training")])])
        client.set_terminated(run_id, "FINISHED")
        goal[reward, seed] = run_id
    client.set_terminated(parent, "FINISHED")
    return {"workdir": workdir, "root": root, "parent": parent, "explore": explore, "goal": goal, "client": client}


@pytest.fixture(scope="module")
def made(sweep, tmp_path_factory):
    """``gcpi report toy --pdf`` through the CLI: its exit code, its output, the page."""
    out = tmp_path_factory.mktemp("out") / "toy.html"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["report", SWEEP, "--workdir", str(sweep["root"]), "--out", str(out), "--pdf"])
    return {"code": code, "stdout": printed.getvalue(), "html": out.read_text(encoding="utf-8"), "path": out}


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(data) for data in re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def test_cli_writes_the_page_and_says_where(made):
    assert made["code"] == 0
    assert f"report: {made['path']}" in made["stdout"]
    assert "pdf: " in made["stdout"] and "(9 pages)" in made["stdout"]
    assert "logged on the parent run" in made["stdout"] and "report/report.html" in made["stdout"]


class _Tags(HTMLParser):
    """Every start tag of a page with its attributes (text, escaped markup included, is not a tag)."""

    def __init__(self, page: str) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str]]] = []
        self.feed(page)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, {k: v or "" for k, v in attrs}))


def test_the_page_is_self_contained(made):
    page = made["html"]
    tags = _Tags(page).tags
    links = {k: v for _, attrs in tags for k, v in attrs.items() if k in ("src", "srcset", "href", "poster", "data",
                                                                          "action", "background")}
    sources = [v for _, attrs in tags for k, v in attrs.items() if k == "src"]
    assert {t for t, _ in tags} <= {"html", "head", "meta", "title", "style", "body", "h1", "h2", "h3", "table",
                                    "thead", "tbody", "tr", "th", "td", "nav", "ol", "li", "a", "p", "code", "b",
                                    "div", "figure", "img", "figcaption", "pre", "details", "summary"}
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert all(v.startswith(("#", "data:image/png;base64,")) for v in links.values())
    assert [a["href"] for t, a in tags if t == "a"] == ["#results", "#curves", "#figures", "#lineage", "#compute",
                                                         "#config"]
    for forbidden in ("<script", "<link", "<iframe", "<object", "<embed", "@import", "url(", "http://", "https://"):
        assert forbidden not in page.lower(), forbidden
    images = _images(page)
    # 4 curve figures (final distance and success per goal; the explore and goal headline curves) and 2 maps
    assert len(images) == len(sources) == 6
    for data in images:
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        Image.open(io.BytesIO(data)).verify()


def test_ledger_strings_are_escaped(made):
    page = made["html"]
    assert SCRIPT not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page  # a param, shown as text
    assert "<b>bold</b>" not in page and "goal-xy-s0 &lt;b&gt;bold&lt;/b&gt;" in page  # a run name
    assert "<img src=x" not in page and "&lt;img src=x onerror=alert(1)&gt;" in page  # the sweep's YAML


def test_results_tables_hold_the_runs_values(made):
    page = made["html"]
    # the goal phase's columns (Phase.columns: success per goal), per variant as mean ± std over the seeds
    assert "0.50 ± 0.25" in page and "0.20 ± 0.10" in page
    # and per run, as the terminal table shows them
    for value in SUCCESS.values():
        assert f'<td class="num">{value:.2f}</td>' in page
    assert "(8, 0)" in page and "coverage" in page and "0.80 ± 0.01" not in page
    assert '<td class="num">0.805 ± 0.005</td>' in page  # explore/coverage, .3f


def test_lineage_and_commits(made, sweep):
    page = made["html"]
    for _, seed in SUCCESS:
        assert f"dataset ← explore-rnd-s{seed} ({sweep['explore'][seed][:8]})" in page
    assert "explore-rnd-s0/dataset @ 0123456789ab (training)" in page
    assert tracking.git_commit()[:12] in page


def test_compute_hours(made):
    page = made["html"]
    assert "6 runs, 0.83 h mean, 5.00 h total (0.2 days)" in page
    cells = lambda *c: "".join(f'<td class="num">{x}</td>' for x in c)
    assert f"<td>explore</td>{cells(2, 2, '0.50', '1.00', '1:00:00')}" in page
    assert f"<td>goal</td>{cells(4, 4, '1.00', '4.00', '4:00:00')}" in page
    assert f"<td>all</td>{cells(6, 6, '0.83', '5.00', '5:00:00')}" in page


def test_config_sections(made):
    page = made["html"]
    assert f"The sweep file, as logged: {SWEEP}.yaml" in page
    # what differs between the goal trials, and what they share
    assert "<th>goal.reward</th>" in page and "<th>data.dataset</th>" in page
    assert "<td class=\"key\">explore.method</td><td>rnd</td>" in page


def test_logged_on_the_parent_run(made, sweep, tmp_path):
    client = sweep["client"]
    logged = {f.path for f in client.list_artifacts(sweep["parent"], "report")}
    assert logged == {"report/report.html", "report/report.pdf"}
    local = client.download_artifacts(sweep["parent"], "report/report.html", str(tmp_path))
    assert Path(local).read_text(encoding="utf-8") == made["html"]


def test_pdf_has_a_page_per_figure(made):
    pdf = made["path"].with_suffix(".pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    # a summary page, a results page per phase (2), the 4 curve figures and the 2 maps
    assert len(re.findall(rb"/Type\s*/Page\b", pdf)) == 9


@pytest.fixture(scope="module")
def direct(sweep, tmp_path_factory):
    """``write_report`` called as a function, one PNG artifact at most, not logged."""
    return write_report(sweep["workdir"], SWEEP, tmp_path_factory.mktemp("direct") / "r.html", log=False,
                        max_images=1)


def test_seed_bands(direct):
    result = direct
    assert [p.title for p in result.plots if p.section == "curves"] == [
        "eval/goal_*/final_distance", "eval/goal_*/success", "explore: headline metrics", "goal: headline metrics"]
    figure = next(p.figure for p in result.plots if p.title == "eval/goal_*/final_distance")
    axes = [ax for ax in figure.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in axes] == ["(0, 0)", "(8, 0)"]
    for ax, goal in zip(axes, GOALS, strict=True):
        lines = {line.get_label(): line for line in ax.get_lines()}
        assert set(lines) == {"goal.reward=xy (n=2)", "goal.reward=state (n=2)"}
        for reward in ("xy", "state"):
            values = np.array([[_distance(reward, s, goal, i) for i in range(len(STEPS))] for s in (0, 1)])
            np.testing.assert_allclose(lines[f"goal.reward={reward} (n=2)"].get_ydata(), values.mean(0))
            np.testing.assert_allclose(lines[f"goal.reward={reward} (n=2)"].get_xdata(), STEPS)
        assert len(ax.collections) == 2  # one band per variant, +- one std over the seeds
        for band, line in zip(ax.collections, ax.get_lines(), strict=True):
            assert np.allclose(band.get_facecolor()[0][:3], matplotlib.colors.to_rgb(line.get_color()))
            reward = line.get_label().split("=")[1].split()[0]
            values = np.array([[_distance(reward, s, goal, i) for i in range(len(STEPS))] for s in (0, 1)])
            edge = band.get_paths()[0].vertices
            upper = {(x, y) for x, y in edge} >= set(zip(STEPS, values.mean(0) + values.std(0), strict=True))
            lower = {(x, y) for x, y in edge} >= set(zip(STEPS, values.mean(0) - values.std(0), strict=True))
            assert upper and lower, (reward, edge)


def test_max_images_lists_the_rest(direct, sweep):
    result = direct
    assert [p.group for p in result.plots if p.section == "figures"] == ["plots/visitation.png"]
    assert result.pdf is None and result.logged == []
    assert result.omitted == [f"plots/visitation.png of explore-rnd-s1 ({sweep['explore'][1][:8]}, seed 1)"]
    assert "1 more PNG artifacts not embedded" in result.html.read_text()


def test_a_copied_workdir_reads_and_logs_its_own_artifacts(made, sweep, tmp_path):
    """The SQLite store records absolute artifact URIs: a copy reads the copy's and writes there."""
    copy = tmp_path / "copy"
    shutil.copytree(sweep["root"], copy)
    original = (sweep["root"] / "artifacts" / SWEEP / sweep["parent"] / "artifacts" / "report" / "report.html")
    before = original.read_bytes()
    result = write_report(Workdir.resolve(copy), SWEEP, tmp_path / "copy.html")
    assert len(_images(result.html.read_text())) == 6
    assert original.read_bytes() == before
    mine = copy / "artifacts" / SWEEP / sweep["parent"] / "artifacts" / "report" / "report.html"
    assert mine.read_bytes() == result.html.read_bytes()


def test_unknown_sweep_names_the_known_ones(sweep, capsys, tmp_path):
    assert main(["report", "nope", "--workdir", str(sweep["root"]), "--out", str(tmp_path / "x.html")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("gcpi: no sweep 'nope' in sqlite:///") and err.rstrip().endswith(f"known sweeps: {SWEEP}")
    assert not (tmp_path / "x.html").exists()
    assert main(["report", SWEEP, "--workdir", str(tmp_path / "none")]) == 1
    assert "no ledger at" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


@pytest.mark.skipif(shutil.which("chromium") is None, reason="headless Chromium (Debian's chromium) not installed")
def test_headless_chromium_renders_the_page(made, tmp_path):
    shot = tmp_path / "shot.png"
    subprocess.run(["chromium", "--headless", "--disable-gpu", "--no-sandbox", "--disable-dev-shm-usage",
                    f"--user-data-dir={tmp_path / 'profile'}", "--no-first-run", "--disable-extensions",
                    "--disable-background-networking", "--disable-component-update", "--hide-scrollbars", f"--screenshot={shot}",
                    "--window-size=1200,5000", made["path"].as_uri()],
                   check=True, capture_output=True, timeout=60)
    image = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert image.shape == (5000, 1200, 3)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 200  # not one colour: text, tables, figures
    # the page itself is grey on white: coloured pixels come from the figures having loaded (the curves'
    # lines, about 9 000 pixels here, and the two small maps, about 17 000 each)
    saturated = (image.max(axis=2) - image.min(axis=2)) > 80
    assert saturated.sum() > 30_000
