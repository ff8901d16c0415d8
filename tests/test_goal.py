"""The goal phase: the baseline preset reproduces the baseline's reports, rewards against numpy (host and
inside the fused device step), dataset goals, the subgoal guides in training and evaluation, and whole
runs through the recording fake."""

import dataclasses
import json
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_mlp
from test_baseline import phase_config
from test_represent import corridor_episode, write_dataset

from gcpi._fields import ConfigKeyError
from gcpi.algorithms import replay, subgoals, tqc
from gcpi.algorithms.representation import encoder
from gcpi.data.artifacts import save_encoder
from gcpi.envs import EnvConfig, at_rest
from gcpi.phases import baseline, goal, guides
from gcpi.phases.context import MemoryContext
from gcpi.phases.evaluation import EvaluationConfig
from gcpi.phases.online import OnlineConfig, train_and_act

GOLDEN = Path(__file__).parent / "data" / "baseline_reports.json"
SMALL_TQC = tqc.TQCConfig(hidden=(32, 32), batch_size=32)


# -- the baseline preset ----------------------------------------------------------------------------


GOLDEN_CASES = {  # the runs recorded at 02aaf87, before the baseline became a preset of the goal phase
    "xy-eval_goal": {"reward": "xy", "goals": "eval_goal"},
    "state-states": {"reward": "state", "goals": "states", "goal_buffer_size": 1000},
    "random-eval_goals": {"reward": "random", "goals": "eval_goals", "repr_hidden": (32, 32), "repr_dim": 16},
}


@pytest.mark.parametrize("case", list(GOLDEN_CASES))
def test_the_baseline_preset_reproduces_the_reports_of_the_baseline_before_it(case):
    config = phase_config(
        env={"max_episode_steps": 50},
        train={"total_steps": 400, "learning_starts": 100, "report_every": 100, "checkpoint_every": 0},
        evaluation={"every": 200, "episodes": 2, "max_episode_steps": 30}, baseline=GOLDEN_CASES[case])
    ctx = MemoryContext(seed=3)
    baseline.run(config, ctx)
    reports = [[step, {k: v for k, v in metrics.items() if k != "steps_per_s"}] for step, metrics in ctx.reports]
    expected = json.loads(GOLDEN.read_text())[case]
    assert [s for s, _ in reports] == [s for s, _ in expected]
    for (_, got), (_, want) in zip(reports, expected, strict=True):
        assert set(got) == set(want)
        np.testing.assert_allclose([got[k] for k in sorted(got)], [want[k] for k in sorted(want)], rtol=1e-6, atol=1e-7)


# -- rewards ----------------------------------------------------------------------------------------


def small_encoder(state_dim: int = 4, seed: int = 0, tanh: bool = False) -> encoder.EncoderParams:
    rng = np.random.default_rng(seed)
    return encoder.init(jax.random.PRNGKey(seed), rng.normal(size=state_dim), rng.uniform(0.5, 3.0, state_dim),
                        encoder.EncoderConfig(hidden=(16, 16), z_dim=6, tanh=tanh))


def np_encode(params: encoder.EncoderParams, x: np.ndarray) -> np.ndarray:
    """``f`` in float64 numpy, from the parameters alone."""
    h = (np.asarray(x, np.float64) - np.asarray(params.mean)) / np.asarray(params.std)
    z = np_mlp(params.net, h)
    return np.tanh(z) if bool(params.tanh) else z


