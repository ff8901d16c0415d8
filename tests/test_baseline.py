"""The baseline phase: rewards against numpy, the visited-state reservoir, and the whole phase (reports,
evaluations, checkpoints, resume) through MemoryContext. The evaluator has tests of its own."""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi import envs
from gcpi.algorithms import tqc
from gcpi.phases import baseline
from gcpi.phases.context import MemoryContext
from gcpi.phases.evaluation import EvaluationConfig
from gcpi.phases.online import OnlineConfig

SMALL = tqc.TQCConfig(hidden=(32, 32), batch_size=32)
UMAZE_LABELS = ["goal_0_0", "goal_4_0", "goal_8_0", "goal_8_4", "goal_8_8", "goal_4_8", "goal_0_8"]
PER_GOAL = ("final_distance", "min_distance", "success", "final_success")
AGGREGATE = ("final_distance", "success", "final_success", "success_all_goals", "escapes", "flips")
EVAL_KEYS = {f"eval/{g}/{m}" for g in UMAZE_LABELS for m in PER_GOAL} | {f"eval/{m}" for m in AGGREGATE}
TRAIN_KEYS = {f"train/{k}" for k in ("critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy", "q_mean")}


# -- rewards ----------------------------------------------------------------------------------------


def test_xy_and_state_rewards_are_negative_squared_distances():
    rng = np.random.default_rng(0)
    s, g = rng.normal(size=(2, 64, 4)).astype(np.float32) * 4
    xy = baseline.make_reward("xy", 4, baseline.BaselineConfig(), 0)
    full = baseline.make_reward("state", 4, baseline.BaselineConfig(), 0)
    expected_xy = -((s[:, 0] - g[:, 0]) ** 2 + (s[:, 1] - g[:, 1]) ** 2)
    np.testing.assert_allclose(xy(s, g), expected_xy, rtol=1e-6)
    np.testing.assert_allclose(full(s, g), -np.einsum("bi,bi->b", s - g, s - g), rtol=1e-6)
    moved = s.copy()
    moved[:, 2:] += 10.0  # velocities: invisible to the x, y reward, not to the full-state one
    np.testing.assert_array_equal(xy(moved, g), xy(s, g))
    assert np.all(full(moved, g) != full(s, g))


def numpy_random_net(config, state_dim, seed):
    """The random representation's parameters, re-created as the phase does, and a numpy forward pass."""
    net = baseline.RandomRepresentation(tuple(config.repr_hidden), config.repr_dim)
    params = net.init(jax.random.PRNGKey(seed + 7919), jnp.zeros((1, state_dim)))["params"]
    layers = [(np.asarray(params[f"Dense_{i}"]["kernel"], np.float64), np.asarray(params[f"Dense_{i}"]["bias"], np.float64))
              for i in range(len(params))]
    widths = [w.shape for w, _ in layers]
    dims = [state_dim, *config.repr_hidden, config.repr_dim]
    assert widths == list(itertools.pairwise(dims))

    def f(x):
        h = np.asarray(x, np.float64)
        for w, b in layers[:-1]:
            h = np.maximum(h @ w + b, 0.0)
        return h @ layers[-1][0] + layers[-1][1]

    return f


@pytest.mark.parametrize("state_dim, config", [
    (4, baseline.BaselineConfig()),  # the thesis' 3 x 256 net on the point
    (29, baseline.BaselineConfig(repr_hidden=(32, 16), repr_dim=8)),  # widths and output size are honoured
])
def test_random_reward_matches_a_numpy_forward_pass_of_the_seeded_net(state_dim, config):
    rng = np.random.default_rng(1)
    s, g = rng.normal(size=(2, 50, state_dim)).astype(np.float32) * 3
    reward = baseline.make_reward("random", state_dim, config, seed=3)
    f = numpy_random_net(config, state_dim, seed=3)
    expected = -np.sum((f(s) - f(g)) ** 2, axis=1)
    assert np.all(expected < -1e-3)
    np.testing.assert_allclose(reward(s, g), expected, rtol=1e-5)
    # zero exactly where s' == g, and another seed is another net
    np.testing.assert_array_equal(reward(s, s), np.zeros(50, np.float32))
    other = baseline.make_reward("random", state_dim, config, seed=4)(s, g)
    assert np.all(np.abs(other - expected) > 1e-3 * np.abs(expected))
    np.testing.assert_allclose(other, -np.sum((numpy_random_net(config, state_dim, 4)(s) -
                                               numpy_random_net(config, state_dim, 4)(g)) ** 2, axis=1), rtol=1e-5)


