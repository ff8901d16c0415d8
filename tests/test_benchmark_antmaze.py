"""The AntMaze pipeline benchmark (benchmarks/pipeline_antmaze.py, issue 26 section 2): the sweeps it writes
load as the platform reads them, the random control matches the explorer's steps, and the tables and the
20M-step projection read the ledger's rows right. Nothing trains."""

import argparse
import importlib.util
from pathlib import Path

import yaml

from gcpi.platform.config.loading import load_sweep
from gcpi.platform.config.pipeline import expand_pipeline

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "pipeline_antmaze.py"
_SPEC = importlib.util.spec_from_file_location("pipeline_antmaze_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)

ARGS = argparse.Namespace(seeds=[2], explore_steps=200_000, represent_epochs=20, goal_steps=800_000, envs=4,
                          utd=0.25, batch=256, hidden=256)


def written(tmp_path, sweep):
    path = tmp_path / f"{sweep['name']}.yaml"
    path.write_text(yaml.safe_dump(sweep, sort_keys=False))
    return load_sweep(path)


def test_the_pipeline_sweep_loads_as_one_chain_per_seed_with_both_rewards(tmp_path):
    sweep = written(tmp_path, bench.pipeline(ARGS, "bench-antmaze-20261224-000000"))
    trials = expand_pipeline(sweep)
    by_phase = {}
    for trial in trials:
        by_phase.setdefault(trial.config.phase, []).append(trial.config)
    assert sorted(by_phase) == ["explore", "goal", "represent"]
    assert len(by_phase["explore"]) == len(by_phase["represent"]) == 1
    goals = by_phase["goal"]
    assert sorted(c.goal.reward for c in goals) == ["encoder", "xy"]
    for config in goals:
        assert config.env.agent == "ant" and config.goal.goals == "dataset" and config.goal.distance == "squared"
        assert config.train.total_steps == 800_000 and config.train.n_envs == 4 and config.train.utd == 0.25
        assert config.tqc.lr_final == 1.0  # the thesis' constant step size
    [explore] = by_phase["explore"]
    assert explore.env.agent == "ant" and explore.explore.method == "rnd"
    assert explore.rnd.predictor_hidden == (256,) * 6  # the thesis' RND networks


def test_the_random_control_takes_the_explorers_steps_and_envs(tmp_path):
    control = bench.random_control(ARGS, "bench-antmaze-20261224-000000-random")
    sweep = written(tmp_path, control)
    explorer = bench.pipeline(ARGS, "x")["stages"]["explore"]["experiment"]["train"]
    assert sweep.experiment_config.explore.method == "random"
    assert sweep.experiment_config.train.total_steps == explorer["total_steps"] == 200_000
    assert sweep.experiment_config.train.n_envs == explorer["n_envs"]
    assert bench.NAME.match(control["name"])[2] == "random"


def test_the_projection_is_twenty_million_steps_at_the_runs_rate():
    rows = [{"params": {"goal.reward": "encoder"}, "seed": 2, "steps_per_s": 250.0},
            {"params": {"goal.reward": "xy"}, "seed": 2, "steps_per_s": None}]
    lines = bench.speed_lines(rows)
    assert lines[0].endswith("250.0 steps/s; 20M steps: 22.2 h")  # 2e7 / 250 / 3600 = 22.22
    assert lines[1].endswith("- steps/s")


def test_the_explore_table_shows_each_method_and_an_unfinished_status():
    row = lambda method, coverage, status: {
        "seed": 2, "status": status, "params": {"explore.method": method}, "steps_per_s": 100.0, "wall_s": 600.0,
        "metrics": {"explore/coverage": coverage, "explore/cells_reached": 3, "dataset/transitions": 200_000}}
    table = bench.explore_table([row("rnd", 0.25, "FINISHED"), row("random", 0.125, "FAILED")])
    lines = table.splitlines()
    assert lines[1].startswith("random") and "0.125" in lines[1] and lines[1].endswith("FAILED")
    assert lines[2].startswith("rnd") and "0.250" in lines[2] and " 10.0 " in lines[2]  # 600 s = 10.0 min


def test_the_goal_stage_alone_takes_its_inputs_from_the_earlier_sweeps_same_seed(tmp_path):
    stage = bench.goal_stage(ARGS, "bench-antmaze-20261224-000000-goal300000", "bench-antmaze-20261224-000000")
    source = {"sweep": "bench-antmaze-20261224-000000", "select": "same-seed"}
    assert stage["pipeline"] == ["goal"]
    assert stage["stages"]["goal"]["inputs"] == {"goal.encoder": source, "data.dataset": source}
    assert bench.NAME.match(stage["name"]).groups() == ("bench-antmaze-20261224-000000", "goal300000")
    sweep = written(tmp_path, stage)
    assert sorted(c.goal.reward for c in (t.config for t in expand_pipeline(sweep))) == ["encoder", "xy"]
