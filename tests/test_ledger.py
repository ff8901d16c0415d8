"""The MLflow ledger's read side and the goal-distance curves, on a SQLite store written by hand."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import sys

import numpy as np
import pytest
from mlflow import MlflowClient
from mlflow.entities import Metric

from gcpi.analysis.curves import goal_column_title, goal_title, mean_std_over_seeds, plot_goal_distances
from gcpi.phases import PHASES
from gcpi.platform.ledger import rows as ledger
from gcpi.platform.records import LEDGER_FIELDS

T0 = 1_700_000_000_000  # ms; every run's start time is fixed so that the order is known
GOALS = ("eval/goal_0_0/final_distance", "eval/goal_8_0/final_distance", "eval/goal_m4p5_8/final_distance")


def _log(client: MlflowClient, run_id: str, step: int, metrics: dict[str, float], ts: int) -> None:
    client.log_batch(run_id, metrics=[Metric(k, v, ts, step) for k, v in metrics.items()])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sweep (parent + 2 seeds), a single finished run, a failed run and one non-gcpi run."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('ledger')}/mlflow.db"
    client = MlflowClient(uri)
    sweep_exp = client.create_experiment("demo")
    runs_exp = client.create_experiment("runs")
    sweep_tags = {"gcpi.sweep": "demo", "gcpi.phase": "baseline", "gcpi.git_commit": "abc", "gcpi.host": "h"}
    parent = client.create_run(sweep_exp, T0, {**sweep_tags, "gcpi.kind": "sweep"}, "demo").info.run_id
    trials = []
    for seed in (0, 1):
        tags = {
            **sweep_tags,
            "gcpi.kind": "trial",
            "gcpi.seed": str(seed),
            "gcpi.trial_id": f"t{seed}",
            "gcpi.variant": "baseline.reward=xy",
            "mlflow.parentRunId": parent,
        }
        run_id = client.create_run(sweep_exp, T0 + 1000 * (seed + 1), tags, f"trial-{seed}").info.run_id
        for i, step in enumerate((0, 100, 200)):
            goals = {g: 10.0 - step / 100 * (j + 1) - seed for j, g in enumerate(GOALS)}
            metrics = {**goals, "eval/success": 0.5 * i, "eval/final_distance": 5.0 - i, "env_step": step}
            _log(client, run_id, step, {**metrics, "wall_s": 1800.0 * (seed + 1) * (i + 1) / 3}, T0 + i)
        client.set_terminated(run_id, "FINISHED", T0 + 10**7)
        trials.append(run_id)
    client.set_terminated(parent, "FINISHED", T0 + 10**7)
    single = client.create_run(
        runs_exp, T0 + 5000, {"gcpi.kind": "run", "gcpi.phase": "explore", "gcpi.seed": "7"}
    )
    _log(client, single.info.run_id, 50, {"steps_per_s": 60.0}, T0)
    _log(client, single.info.run_id, 120, {"steps_per_s": 62.0}, T0 + 1)
    client.set_terminated(single.info.run_id, "FINISHED", T0 + 5000 + 3_600_000)  # 1 h by the clock
    failed = client.create_run(runs_exp, T0 + 6000, {"gcpi.kind": "run", "gcpi.phase": "goal"}, "broken")
    client.set_terminated(failed.info.run_id, "FAILED", T0 + 6000 + 90_000)
    client.create_run(runs_exp, T0 + 7000, {"other": "x"})  # not a gcpi run: ignored
    return {
        "uri": uri,
        "parent": parent,
        "trials": trials,
        "single": single.info.run_id,
        "failed": failed.info.run_id,
    }


def test_rows_newest_first_with_fields(store):
    rows = ledger.ledger_rows(store["uri"])
    assert [r["run_id"] for r in rows] == [store["failed"], store["single"], *reversed(store["trials"])]
    assert all(tuple(r) == LEDGER_FIELDS for r in rows)
    failed, single, trial1, trial0 = rows
    assert failed == {
        "run_id": store["failed"],
        "sweep": None,
        "stage": None,
        "phase": "goal",
        "status": "FAILED",
        "seed": None,
        "variant": None,
        "name": "broken",
        "upstream": {},
        "wall_s": 90.0,
        "step": 0,
        "metrics": {},
    }
    assert single["status"] == "FINISHED" and single["seed"] == 7 and single["phase"] == "explore"
    assert single["wall_s"] == 3600.0 and single["step"] == 120 and single["metrics"] == {"steps_per_s": 62.0}
    assert trial0["seed"] == 0 and trial1["seed"] == 1 and trial0["name"] == "trial-0"
    assert trial0["sweep"] == "demo" and trial0["variant"] == "baseline.reward=xy"
    assert trial0["wall_s"] == 1800.0 and trial1["wall_s"] == 3600.0  # the metric, not the clock
    assert trial0["step"] == 200
    assert trial1["metrics"] == {
        **{g: 10.0 - 2 * (j + 1) - 1 for j, g in enumerate(GOALS)},
        "eval/success": 1.0,
        "eval/final_distance": 3.0,
        "env_step": 200.0,
        "wall_s": 3600.0,
    }


def test_sweep_filter_parents_and_pagination(store, monkeypatch):
    assert [r["run_id"] for r in ledger.ledger_rows(store["uri"], "demo")] == store["trials"][::-1]
    with_parent = ledger.ledger_rows(store["uri"], "demo", include_parents=True)
    assert [r["run_id"] for r in with_parent] == [*store["trials"][::-1], store["parent"]]
    assert ledger.ledger_rows(store["uri"], "nope") == []
    everything = ledger.ledger_rows(store["uri"])
    monkeypatch.setattr(ledger, "_PAGE_SIZE", 1)  # every run and experiment on a page of its own
    assert [r["run_id"] for r in ledger.ledger_rows(store["uri"])] == [r["run_id"] for r in everything]


def test_totals_by_hand(store):
    summary = ledger.totals(ledger.ledger_rows(store["uri"]))
    total_h = (90 + 3600 + 3600 + 1800) / 3600
    assert summary["runs"] == 4
    assert summary["total_hours"] == pytest.approx(total_h)
    assert summary["mean_hours"] == pytest.approx(total_h / 4)
    assert summary["total_days"] == pytest.approx(total_h / 24)
    assert ledger.totals([]) == {"runs": 0, "mean_hours": 0.0, "total_hours": 0.0, "total_days": 0.0}
    assert (
        ledger.format_totals(
            {"runs": 371, "mean_hours": 12.18, "total_hours": 4519.0, "total_days": 4519 / 24}
        )
        == "371 runs, 12.18 h mean, 4519.00 h total (188.3 days)"
    )


def test_formats(store):
    rows = ledger.ledger_rows(store["uri"])
    parsed = json.loads(ledger.format_rows(rows, "json"))
    assert isinstance(parsed, list) and len(parsed) == 4
    assert all(set(r) == set(LEDGER_FIELDS) for r in parsed)
    assert parsed[1]["seed"] == 7 and parsed[3]["metrics"]["eval/success"] == 1.0

    lines = list(csv.reader(io.StringIO(ledger.format_rows(rows, "csv"))))
    assert lines[0] == list(ledger.CSV_COLUMNS) and len(lines) == 5
    # every phase's headline metrics, each once, in registry order
    headline = list(dict.fromkeys(c.metric for phase in PHASES.values() for c in phase.headline))
    assert lines[0][-len(headline):] == headline
    assert headline[:4] == ["eval/success", "eval/final_distance", "explore/coverage", "explore/cells_reached"]
    column = {name: i for i, name in enumerate(lines[0])}
    assert lines[4][column["seed"]] == "0" and [lines[4][column[m]] for m in headline] == ["1.0", "3.0"] + [""] * (len(headline) - 2)
    assert all(lines[1][column[m]] == "" for m in headline)

    table = ledger.format_rows(rows, "table")
    assert all(r["run_id"][:8] in table for r in rows)
    for header in ("run", "name", "sweep", "phase", "status", "seed", "variant", "step", "success", "final dist"):
        assert header in table
    assert "1:00:00" in table and "0:01:30" in table
    assert table.strip().splitlines()[-1] == ledger.format_totals(ledger.totals(rows))
    with pytest.raises(ValueError, match="unknown ledger format"):
        ledger.format_rows(rows, "xml")  # type: ignore[arg-type]


def test_json_is_strict_with_nan():
    row = {k: None for k in LEDGER_FIELDS} | {"metrics": {"loss": math.nan}, "wall_s": 1.0}
    assert json.loads(ledger.format_rows([row], "json"))[0]["metrics"] == {"loss": None}


def test_metric_histories_sorted_latest_per_step(store):
    client = MlflowClient(store["uri"])
    run_id = client.create_run(client.get_experiment_by_name("runs").experiment_id, T0).info.run_id  # no kind
    _log(client, run_id, 50, {"steps_per_s": 60.0}, T0)
    _log(client, run_id, 120, {"steps_per_s": 62.0}, T0 + 1)
    # logged out of order, and step 50 again later (a resumed run repeating a step): the later value wins
    client.log_batch(run_id, metrics=[Metric("loss", 3.0, T0 + 5, 80), Metric("loss", 1.0, T0 + 6, 10)])
    client.log_batch(run_id, metrics=[Metric("loss", 2.0, T0 + 7, 50), Metric("loss", 9.0, T0 + 8, 50)])
    histories = ledger.metric_histories(store["uri"], [run_id], ["loss", "steps_per_s", "missing"])
    assert histories == {
        run_id: {
            "loss": [(10, 1.0), (50, 9.0), (80, 3.0)],
            "steps_per_s": [(50, 60.0), (120, 62.0)],
            "missing": [],
        }
    }


def test_sweep_goal_histories_groups_by_variant(store):
    grouped = ledger.sweep_goal_histories(store["uri"], "demo")
    assert list(grouped) == ["baseline.reward=xy"]
    seed0, seed1 = grouped["baseline.reward=xy"]
    assert list(seed0) == list(GOALS)  # the order the run logged them
    assert seed0[GOALS[1]] == [(0, 10.0), (100, 8.0), (200, 6.0)]
    assert seed1[GOALS[1]] == [(0, 9.0), (100, 7.0), (200, 5.0)]
    assert ledger.sweep_goal_histories(store["uri"], "nope") == {}


def test_mean_std_over_seeds_aligned_and_interpolated():
    a, b = [(0, 1.0), (10, 3.0), (20, 5.0)], [(10, 2.0), (0, 4.0), (20, 0.0)]  # b out of order
    steps, mean, std = mean_std_over_seeds([a, b])
    seeds = np.array([[1.0, 3.0, 5.0], [4.0, 2.0, 0.0]])
    np.testing.assert_array_equal(steps, [0, 10, 20])
    np.testing.assert_allclose(mean, seeds.mean(axis=0))
    np.testing.assert_allclose(std, seeds.std(axis=0))
    # c covers 5..15 only: interpolated at 10, absent at 0 and 20
    steps, mean, std = mean_std_over_seeds([a, [(5, 0.0), (15, 2.0)]])
    np.testing.assert_array_equal(steps, [0, 5, 10, 15, 20])
    np.testing.assert_allclose(mean, [1.0, (2.0 + 0.0) / 2, (3.0 + 1.0) / 2, (4.0 + 2.0) / 2, 5.0])
    np.testing.assert_allclose(std, [0.0, 1.0, 1.0, 1.0, 0.0])
    steps, mean, std = mean_std_over_seeds([a])
    np.testing.assert_allclose(mean, [1.0, 3.0, 5.0])
    np.testing.assert_allclose(std, 0.0)
    assert all(len(x) == 0 for x in mean_std_over_seeds([[]]))


def test_goal_title():
    assert goal_title("eval/goal_8_0/final_distance") == "(8, 0)"
    assert goal_title("eval/goal_m4p5_8/final_distance") == "(-4.5, 8)"
    # the tables mark the start cell, which they show and never count
    assert goal_column_title("eval/goal_0_0/success") == "(0, 0) start"
    assert goal_column_title("eval/goal_8_0/success") == "(8, 0)"


def test_results_name_the_report_of_a_sweep_and_not_of_single_runs(tmp_path):
    import io

    from gcpi.platform.ledger.report import print_results
    from gcpi.platform.services.workdir import Workdir

    workdir = Workdir.resolve(tmp_path / "runs")
    row = lambda sweep: {"run_id": "1" * 32, "name": "goal-s0", "sweep": sweep, "stage": None, "upstream": {},
                         "phase": "goal", "status": "FINISHED", "seed": 0, "variant": None, "step": 10,
                         "wall_s": 1.0, "metrics": {"eval/goal_0_0/success": 1.0, "eval/goal_8_0/success": 0.5,
                                                    "eval/success": 0.5, "eval/final_success": 0.25}}
    out = io.StringIO()
    print_results(workdir, rows=[row("demo-20261224")], out=out)
    text = out.getvalue()
    assert "report: gcpi report demo-20261224 --workdir" in text
    assert "(0, 0) start" in text and "final, start cell out" in text and "0.25" in text
    out = io.StringIO()
    print_results(workdir, rows=[row(None)], out=out)
    assert "gcpi report" not in out.getvalue()


@pytest.mark.parametrize("seeds, goals", [(2, GOALS), (1, GOALS[:1])])
def test_plot_goal_distances_writes_png(store, tmp_path, seeds, goals):
    histories = ledger.sweep_goal_histories(store["uri"], "demo")
    other = [{g: [(s, v + 1) for s, v in run[g]] for g in goals} for run in histories["baseline.reward=xy"]]
    histories = {
        "xy": [{g: run[g] for g in goals} for run in histories["baseline.reward=xy"]][:seeds],
        "state": other[:seeds],
    }
    path = plot_goal_distances(histories, tmp_path / "figs" / "goals.png", title="demo")
    assert path == tmp_path / "figs" / "goals.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000
    with pytest.raises(ValueError):
        plot_goal_distances({}, tmp_path / "empty.png")


# -- pruned trials, lineage, the summary by phase, status and sweep ----------------------------------

DATASET_RUN, ENCODER_RUN = "1a2b3c4d" + "0" * 24, "9f8e7d6c" + "1" * 24


@pytest.fixture(scope="module")
def lineage_store(tmp_path_factory):
    """Sweep ``a``: finished, pruned (KILLED + tag), killed (no tag), pruned tag but FAILED, pruned tag but
    still RUNNING; sweep ``b``: finished and failed; two single runs of a pipeline with lineage tags."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('lineage')}/mlflow.db"
    client = MlflowClient(uri)
    ids: dict[str, str] = {}

    def make(key, experiment, start, tags, hours, status):
        run_id = client.create_run(experiment, T0 + start, tags, key).info.run_id
        _log(client, run_id, 10, {"wall_s": hours * 3600}, T0)
        if status != "RUNNING":
            client.set_terminated(run_id, status, T0 + start + 1000)
        ids[key] = run_id

    a, b, runs = (client.create_experiment(n) for n in ("a", "b", "runs"))
    trial = {"gcpi.kind": "trial", "gcpi.phase": "explore", "gcpi.seed": "0"}
    pruned = {"gcpi.pruned": "true"}
    make("a-done", a, 1, {**trial, "gcpi.sweep": "a"}, 10.0, "FINISHED")
    make("a-pruned", a, 2, {**trial, "gcpi.sweep": "a", **pruned}, 2.0, "KILLED")
    make("a-killed", a, 3, {**trial, "gcpi.sweep": "a"}, 1.0, "KILLED")
    make("a-failed", a, 4, {**trial, "gcpi.sweep": "a", **pruned}, 0.5, "FAILED")
    make("a-running", a, 5, {**trial, "gcpi.sweep": "a", **pruned}, 0.25, "RUNNING")
    make("b-done", b, 6, {**trial, "gcpi.sweep": "b", "gcpi.phase": "represent"}, 4.0, "FINISHED")
    make("b-failed", b, 7, {**trial, "gcpi.sweep": "b", "gcpi.phase": "represent"}, 1.0, "FAILED")
    make("encoder", runs, 8, {"gcpi.kind": "run", "gcpi.phase": "represent", "gcpi.stage": "encode",
                              "gcpi.upstream.dataset": DATASET_RUN}, 3.0, "FINISHED")
    make("policy", runs, 9, {"gcpi.kind": "run", "gcpi.phase": "baseline", "gcpi.stage": "policy",
                             "gcpi.upstream.encoder": ENCODER_RUN, "gcpi.upstream.dataset": DATASET_RUN},
         6.0, "FINISHED")
    return {"uri": uri, **ids}


