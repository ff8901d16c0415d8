"""The thesis' offline experiments (5.3.1, figures 5.24-5.26) and their PointMaze twins as chained pipelines."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcpi.platform.config.loading import load_sweep
from gcpi.platform.config.pipeline import PipelineConfig, expand_pipeline

SWEEPS = Path(__file__).parents[1] / "sweeps" / "thesis"
EXPLORE_DATASET = {"sweep": "thesis-explore-dataset", "select": "best", "metric": "explore/coverage", "mode": "max"}
BETAS = {"iql": [10.0, 1.0, 0.1], "cql": [None], "tqc": [None]}


@pytest.mark.parametrize("learner", ["iql", "cql", "tqc"])
def test_each_figures_sweep_conditions_its_learner_on_8_0_with_the_cheated_encoder_and_x_y(learner):
    trials = expand_pipeline(load_sweep(SWEEPS / f"offline_{learner}.yaml"))
    represent = [t for t in trials if t.stage == "represent"]
    offline = [t for t in trials if t.stage == "offline"]
    assert sorted(t.seed for t in represent) == [0, 1, 2]
    assert len(offline) == 3 * 2 * len(BETAS[learner])
    for t in represent:
        assert (t.config.represent.method, t.config.represent.negatives, t.config.represent.n_negatives) == (
            "temporal_distance", "cheated", 10)
    rewards = set()
    for t in offline:
        cfg = t.config
        assert t.resources.gpu == 0.5 and t.inputs["data.dataset"] == {"external": EXPLORE_DATASET, "artifact": "dataset"}
        assert t.inputs["goal.encoder"] == {"trial": t.parent, "artifact": "encoder"} and trials[t.parent].seed == t.seed
        assert (cfg.env.agent, cfg.offline.learner, cfg.goal.goals, cfg.goal.goal) == ("ant", learner, "eval_goal", (8.0, 0.0))
        assert cfg.goal.distance == "squared"
        rewards.add((cfg.goal.reward, cfg.iql.beta if learner == "iql" else None))
        if learner == "cql":
            assert (cfg.cql.alpha, cfg.cql.n_actions) == (5.0, 4)
    assert rewards == {(r, b) for r in ("encoder", "xy") for b in BETAS[learner]}


@pytest.mark.parametrize("learner", ["iql", "cql", "tqc"])
def test_the_pointmaze_twins_chain_explore_represent_offline_per_seed(learner):
    sweep = load_sweep(SWEEPS / f"offline_{learner}_pointmaze.yaml")
    assert isinstance(sweep, PipelineConfig) and sweep.pipeline == ["explore", "represent", "offline"]
    trials = expand_pipeline(sweep)
    for t in (t for t in trials if t.stage == "offline"):
        assert trials[t.inputs["data.dataset"]["trial"]].stage == "explore"
        assert trials[t.inputs["goal.encoder"]["trial"]].stage == "represent"
        assert (t.config.env.agent, t.config.offline.learner) == ("point", learner)