# -- visited states --------------------------------------------------------------------------------


def test_visited_states_keep_exactly_the_first_capacity_states_until_full():
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    visited = baseline.VisitedStates(5, 3, rng)
    states = np.arange(21, dtype=np.float32).reshape(7, 3)
    visited.add(states[:2])
    visited.add(states[2:5])
    np.testing.assert_array_equal(visited.states, states[:5])
    assert visited.seen == 5 and rng.bit_generator.state == before  # no draws while filling
    sampled = visited.sample(np.random.default_rng(1))
    assert any(np.array_equal(sampled, row) for row in states[:5])
    visited.add(states[5:])  # past capacity: each new state replaces a slot or is dropped, using the rng
    assert visited.seen == 7 and rng.bit_generator.state != before
    kept = {tuple(row) for row in visited.states}
    assert len(kept) == 5 and kept <= {tuple(row) for row in states}


def test_visited_states_are_a_uniform_reservoir_sample():
    capacity, stream, trials = 10, 60, 1500
    rng = np.random.default_rng(2)
    counts = np.zeros(stream)
    items = np.arange(stream, dtype=np.float32)[:, None]
    for _ in range(trials):
        visited = baseline.VisitedStates(capacity, 1, rng)
        visited.add(items)
        kept = visited.states[:, 0].astype(int)
        assert len(set(kept)) == capacity and visited.seen == stream
        counts[kept] += 1
    freq, p = counts / trials, capacity / stream
    # Each frequency is Binomial(trials, p) / trials with std sqrt(p (1 - p) / trials) = 0.0096: 5 std
    # (0.048) is loose enough for 60 states at once, and tight enough to catch a keep-first or
    # keep-last scheme (frequencies 1 or 0) or a sampler off by a factor of 1.3 or more.
    assert np.max(np.abs(freq - p)) < 5 * np.sqrt(p * (1 - p) / trials)
    assert abs(freq[:capacity].mean() - p) < 0.02 and abs(freq[-capacity:].mean() - p) < 0.02


# -- the phase through the recording fake -----------------------------------------------------------


PHASE_CONFIG = baseline.BaselineSections(
    env=envs.EnvConfig(agent="point", maze="umaze", max_episode_steps=100),
    tqc=SMALL,
    train=OnlineConfig(total_steps=300, learning_starts=100, report_every=100, checkpoint_every=100,
                       buffer_size=256),
    evaluation=EvaluationConfig(every=150, episodes=1, max_episode_steps=20),
    baseline=baseline.BaselineConfig(goals="eval_goals"),
)


def phase_config(**changes):
    """``PHASE_CONFIG`` with some fields of some sections changed: ``phase_config(train={"utd": 2.0})``."""
    sections = {name: dataclasses.replace(getattr(PHASE_CONFIG, name), **values) for name, values in changes.items()}
    return dataclasses.replace(PHASE_CONFIG, **sections)


def split_reports(ctx):
    evals = [(s, m) for s, m in ctx.reports if any(k.startswith("eval/") for k in m)]
    train = [(s, m) for s, m in ctx.reports if not any(k.startswith("eval/") for k in m)]
    return train, evals


@pytest.fixture(scope="module")
def first_run():
    ctx = MemoryContext(seed=0)
    metrics = baseline.run(phase_config(), ctx)
    return ctx, metrics


