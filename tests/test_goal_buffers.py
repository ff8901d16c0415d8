"""DISCERN's goal buffers (gcpi.phases.goal_buffers; thesis 4.3): both replacement rules on hand-made sequences,
the goal phase training on buffer goals with figure 4.7's metrics, and the buffer carried through a resume."""

import numpy as np
import pytest
from test_goal import corridor, goal_config  # noqa: F401 (a fixture)

from gcpi.phases import goal
from gcpi.phases.context import MemoryContext
from gcpi.phases.goal_buffers import DiscernBuffer, GoalDistances


def buffer(mode, p_replace, p_add=0.0, capacity=2, seed=0):
    return DiscernBuffer(capacity, 2, mode, p_replace, p_add, np.random.default_rng(seed))


def test_a_buffer_fills_in_order_then_the_random_rule_replaces_the_drawn_goal():
    b = buffer("random", p_replace=1.0)
    b.add(np.array([[0, 0], [1, 1]], np.float32))
    assert b.size == 2 and b.states.tolist() == [[0, 0], [1, 1]]
    twin = np.random.default_rng(0)  # the same draws: an index, then a uniform number, per candidate
    expected = [[0, 0], [1, 1]]
    for value in (5.0, 6.0, 7.0):
        expected[int(twin.integers(2))] = [value, value]
        twin.random()
        b.add(np.array([[value, value]], np.float32))
    assert b.states.tolist() == expected and b.replaced == 3 and b.seen == 5
    never = buffer("random", p_replace=0.0)
    never.add(np.arange(10, dtype=np.float32).reshape(5, 2))
    assert never.states.tolist() == [[0, 1], [2, 3]] and never.replaced == 0


def test_the_diverse_rule_replaces_for_a_state_farther_from_the_mean_and_not_for_a_nearer_one():
    b = buffer("diverse", p_replace=1.0, p_add=0.0)
    b.add(np.array([[0, 0], [2, 0]], np.float32))  # mean (1, 0); both goals 1 from it
    b.add(np.array([[1.5, 0], [1, 0.5]], np.float32))  # 0.5 from the mean: nearer than any goal, never added
    assert b.states.tolist() == [[0, 0], [2, 0]]
    twin = np.random.default_rng(0)
    twin.integers(2), twin.random(), twin.integers(2), twin.random()
    index = int(twin.integers(2))
    b.add(np.array([[5, 0]], np.float32))  # 4 from the mean: farther than the drawn goal, replaces it
    assert b.states[index].tolist() == [5, 0] and b.states[1 - index].tolist() in ([0, 0], [2, 0])
    nondiverse = buffer("diverse", p_replace=0.0, p_add=1.0)
    nondiverse.add(np.array([[0, 0], [2, 0], [1, 0]], np.float32))  # nearer, and added with p_add_non_diverse
    assert [1, 0] in nondiverse.states.tolist()


def test_goals_are_drawn_from_the_filled_part_and_a_saved_buffer_continues_the_same_sequence():
    b = buffer("diverse", 0.5, 0.5, capacity=4, seed=3)
    b.add(np.array([[1, 1], [2, 2]], np.float32))
    assert all(b.sample(np.random.default_rng(i)).tolist() in ([1, 1], [2, 2]) for i in range(20))
    b.add(np.random.default_rng(1).normal(size=(50, 2)).astype(np.float32))
    copy = buffer("diverse", 0.5, 0.5, capacity=4, seed=99)
    copy.load(b.state_dict())
    more = np.random.default_rng(2).normal(size=(50, 2)).astype(np.float32) * 3
    b.add(more)
    copy.add(more)
    assert b.states.tolist() == copy.states.tolist() and b.replaced == copy.replaced > 0


def test_episode_distances_are_taken_at_each_episodes_first_and_last_step():
    d = GoalDistances(n_envs=2, state_dim=2)
    goal = [3.0, 4.0]
    step = lambda obs, nxt, done: d.add({"obs": np.array([o + goal for o in obs], np.float32),
                                         "next_obs": np.array([o + goal for o in nxt], np.float32),
                                         "terminated": np.zeros(2, bool), "truncated": np.array(done)})
    step([[0, 0], [3, 0]], [[1, 0], [3, 1]], [False, True])  # env 0 starts 5 away; env 1 starts 4 away, ends 3
    step([[1, 0], [0, 4]], [[3, 3], [3, 4]], [True, True])  # env 1 started again at 3 (new episode)
    assert d.metrics() == {"train/goal_start_distance": pytest.approx((5 + 4 + 3) / 3),
                           "train/goal_final_distance": pytest.approx((3 + np.hypot(0, 1) + 0) / 3)}
    assert d.metrics() == {}


def test_a_run_on_discern_goals_reports_figure_4_7_and_resumes_with_its_buffer(corridor):  # noqa: F811
    ds, encoder_dir = corridor
    config = goal_config(ds, encoder_dir, goal={"goals": "discern", "discern": "diverse", "discern_size": 50,
                                                "p_replace": 0.5, "p_add_non_diverse": 0.1})
    whole = MemoryContext(seed=1)
    metrics = goal.run(config, whole)
    assert metrics["goal_buffer/size"] == 50 and metrics["goal_buffer/replaced"] > 0
    reported = [m for _, m in whole.reports if "train/goal_start_distance" in m]
    assert reported and all(0 < m["goal_buffer/coverage"] <= 1 and m["goal_buffer/size"] <= 50 for m in reported)
    assert 0 < metrics["goal_buffer/coverage"] <= 1
    saved = whole.checkpoints[0][1]["visited"]
    assert len(saved["states"]) == 50
    resumed = MemoryContext(seed=1)
    resumed.checkpoints = [whole.checkpoints[0]]
    goal.run(config, resumed)  # the envs are reset at a resume: the states after it differ, the buffer continues
    before, after = saved, resumed.checkpoints[-1][1]["visited"]
    assert after["seen"] == whole.checkpoints[-1][1]["visited"]["seen"] > before["seen"]
    kept = (np.asarray(after["states"]) == np.asarray(before["states"])).all(axis=1).sum()
    assert kept >= 50 - (after["replaced"] - before["replaced"]) and kept > 0  # a new buffer would keep none
