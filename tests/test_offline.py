"""The offline phase (thesis 5.3.1): its relabelled batches (goals of the same episode's future or of followable
episodes, at rest; the fixed evaluation goal), the rewards computed inside its dispatch against numpy, whole
runs of each learner through the recording fake, an exact resume, several seeds in one vmap, and bad input."""

import dataclasses
import types

import jax
import numpy as np
import pytest
from test_goal import flagged_dataset, xy_encoder
from test_represent import write_dataset

from gcpi._fields import ConfigKeyError
from gcpi.algorithms import tqc
from gcpi.algorithms.offline.configs import CQLConfig, GCIVLConfig, IQLConfig
from gcpi.data.artifacts import save_encoder
from gcpi.envs import EnvConfig
from gcpi.phases import PHASES, offline
from gcpi.phases import offline_run as run_module
from gcpi.phases.context import MemoryContext
from gcpi.phases.evaluation import EvaluationConfig
from gcpi.phases.represent_learners import EpochOrder


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    """A corridor dataset (10 episodes of 120 steps) and an encoder whose f is x, y exactly."""
    root = tmp_path_factory.mktemp("offline")
    ds = write_dataset(root / "ds", n_episodes=10, length=120, seed=3)
    return ds, save_encoder(root / "encoder", xy_encoder(), {"learner": "test"})


def offline_config(ds, encoder_dir=None, **sections) -> offline.OfflineSections:
    base = offline.OfflineSections(
        env=EnvConfig(agent="point", maze="umaze", max_episode_steps=60),
        data=offline.OfflineDataConfig(dataset=str(ds.root)),
        offline=offline.OfflineConfig(epochs=2, updates_per_dispatch=4, report_every=8, checkpoint_every=16),
        goal=offline.OfflineGoalConfig(reward="encoder" if encoder_dir else "xy", encoder=str(encoder_dir or "")),
        evaluation=EvaluationConfig(episodes=1, max_episode_steps=20),
        iql=IQLConfig(hidden=(32, 32), batch_size=64),
        tqc=tqc.TQCConfig(hidden=(32, 32), batch_size=64),
        cql=CQLConfig(n_actions=2), gcivl=GCIVLConfig(hidden=(32, 32), batch_size=64))
    return dataclasses.replace(base, **{k: dataclasses.replace(getattr(base, k), **v) for k, v in sections.items()})


def test_the_phase_is_registered_with_its_inputs():
    phase = PHASES["offline"]
    assert phase.inputs == {"data.dataset": "dataset", "goal.encoder": "encoder"} and phase.outputs == ("policy",)
    config = offline_config(types.SimpleNamespace(root="ds"), goal={"goals": "eval_goal"})
    assert phase.tags(config) == {"privileged": "true", "trains_on": "eval_goal"}
    assert phase.tags(dataclasses.replace(config, goal=offline.OfflineGoalConfig())) == {}


# -- relabelled batches -----------------------------------------------------------------------------


def test_dataset_goals_are_later_states_of_the_same_episode_or_followable_states_at_rest(tmp_path):
    ds = flagged_dataset(tmp_path / "ds")  # 5 episodes of 60 steps; episode 1 escaped
    relabel = run_module.Relabeller(offline_config(ds, goal={"future": 0.5}), ds)
    rng = np.random.default_rng(0)
    index = rng.integers(0, len(ds), size=4000)
    rows = relabel.rows(np.random.default_rng(1), index)
    episode_of = ds.episode_of(np.arange(len(ds)))
    same = episode_of[rows] == episode_of[index]
    future = same & (rows >= index)
    assert 0.4 < future.mean() < 0.7  # about half from the own future (a random row may share the episode)
    # a random goal never comes from the escaped episode (rows 60..119); only its own transitions' futures do
    assert (episode_of[rows[~future]] != 1).all() and (episode_of[index[episode_of[rows] == 1]] == 1).all()
    goals = relabel.assemble({"obs": ds.gather("obs", index), "goal": ds.gather("next_obs", rows)})["goal"]
    np.testing.assert_array_equal(goals[:, :2], ds.gather("next_obs", rows)[:, :2])
    assert (goals[:, 2:] == 0).all()  # at rest


