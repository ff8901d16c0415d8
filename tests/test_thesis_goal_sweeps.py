"""The thesis' online goal-conditioned experiments (5.3.2-5.3.3, figures 5.27-5.35) as chained pipelines."""

from __future__ import annotations

from pathlib import Path

from gcpi.platform.config.loading import load_sweep
from gcpi.platform.config.pipeline import PipelineConfig, expand_pipeline

SWEEPS = Path(__file__).parents[1] / "sweeps" / "thesis"

EXPLORE_DATASET = {"sweep": "thesis-explore-dataset", "select": "best", "metric": "explore/coverage", "mode": "max"}

CHEATED = ("temporal_distance", "cheated", 10)
TEMPORAL = ("temporal_distance", "none", None)
SIMCLR = ("simclr", "none", (8192, 1.5, 1))

# file -> (representation, training goals, subgoal method)
EXPERIMENTS = {
    "goal_cheated_eval_goals.yaml": (CHEATED, "eval_goals", "none"),  # figure 5.27
    "goal_temporal_eval_goals.yaml": (TEMPORAL, "eval_goals", "none"),  # 5.28
    "goal_simclr_eval_goals.yaml": (SIMCLR, "eval_goals", "none"),  # 5.29
    "goal_cheated_dataset_goals.yaml": (CHEATED, "dataset", "none"),  # 5.30
    "goal_subgoals_eval_goals.yaml": (SIMCLR, "eval_goals", "trajectory"),  # 5.32
    "goal_subgoals_dataset_goals.yaml": (SIMCLR, "dataset", "trajectory"),  # 5.33
    "goal_high_level_policy.yaml": (SIMCLR, "dataset", "policy"),  # 5.34-5.35
}


def test_the_thesis_goal_sweeps_chain_each_figures_representation_to_its_goal_runs():
    for name, (representation, goals, method) in EXPERIMENTS.items():
        sweep = load_sweep(SWEEPS / name)
        assert isinstance(sweep, PipelineConfig) and sweep.pipeline == ["represent", "goal"], name
        trials = expand_pipeline(sweep)
        represent = [t for t in trials if t.stage == "represent"]
        goal = [t for t in trials if t.stage == "goal"]
        assert sorted(t.seed for t in represent) == sorted(t.seed for t in goal) == [0, 1, 2], name
        for t in trials:
            assert t.resources.gpu == 0.5 and t.resources.cpu == 2, name
            assert t.inputs["data.dataset"] == {"external": EXPLORE_DATASET, "artifact": "dataset"}, name

        kind, negatives, settings = representation
        for t in represent:
            cfg = t.config
            assert (cfg.represent.method, cfg.represent.negatives) == (kind, negatives), name
            assert (cfg.represent.seeds, cfg.represent.epochs) == (1, 100), name
            if kind == "simclr":
                assert (cfg.simclr.batch_size, cfg.simclr.temperature, cfg.simclr.max_k) == settings, name
            elif negatives == "cheated":
                assert cfg.represent.n_negatives == settings, name

        for t in goal:
            cfg = t.config
            assert t.inputs["goal.encoder"] == {"trial": t.parent, "artifact": "encoder"}, name
            assert trials[t.parent].stage == "represent" and trials[t.parent].seed == t.seed, name
            assert (cfg.env.agent, cfg.env.maze) == ("ant", "umaze"), name
            assert cfg.train.total_steps == 20_000_000, name
            assert (cfg.evaluation.every, cfg.evaluation.episodes) == (500_000, 10), name
            assert (cfg.goal.reward, cfg.goal.distance, cfg.goal.goals) == ("encoder", "squared", goals), name
            assert cfg.subgoals.method == method, name
            if method != "none":
                assert cfg.subgoals.every == 50, name
            if method == "policy":
                hl = cfg.high_level
                assert (tuple(hl.hidden), hl.learning_rate, hl.batch_size) == ((256, 256, 256), 3e-4, 512), name
                assert (hl.train_tuples, hl.test_tuples) == (50_000_000, 5_000_000), name