@pytest.mark.parametrize("rule", ["squared", "distance", "tldr"])
def test_encoder_rewards_are_the_rules_of_numpy_distances(rule):
    params = small_encoder(tanh=rule == "distance")
    rng = np.random.default_rng(4)
    s, s_next, g = rng.normal(size=(3, 40, 4)).astype(np.float32) * 3
    reward = goal.make_reward(goal.GoalConfig(reward="encoder", distance=rule), 4, 0, params)(s, s_next, g)
    z, z_next, z_goal = (np_encode(params, x) for x in (s, s_next, g))
    expected = {"squared": -np.sum((z_next - z_goal) ** 2, axis=1),
                "distance": -np.linalg.norm(z_next - z_goal, axis=1),
                "tldr": np.linalg.norm(z_goal - z, axis=1) - np.linalg.norm(z_goal - z_next, axis=1)}[rule]
    np.testing.assert_allclose(reward, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("rule", ["squared", "distance"])
def test_the_encoder_reward_with_the_state_appended_adds_both_spaces(rule):
    params = small_encoder(seed=3)
    rng = np.random.default_rng(6)
    s, s_next, g = rng.normal(size=(3, 40, 4)).astype(np.float32) * 3
    config = goal.GoalConfig(reward="encoder", distance=rule, state_weight=0.5)
    reward = goal.make_reward(config, 4, 0, params)(s, s_next, g)
    squared = np.sum((np_encode(params, s_next) - np_encode(params, g)) ** 2, axis=1) \
        + 0.25 * np.sum((s_next.astype(np.float64) - g) ** 2, axis=1)  # weight^2 ||s' - g||^2
    expected = -squared if rule == "squared" else -np.sqrt(squared)
    np.testing.assert_allclose(reward, expected, rtol=1e-4, atol=1e-5)
    alone = goal.make_reward(goal.GoalConfig(reward="encoder", distance=rule), 4, 0, params)(s, s_next, g)
    assert np.all(reward < alone - 1e-3)  # the state's term is there: the check can fail


def test_the_state_weight_is_read_by_the_encoder_reward_only():
    from gcpi.phases.goal import GoalSections, ignored

    sections = GoalSections(goal=goal.GoalConfig(reward="xy", state_weight=1.0))
    assert "goal.state_weight" in ignored(sections)
    assert "goal.state_weight" not in ignored(GoalSections(goal=goal.GoalConfig(reward="encoder")))


def test_xy_and_state_rewards_take_the_rule_too():
    s, s_next, g = np.array([[0, 0, 1, 1]]), np.array([[3, 0, 5, 5]]), np.array([[3, 4, 0, 0]])
    f = lambda kind, rule: float(goal.make_reward(goal.GoalConfig(reward=kind, distance=rule), 4, 0)(s, s_next, g)[0])
    assert f("xy", "squared") == -16.0 and f("xy", "distance") == -4.0 and f("xy", "tldr") == 5.0 - 4.0
    assert f("state", "squared") == -(16 + 25 + 25) and np.isclose(f("state", "distance"), -np.sqrt(66))


def _gap_step(aux, batch, *, state_dim, rule):
    """The phase's device reward, and how far it lies from the reward the host stored with each row."""
    aux, rewarded, metrics = goal.reward_step(aux, batch, state_dim=state_dim, rule=rule, features=encoder.encode)
    gap = jnp.max(jnp.abs(rewarded["reward"] - batch["reward"]))
    return aux, rewarded, {**metrics, "gap": gap, "spread": jnp.std(rewarded["reward"])}


@pytest.mark.parametrize("rule", ["squared", "tldr"])
def test_the_encoder_reward_inside_the_fused_step_equals_the_host_reward_of_the_same_rows(rule):
    params = small_encoder(seed=2)
    rng = np.random.default_rng(5)
    n = 256
    s, s_next, g = (rng.normal(size=(n, 4)).astype(np.float32) * 4 for _ in range(3))
    host = goal.make_reward(goal.GoalConfig(reward="encoder", distance=rule), 4, 0, params)(s, s_next, g)
    buffer = replay.add(replay.init(n, 8, 2), {
        "obs": np.concatenate([s, g], 1), "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32), "reward": host,
        "next_obs": np.concatenate([s_next, g], 1), "done": np.zeros(n, np.float32)})
    agent = tqc.init(jax.random.PRNGKey(0), 8, 2, SMALL_TQC)
    step = partial(_gap_step, state_dim=4, rule=rule)
    *_, metrics, _ = train_and_act(agent, params, buffer, transitions=None, obs=np.zeros((1, 8), np.float32),
                                   key=jax.random.PRNGKey(1), n_updates=5, with_metrics=True, aux_step=step)
    assert float(metrics["spread"]) > 0.1  # the rewards differ from row to row: the check can fail
    assert float(metrics["gap"]) < 1e-4 * max(1.0, float(np.abs(host).max()))


# -- dataset goals ----------------------------------------------------------------------------------


def flagged_dataset(root):
    rng = np.random.default_rng(1)
    episodes = [corridor_episode(rng, 60) for _ in range(5)]
    episodes[1]["escaped"] = np.arange(60) == 40  # escaped once: the whole episode is not followable
    episodes[3]["flipped"] = np.zeros(60, bool)
    return write_dataset(root, episodes=episodes)


def test_followable_rows_leave_out_every_episode_that_escaped(tmp_path):
    ds = flagged_dataset(tmp_path / "ds")
    rows = guides.followable_rows(ds)
    assert len(rows) == 4 * 60 and not np.isin(np.arange(60, 120), rows).any()


def test_dataset_goals_are_followable_states_at_rest(tmp_path):
    ds = flagged_dataset(tmp_path / "ds")
    rows = guides.followable_rows(ds)
    sampler = goal.dataset_goals(ds, rows, "point", rest=True)
    rng = np.random.default_rng(0)
    drawn = np.stack([sampler(rng) for _ in range(200)])
    states = ds.gather("obs", rows)
    assert (drawn[:, 2:] == 0).all()  # velocities zero
    assert all((np.abs(states[:, :2] - x[:2]).sum(1) == 0).any() for x in drawn)  # positions of followable rows
    moving = goal.dataset_goals(ds, rows, "point", rest=False)(np.random.default_rng(0))
    assert (np.abs(states - moving).sum(1) == 0).any() and np.abs(moving[2:]).sum() > 0


# -- whole runs -------------------------------------------------------------------------------------


def xy_encoder() -> encoder.EncoderParams:
    """An encoder whose f is x, y exactly (ReLU units x+, x-, y+, y-, then their differences)."""
    hidden = np.zeros((4, 4), np.float32)
    hidden[0, 0], hidden[0, 1], hidden[1, 2], hidden[1, 3] = 1, -1, 1, -1
    out = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], np.float32)
    net = {"Dense_0": {"kernel": hidden, "bias": np.zeros(4, np.float32)},
           "Dense_1": {"kernel": out, "bias": np.zeros(2, np.float32)}}
    return encoder.from_state_dict({"net": net, "mean": np.zeros(4), "std": np.ones(4), "tanh": np.asarray(False)})


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    """A corridor dataset and an encoder of x, y (distances in it are x, y distances)."""
    root = tmp_path_factory.mktemp("goal")
    ds = write_dataset(root / "ds", n_episodes=10, length=120, seed=3)
    params = xy_encoder()
    directory = save_encoder(root / "encoder", params, {"learner": "test"})
    return ds, directory