def test_future_goals_cover_the_whole_rest_of_the_episode_and_only_it(tmp_path):
    ds = write_dataset(tmp_path / "ds", n_episodes=3, length=50)
    relabel = run_module.Relabeller(offline_config(ds, goal={"future": 1.0}), ds)
    index = np.full(20_000, 55)  # step 5 of episode 1 (rows 50..99)
    rows = relabel.rows(np.random.default_rng(2), index)
    assert rows.min() == 55 and rows.max() == 99  # next_obs of row 55 is s_6; of row 99, the episode's last state
    counts = np.bincount(rows - 55)
    assert len(counts) == 45 and counts.min() > 0.6 * counts.mean()  # uniform over the 45 later states


def test_the_evaluation_goal_is_every_transitions_goal(corridor):
    ds, _ = corridor
    config = offline_config(ds, goal={"goals": "eval_goal"})
    relabel = run_module.Relabeller(config, ds)
    order = EpochOrder(len(ds), 64)
    batch = run_module.chunk_batches(ds, order, relabel, [0, 1], 0, 3)
    assert batch["obs"].shape == (2, 3, 64, 4) and batch["goal"].shape == (2, 3, 64, 4)
    np.testing.assert_array_equal(batch["goal"].reshape(-1, 4), np.tile(config.env.goal_state(8, 0), (384, 1)))


def test_an_epoch_passes_every_transition_once_and_a_batch_depends_on_its_seed_and_update_only(corridor):
    ds, _ = corridor
    relabel = run_module.Relabeller(offline_config(ds), ds)
    order = EpochOrder(len(ds), 100)  # 1200 transitions: 12 updates an epoch
    whole = run_module.chunk_batches(ds, order, relabel, [0, 5], 0, 12)
    seen = np.sort(whole["obs"][0].reshape(-1, 4), axis=0)
    np.testing.assert_array_equal(seen, np.sort(ds.gather("obs", np.arange(len(ds))), axis=0))
    late = run_module.chunk_batches(ds, order, relabel, [5], 7, 2)  # another seed set, another start
    for key in whole:
        np.testing.assert_array_equal(late[key][0], whole[key][1, 7:9])


# -- rewards inside the dispatch ----------------------------------------------------------------------


def _recorded(state, batch, with_metrics):
    """An update that returns its batch's reward and observations as metrics (to see what it was given)."""
    return state, {"reward": batch["reward"], "obs": batch["obs"], "next_obs": batch["next_obs"]}


@pytest.mark.parametrize("rule", ["squared", "distance", "tldr"])
def test_the_dispatch_rewards_every_update_with_the_goal_phases_rule_against_numpy(corridor, rule):
    ds, encoder_dir = corridor
    config = offline_config(ds, encoder_dir, goal={"distance": rule, "state_weight": 0.5})
    from gcpi.data.artifacts import load_encoder

    params, _ = load_encoder(encoder_dir)
    features, aux = run_module.representation("encoder", 4, config.goal, 0, params)
    batch = run_module.chunk_batches(ds, EpochOrder(len(ds), 32), run_module.Relabeller(config, ds), [0], 0, 2)
    for u in range(2):
        one = {k: v[0, u] for k, v in batch.items()}
        _, seen = run_module._one_update(_recorded, features, rule, aux, None, (one, True))
        s, s2, g = one["obs"], one["next_obs"], one["goal"]
        z = lambda x: np.concatenate([x[:, :2], 0.5 * x], axis=1)  # f = [x, y] (the x,y encoder) and 0.5 s
        if rule == "squared":
            expected = -np.sum((z(s2) - z(g)) ** 2, axis=1)
        elif rule == "distance":
            expected = -np.linalg.norm(z(s2) - z(g), axis=1)
        else:
            expected = np.linalg.norm(z(g) - z(s), axis=1) - np.linalg.norm(z(g) - z(s2), axis=1)
        np.testing.assert_allclose(np.asarray(seen["reward"]), expected, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(seen["obs"]), np.concatenate([s, g], axis=1))
        np.testing.assert_array_equal(np.asarray(seen["next_obs"]), np.concatenate([s2, g], axis=1))


# -- whole runs -------------------------------------------------------------------------------------