def _by_name(rows):
    return {r["name"]: r for r in rows}


def test_pruned_status_and_lineage_fields(lineage_store):
    rows = _by_name(ledger.ledger_rows(lineage_store["uri"]))
    assert {k: r["status"] for k, r in rows.items()} == {
        "a-done": "FINISHED", "a-pruned": "PRUNED", "a-killed": "KILLED", "a-failed": "FAILED",
        "a-running": "RUNNING", "b-done": "FINISHED", "b-failed": "FAILED", "encoder": "FINISHED",
        "policy": "FINISHED"}
    assert rows["policy"]["upstream"] == {"dataset": DATASET_RUN, "encoder": ENCODER_RUN}
    assert rows["policy"]["stage"] == "policy" and rows["encoder"]["stage"] == "encode"
    assert rows["encoder"]["upstream"] == {"dataset": DATASET_RUN}
    assert rows["a-done"]["upstream"] == {} and rows["a-done"]["stage"] is None

    parsed = {r["name"]: r for r in json.loads(ledger.format_rows(list(rows.values()), "json"))}
    assert parsed["policy"]["upstream"] == {"dataset": DATASET_RUN, "encoder": ENCODER_RUN}  # full ids
    assert parsed["a-pruned"]["status"] == "PRUNED" and parsed["encoder"]["stage"] == "encode"

    lines = list(csv.DictReader(io.StringIO(ledger.format_rows(list(rows.values()), "csv"))))
    by_name = {line["name"]: line for line in lines}
    assert by_name["policy"]["inputs"] == f"dataset:{DATASET_RUN} encoder:{ENCODER_RUN}"
    assert by_name["policy"]["stage"] == "policy" and by_name["a-done"]["inputs"] == ""
    assert by_name["a-pruned"]["status"] == "PRUNED"

    table = ledger.format_rows(list(rows.values()), "table", width=220)
    header = table.splitlines()[0].split()
    assert header[:5] == ["run", "name", "sweep", "stage", "inputs"]
    lines = table.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith(lineage_store["policy"][:8]))
    assert lines[at].split()[1:5] == ["policy", "-", "policy", "dataset:1a2b3c4d"]  # one input a line, short ids
    assert lines[at + 1].split() == ["encoder:9f8e7d6c"] and DATASET_RUN not in table
    # no lineage anywhere: no lineage columns
    plain = ledger.format_rows([rows["a-done"], rows["b-done"]], "table", width=220)
    assert plain.splitlines()[0].split()[:4] == ["run", "name", "sweep", "phase"]