def test_phase_reports_evaluates_checkpoints_and_logs_the_final_agent(first_run):
    ctx, metrics = first_run
    assert [s for s, _ in ctx.reports] == [0, 100, 150, 200, 300, 300]
    train, evals = split_reports(ctx)
    assert [s for s, _ in train] == [100, 200, 300]
    base = {"steps_per_s", "episodes", "episode_return"}
    assert set(train[0][1]) == base  # no update before learning_starts = 100
    assert set(train[1][1]) == set(train[2][1]) == base | TRAIN_KEYS
    assert [m["episodes"] for _, m in train] == [1.0, 2.0, 3.0]  # 100-step episodes
    assert [s for s, _ in evals] == [0, 150, 300]  # the initial policy, then every 150 steps
    for _, m in evals:
        assert set(m) == EVAL_KEYS and m["eval/escapes"] == 0.0 and m["eval/flips"] == 0.0
        assert m["eval/success"] == pytest.approx(np.mean([m[f"eval/{g}/success"] for g in UMAZE_LABELS[1:]]))
        assert m["eval/success_all_goals"] == pytest.approx(np.mean([m[f"eval/{g}/success"] for g in UMAZE_LABELS]))

    assert [s for s, _ in ctx.checkpoints] == [100, 200, 300]
    at200 = ctx.checkpoints[1][1]["online"]
    assert set(ctx.checkpoints[1][1]) == {"online", "evaluations"} and at200["step"] == 200
    assert at200["buffer"]["size"] == 200
    # the evaluations so far (steps 0 and 150): each goal's final distance, as the run reported it
    held = ctx.checkpoints[1][1]["evaluations"]
    assert held.shape == (2, 1 + len(UMAZE_LABELS)) and held[:, 0].tolist() == [0, 150]
    np.testing.assert_allclose(held[1, 1:], [evals[1][1][f"eval/{g}/final_distance"] for g in UMAZE_LABELS], rtol=1e-6)
    # the stored reward is -||xy(s') - xy(g)||^2, the goal one of the seven evaluation goals
    data = at200["buffer"]["data"]
    nxt = data["next_obs"]
    np.testing.assert_allclose(data["reward"], -np.sum((nxt[:, :2] - nxt[:, 4:6]) ** 2, axis=1), rtol=1e-6)
    goals = envs.evaluation_goals("point", "umaze")
    assert np.all((data["obs"][:, None, 4:] == goals[None]).all(axis=2).any(axis=1))
    # episode_return at 200: the mean of the two finished episodes' reward sums
    returns = [data["reward"][:100].astype(np.float64).sum(), data["reward"][100:].astype(np.float64).sum()]
    assert train[1][1]["episode_return"] == pytest.approx(np.mean(returns), rel=1e-5)

    final = ctx.models["final_agent"]["agent"]
    assert int(final["step"]) == 200  # one update per env step from step 100 to 299
    last = ctx.checkpoints[2][1]["online"]["agent"]
    for x, y in zip(jax.tree.leaves(final["actor_params"]), jax.tree.leaves(last["actor_params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert metrics["eval/success"] == evals[-1][1]["eval/success"]
    assert metrics["train/critic_loss"] == train[-1][1]["train/critic_loss"]


def test_phase_resumes_from_a_checkpoint_through_the_fake(first_run):
    first, _ = first_run
    ctx = MemoryContext(seed=0)
    ctx.checkpoints.append(first.checkpoints[1])  # the run died after its checkpoint at 200
    metrics = baseline.run(phase_config(), ctx)
    train, evals = split_reports(ctx)
    assert [s for s, _ in train] == [300] and set(train[0][1]) == {"steps_per_s", "episodes", "episode_return"} | TRAIN_KEYS
    assert train[0][1]["episodes"] == 3.0
    assert [s for s, _ in evals] == [300] and "eval/success" in metrics  # the final policy is evaluated
    assert [s for s, _ in ctx.checkpoints] == [200, 300]
    resumed = ctx.checkpoints[-1][1]["online"]
    assert resumed["step"] == 300 and int(ctx.models["final_agent"]["agent"]["step"]) == 200
    # the buffer went on from the checkpoint's: rows 44..199 survive the ring's wrap at 256
    before = first.checkpoints[1][1]["online"]["buffer"]
    assert resumed["buffer"]["ptr"] == 300 - 256 and resumed["buffer"]["size"] == 256
    for k in ("obs", "next_obs", "reward"):
        np.testing.assert_array_equal(resumed["buffer"]["data"][k][44:200], before["data"][k][44:200])
        assert not np.array_equal(resumed["buffer"]["data"][k][:44], before["data"][k][:44])


def test_resumed_phase_evaluates_on_the_same_steps_as_an_uninterrupted_run(first_run):
    # Uninterrupted: evaluations at 0, 150 and 300. Resumed at 200, the next is due at 300 (the grid of
    # multiples of evaluation.every), not at 200 + 150 = 350.
    first, _ = first_run
    ctx = MemoryContext(seed=0)
    ctx.checkpoints.append(first.checkpoints[1])
    baseline.run(phase_config(train={"total_steps": 450}), ctx)
    _, evals = split_reports(ctx)
    assert [s for s, _ in evals] == [300, 450]


@pytest.mark.parametrize("reward", ["state", "random"])
@pytest.mark.parametrize("goals", ["eval_goal", "states"])
def test_phase_runs_with_every_reward_and_goal_mode(reward, goals):
    config = phase_config(
        env={"max_episode_steps": 40},
        train={"total_steps": 120, "learning_starts": 40, "report_every": 40, "checkpoint_every": 120},
        evaluation={"every": 0},
        baseline={"reward": reward, "goals": goals, "repr_hidden": (32, 32), "repr_dim": 16, "goal_buffer_size": 1000},
    )
    ctx = MemoryContext(seed=1)
    metrics = baseline.run(config, ctx)
    train, evals = split_reports(ctx)
    assert [s for s, _ in train] == [40, 80, 120]
    assert "train/critic_loss" not in train[0][1] and TRAIN_KEYS <= set(train[1][1]) and TRAIN_KEYS <= set(train[2][1])
    assert [s for s, _ in evals] == [120] and set(evals[0][1]) == EVAL_KEYS and "eval/success" in metrics
    assert [s for s, _ in ctx.checkpoints] == [120]
    state = ctx.checkpoints[0][1]
    data = state["online"]["buffer"]["data"]
    s, g, nxt = data["obs"][:, 4:], data["next_obs"][:, :4], data["next_obs"][:, 4:]
    assert len(s) == 120

    if reward == "state":
        np.testing.assert_allclose(data["reward"], -np.sum((g - nxt) ** 2, axis=1), rtol=1e-6)
    else:
        expected = baseline.make_reward("random", 4, config.baseline, seed=1)(g, nxt)
        np.testing.assert_allclose(data["reward"], expected, rtol=1e-5)
        assert not np.allclose(data["reward"], -np.sum((g - nxt) ** 2, axis=1), rtol=1e-2)

    if goals == "eval_goal":
        np.testing.assert_array_equal(s, np.tile([8.0, 0.0, 0.0, 0.0], (120, 1)))  # baseline.goal (8, 0)
        assert set(state) == {"online", "evaluations"}  # no goal buffer to keep
    else:
        # The first episode's goal is the start ("stay"); later ones are states visited before they began.
        np.testing.assert_array_equal(s[:40], np.zeros((40, 4)))
        for start in (40, 80):
            np.testing.assert_array_equal(s[start:start + 40], np.tile(s[start], (40, 1)))
            assert (g[:start] == s[start]).all(axis=1).any()
        # below its capacity the reservoir holds every visited state, in order
        assert state["visited"]["seen"] == 120
        np.testing.assert_array_equal(state["visited"]["states"], g)


def test_visited_state_goals_stay_fixed_for_the_whole_episode():
    config = phase_config(
        env={"max_episode_steps": 40},
        train={"total_steps": 120, "learning_starts": 120, "report_every": 120, "checkpoint_every": 120},
        evaluation={"every": 0},
        baseline={"goals": "states", "goal_buffer_size": 64},  # full after 64 steps: slots get replaced
    )
    ctx = MemoryContext(seed=1)
    baseline.run(config, ctx)
    data = ctx.checkpoints[0][1]["online"]["buffer"]["data"]
    assert ctx.checkpoints[0][1]["visited"]["seen"] == 120
    for start in (0, 40, 80):  # one goal per 40-step episode, the same in s and s' of every transition
        episode = slice(start, start + 40)
        np.testing.assert_array_equal(data["obs"][episode, 4:], np.tile(data["obs"][start, 4:], (40, 1)))
        np.testing.assert_array_equal(data["next_obs"][episode, 4:], data["obs"][episode, 4:])
