"""The maze contract: frame, observation layout, evaluation goals, flags, env checker, goal wrapper."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gcpi import envs
from gcpi.envs.layouts import CELL, Layout

U_GOALS = [(0, 0), (4, 0), (8, 0), (8, 4), (8, 8), (4, 8), (0, 8)]


@pytest.mark.parametrize("agent", envs.AGENTS)
@pytest.mark.parametrize("maze", envs.MAZES)
def test_check_env_and_start(agent, maze):
    env = envs.make(agent, maze)
    check_env(env.unwrapped, skip_render_check=True)
    state, info = env.reset(seed=3)
    assert state.dtype == np.float32 and state.shape == (envs.OBS_DIM[agent],)
    assert np.all(np.abs(state[:2]) <= 0.1 + 1e-6), state[:2]  # start at (0, 0) with +-0.1 noise
    assert not info["escaped"] and not info["flipped"]
    np.testing.assert_array_equal(info["xy"], state[:2])


def test_time_limit_is_1000_steps_without_termination():
    env = envs.make("point", "umaze")
    env.reset(seed=0)
    for t in range(1, 1001):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert reward == 0.0 and not terminated
        assert truncated == (t == 1000)


def test_ant_frame_skip_and_observation_order():
    env = envs.make("ant", "umaze")
    inner = env.unwrapped._inner.ant_env
    assert inner.frame_skip == 5
    state, _ = env.reset(seed=1)
    qpos, qvel = inner.data.qpos, inner.data.qvel
    offset = env.unwrapped._offset
    np.testing.assert_allclose(state[:2], qpos[:2] + offset, atol=1e-5, err_msg="x, y in the D4RL frame")
    np.testing.assert_allclose(state[2:15], qpos[2:], atol=1e-5, err_msg="z, quaternion, 8 joints")
    np.testing.assert_allclose(state[15:], qvel, atol=1e-5, err_msg="torso lin vel, ang vel, 8 joint vels")
    state, *_ = env.step(env.action_space.sample())
    np.testing.assert_allclose(state[:2], inner.data.qpos[:2] + offset, atol=1e-5)


@pytest.mark.parametrize("agent", envs.AGENTS)
@pytest.mark.parametrize("maze", envs.MAZES)
def test_walls_in_the_simulator_are_walls_of_the_layout(agent, maze):
    """Every MuJoCo wall block, moved into our frame, sits on a wall cell of the D4RL layout, and back."""
    env = envs.make(agent, maze).unwrapped
    model = env._inner.ant_env.model if agent == "ant" else env._inner.point_env.model
    layout = Layout.get(maze)
    scale = env._scale
    centres = []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("block_"):
            centres.append(model.geom_pos[g][:2] * scale + env._offset)
    centres = np.array(centres)
    assert len(centres) == int(layout.grid.sum())
    rows, cols = layout.cell_of(centres)
    assert np.all(layout.grid[rows, cols] == 1)
    np.testing.assert_allclose(np.mod(centres, CELL), 0.0, atol=1e-6)  # wall centres on the cell lattice


def test_umaze_evaluation_goals_in_corridor_order():
    goals = envs.evaluation_goals("ant", "umaze")
    assert goals.shape == (7, 29) and goals.dtype == np.float32
    np.testing.assert_array_equal(goals[:, :2], np.array(U_GOALS, dtype=np.float32))
    layout = Layout.get("umaze")
    assert layout.is_free(np.array([8.0, 8.0])) and not layout.is_free(np.array([4.0, 4.0]))
    assert layout.cell_of(np.array([8.0, 8.0])) == (3, 3)  # top-right free cell
    assert envs.evaluation_goals("point", "umaze").shape == (7, 4)


@pytest.mark.parametrize("maze", ["medium", "large"])
def test_bigger_mazes_list_every_free_cell_by_corridor_distance(maze):
    layout = Layout.get(maze)
    goals = envs.evaluation_goals("ant", maze)
    assert len(goals) == int((layout.grid == 0).sum())
    np.testing.assert_array_equal(goals[0, :2], [0.0, 0.0])
    dist = [layout.corridor_distance[tuple(int(v) for v in rc)] for rc in zip(*layout.cell_of(goals[:, :2]))]
    assert dist == sorted(dist) and len(set(map(tuple, goals[:, :2]))) == len(goals)


def test_goal_state_layout():
    goal = envs.goal_state("ant", 8.0, 4.0)
    expected = np.zeros(29, dtype=np.float32)
    expected[:4] = (8.0, 4.0, 0.75, 1.0)  # x, y, standing height, identity quaternion; joints 0
    np.testing.assert_array_equal(goal, expected)
    np.testing.assert_array_equal(envs.goal_state("point", 1.0, 2.0), [1.0, 2.0, 0.0, 0.0])
    np.testing.assert_array_equal(envs.xy(np.stack([goal, goal])), [[8.0, 4.0], [8.0, 4.0]])


def test_escape_and_flip_flags():
    layout = Layout.get("umaze")
    assert list(layout.is_free(np.array([[0.0, 0.0], [4.0, 4.0], [-3.0, 0.0], [9.9, 9.9]]))) == [
        True, False, False, True
    ]
    upright = envs.goal_state("ant", 0, 0)
    flipped = upright.copy()
    flipped[3:7] = (0.0, 1.0, 0.0, 0.0)  # 180 degrees about x
    assert list(envs.is_flipped(np.stack([upright, flipped]))) == [False, True]

    env = envs.make("ant", "umaze")
    env.reset(seed=0)
    inner = env.unwrapped._inner.ant_env
    qpos = inner.data.qpos.copy()
    qpos[:2] = np.array([4.0, 4.0]) - env.unwrapped._offset  # inside the middle block
    qpos[3:7] = (0.0, 1.0, 0.0, 0.0)
    inner.set_state(qpos, inner.data.qvel * 0)
    _, _, _, _, info = env.step(np.zeros(8))
    assert info["escaped"] and info["flipped"]


def test_point_observation_is_scaled_to_4_unit_cells():
    env = envs.make("point", "umaze")
    state, _ = env.reset(seed=0)
    inner = env.unwrapped._inner.point_env
    np.testing.assert_allclose(state[2:], inner.data.qvel[:2] * 4.0, atol=1e-5)
    for _ in range(50):
        state, *_ = env.step(np.array([1.0, 0.0]))
    assert state[0] > 1.0 and state[2] > 0.0  # pushing +x moves +x in our frame


def test_goal_conditioned_rewards_and_vector_envs():
    goals = envs.evaluation_goals("point", "umaze")

    def make_one():
        return envs.GoalConditioned(envs.make("point", "umaze"), envs.uniform_goals(goals))

    env = make_one()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"goal": goals[2]})
    np.testing.assert_array_equal(obs[4:], goals[2])
    obs, reward, *_ , info = env.step(np.zeros(2))
    s = obs[:4]
    assert reward == pytest.approx(-((s[0] - 8.0) ** 2 + s[1] ** 2), rel=1e-5)
    assert info["distance_xy"] == pytest.approx(np.hypot(s[0] - 8.0, s[1]), rel=1e-5)

    state_env = envs.GoalConditioned(envs.make("point", "umaze"), envs.uniform_goals(goals),
                                     envs.state_distance_reward)
    obs, _ = state_env.reset(seed=0)
    obs, reward, *_ = state_env.step(np.zeros(2))
    assert reward == pytest.approx(-float(np.sum((obs[:4] - obs[4:]) ** 2)), rel=1e-5)

    vec = gym.vector.SyncVectorEnv([make_one for _ in range(3)])
    obs, _ = vec.reset(seed=[0, 1, 2])
    assert obs.shape == (3, 8)
    obs, rewards, *_ = vec.step(np.zeros((3, 2)))
    expected = envs.xy_distance_reward(obs[:, :4], obs[:, 4:])
    np.testing.assert_allclose(rewards, expected, rtol=1e-5)


def test_representation_reward_is_negative_squared_distance_of_encodings():
    weights = np.arange(12, dtype=np.float32).reshape(4, 3) / 10
    reward = envs.representation_reward(lambda s: np.tanh(s @ weights))
    s, g = np.ones((2, 4), np.float32), np.zeros((2, 4), np.float32)
    expected = -np.sum((np.tanh(s @ weights) - np.tanh(g @ weights)) ** 2, axis=-1)
    np.testing.assert_allclose(reward(s, g), expected, rtol=1e-6)


def test_xla_defaults_keep_the_users_flags():
    from gcpi._xla import CPU_FLAGS, apply_defaults

    env = {"XLA_FLAGS": "--xla_cpu_use_xnnpack=false --foo=1"}
    value = apply_defaults(env)
    assert "--xla_cpu_use_xnnpack=false" in value and "--xla_cpu_use_xnnpack=true" not in value
    assert all(k in value for k in CPU_FLAGS) and value.startswith("--xla_cpu_use_xnnpack=false --foo=1")
    assert apply_defaults({"GCPI_XLA_DEFAULTS": "0"}) == ""