def test_filters_by_phase_and_status(lineage_store):
    uri = lineage_store["uri"]
    assert {r["name"] for r in ledger.ledger_rows(uri, status="PRUNED")} == {"a-pruned"}
    assert {r["name"] for r in ledger.ledger_rows(uri, status="killed")} == {"a-killed"}
    assert {r["name"] for r in ledger.ledger_rows(uri, phase="represent")} == {"b-done", "b-failed", "encoder"}
    assert {r["name"] for r in ledger.ledger_rows(uri, "b", status="FAILED")} == {"b-failed"}
    assert ledger.ledger_rows(uri, phase="nope") == []


def test_summary_by_phase_status_and_sweep_by_hand(lineage_store):
    result = ledger.summary(ledger.ledger_rows(lineage_store["uri"]))
    assert result["by_phase"] == [
        {"phase": "baseline", "status": "FINISHED", "runs": 1},
        {"phase": "explore", "status": "RUNNING", "runs": 1},
        {"phase": "explore", "status": "FINISHED", "runs": 1},
        {"phase": "explore", "status": "PRUNED", "runs": 1},
        {"phase": "explore", "status": "KILLED", "runs": 1},
        {"phase": "explore", "status": "FAILED", "runs": 1},
        {"phase": "represent", "status": "FINISHED", "runs": 2},
        {"phase": "represent", "status": "FAILED", "runs": 1},
    ]
    a_hours, b_hours, single_hours = 10 + 2 + 1 + 0.5 + 0.25, 4 + 1, 3 + 6
    assert [s["sweep"] for s in result["sweeps"]] == ["a", "b", None]
    for line, runs, hours in zip(result["sweeps"], (5, 2, 2), (a_hours, b_hours, single_hours), strict=True):
        assert line["runs"] == runs
        assert line["total_hours"] == pytest.approx(hours) and line["mean_hours"] == pytest.approx(hours / runs)
        assert line["total_days"] == pytest.approx(hours / 24)
    total = a_hours + b_hours + single_hours
    assert result["total"]["runs"] == 9 and result["total"]["total_hours"] == pytest.approx(total)
    assert ledger.summary([]) == {"by_phase": [], "sweeps": [], "total": ledger.totals([])}


