"""HILP's expectile temporal distance: the loss against numpy, the hindsight-goal sampler on a real
dataset, and learning the steps-to-goal order of a U-shaped corridor."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import spearmanr

from gcpi.algorithms.representation import expectile as ex
from gcpi.data.store import Dataset, DatasetWriter

SMALL = ex.ExpectileConfig(hidden=(16, 16), latent_dim=4, batch_size=32)


# -- the loss -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("tau", [0.1, 0.5, 0.7, 0.95])
def test_expectile_loss_is_the_asymmetric_square(tau: float) -> None:
    adv = np.array([-2.0, -1e-3, 0.0, 1e-3, 3.0])
    diff = np.array([0.5, -1.5, 2.0, -0.25, 1.0])
    expected = np.array([(1 - tau) * 0.25, (1 - tau) * 2.25, tau * 4.0, tau * 0.0625, tau * 1.0])
    np.testing.assert_allclose(ex.expectile_loss(jnp.array(adv), jnp.array(diff), tau), expected, rtol=1e-6)


def _np_mlp(params: dict, i: int, x: np.ndarray) -> np.ndarray:
    """Network ``i`` of the stacked ensemble, by hand: ReLU layers, then a linear head."""
    names = sorted(params, key=lambda n: int(n.split("_")[1]))
    for j, name in enumerate(names):
        x = x @ np.asarray(params[name]["kernel"][i]) + np.asarray(params[name]["bias"][i])
        if j < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x


def _np_value_loss(state: ex.ExpectileState, batch: dict, tau: float, gamma: float) -> float:
    """HILP's double-V expectile loss, written independently in numpy."""
    mean, std = np.asarray(state.obs_mean), np.asarray(state.obs_std)

    def v(params: dict, i: int, s: np.ndarray, g: np.ndarray) -> np.ndarray:
        a, b = _np_mlp(params, i, (s - mean) / std), _np_mlp(params, i, (g - mean) / std)
        return -np.sqrt(np.maximum(((a - b) ** 2).sum(-1), 1e-6))

    s, s2, g = (np.asarray(batch[k], np.float64) for k in ("obs", "next_obs", "goal"))
    done = np.asarray(batch["reached"], np.float64)
    r, m = done - 1.0, 1.0 - done
    nv = [v(state.target_params, i, s2, g) for i in range(2)]
    vt = [v(state.target_params, i, s, g) for i in range(2)]
    adv = r + gamma * m * np.minimum(nv[0], nv[1]) - (vt[0] + vt[1]) / 2
    total = 0.0
    for i in range(2):
        diff = r + gamma * m * nv[i] - v(state.params, i, s, g)
        total += np.mean(np.where(adv >= 0, tau, 1 - tau) * diff**2)
    return total


@pytest.mark.parametrize("tau,gamma", [(0.95, 0.99), (0.7, 0.9), (0.3, 0.5)])
def test_value_loss_equals_numpy(tau: float, gamma: float) -> None:
    rng = np.random.default_rng(0)
    cfg = dataclasses.replace(SMALL, expectile=tau, discount=gamma)
    state = ex.init(jax.random.PRNGKey(1), 3, cfg, obs_mean=np.array([1.0, -1.0, 0.5]), obs_std=np.array([2.0, 1.0, 0.5]))
    noisy = jax.tree_util.tree_map(lambda p: p + 0.1 * jax.random.normal(jax.random.PRNGKey(2), p.shape), state.params)
    state = state.replace(target_params=noisy)  # targets differ from the online networks
    batch = {k: rng.normal(size=(64, 3)).astype(np.float32) for k in ("obs", "next_obs", "goal")}
    batch["reached"] = rng.random(64) < 0.3
    batch["goal"][batch["reached"]] = batch["obs"][batch["reached"]]
    loss, metrics = jax.jit(ex.value_loss)(state, state.params, {k: jnp.asarray(v) for k, v in batch.items()})
    expected = _np_value_loss(state, batch, tau, gamma)
    np.testing.assert_allclose(float(loss), expected, rtol=2e-5)
    assert 0.0 < float(metrics["accept_prob"]) < 1.0  # both branches of the expectile were taken


