"""Chained pipelines and Optuna searches through the real ``gcpi`` command on PointMaze, tiny budgets.

One module-scoped pipeline (explore -> represent, 2 seeds) is SIGKILLed mid-represent and resumed; an
Optuna search of SimCLR on its seed-0 dataset is SIGKILLed after some trials and resumed. Each test
reads what they left in MLflow, the Optuna study and Ray storage.
"""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest
from test_represent_platform import EXPLORE as SMALL_EXPLORE
from test_sweep import gcpi, kill_sweep_when, runs_of, write

from gcpi.platform.ledger import rows as ledger

PIPELINE = "pipe"
STUDY = "study"
REPRESENT_UPDATES_BEFORE_KILL = 40

EXPLORE = {**{k: v for k, v in SMALL_EXPLORE.items() if k not in ("phase", "name")},
           "train": {**SMALL_EXPLORE["train"], "total_steps": 1200, "report_every": 400, "buffer_size": 1200}}
REPRESENT = {
    "data": {"eval_states": 1000},
    "represent": {"method": "temporal_distance", "negatives": "random", "epochs": 40, "report_every": 10,
                  "checkpoint_every": 20, "probe_retention": False},
    "encoder": {"hidden": [32, 32], "z_dim": 8}, "temporal_distance": {"n_states": 50},
}


def trials_of(mlflow, sweep: str) -> list:
    return [r for r in runs_of(mlflow, sweep) if r.data.tags.get("gcpi.kind") == "trial"]


def stage_runs(mlflow, stage: str) -> dict[int, object]:
    return {int(r.data.tags["gcpi.seed"]): r for r in trials_of(mlflow, PIPELINE) if r.data.tags["gcpi.stage"] == stage}


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """The pipeline killed once both explores finished and a represent stage is past a checkpoint, then resumed."""
    tmp = tmp_path_factory.mktemp("pipeline")
    workdir = tmp / "w"
    path = write(tmp / "pipe.yaml", {
        "name": PIPELINE, "seeds": [0, 1], "pipeline": ["explore", "represent"], "max_failures": 1,
        "stages": {"explore": {"resources": {"cpu": 1}, "experiment": EXPLORE},
                   "represent": {"resources": {"cpu": 1}, "experiment": REPRESENT}}})

    def mid_represent(mlflow) -> bool:
        runs = stage_runs(mlflow, "represent")
        return any(r.data.metrics.get("env_step", 0) >= REPRESENT_UPDATES_BEFORE_KILL for r in runs.values())

    mlflow = kill_sweep_when(path, workdir, PIPELINE, mid_represent, "a represent stage past its checkpoint")
    explore_before = {seed: (r.info.run_id, r.info.end_time, r.info.status) for seed, r in stage_runs(mlflow, "explore").items()}
    represent_before = {seed: r.info.run_id for seed, r in stage_runs(mlflow, "represent").items()}
    killed_rows = ledger_statuses(workdir)
    resumed = gcpi("resume", PIPELINE, workdir=workdir)
    return {"workdir": workdir, "tmp": tmp, "mlflow": mlflow, "resumed": resumed, "killed_rows": killed_rows,
            "explore_before": explore_before, "represent_before": represent_before}


def ledger_statuses(workdir: Path) -> dict[tuple[str, int | None], str]:
    """The pipeline's ledger statuses by (stage, seed), its parent as ("sweep", None)."""
    rows = ledger.ledger_rows(f"sqlite:///{workdir / 'mlflow.db'}", PIPELINE, include_parents=True)
    return {(r["stage"] or "sweep", r["seed"]): r["status"] for r in rows}


def test_the_killed_pipelines_driver_reads_lost_in_the_ledger_then_finished_once_resumed(pipeline):
    assert pipeline["killed_rows"][("sweep", None)] == "LOST"  # MLflow: RUNNING; its driver's pid is gone
    assert pipeline["killed_rows"][("explore", 0)] == pipeline["killed_rows"][("explore", 1)] == "FINISHED"
    assert set(ledger_statuses(pipeline["workdir"]).values()) == {"FINISHED"}


def test_a_killed_pipeline_resumes_without_running_a_finished_stage_again(pipeline):
    result, mlflow = pipeline["resumed"], pipeline["mlflow"]
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    explore, represent = stage_runs(mlflow, "explore"), stage_runs(mlflow, "represent")
    assert len(trials_of(mlflow, PIPELINE)) == 4 and set(explore) == set(represent) == {0, 1}
    assert all(status == "FINISHED" for _, _, status in pipeline["explore_before"].values())
    for seed, run in explore.items():  # the same runs, untouched by the resume
        assert (run.info.run_id, run.info.end_time, run.info.status) == pipeline["explore_before"][seed]
        assert "gcpi.restarts" not in run.data.tags
    killed = [seed for seed, run_id in pipeline["represent_before"].items() if represent[seed].info.run_id == run_id]
    assert killed, "the represent stage killed mid-way continued in a run of its own"
    for seed, run in represent.items():
        assert run.info.status == "FINISHED" and "geodesic_score" in run.data.metrics
    assert any(int(represent[seed].data.tags.get("gcpi.restarts", "0")) >= 1 for seed in killed)


