"""The goal evaluator against episodes replayed by hand on PointMaze U-maze: success counted from the
first action on (never the start state), success vs final success, the headline without the start
cell, and TQC's deterministic policy through :func:`tqc_policy`."""

import math

import jax
import numpy as np
import pytest

from gcpi import envs
from gcpi.algorithms import tqc
from gcpi.phases.evaluation import EvaluationConfig, GoalEvaluator, goal_label, tqc_policy

ENV = envs.EnvConfig(agent="point", maze="umaze")
GOALS = envs.evaluation_goals("point", "umaze")
UMAZE_LABELS = ["goal_0_0", "goal_4_0", "goal_8_0", "goal_8_4", "goal_8_8", "goal_4_8", "goal_0_8"]
PER_GOAL = ("final_distance", "min_distance", "success", "final_success")
AGGREGATE = ("success", "final_success", "success_all_goals", "final_distance", "escapes", "flips")
EXPECTED_KEYS = {f"{g}/{m}" for g in UMAZE_LABELS for m in PER_GOAL} | set(AGGREGATE)


def evaluate(policy, goals=GOALS, seed=3, **config):
    """The evaluator's metrics for ``policy``, twice: the same episodes on every call."""
    evaluator = GoalEvaluator(ENV, goals, EvaluationConfig(**config), seed=seed)
    try:
        metrics = evaluator(policy)
        assert evaluator(policy) == metrics
    finally:
        evaluator.close()
    return metrics


def replay(policy, goals, episodes, steps, seed):
    """Every episode stepped alone, one observation at a time: per goal, per episode, the x, y
    distances to the goal at t = 0 .. steps (float64), and whether x, y ever left the free cells."""
    layout = envs.Layout.get("umaze")
    distances, escaped = [], []
    for g, goal in enumerate(goals):
        distances.append([])
        for e in range(episodes):
            env = ENV.make().unwrapped
            state, _ = env.reset(seed=seed * 100_003 + g * episodes + e)  # documented by GoalEvaluator
            low, high = env.action_space.low, env.action_space.high
            trace = [math.dist(state[:2], goal[:2])]
            for _ in range(steps):
                action = policy(np.concatenate([state, goal])[None].astype(np.float32))[0]
                state, *_ = env.step(low + (action + 1.0) * 0.5 * (high - low))
                trace.append(math.dist(state[:2], goal[:2]))
                escaped.append(not layout.is_free(state[:2]))
            env.close()
            distances[-1].append(trace)
    return distances, escaped


def expected_metrics(distances, escaped, labels, radius):
    """The metrics the evaluator should report, from replayed distances: success and the minimum over
    t >= 1 only; the headline over the goals other than the start cell ``goal_0_0``."""
    metrics = {}
    for label, traces in zip(labels, distances, strict=True):
        metrics[f"{label}/final_distance"] = np.mean([t[-1] for t in traces])
        metrics[f"{label}/min_distance"] = np.mean([min(t[1:]) for t in traces])
        metrics[f"{label}/success"] = np.mean([min(t[1:]) <= radius for t in traces])
        metrics[f"{label}/final_success"] = np.mean([t[-1] <= radius for t in traces])
    others = [label for label in labels if label != "goal_0_0"]
    metrics["success"] = np.mean([metrics[f"{g}/success"] for g in others])
    metrics["final_success"] = np.mean([metrics[f"{g}/final_success"] for g in others])
    metrics["success_all_goals"] = np.mean([metrics[f"{g}/success"] for g in labels])
    metrics["final_distance"] = np.mean([t[-1] for traces in distances for t in traces])
    metrics["escapes"] = float(sum(escaped))
    metrics["flips"] = 0.0
    return metrics


def assert_metrics_equal(metrics, expected):
    assert set(metrics) == set(expected)
    for name, value in expected.items():
        if name.endswith(("success", "success_all_goals")) or name in ("escapes", "flips"):
            assert metrics[name] == pytest.approx(value, rel=1e-12), name  # ratios of counts: exact
        else:
            assert metrics[name] == pytest.approx(value, rel=1e-5), name  # float32 norms vs float64


# -- scripted policies (numpy, so a batch of one computes the same actions as the evaluator's batch) --


def idle(obs):
    return np.zeros((len(obs), 2), np.float32)


def towards_goal(obs):
    """A proportional-derivative controller towards the goal's x, y (reaches the near goals)."""
    xy, velocity, goal_xy = obs[:, 0:2], obs[:, 2:4], obs[:, 4:6]
    return np.clip(2.0 * (goal_xy - xy) - 0.2 * velocity, -1.0, 1.0)


def away_from_goal(obs):
    """Full speed straight away from the goal's x, y."""
    offset = obs[:, 0:2] - obs[:, 4:6]
    return offset / np.linalg.norm(offset, axis=1, keepdims=True)


def full_speed_east(obs):
    return np.tile(np.array([1.0, 0.0], np.float32), (len(obs), 1))


# -- tests ------------------------------------------------------------------------------------------


def test_goal_labels_are_the_thesis_goals():
    assert [goal_label(g) for g in GOALS] == UMAZE_LABELS


