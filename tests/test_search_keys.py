"""A sweep that searches a key its phase does not read in that configuration is refused at the key (issue 25,
section 3): its trials would differ in nothing but their names (``Phase.ignores``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from gcpi.platform.config.loading import ConfigError, expand_trials, load_sweep


def sweep_file(tmp_path: Path, represent: dict, search: dict, optuna: bool = False) -> Path:
    (tmp_path / "ds").mkdir(exist_ok=True)
    (tmp_path / "ds" / "manifest.json").write_text("{}")
    experiment = {"phase": "represent", "data": {"dataset": str(tmp_path / "ds")}, "represent": represent}
    data = {"name": "s", "seeds": [0], "experiment": experiment}
    data["search"] = ({"algorithm": "optuna", "metric": "geodesic_gain", "mode": "max", "num_samples": 2,
                       "space": search} if optuna else search)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_searching_the_gmm_model_without_gmm_negatives_is_an_error_at_its_search_key(tmp_path):
    path = sweep_file(tmp_path, {"negatives": "random"}, {"represent.gmm_model": {"grid": ["", str(tmp_path)]}})
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert (err.value.key, err.value.message) == (
        "search.represent.gmm_model",
        "the phase does not read it in this sweep: read by gmm negatives only, not represent.negatives random")


def test_searching_another_learners_section_is_an_error_in_a_grid_and_in_a_study(tmp_path):
    search = {"simclr.temperature": {"grid": [0.1, 0.5]}}
    for optuna in (False, True):
        with pytest.raises(ConfigError) as err:
            load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, search, optuna))
        assert err.value.key == ("search.space." if optuna else "search.") + "simclr.temperature"
        assert "read by represent.method simclr only, not temporal_distance" in err.value.message


def test_a_key_read_by_some_of_the_searched_settings_is_searched(tmp_path):
    search = {"represent.negatives": {"grid": ["random", "uniform"]}, "represent.negatives_widen": {"grid": [0.1, 0.2]}}
    sweep = load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, search))
    assert len(expand_trials(sweep)) == 4
    study = {"represent.negatives": {"choice": ["random", "uniform"]}, "represent.negatives_widen": {"uniform": [0, 1]}}
    assert load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, study, optuna=True)).search.num_samples == 2
    read = load_sweep(sweep_file(tmp_path, {"method": "simclr"}, {"simclr.temperature": {"grid": [0.1, 0.5]}}))
    assert [t.config.simclr.temperature for t in expand_trials(read)] == [0.1, 0.5]


def phase_sweep(tmp_path: Path, experiment: dict, search: dict) -> Path:
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({"name": "s", "seeds": [0], "experiment": experiment, "search": search}))
    return path


@pytest.mark.parametrize(("experiment", "key", "why"), [
    ({"goal": {"reward": "xy", "goals": "eval_goals"}}, "goal.encoder",
     "read by the encoder reward or subgoals only, not goal.reward xy"),
    ({"goal": {"reward": "xy", "goals": "eval_goals"}}, "goal.goal", "read when goal.goals is eval_goal only, not eval_goals"),
    ({"goal": {"reward": "state", "goals": "eval_goals"}}, "goal.repr_dim",
     "read by the random reward only, not goal.reward state"),
    ({"goal": {"reward": "xy", "goals": "eval_goals"}}, "data.verify",
     "read by dataset goals or subgoals only, not goal.goals eval_goals"),
    ({"goal": {"reward": "xy", "goals": "eval_goals"}}, "high_level.epochs",
     "read by policy subgoals only, not subgoals.method none"),
])
def test_searching_a_goal_key_its_rewards_and_goals_do_not_read_is_an_error(tmp_path, experiment, key, why):
    values = {"goal.encoder": ["a", "b"], "goal.goal": [[8.0, 0.0], [0.0, 8.0]], "goal.repr_dim": [8, 16],
              "data.verify": [True, False], "high_level.epochs": [1, 2]}[key]
    with pytest.raises(ConfigError) as err:
        load_sweep(phase_sweep(tmp_path, {"phase": "goal", **experiment}, {key: {"grid": values}}))
    assert (err.value.key, err.value.message) == (f"search.{key}", f"the phase does not read it in this sweep: {why}")


def test_searching_the_goal_of_eval_goal_training_or_an_intrinsic_section_its_method_reads_is_fine(tmp_path):
    goal = {"phase": "goal", "goal": {"reward": "xy", "goals": "eval_goal"}}
    sweep = load_sweep(phase_sweep(tmp_path, goal, {"goal.goal": {"grid": [[8.0, 0.0], [0.0, 8.0]]}}))
    assert [t.config.goal.goal for t in expand_trials(sweep)] == [(8.0, 0.0), (0.0, 8.0)]
    noveld = {"phase": "explore", "explore": {"method": "noveld"}}
    sweep = load_sweep(phase_sweep(tmp_path, noveld, {"rnd.learning_rate": {"grid": [1e-4, 1e-3]}}))
    assert len(expand_trials(sweep)) == 2  # NovelD's novelty is RND's predictor


@pytest.mark.parametrize(("method", "key", "why"), [
    ("rnd", "e3b.ridge", "read by explore.method e3b or noveld_e3b only, not rnd"),
    ("e3b", "rnd.learning_rate", "read by explore.method rnd or noveld or noveld_e3b only, not e3b"),
    ("random", "tqc.learning_rate", "not read by explore.method random (uniform actions, no learner)"),
])
def test_searching_a_section_the_exploration_method_does_not_read_is_an_error(tmp_path, method, key, why):
    experiment = {"phase": "explore", "explore": {"method": method}}
    with pytest.raises(ConfigError) as err:
        load_sweep(phase_sweep(tmp_path, experiment, {key: {"grid": [1e-4, 1e-3]}}))
    assert (err.value.key, err.value.message) == (f"search.{key}", f"the phase does not read it in this sweep: {why}")
