"""The offline benchmark (benchmarks/offline_pointmaze.py, issue 27): its sweeps load as the platform reads them
(every learner x reward x goals on each seed's own dataset and encoder; GCIVL on the same datasets) and its
table and moonshot verdict on hand-made rows (the start cell never counts)."""

import argparse
import importlib.util
from pathlib import Path

import yaml

from gcpi.platform.config.loading import load_sweep
from gcpi.platform.config.pipeline import expand_pipeline

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "offline_pointmaze.py"
_SPEC = importlib.util.spec_from_file_location("offline_pointmaze_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)

ARGS = argparse.Namespace(seeds=[2, 3], epochs=7, hidden=16)


def test_the_main_sweep_runs_every_learner_reward_and_goal_set_on_each_seeds_own_chain(tmp_path):
    path = tmp_path / "bench-offline-20261224-000000.yaml"
    path.write_text(yaml.safe_dump(bench.main_sweep(ARGS, path.stem), sort_keys=False))
    trials = expand_pipeline(load_sweep(path))
    offline = [t for t in trials if t.stage == "offline"]
    assert len(offline) == 2 * 3 * 2 * 2
    combos = {(t.seed, t.config.offline.learner, t.config.goal.reward, t.config.goal.goals) for t in offline}
    assert len(combos) == len(offline)
    for t in offline:
        dataset, encoder = t.inputs["data.dataset"], t.inputs["goal.encoder"]
        assert trials[dataset["trial"]].stage == "explore" and trials[encoder["trial"]].stage == "represent"
        assert trials[dataset["trial"]].seed == trials[encoder["trial"]].seed == t.seed
        cfg = t.config
        assert cfg.offline.epochs == 7 and cfg.iql.hidden == cfg.tqc.hidden == (16, 16)
        assert (cfg.goal.distance, cfg.cql.alpha, cfg.cql.n_actions, cfg.iql.beta) == ("squared", 5.0, 4, 10.0)


def test_the_gcivl_sweep_reads_the_main_sweeps_datasets_of_the_same_seed():
    sweep = bench.gcivl_sweep(ARGS, "bench-offline-20261224-000000-gcivl", "bench-offline-20261224-000000")
    stage = sweep["stages"]["offline"]
    assert stage["inputs"] == {"data.dataset": {"sweep": "bench-offline-20261224-000000", "select": "same-seed"}}
    assert stage["experiment"]["offline"]["learner"] == "gcivl" and stage["experiment"]["goal"] == {"goals": "dataset"}
    assert bench.NAME.match(sweep["name"])[2] == "gcivl"


def row(learner, goals, seed, final, status="FINISHED"):
    goals_of = dict(zip(bench.pm.GOALS, final))
    return {"learner": learner, "reward": "xy", "goals": goals, "seed": seed, "status": status, "minutes": 1.5,
            "final_success": goals_of, "final_distance": {g: 1.0 for g in bench.pm.GOALS}, "q_overestimation": 2.0}


def test_the_moonshot_counts_non_start_goals_from_dataset_goals_in_every_seed():
    rows = [row("iql", "dataset", 2, [1, 1, 1, 1, 1, 0.8, 0]), row("iql", "dataset", 3, [1, 1, 1, 1, 1, 1, 1]),
            row("cql", "dataset", 2, [1, 0, 0, 0, 0, 0, 0]), row("cql", "dataset", 3, [1, 1, 1, 1, 1, 1, 1]),
            row("tqc", "eval_goal", 2, [1] * 7), row("tqc", "dataset", 2, [1] * 7),
            row("tqc", "dataset", 3, [1] * 7, status="FAILED")]
    lines = bench.moonshot(rows, [2, 3])
    assert "iql + xy, dataset goals: MET (seed 2: 5/6, seed 3: 6/6)" in lines
    assert "cql + xy, dataset goals: NOT MET (seed 2: 0/6, seed 3: 6/6)" in lines  # the start cell never counts
    assert "tqc + xy, dataset goals: NOT MET (seed 2: 6/6, seed 3: -)" in lines  # a failed run is no result
    text = bench.table(rows)
    assert "(0,0) start" in text and "FAILED" in text and " 5/6 " in text
