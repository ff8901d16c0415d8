"""The chapter 4 baselines benchmark (benchmarks/baselines_pointmaze.py, issue 28 section 3): each baseline's
sweep loads as the platform reads it with the pipeline benchmark's budget and its own goals and online
encoder, its rows are named by their baseline (privileged ones marked), and the figure draws. Nothing trains."""

import argparse
import importlib.util
from pathlib import Path

import pytest
import yaml

from gcpi.platform.config.expansion import expand_trials
from gcpi.platform.config.loading import load_sweep

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "baselines_pointmaze.py"
_SPEC = importlib.util.spec_from_file_location("baselines_pointmaze_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)

ARGS = argparse.Namespace(seeds=[2, 3], goal_steps=300_000, explore_steps=20_000, represent_epochs=5,
                          episode_steps=300, hidden=64, encoder_hidden=64, utd=1.0, distance="distance",
                          lr_final=0.0, rewards=["encoder", "state", "xy"], extra=[], no_thesis=False,
                          state_weight=1.0)
MAIN = "bench-pipeline-20261224-000000"


@pytest.mark.parametrize("name", list(bench.BASELINES))
def test_each_baseline_is_a_goal_sweep_at_the_pipeline_benchmarks_budget(tmp_path, name):
    sweep = bench.baseline_sweep(ARGS, MAIN, name)
    path = tmp_path / f"{sweep['name']}.yaml"
    path.write_text(yaml.safe_dump(sweep, sort_keys=False))
    trials = expand_trials(load_sweep(path))
    assert bench.pm.NAME.match(sweep["name"])[2] == name and [t.seed for t in trials] == [2, 3]
    for t in trials:
        cfg = t.config.phase_config()
        goal, encoder = bench.BASELINES[name]
        assert (cfg.goal.reward, cfg.goal.goals) == (goal["reward"], goal["goals"])
        assert cfg.encoder.tanh == encoder["tanh"] and cfg.encoder.hidden == (64, 64)
        assert (cfg.train.total_steps, cfg.tqc.hidden, cfg.tqc.lr_final, cfg.goal.distance) == (
            300_000, (64, 64), 0.0, "distance")
        assert cfg.simclr.temperature == 0.1 and cfg.simclr.projection_hidden == (64,)
        assert cfg.env.agent == "point" and cfg.env.max_episode_steps == 300
        if cfg.goal.goals == "discern":
            assert cfg.goal.discern == goal["discern"] and cfg.goal.discern_size == 1024
        privileged = cfg.goal.goals == "eval_goals"
        assert privileged == (name in bench.PRIVILEGED)


def test_rows_are_named_by_their_baseline_and_the_figure_draws(tmp_path):
    def row(variant, seed, success):
        return {"variant": variant, "setting": "distance", "seed": seed, "status": "FINISHED",
                "final_success": dict.fromkeys(bench.pm.GOALS, success), "final_distance": {}}

    rows = [bench.label(row("simclr+online_simclr_tanh", 2, 0.5)), bench.label(row("simclr+discern_diverse", 2, 0.0)),
            bench.label(row("encoder", 2, 1.0)), bench.label(row("encoder+thesis", 2, 1.0))]
    assert [r["variant"] for r in rows] == ["online_simclr_tanh (privileged)", "discern_diverse", "encoder",
                                            "encoder+thesis"]
    path = bench.figure(rows, tmp_path / "baselines.png")
    assert path.stat().st_size > 10_000