def goal_config(ds, encoder_dir, **sections):
    base = goal.GoalSections(
        env=EnvConfig(agent="point", maze="umaze", max_episode_steps=60), tqc=SMALL_TQC,
        train=OnlineConfig(total_steps=240, learning_starts=60, report_every=60, checkpoint_every=120, buffer_size=512,
                           n_envs=2),
        evaluation=EvaluationConfig(every=0, episodes=1, max_episode_steps=20),
        goal=goal.GoalConfig(reward="encoder", goals="dataset", encoder=str(encoder_dir)),
        data=goal.GoalDataConfig(dataset=str(ds.root)))
    return dataclasses.replace(base, **{k: dataclasses.replace(getattr(base, k), **v) for k, v in sections.items()})


def stored_rows(ctx):
    data = ctx.checkpoints[-1][1]["online"]["buffer"]["data"]
    return data["obs"], data["next_obs"], data["reward"]


def test_a_run_on_dataset_goals_stores_encoder_rewards_of_its_own_rows(corridor):
    ds, encoder_dir = corridor
    ctx = MemoryContext(seed=0)
    metrics = goal.run(goal_config(ds, encoder_dir), ctx)
    assert "eval/success" in metrics and [s for s, _ in ctx.checkpoints] == [120, 240]
    obs, next_obs, reward = stored_rows(ctx)
    assert len(obs) == 240
    np.testing.assert_array_equal(obs[:, 4:], next_obs[:, 4:])  # a transition keeps its goal
    assert (obs[:, 6:] == 0).all()  # dataset goals at rest
    positions = ds.gather("obs", np.arange(len(ds)))[:, :2]
    assert all((np.abs(positions - g).sum(1) == 0).any() for g in obs[:, 4:6])
    expected = -np.sum((next_obs[:, :2] - next_obs[:, 4:6]) ** 2, axis=1)  # f is x, y
    np.testing.assert_allclose(reward, expected, rtol=1e-4, atol=1e-5)
    assert list(ctx.models) == ["policy"]