def test_update_is_adam_on_the_loss_then_polyak_of_the_pre_step_params() -> None:
    rng = np.random.default_rng(1)
    state = ex.init(jax.random.PRNGKey(0), 3, SMALL)
    state = state.replace(target_params=jax.tree_util.tree_map(lambda p: p * 0.5, state.params))
    batch = {k: jnp.asarray(rng.normal(size=(32, 3)), jnp.float32) for k in ("obs", "next_obs", "goal")}
    batch["reached"] = jnp.zeros(32, bool)
    new, _ = ex.update(state, batch)
    tau = SMALL.polyak
    for p, t, nt in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(state.target_params),
                        jax.tree_util.tree_leaves(new.target_params), strict=True):
        np.testing.assert_allclose(nt, tau * p + (1 - tau) * t, rtol=1e-6, atol=1e-7)
    assert int(new.step) == 1
    loss = jax.jit(ex.value_loss)
    before = float(loss(state, state.params, batch)[0])
    for _ in range(20):
        state, _ = ex.update(state, batch)
    assert float(loss(state, state.params, batch)[0]) < before


def test_update_many_is_k_updates_and_seeds_vmap() -> None:
    rng = np.random.default_rng(2)
    batches = {k: jnp.asarray(rng.normal(size=(3, 32, 3)), jnp.float32) for k in ("obs", "next_obs", "goal")}
    batches["reached"] = jnp.asarray(rng.random((3, 32)) < 0.2)
    state = ex.init(jax.random.PRNGKey(0), 3, SMALL)
    one = state
    for i in range(3):
        one, _ = ex.update(one, {k: v[i] for k, v in batches.items()})
    many, metrics = ex.update_many(state, batches)
    for a, b in zip(jax.tree_util.tree_leaves(one.params), jax.tree_util.tree_leaves(many.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert int(many.step) == 3 and metrics["expectile_loss"].shape == ()
    # two seeds in one vmap give what two separate runs give
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    states = jax.vmap(lambda k: ex.init(k, 3, SMALL))(keys)
    batch = {k: v[0] for k, v in batches.items()}
    vmapped, _ = jax.vmap(ex.update, in_axes=(0, None))(states, batch)
    for s in range(2):
        alone, _ = ex.update(ex.init(keys[s], 3, SMALL), batch)
        for a, b in zip(jax.tree_util.tree_leaves(alone.params), jax.tree_util.tree_leaves(vmapped.params), strict=True):
            np.testing.assert_allclose(a, b[s], rtol=1e-5, atol=1e-6)


def test_config_checks_the_goal_mixture() -> None:
    with pytest.raises(ValueError, match="must be 1"):
        ex.ExpectileConfig(p_trajgoal=0.5, p_randomgoal=0.4, p_currgoal=0.0)


# -- the sampler on a real dataset ---------------------------------------------------------------------


def _write(root, episodes: list[np.ndarray]) -> Dataset:
    """A dataset of state sequences ``(L + 1, D)`` (one episode each), written by the project's writer."""
    with DatasetWriter(root, episodes[0].shape[1], 1, shard_size=97) as w:
        for states in episodes:
            n = len(states) - 1
            w.add_episode({"obs": states[:-1].astype(np.float32), "next_obs": states[1:].astype(np.float32),
                           "action": np.zeros((n, 1), np.float32)})
    return Dataset(root)


def test_sampler_draws_hindsight_goals_from_the_episode_future(tmp_path) -> None:
    rng = np.random.default_rng(0)
    lengths = rng.integers(1, 200, size=40)
    ds = _write(tmp_path / "d", [np.stack([np.full(n + 1, e), np.arange(n + 1)], 1) for e, n in enumerate(lengths)])
    cfg = dataclasses.replace(SMALL, p_trajgoal=0.5, p_randomgoal=0.3, p_currgoal=0.2, discount=0.9)
    b = ex.sample_batch(ds, np.random.default_rng(1), 20_000, cfg)
    episode, step = b["obs"][:, 0], b["obs"][:, 1]
    np.testing.assert_array_equal(b["next_obs"], b["obs"] + [0, 1])
    same = b["goal"][:, 0] == episode
    ahead = b["goal"][:, 1] - step
    future = same & (ahead >= 1)
    assert np.all(b["goal"][same, 1] <= lengths[episode[same].astype(int)])  # at most the episode's final state
    np.testing.assert_array_equal(b["reached"], np.all(b["goal"] == b["obs"], axis=1))
    assert abs(future.mean() - 0.5) < 0.02 and abs(b["reached"].mean() - 0.2) < 0.02
    share = lengths / lengths.sum()  # a random goal lands in another episode with probability 1 - share_e
    assert abs((~same).mean() - 0.3 * (1 - np.sum(share**2))) < 0.02
    # episode goals only: within the episode, k >= 1 ahead; geometric k has mean 1 / (1 - 0.9) = 10
    # where the episode is long enough not to clip it
    only = dataclasses.replace(cfg, p_trajgoal=1.0, p_randomgoal=0.0, p_currgoal=0.0)
    t = ex.sample_batch(ds, np.random.default_rng(3), 20_000, only)
    ahead, room = t["goal"][:, 1] - t["obs"][:, 1], lengths[t["obs"][:, 0].astype(int)] - t["obs"][:, 1]
    assert np.all(t["goal"][:, 0] == t["obs"][:, 0]) and np.all((ahead >= 1) & (ahead <= room))
    assert not t["reached"].any()
    unclipped = room >= 80  # P(k > 80) = 0.9^80 < 3e-4
    assert unclipped.sum() > 5000 and abs(ahead[unclipped].mean() - 10.0) < 0.4
    again = ex.sample_batch(ds, np.random.default_rng(1), 20_000, cfg)
    assert all(np.array_equal(b[k], again[k]) for k in b)
    uniform = ex.sample_batch(ds, np.random.default_rng(2), 20_000, dataclasses.replace(cfg, geometric_goals=False))
    last = uniform["goal"][:, 1] == lengths[uniform["obs"][:, 0].astype(int)]
    assert last.any()  # the final state of an episode is a goal too
    rows = np.arange(10)
    np.testing.assert_array_equal(ex.sample_batch(ds, rng, 0, cfg, index=rows)["obs"], ds.gather("obs", rows))


# -- learning --------------------------------------------------------------------------------------------

# A U-shaped corridor (left arm down, bottom, right arm up) around a wall: cell i is i steps from cell 0.
CORRIDOR = np.array([(0, y) for y in range(6, -1, -1)] + [(x, 0) for x in range(1, 5)] + [(4, y) for y in range(1, 7)],
                    np.float32)


def test_learned_distance_orders_a_corridor_by_steps_to_goal(tmp_path) -> None:
    rng = np.random.default_rng(0)
    n = len(CORRIDOR)
    episodes = []
    for _ in range(300):  # random walks along the corridor
        moves = rng.choice([-1, 1], size=40)
        pos = np.clip(rng.integers(0, n) + np.concatenate([[0], np.cumsum(moves)]), 0, n - 1)
        episodes.append(CORRIDOR[pos])
    ds = _write(tmp_path / "d", episodes)
    cfg = ex.ExpectileConfig(hidden=(64, 64), latent_dim=8, discount=0.97, learning_rate=1e-3, batch_size=256)
    obs = ds.gather("obs", np.arange(len(ds)))
    state = ex.init(jax.random.PRNGKey(0), 2, cfg, obs.mean(0), obs.std(0))
    sampler = np.random.default_rng(1)
    k = 100
    for _ in range(30):  # 3000 updates, 100 per dispatch
        flat = ex.sample_batch(ds, sampler, k * cfg.batch_size, cfg)
        state, metrics = ex.update_many(state, {key: v.reshape(k, cfg.batch_size, *v.shape[1:]) for key, v in flat.items()})
    steps = np.arange(n)
    scores = {}
    for goal in (0, n - 1, 8):
        d = np.asarray(ex.distance(state, jnp.asarray(CORRIDOR), jnp.asarray(np.repeat(CORRIDOR[goal:goal + 1], n, 0))))
        scores[goal] = spearmanr(d, np.abs(steps - goal)).statistic
    raw = spearmanr(np.linalg.norm(CORRIDOR - CORRIDOR[0], axis=1), steps).statistic
    assert raw < 0.6  # x, y alone do not see the wall
    assert min(scores.values()) >= 0.9, (scores, metrics)
    # and the scale is the discounted step count -V* = (1 - gamma^k) / (1 - gamma) (measured: within 10%)
    d0 = np.asarray(ex.distance(state, jnp.asarray(CORRIDOR), jnp.asarray(np.repeat(CORRIDOR[:1], n, 0))))
    optimal = (1 - cfg.discount**steps) / (1 - cfg.discount)
    np.testing.assert_allclose(d0[1:], optimal[1:], rtol=0.2)
    z = np.asarray(ex.encode(state, jnp.asarray(CORRIDOR)))
    assert z.shape == (n, cfg.latent_dim)
    exported = ex.encoder_state_dict(state)  # phi_1 with its input statistics, as the encoder stores f
    x = (CORRIDOR - exported["mean"]) / exported["std"]
    by_hand = _np_mlp(jax.tree_util.tree_map(lambda p: p[None], exported["net"]), 0, x)
    np.testing.assert_allclose(by_hand, z, rtol=1e-4, atol=1e-5)
    assert not exported["tanh"]