def test_summary_formats(lineage_store):
    rows = ledger.ledger_rows(lineage_store["uri"])
    text = ledger.format_rows(rows, "table", width=200)
    assert text.strip().splitlines()[-1] == "9 runs, 3.08 h mean, 27.75 h total (1.2 days)"
    summary = text[text.index("runs by phase and status"):].splitlines()
    assert summary[1].split() == ["phase", "running", "finished", "pruned", "killed", "failed", "all"]
    assert summary[2].split() == ["baseline", "0", "1", "0", "0", "0", "1"]
    assert summary[3].split() == ["explore", "1", "1", "1", "1", "1", "5"]
    assert summary[4].split() == ["represent", "0", "2", "0", "0", "1", "3"]
    sweeps = text[text.index("compute by sweep"):].splitlines()
    assert sweeps[1].split() == ["sweep", "runs", "mean", "h", "total", "h"]
    assert sweeps[2].split() == ["a", "5", "2.75", "13.75"]
    assert sweeps[3].split() == ["b", "2", "2.50", "5.00"]
    assert sweeps[4].split() == ["-", "(single", "runs)", "2", "4.50", "9.00"]
    assert ledger.format_summary(rows, "table").strip().startswith("runs by phase and status")
    narrow = ledger.format_summary(rows[:1], "table").splitlines()  # titles whole above a narrow table
    assert "runs by phase and status" in narrow and "compute by sweep" in narrow

    parsed = json.loads(ledger.format_summary(rows, "json"))
    assert parsed == json.loads(json.dumps(ledger.summary(rows)))
    assert set(parsed) == {"by_phase", "sweeps", "total"}
    lines = list(csv.reader(io.StringIO(ledger.format_summary(rows, "csv"))))
    assert lines[0] == ["sweep", "runs", "mean_hours", "total_hours", "total_days"]
    assert [line[0] for line in lines[1:]] == ["a", "b", "-", "total"]
    assert float(lines[1][3]) == pytest.approx(13.75) and float(lines[4][3]) == pytest.approx(27.75)
    assert ledger.format_summary([], "table").strip() == "0 runs, 0.00 h mean, 0.00 h total (0.0 days)"


