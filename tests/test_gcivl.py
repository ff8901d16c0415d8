"""GCIVL (gcpi.algorithms.offline.gcivl): its value and actor losses against numpy on a hand-made batch, the
update's order (pre-step values for the actor and the target), its goals in the offline phase (the state
itself with reward 0 and the episode ended, geometric futures, random states; actor goals in the future),
and learning: a point that reaches goals it was never shown as a pair."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_offline import offline_config
from test_represent import write_dataset

from gcpi._fields import ConfigKeyError
from gcpi.algorithms.offline import gcivl
from gcpi.phases import offline
from gcpi.phases import offline_run as run_module
from gcpi.phases.represent_learners import EpochOrder


def test_the_value_loss_is_the_expectile_of_each_nets_residual_on_the_targets_advantage_side():
    rng = np.random.default_rng(0)
    v, v_t, nv_t = (rng.normal(size=(2, 6)).astype(np.float32) for _ in range(3))
    reward = np.array([-1, -1, 0, -1, -1, 0], np.float32)
    mask = 1.0 - (reward == 0)
    gamma, tau = 0.9, 0.8
    expected = 0.0
    for b in range(6):
        adv = reward[b] + gamma * mask[b] * min(nv_t[0, b], nv_t[1, b]) - (v_t[0, b] + v_t[1, b]) / 2
        w = tau if adv >= 0 else 1 - tau
        for i in range(2):
            expected += w * (reward[b] + gamma * mask[b] * nv_t[i, b] - v[i, b]) ** 2 / 6
    got = gcivl.value_loss_terms(jnp.asarray(v), jnp.asarray(v_t), jnp.asarray(nv_t), jnp.asarray(reward),
                                 jnp.asarray(mask), gamma, tau)
    np.testing.assert_allclose(float(got), expected, rtol=1e-5)


def test_the_actor_loss_weighs_the_unit_gaussians_log_density_by_the_clipped_exponentiated_advantage():
    mean = np.array([[0.1, -0.2], [0.5, 0.5], [0.0, 0.0]], np.float32)
    action = np.array([[0.0, 0.0], [1.0, -1.0], [0.3, 0.3]], np.float32)
    v = np.array([[-5.0, -2.0, -1.0], [-5.0, -2.0, -3.0]], np.float32)
    nv = np.array([[-4.0, -2.5, 10.0], [-4.0, -2.5, 10.0]], np.float32)
    alpha, cap = 2.0, 100.0
    adv = nv.mean(0) - v.mean(0)  # 1, -0.5, 12
    w = np.minimum(np.exp(alpha * adv), cap)  # e^2, e^-1, 100 (clipped)
    log_prob = (-0.5 * (action - mean) ** 2 - 0.5 * np.log(2 * np.pi)).sum(1)
    loss, weight = gcivl.actor_loss_terms(jnp.asarray(mean), jnp.asarray(action), jnp.asarray(v), jnp.asarray(nv),
                                          alpha, cap)
    np.testing.assert_allclose(np.asarray(weight), w, rtol=1e-5)
    assert weight[2] == cap
    np.testing.assert_allclose(float(loss), -np.mean(w * log_prob), rtol=1e-5)


def small(**changes) -> gcivl.GCIVLConfig:
    return gcivl.GCIVLConfig(**{"hidden": (32, 32), "batch_size": 64, **changes})


def batch_of(rng, n=64, d=2):
    return {"obs": rng.normal(size=(n, d)).astype(np.float32), "next_obs": rng.normal(size=(n, d)).astype(np.float32),
            "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            "value_goal": rng.normal(size=(n, d)).astype(np.float32),
            "actor_goal": rng.normal(size=(n, d)).astype(np.float32),
            "reward": -np.ones(n, np.float32), "mask": np.ones(n, np.float32)}


def test_the_target_moves_towards_the_pre_step_values_and_the_update_is_deterministic():
    state = gcivl.init(jax.random.PRNGKey(0), 4, 2, small(polyak=0.5))
    batch = batch_of(np.random.default_rng(1))
    one, metrics = gcivl.update(state, batch)
    expected = jax.tree.map(lambda p, t: 0.5 * p + 0.5 * t, state.value_params, state.target_value_params)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), one.target_value_params, expected)
    assert not np.allclose(jax.tree.leaves(one.value_params)[0], jax.tree.leaves(state.value_params)[0])
    again, _ = gcivl.update(state, batch)
    jax.tree.map(np.testing.assert_array_equal, one, again)
    assert set(metrics) == {"value_loss", "actor_loss", "v_mean", "v_min", "v_max", "weight_mean", "adv_mean"}


def test_its_goals_are_the_state_itself_with_reward_zero_a_later_state_or_a_random_one(tmp_path):
    ds = write_dataset(tmp_path / "ds", n_episodes=4, length=50)
    config = offline_config(ds, offline={"learner": "gcivl"}, gcivl={"hidden": (32, 32), "batch_size": 64})
    relabel = run_module.relabeller(config, ds)
    batch = run_module.chunk_batches(ds, EpochOrder(len(ds), 200), relabel, [0], 0, 1)
    b = {k: v[0, 0] for k, v in batch.items()}
    assert "done" not in b and "goal" not in b
    here = b["reward"] == 0
    assert 0.1 < here.mean() < 0.3 and (b["mask"] == 1 - here).all() and set(np.unique(b["reward"])) == {-1.0, 0.0}
    np.testing.assert_array_equal(b["value_goal"][here, :2], b["obs"][here, :2])  # the state itself
    assert (b["value_goal"][:, 2:] == 0).all() and (b["actor_goal"][:, 2:] == 0).all()  # at rest
    states = ds.gather("next_obs", np.arange(len(ds)))[:, :2]
    episode = ds.episode_of(np.arange(len(ds)))
    for i in range(len(b["obs"])):  # every actor goal a later state of the transition's own episode
        row = int(np.flatnonzero((ds.gather("obs", np.arange(len(ds))) == b["obs"][i]).all(1))[0])
        hits = np.flatnonzero((states == b["actor_goal"][i, :2]).all(1))
        assert any(episode[h] == episode[row] and h >= row for h in hits)


def test_gcivl_needs_dataset_goals(tmp_path):
    ds = write_dataset(tmp_path / "ds", n_episodes=2, length=20)
    with pytest.raises(ConfigKeyError, match="goals must be dataset"):
        offline_config(ds, offline={"learner": "gcivl"}, goal={"goals": "eval_goal"})
    config = offline_config(ds, offline={"learner": "gcivl"})
    ignored = offline.PHASE.ignores(config)
    assert "goal.reward" in ignored and "iql" in ignored and "gcivl" not in ignored


def test_gcivl_learns_to_reach_goals_on_a_line_from_random_walks():
    """Random walks on a line, x in [-1, 1], a = the step: from any start the policy must step towards any goal
    (pairs the walks hold only by relabelling). Behaviour cloning would be the walk: mean action 0."""
    rng = np.random.default_rng(0)
    n_eps, length = 40, 50
    x = np.zeros((n_eps, length + 1))
    actions = rng.uniform(-1, 1, (n_eps, length))
    for t in range(length):
        x[:, t + 1] = np.clip(x[:, t] + 0.1 * actions[:, t], -1, 1)
    obs, nxt = x[:, :-1].reshape(-1, 1), x[:, 1:].reshape(-1, 1)
    acts = actions.reshape(-1, 1)
    state = gcivl.init(jax.random.PRNGKey(0), 2, 1, small(alpha=3.0, discount=0.95))
    ep = np.repeat(np.arange(n_eps), length)
    t_of = np.tile(np.arange(length), n_eps)
    for step in range(1500):
        idx = rng.integers(0, len(obs), 256)
        k = np.minimum(rng.geometric(0.05, 256), length - t_of[idx])
        future = nxt[ep[idx] * length + t_of[idx] + k - 1]
        kind = rng.choice(3, 256, p=[0.2, 0.5, 0.3])
        value_goal = np.where((kind == 0)[:, None], obs[idx], np.where((kind == 1)[:, None], future,
                                                                        obs[rng.integers(0, len(obs), 256)]))
        actor_goal = nxt[ep[idx] * length + t_of[idx] + rng.integers(0, length - t_of[idx])]
        success = (kind == 0).astype(np.float32)
        batch = {"obs": obs[idx].astype(np.float32), "next_obs": nxt[idx].astype(np.float32),
                 "action": acts[idx].astype(np.float32), "value_goal": value_goal.astype(np.float32),
                 "actor_goal": actor_goal.astype(np.float32), "reward": success - 1, "mask": 1 - success}
        state, _ = gcivl.update(state, batch)
    s = np.linspace(-0.8, 0.8, 9)
    test = np.array([[a, g] for a in s for g in s if abs(a - g) > 0.3], np.float32)
    action = np.asarray(gcivl.act(state, test))[:, 0]
    right = np.mean(np.sign(action) == np.sign(test[:, 1] - test[:, 0]))
    assert right > 0.9, right