def test_each_stage_consumed_its_own_seeds_upstream_artifact(pipeline):
    mlflow = pipeline["mlflow"]
    explore, represent = stage_runs(mlflow, "explore"), stage_runs(mlflow, "represent")
    for seed in (0, 1):
        upstream = explore[seed].info.run_id
        run = represent[seed]
        assert run.data.params["data.dataset"] == f"run:{upstream}/dataset"
        assert run.data.tags["gcpi.upstream.dataset"] == upstream
        assert run.data.tags["gcpi.chain"] == explore[seed].data.tags["gcpi.chain"] == f"s{seed}"
    parent = next(r for r in runs_of(mlflow, PIPELINE) if r.data.tags.get("gcpi.kind") == "sweep")
    chains = json.loads(Path(mlflow.download_artifacts(parent.info.run_id, "pipeline/chains.json",
                                                       str(pipeline["tmp"]))).read_text())
    assert chains["stages"] == ["explore", "represent"]
    assert {c: {s: e["run_id"] for s, e in stages.items()} for c, stages in chains["chains"].items()} == {
        f"s{seed}": {"explore": explore[seed].info.run_id, "represent": represent[seed].info.run_id}
        for seed in (0, 1)}


# -- an Optuna search --------------------------------------------------------------------------------

SAMPLES = 4


def study_sweep(dataset: str) -> dict:
    return {
        "name": STUDY, "seeds": [0], "resources": {"cpu": 1}, "max_concurrent": 1,
        "search": {"algorithm": "optuna", "metric": "geodesic_score", "mode": "max", "num_samples": SAMPLES,
                   "seed": 3, "space": {"simclr.temperature": {"loguniform": [0.05, 1.0]},
                                        "simclr.batch_size": {"choice": [64, 128]}}},
        "experiment": {"phase": "represent", "data": {"dataset": dataset, "eval_states": 1000},
                       "represent": {"method": "simclr", "epochs": 1, "report_every": 5, "probe_retention": False},
                       "encoder": {"hidden": [32, 32], "z_dim": 8},
                       "simclr": {"projection_hidden": [32], "projection_dim": 8}},
    }


@pytest.fixture(scope="module")
def study(pipeline):
    workdir, tmp, mlflow = pipeline["workdir"], pipeline["tmp"], pipeline["mlflow"]
    dataset = f"run:{stage_runs(mlflow, 'explore')[0].info.run_id}/dataset"
    path = write(tmp / "study.yaml", study_sweep(dataset))
    storage = f"sqlite:///{workdir / 'optuna.db'}"

    def two_done(_mlflow) -> bool:
        try:
            trials = optuna.load_study(study_name=STUDY, storage=storage).trials
        except (KeyError, ValueError):  # not created yet
            return False
        return sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials) >= 2

    kill_sweep_when(path, workdir, STUDY, two_done, "two complete trials")
    before = optuna.load_study(study_name=STUDY, storage=storage).trials
    finished_before = {int(r.data.tags["gcpi.trial_index"]): (r.info.run_id, r.info.end_time)
                       for r in trials_of(mlflow, STUDY) if r.info.status == "FINISHED"}
    resumed = gcpi("resume", STUDY, workdir=workdir)
    return {"before": before, "finished_before": finished_before, "resumed": resumed, "storage": storage,
            "workdir": workdir, "tmp": tmp, "mlflow": mlflow, "path": path}


@pytest.mark.slow  # the Optuna study killed and resumed: ~90 s on 2 cores (`pytest -m slow`)
def test_a_killed_search_resumes_the_same_study_without_running_a_trial_twice(study):
    result, mlflow = study["resumed"], study["mlflow"]
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    after = optuna.load_study(study_name=STUDY, storage=study["storage"]).trials
    states = optuna.trial.TrialState
    assert len(after) >= len(study["before"])  # the same study, grown
    for old in study["before"]:
        if old.state == states.COMPLETE:  # kept, with its value
            assert after[old.number].state == states.COMPLETE and after[old.number].value == old.value
    assert sum(t.state in (states.COMPLETE, states.PRUNED) for t in after) == SAMPLES
    assert not [t for t in after if t.state in (states.RUNNING, states.WAITING)]
    runs = trials_of(mlflow, STUDY)
    indices = [int(r.data.tags["gcpi.trial_index"]) for r in runs]
    assert len(indices) == len(set(indices))  # one MLflow run per Optuna trial
    by_index = {int(r.data.tags["gcpi.trial_index"]): r for r in runs}
    for index, (run_id, end_time) in study["finished_before"].items():  # never run again
        assert (by_index[index].info.run_id, by_index[index].info.end_time) == (run_id, end_time)
    for trial in after:
        if trial.state == states.COMPLETE:
            run = by_index[trial.number]
            assert run.info.status == "FINISHED"
            assert run.data.metrics["geodesic_score"] == pytest.approx(trial.value, abs=1e-12)


@pytest.mark.slow  # the Optuna study killed and resumed: ~90 s on 2 cores (`pytest -m slow`)
def test_the_best_trial_is_tagged_with_a_yaml_that_reproduces_its_score(study):
    mlflow, tmp = study["mlflow"], study["tmp"]
    best = optuna.load_study(study_name=STUDY, storage=study["storage"]).best_trial
    assert f"best trial {best.number}" in study["resumed"].stdout
    parent = next(r for r in runs_of(mlflow, STUDY) if r.data.tags.get("gcpi.kind") == "sweep")
    tags = parent.data.tags
    assert float(tags["gcpi.best.score"]) == best.value and int(tags["gcpi.best.trial"]) == best.number
    assert json.loads(tags["gcpi.best.simclr.batch_size"]) == best.params["simclr.batch_size"]
    listed = {a.path for a in mlflow.list_artifacts(parent.info.run_id, "best")}
    assert {"best/best.yaml", "best/optimization_history.png", "best/param_importances.png"} <= listed
    best_yaml = Path(mlflow.download_artifacts(parent.info.run_id, "best/best.yaml", str(tmp / "best")))
    result = gcpi("run", str(best_yaml), "--no-progress", "--threads", "1", workdir=study["workdir"])
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    (again,) = [r for r in runs_of(mlflow, "runs") if r.data.tags.get("gcpi.phase") == "represent"]
    assert again.data.metrics["geodesic_score"] == pytest.approx(best.value, abs=1e-6)
