"""The thesis' chapter 4 sweeps (4.2-4.3, figures 4.3-4.7): the online representation rewards and DISCERN's
goal buffers on AntMaze U, and their PointMaze twins, expand to the trials each figure needs."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcpi.platform.config.expansion import expand_trials
from gcpi.platform.config.loading import load_sweep

SWEEPS = Path(__file__).parents[1] / "sweeps" / "thesis"

# file -> (searched key, its values, training goals)
FIGURES = {
    "goal_online_rewards": ("goal.reward", ["simclr", "inverse_dynamics", "random"], "eval_goal"),  # 4.3
    "goal_online_temperatures": ("simclr.temperature", [0.01, 0.5, 1.0], "eval_goal"),  # 4.3
    "goal_online_all_goals": ("encoder.tanh", [False, True], "eval_goals"),  # 4.4-4.6
    "goal_discern": ("goal.discern", ["random", "diverse"], "discern"),  # 4.7
}


def value(config, key):
    section, name = key.split(".")
    return getattr(getattr(config, section), name)


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("name", list(FIGURES))
def test_each_figures_sweep_trains_its_variants_on_the_figures_goals(name, twin):
    key, values, goals = FIGURES[name]
    sweep = load_sweep(SWEEPS / f"{name}{'_pointmaze' if twin else ''}.yaml")
    trials = expand_trials(sweep)
    seeds = [0, 1] if twin else [0, 1, 2]
    assert sorted(t.seed for t in trials) == sorted(seeds * len(values))
    assert [value(t.config.phase_config(), key) for t in trials[:: len(seeds)]] == values
    for t in trials:
        cfg = t.config.phase_config()
        assert (cfg.env.agent, cfg.env.maze, cfg.goal.goals, cfg.goal.distance) == (
            "point" if twin else "ant", "umaze", goals, "squared")
        assert cfg.train.total_steps == (100_000 if twin else 1_000_000)
        if goals == "eval_goal":
            assert cfg.goal.goal == (8.0, 0.0)
        if cfg.goal.reward == "simclr":  # the thesis' SimCLR: temperature 0.1 unless searched, 1x head
            assert cfg.simclr.temperature == (value(cfg, key) if key == "simclr.temperature" else 0.1)
            assert len(cfg.simclr.projection_hidden) == 1 and len(cfg.encoder.hidden) == 3
        assert cfg.goal.reward in ("simclr", "inverse_dynamics", "random")
        assert cfg.encoder.tanh == (value(cfg, key) if key == "encoder.tanh" else name == "goal_discern")
        if not twin:
            assert cfg.tqc.batch_size == 512 and cfg.tqc.hidden == (256, 256) and cfg.encoder.hidden == (256,) * 3
    if name == "goal_discern":
        cfg = trials[0].config.phase_config().goal
        assert (cfg.discern_size, cfg.p_replace, cfg.p_add_non_diverse) == (1024, 0.001, 0.001)