def test_a_run_with_hindsight_goals_stores_each_rows_episode_step_and_trains_to_the_end(corridor):
    ds, encoder_dir = corridor
    ctx = MemoryContext(seed=0)
    metrics = goal.run(goal_config(ds, encoder_dir, goal={"hindsight": 0.5}), ctx)
    assert "eval/success" in metrics and np.isfinite(metrics["train/critic_loss"])
    t = ctx.checkpoints[-1][1]["online"]["buffer"]["data"]["t"]
    # 2 envs add a row each per step; episodes of 60 steps: row p is step (p // 2) % 60 of its episode
    np.testing.assert_array_equal(t, (np.arange(240) // 2) % 60)


def test_a_run_with_an_encoder_reward_resumes_from_its_checkpoint_to_the_end_of_an_uninterrupted_one(corridor):
    """The encoder rides in the loop's auxiliary state, which a checkpoint does not hold: a resumed run gets
    it back and ends where the uninterrupted run ends."""
    ds, encoder_dir = corridor
    config = goal_config(ds, encoder_dir)
    whole = MemoryContext(seed=4)
    goal.run(config, whole)
    resumed = MemoryContext(seed=4)
    resumed.checkpoints = [whole.checkpoints[0]]  # killed after step 120 of 240
    goal.run(config, resumed)
    assert [s for s, _ in resumed.checkpoints] == [120, 240]
    _, _, reward = stored_rows(resumed)
    _, _, expected = stored_rows(whole)
    assert len(reward) == len(expected) == 240 and np.isfinite(reward).all()
    np.testing.assert_array_equal(reward[:120], expected[:120])  # the part before the kill, restored


def goal_table(ctx) -> list[list[str]]:
    """The rows of the run's ``figures/goal_distances.csv`` (its figure beside it)."""
    figures = {a.relative_to(ctx.workdir / "artifacts").as_posix(): a for a in ctx.artifacts}
    assert "figures/goal_distances.png" in figures, sorted(figures)
    return [line.split(",") for line in figures["figures/goal_distances.csv"].read_text().splitlines()]


def test_a_run_logs_its_own_distance_to_each_goal_over_training_and_keeps_it_across_a_resume(corridor):
    ds, encoder_dir = corridor
    config = goal_config(ds, encoder_dir, evaluation={"every": 120})
    whole = MemoryContext(seed=5)
    goal.run(config, whole)
    header, *rows = goal_table(whole)
    labels = [f"goal_{x}_{y}" for x, y in ((0, 0), (4, 0), (8, 0), (8, 4), (8, 8), (4, 8), (0, 8))]
    assert header == ["step", *labels] and [int(r[0]) for r in rows] == [0, 120, 240]
    reported = {step: m for step, m in whole.reports if "eval/final_distance" in m}
    for row in rows:  # each row is what the run reported at that step, goal by goal
        np.testing.assert_allclose([float(d) for d in row[1:]],
                                   [reported[int(row[0])][f"eval/{label}/final_distance"] for label in labels],
                                   rtol=1e-5)
    resumed = MemoryContext(seed=5)
    resumed.checkpoints = [whole.checkpoints[0]]  # killed after step 120: the evaluations at 0 and 120 are held
    goal.run(config, resumed)
    assert [int(r[0]) for r in goal_table(resumed)[1:]] == [0, 120, 240]


def test_a_trajectory_guided_run_conditions_each_step_on_a_subgoal_of_the_dataset(corridor):
    ds, encoder_dir = corridor
    ctx = MemoryContext(seed=1)
    goal.run(goal_config(ds, encoder_dir, subgoals={"method": "trajectory", "every": 20}), ctx)
    obs, next_obs, _ = stored_rows(ctx)
    np.testing.assert_array_equal(obs[:, 4:], next_obs[:, 4:])
    states = ds.gather("obs", np.arange(len(ds)))
    goals = obs[:, 4:]
    from_data = np.array([(np.abs(states - g).sum(1) == 0).any() for g in goals])
    at_rest_goal = (goals[:, 2:] == 0).all(axis=1)
    assert (from_data | at_rest_goal).all()  # a trajectory's state, or the episode's goal at rest
    assert from_data.mean() > 0.5  # mostly subgoals: the corridor episodes are 120 states, every 20th a candidate
    assert len({g.tobytes() for g in goals}) > 4  # the subgoal moves on within episodes
    figures = [p for p in ctx.artifacts if p.parent.name == "subgoals"]
    assert len(figures) == 6  # figure 5.31 for every evaluation goal but the start cell's


def test_a_policy_guided_run_pretrains_the_high_level_policy_and_resumes_without_pretraining(corridor, monkeypatch):
    ds, encoder_dir = corridor
    high = {"hidden": (32, 32), "batch_size": 64, "train_tuples": 64 * 40, "test_tuples": 128}
    config = goal_config(ds, encoder_dir, subgoals={"method": "policy", "every": 20}, high_level=high)
    ctx = MemoryContext(seed=2)
    goal.run(config, ctx)
    first = [m for _, m in ctx.reports if "high_level/test_loss" in m]
    assert len(first) == 1 and np.isfinite(first[0]["high_level/test_loss"])
    assert {"loss.png", "loss.csv"} <= {p.name for p in ctx.artifacts if p.parent.name == "high_level"}
    curve = np.loadtxt(next(p for p in ctx.artifacts if p.name == "loss.csv"), delimiter=",", skiprows=1)
    assert curve[-1, 1] < curve[0, 1]  # the train loss fell
    first_checkpoint = ctx.checkpoints[0][1]
    assert set(first_checkpoint) == {"high_level"}  # saved once pre-trained, before any env step
    monkeypatch.setattr(guides, "pretrain_high_level", lambda *a, **k: pytest.fail("pre-trained again"))
    resumed = MemoryContext(seed=2)  # killed right after pre-training: it trains online with that policy
    resumed.checkpoints = [ctx.checkpoints[0]]
    assert "eval/success" in goal.run(config, resumed)
    online = [state for _, state in resumed.checkpoints[1:]]
    assert online and all("online" in state for state in online)
    for state in online:
        jax.tree.map(np.testing.assert_array_equal, state["high_level"]["params"], first_checkpoint["high_level"]["params"])


def test_high_level_tuples_follow_the_subgoal_procedure_on_the_host(corridor):
    """Each (state, goal, subgoal): the state in the goal's episode at or before it, the subgoal the first
    pruned candidate of the goal's trajectory after the state (the goal itself when none is)."""
    ds, _ = corridor
    every, size = 20, 256
    rows = np.arange(len(ds))
    obs = ds.gather("obs", rows)
    z = obs[:, :2]  # the x, y encoder's representation
    starts = ds.episode_starts[ds.episode_of(rows)]
    k = int(np.ceil(ds.episode_lengths.max() / every)) + 1
    tuples = jax.jit(partial(guides._tuple_batch, every=every, k=k, size=size, position_dims=2, rest=True))(
        jax.random.PRNGKey(0), jnp.asarray(obs), jnp.asarray(z), jnp.asarray(rows), jnp.asarray(starts))
    state, goal_, subgoal = (np.asarray(tuples[key]) for key in ("state", "goal", "subgoal"))
    assert (goal_[:, 2:] == 0).all()
    checked_ahead = 0
    for i in range(size):
        g = int(np.flatnonzero((obs[:, :2] == goal_[i, :2]).all(1))[0])  # the goal's row (positions are distinct)
        s = int(np.flatnonzero((obs == state[i]).all(1))[0])
        start = int(starts[g])
        assert start <= s <= g
        path = subgoals.candidates(start, g, every)
        kept = path[subgoals.prune_reference(z[path])]
        ahead = kept[kept > s]
        expected = obs[ahead[0]] if len(ahead) and ahead[0] != g else goal_[i]
        checked_ahead += bool(len(ahead)) and ahead[0] != g
        np.testing.assert_array_equal(subgoal[i], expected)
    assert checked_ahead > size // 4  # most tuples have a subgoal before the goal: the check is not only "g"


def test_a_dataset_of_another_maze_is_refused_before_its_shards_are_hashed(corridor, monkeypatch):
    ds, encoder_dir = corridor
    config = goal_config(ds, encoder_dir, env={"maze": "medium"})
    monkeypatch.setattr(type(ds), "verify", lambda self, workers=None: pytest.fail("hashed first"))
    with pytest.raises(ConfigKeyError, match="4-d states of maze umaze, but the env is point") as err:
        goal.open_inputs(config, MemoryContext(seed=0))
    assert err.value.key == ("data", "dataset")  # the CLI names the key and exits 2


def test_an_encoder_of_another_state_size_is_refused_at_its_key(corridor, tmp_path):
    ds, _ = corridor
    wide = save_encoder(tmp_path / "wide", small_encoder(state_dim=29), {"learner": "test"})
    with pytest.raises(ConfigKeyError, match="an encoder of 29-d states, the env's are 4-d") as err:
        goal.open_inputs(goal_config(ds, wide), MemoryContext(seed=0))
    assert err.value.key == ("goal", "encoder")


def test_at_rest_zeroes_the_velocities_only():
    state = np.arange(29, dtype=np.float32) + 1
    rest = at_rest("ant", state)
    assert (rest[:15] == state[:15]).all() and (rest[15:] == 0).all()