def test_the_ledger_command_filters_and_summarises(lineage_store, tmp_path, capsys):
    from gcpi.platform import cli

    base = ["ledger", "--tracking-uri", lineage_store["uri"], "--workdir", str(tmp_path / "w")]
    assert cli.main([*base, "--format", "json", "--status", "pruned"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert isinstance(rows, list) and [r["name"] for r in rows] == ["a-pruned"]
    assert cli.main([*base, "--format", "json", "--summary", "--phase", "represent"]) == 0
    parsed = json.loads(capsys.readouterr().out)
    assert parsed["total"]["runs"] == 3 and [s["sweep"] for s in parsed["sweeps"]] == ["b", None]
    assert cli.main([*base, "--sweep", "a"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "5 runs, 2.75 h mean, 13.75 h total (0.6 days)"
    status = next(a for a in cli._parser()._subparsers._group_actions[0].choices["ledger"]._actions
                  if a.dest == "status")
    assert tuple(status.choices) == ledger.STATUSES


def test_a_sweep_whose_trials_finished_or_were_pruned_exits_0(lineage_store, tmp_path, monkeypatch, capsys):
    import types

    from gcpi.platform import cli
    from gcpi.platform.config import loading as cfg

    rows = {r["name"]: r for r in ledger.ledger_rows(lineage_store["uri"], "a")}
    outcome = [rows["a-done"], rows["a-pruned"]]
    stub = types.SimpleNamespace(SweepError=RuntimeError, resume_sweep=None,
                                 run_sweep=lambda sweep, workdir, address=None: list(outcome))
    monkeypatch.setitem(sys.modules, "gcpi.platform.execution.sweep", stub)
    monkeypatch.setattr(cfg, "load_sweep", lambda path, overrides, check=None: None)
    argv = ["sweep", "s.yaml", "--workdir", str(tmp_path / "w")]
    assert cli.main(argv) == 0
    outcome.append(rows["a-killed"])  # killed without the pruned tag: a trial that did not finish
    assert cli.main(argv) == 1
    assert "PRUNED" in capsys.readouterr().out


# -- the table fits the width it prints to -------------------------------------------------------------

LONG_SWEEP, LONG_VARIANT = "represent-simclr-temperature-grid", "simclr.temperature=0.5,negatives=gmm"


def _wide_rows() -> list[dict]:
    """Three runs with long sweep and variant names, every headline metric, one with lineage."""
    def row(i: int, **fields) -> dict:
        metrics = {c.metric: 0.1 * i + j / 100 for j, c in enumerate(ledger.HEADLINE)}
        return {**{k: None for k in LEDGER_FIELDS}, "run_id": f"{i:08d}" + "ab" * 12,
                "name": f"represent-{i}", "sweep": LONG_SWEEP, "phase": "represent", "status": "FINISHED",
                "seed": i, "variant": f"{LONG_VARIANT}-{i}", "upstream": {}, "wall_s": 3600.0 * i, "step": 1000 * i,
                "metrics": metrics, **fields}

    return [row(1), row(2, stage="policy", upstream={"dataset": DATASET_RUN}), row(3)]


def test_the_table_splits_to_fit_a_narrow_width_and_cuts_nothing():
    rows = _wide_rows()
    text = ledger.format_rows(rows, "table", width=80)
    assert all(len(line) <= 80 for line in text.splitlines())
    words = set(text.split())
    assert LONG_SWEEP in words and all(r["variant"] in words for r in rows)  # whole, on one line
    assert {"represent", "FINISHED", "policy", "dataset:1a2b3c4d"} <= words
    for column in ledger.HEADLINE:
        assert column.title in text
        assert all(column.cell(r["metrics"][column.metric]) in words for r in rows)
    tables = text[: text.index("runs by phase and status")].strip().split("\n\n")
    assert len(tables) > 1 and all(t.split()[0] == "run" for t in tables)  # each table led by the run id
    for table, row in itertools.product(tables, rows):  # every run on one line of each
        assert sum(line.startswith(row["run_id"][:8]) for line in table.splitlines()) == 1
    assert text.strip().splitlines()[-1] == ledger.format_totals(ledger.totals(rows))
    summary = ledger.format_summary(rows, "table", width=40)  # keeps to the width: folds, never cuts
    assert all(len(line) <= 40 for line in summary.splitlines()) and "…" not in summary + text


def test_the_table_at_its_natural_width_is_one_line_a_run():
    rows = _wide_rows()
    text = ledger.format_rows(rows, "table", width=None)
    table = text[: text.index("runs by phase and status")].strip()
    assert "\n\n" not in table  # one table
    header = table.splitlines()[0]
    assert header.split()[:6] == ["run", "name", "sweep", "stage", "inputs", "phase"]
    assert header.rstrip().endswith("wall time") and all(c.title in header for c in ledger.HEADLINE)
    lines = {r["run_id"]: next(line for line in table.splitlines() if line.startswith(r["run_id"][:8]))
             for r in rows}
    for row in rows:
        assert row["sweep"] in lines[row["run_id"]] and row["variant"] in lines[row["run_id"]]
        assert lines[row["run_id"]].rstrip().endswith(ledger.hms(row["wall_s"]))
    # a width the whole table fits in gives the same single table
    assert ledger.format_rows(rows, "table", width=max(len(line) for line in table.splitlines())) == text
    assert ledger.format_summary(rows, "table").splitlines()[-1] == ledger.format_totals(ledger.totals(rows))


def test_the_ledger_command_takes_a_width(lineage_store, tmp_path, capsys, monkeypatch):
    from gcpi.platform import cli

    base = ["ledger", "--tracking-uri", lineage_store["uri"], "--workdir", str(tmp_path / "w")]
    with pytest.raises(SystemExit) as stopped:
        cli.main([*base, "--width", "30"])
    assert stopped.value.code == 2 and "--width: 30 is too narrow" in capsys.readouterr().err
    assert cli.main([*base, "--width", "60"]) == 0
    out = capsys.readouterr().out
    assert all(len(line) <= 60 for line in out.splitlines())
    assert "\n\n" in out[: out.index("runs by phase and status")].strip()  # split into tables
    assert cli.main(base) == 0  # into a pipe (capsys): as wide as the table needs, one table
    out = capsys.readouterr().out
    assert "\n\n" not in out[: out.index("runs by phase and status")].strip()
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)  # a terminal 70 columns wide
    monkeypatch.setenv("COLUMNS", "70")
    assert cli.main(base) == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 70
    assert "\n\n" in out[: out.index("runs by phase and status")].strip()