@pytest.mark.parametrize("order", ["corridor", "reversed"])
def test_idle_policy_succeeds_only_on_the_start_cell_which_the_headline_leaves_out(order):
    goals = GOALS if order == "corridor" else GOALS[::-1]  # the start cell is found by position, not index
    labels = [goal_label(g) for g in goals]
    metrics = evaluate(idle, goals, episodes=1, max_episode_steps=5)
    # the point never moves: every distance is its start's, within 0.1 (the reset noise) of (0, 0)
    for g, label in enumerate(labels):
        assert metrics[f"{label}/min_distance"] == pytest.approx(metrics[f"{label}/final_distance"])
        assert abs(metrics[f"{label}/final_distance"] - np.linalg.norm(goals[g, :2])) <= 0.1 * math.sqrt(2)
    assert metrics["goal_0_0/success"] == metrics["goal_0_0/final_success"] == 1.0
    assert all(metrics[f"{g}/success"] == metrics[f"{g}/final_success"] == 0.0 for g in labels if g != "goal_0_0")
    assert metrics["success"] == metrics["final_success"] == 0.0  # not 1/7
    assert metrics["success_all_goals"] == pytest.approx(1 / 7)
    distances, escaped = replay(idle, goals, episodes=1, steps=5, seed=3)
    assert_metrics_equal(metrics, expected_metrics(distances, escaped, labels, 0.5))


def test_goals_all_in_the_start_cell_leave_no_headline_and_are_refused():
    with pytest.raises(ValueError, match="within 0.5 of the start"):
        GoalEvaluator(ENV, np.stack([GOALS[0], envs.goal_state("point", 0.3, -0.2)]), EvaluationConfig())


def test_goal_seeking_policy_metrics_match_episodes_replayed_by_hand():
    metrics = evaluate(towards_goal, episodes=2, max_episode_steps=60)
    distances, escaped = replay(towards_goal, GOALS, episodes=2, steps=60, seed=3)
    expected = expected_metrics(distances, escaped, UMAZE_LABELS, 0.5)
    # the replay discriminates: the near goals are reached, the far ones are not
    assert expected["goal_4_0/success"] == 1.0 and expected["goal_8_8/success"] == 0.0
    assert_metrics_equal(metrics, expected)
    assert metrics["escapes"] == 0.0


def test_success_and_min_distance_ignore_the_start_state():
    # a radius the start is within and that the first step away already leaves
    distances, escaped = replay(away_from_goal, GOALS[:2], episodes=1, steps=10, seed=3)
    (trace,), _ = distances
    radius = 0.5 * (trace[0] + trace[1])
    assert trace[0] <= radius < min(trace[1:])
    metrics = evaluate(away_from_goal, GOALS[:2], episodes=1, max_episode_steps=10, success_radius=radius)
    assert metrics["goal_0_0/success"] == 0.0 and metrics["goal_0_0/final_success"] == 0.0
    assert metrics["goal_0_0/min_distance"] == pytest.approx(min(trace[1:]), rel=1e-5)
    assert metrics["goal_0_0/min_distance"] > trace[0]
    assert_metrics_equal(metrics, expected_metrics(distances, escaped, UMAZE_LABELS[:2], radius))


def test_passing_through_a_goal_is_success_but_not_final_success():
    metrics = evaluate(full_speed_east, episodes=2, max_episode_steps=40)  # passes x = 4 near t = 29
    assert metrics["goal_4_0/success"] == 1.0 and metrics["goal_4_0/final_success"] == 0.0
    assert metrics["goal_4_0/min_distance"] <= 0.5 < metrics["goal_4_0/final_distance"]
    distances, escaped = replay(full_speed_east, GOALS, episodes=2, steps=40, seed=3)
    assert_metrics_equal(metrics, expected_metrics(distances, escaped, UMAZE_LABELS, 0.5))


def test_tqc_policy_is_the_deterministic_actor_and_evaluates_like_a_replay():
    agent = tqc.init(jax.random.PRNGKey(5), 8, 2, tqc.TQCConfig(hidden=(32, 32), batch_size=32))
    agent = agent.replace(actor_params=jax.tree.map(lambda x: 5.0 * x, agent.actor_params))  # so it moves
    policy = tqc_policy(agent)
    obs = np.random.default_rng(0).normal(size=(5, 8)).astype(np.float32) * 4
    action = policy(obs)
    assert isinstance(action, np.ndarray) and action.shape == (5, 2)
    np.testing.assert_array_equal(action, np.asarray(tqc.act(agent, obs, jax.random.PRNGKey(1), deterministic=True)))

    with pytest.raises(TypeError, match="tqc_policy"):
        evaluate(agent, episodes=1, max_episode_steps=2)
    metrics = evaluate(policy, episodes=2, max_episode_steps=20)
    distances, escaped = replay(policy, GOALS, episodes=2, steps=20, seed=3)
    assert all(t[-1] != t[0] for traces in distances for t in traces)  # the point did move
    expected = expected_metrics(distances, escaped, UMAZE_LABELS, 0.5)
    # batch 14 in the evaluator vs batch 1 here: float32 dots may round differently, hence the distances'
    # tolerance; no success lies within that rounding of the radius
    assert all(abs(min(t[1:]) - 0.5) > 1e-3 and abs(t[-1] - 0.5) > 1e-3 for traces in distances for t in traces)
    assert_metrics_equal(metrics, expected)
    assert set(metrics) == EXPECTED_KEYS