@pytest.mark.parametrize("learner", ["iql", "cql", "tqc", "gcivl"])
def test_a_run_of_each_learner_trains_its_epochs_evaluates_every_goal_and_logs_its_policy(corridor, learner):
    ds, encoder_dir = corridor
    ctx = MemoryContext(seed=0)
    metrics = offline.run(offline_config(ds, encoder_dir, offline={"learner": learner}), ctx)
    total = 2 * (len(ds) // 64)  # 2 epochs of 18 updates
    assert [s for s, _ in ctx.checkpoints] == [16, 32]
    assert metrics["epoch"] == pytest.approx(2.0)
    for g in ("0_0", "4_0", "8_0", "8_4", "8_8", "4_8", "0_8"):
        assert 0.0 <= metrics[f"eval/goal_{g}/final_success"] <= 1.0
    if learner == "gcivl":  # no Q: its values of the steps to a goal, <= 0 under a reward of -1 a step
        assert np.isfinite(metrics["v_mean"]) and -1.0 <= metrics["reward_mean"] <= 0.0
    else:
        assert np.isfinite([metrics["q_data_mean"], metrics["q_policy_mean"], metrics["q_overestimation"]]).all()
        assert metrics["q_overestimation"] == pytest.approx(metrics["q_policy_mean"] - metrics["q_data_mean"])
    assert list(ctx.models) == ["policy"] and ctx.models["policy"]["learner"] == learner
    if learner in ("cql", "tqc"):  # offline TQC is CQL without its penalty
        assert (metrics["cql_penalty"] == 0.0) == (learner == "tqc") and metrics["cql_gap"] != 0.0
    steps = sorted({step for step, m in ctx.reports if "steps_per_s" in m})
    assert steps == [8, 16, 24, 32, total]


def test_a_resumed_run_ends_where_an_uninterrupted_one_ends(corridor):
    ds, encoder_dir = corridor
    config = offline_config(ds, encoder_dir, offline={"learner": "cql"})
    whole = MemoryContext(seed=3)
    offline.run(config, whole)
    resumed = MemoryContext(seed=3)
    resumed.checkpoints = [whole.checkpoints[0]]  # killed after update 16 of 36
    offline.run(config, resumed)
    a, b = whole.models["policy"]["agent"], resumed.models["policy"]["agent"]
    jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)


def test_seeds_in_one_vmap_are_the_runs_of_each_seed_alone(corridor):
    ds, _ = corridor
    config = offline_config(ds, offline={"learner": "iql", "epochs": 1})
    together = MemoryContext(seed=0)
    metrics = offline.run(dataclasses.replace(config, offline=dataclasses.replace(config.offline, seeds=2)), together)
    alone = MemoryContext(seed=1)
    single = offline.run(config, alone)
    np.testing.assert_allclose(metrics["seed_1/q_data_mean"], single["q_data_mean"], rtol=1e-5)
    jax.tree_util.tree_map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6),
                           together.models["policies/seed_1"]["agent"], alone.models["policy"]["agent"])


# -- bad input --------------------------------------------------------------------------------------


def _ant_encoder(directory):
    """An encoder artifact of 29-d (ant) states."""
    from gcpi.algorithms.representation import encoder

    params = encoder.from_state_dict({
        "net": {"Dense_0": {"kernel": np.zeros((29, 4), np.float32), "bias": np.zeros(4, np.float32)}},
        "mean": np.zeros(29), "std": np.ones(29), "tanh": np.asarray(False)})
    return save_encoder(directory, params, {"learner": "test"})


def test_an_encoder_of_another_state_size_is_refused(corridor, tmp_path):
    ds, _ = corridor
    directory = _ant_encoder(tmp_path / "ant_encoder")
    with pytest.raises(ConfigKeyError, match="an encoder of 29-d states, the dataset's are 4-d") as err:
        offline.run(offline_config(ds, directory), MemoryContext(seed=0))
    assert err.value.key == ("goal", "encoder")


def test_a_dataset_of_another_maze_is_refused_before_its_shards_are_hashed(corridor, monkeypatch):
    ds, _ = corridor
    monkeypatch.setattr(type(ds), "verify", lambda self, workers=None: pytest.fail("hashed first"))
    with pytest.raises(ConfigKeyError, match="4-d states of maze umaze, but the env is point") as err:
        run_module.open_inputs(offline_config(ds, env={"maze": "medium"}), MemoryContext(seed=0))
    assert err.value.key == ("data", "dataset")
