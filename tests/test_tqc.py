"""TQC: losses and targets against an independent numpy implementation; learning on Pendulum."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi.algorithms import replay, tqc
from gcpi.phases import online


def np_quantile_huber(quantiles, target, kappa=1.0, mask=None):
    """Reference: per critic c, mean over (b, m, kept k) of |tau_m - 1{d<0}| huber(d) / kappa; sum over c."""
    n_critics, batch, m = quantiles.shape
    mask = np.ones(target.shape, bool) if mask is None else np.asarray(mask, bool)
    tau = (np.arange(m) + 0.5) / m
    total = 0.0
    for c in range(n_critics):
        acc = 0.0
        for b in range(batch):
            d = target[b][mask[b]][None, :] - quantiles[c, b][:, None]  # (M, kept atoms of row b)
            h = np.where(np.abs(d) <= kappa, 0.5 * d**2, kappa * (np.abs(d) - 0.5 * kappa))
            acc += np.sum(np.abs(tau[:, None] - (d < 0)) * h / kappa)
        total += acc / (m * mask.sum())
    return total


LOSSES = [pytest.param(tqc.quantile_huber_loss, id="fast"), pytest.param(tqc.quantile_huber_loss_reference, id="reference")]


def random_mask(rng, batch, n_atoms):
    """A truncation-like mask with a different number of kept atoms per row (at least one)."""
    mask = rng.random((batch, n_atoms)) < rng.uniform(0.3, 0.9)
    mask[np.arange(batch), rng.integers(0, n_atoms, batch)] = True
    return mask


def np_truncated_target(next_q, reward, done, next_logp, alpha, gamma, drop):
    """Reference: pool all critics' atoms, sort, keep the smallest C*(M-drop), soft Bellman backup."""
    n_critics, batch, m = next_q.shape
    pooled = np.sort(np.transpose(next_q, (1, 0, 2)).reshape(batch, -1), axis=1)[:, : n_critics * (m - drop)]
    return reward[:, None] + gamma * (1 - done[:, None]) * (pooled - alpha * next_logp[:, None])


@pytest.mark.parametrize("loss_fn", LOSSES)
@pytest.mark.parametrize(("kappa", "masked"), [(1.0, False), (0.5, False), (1.0, True), (2.0, True)])
def test_quantile_huber_loss_and_gradient_match_numpy(loss_fn, kappa, masked):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, 6, 5)).astype(np.float32) * 2
    target = rng.normal(size=(6, 8)).astype(np.float32) * 2
    mask = random_mask(rng, 6, 8) if masked else np.ones((6, 8), bool)
    assert masked == (not mask.all())
    loss = loss_fn(jnp.asarray(q), jnp.asarray(target), jnp.asarray(mask), kappa)
    assert float(loss) == pytest.approx(np_quantile_huber(q, target, kappa, mask), rel=1e-5)
    # gradient against central finite differences of the numpy reference
    grad = np.asarray(jax.grad(loss_fn)(jnp.asarray(q), jnp.asarray(target), jnp.asarray(mask), kappa))
    eps = 1e-3
    for idx in [(0, 0, 0), (1, 3, 2), (2, 5, 4), (0, 2, 1)]:
        up, down = q.astype(np.float64), q.astype(np.float64)
        up[idx] += eps
        down[idx] -= eps
        fd = (np_quantile_huber(up, target, kappa, mask) - np_quantile_huber(down, target, kappa, mask)) / (2 * eps)
        assert grad[idx] == pytest.approx(fd, rel=1e-3, abs=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_fast_quantile_huber_loss_and_its_gradient_equal_the_autodiff_reference(seed):
    """Random shapes, kappas and truncation masks (top-k ones and ragged ones); the fast loss's hand-written
    VJP against ``jax.grad`` of the paper-notation reference, with and without the value computed."""
    rng = np.random.default_rng(100 + seed)
    n_critics, batch, m = int(rng.integers(1, 5)), int(rng.integers(1, 40)), int(rng.integers(1, 30))
    n_atoms = n_critics * m
    kappa = float(rng.choice([0.1, 0.5, 1.0, 3.0]))
    scale = float(rng.choice([0.2, 1.0, 5.0]))  # TD errors mostly inside, around, or outside kappa
    q = jnp.asarray(rng.normal(size=(n_critics, batch, m)) * scale, jnp.float32)
    target = jnp.asarray(rng.normal(size=(batch, n_atoms)) * scale, jnp.float32)
    if seed % 2:
        mask = jnp.asarray(random_mask(rng, batch, n_atoms))
    else:
        mask = tqc.truncation_mask(target, int(rng.integers(0, n_atoms)))
    reference, reference_grad = jax.value_and_grad(tqc.quantile_huber_loss_reference)(q, target, mask, kappa)
    value, grad = jax.value_and_grad(tqc.quantile_huber_loss)(q, target, mask, kappa)
    grad_only = jax.grad(tqc.quantile_huber_loss)(q, target, mask, kappa, False)
    assert float(value) == pytest.approx(float(reference), rel=1e-5)
    atol = 1e-6 * float(jnp.max(jnp.abs(reference_grad)))
    np.testing.assert_allclose(np.asarray(grad), np.asarray(reference_grad), rtol=1e-5, atol=atol)
    np.testing.assert_allclose(np.asarray(grad_only), np.asarray(reference_grad), rtol=1e-5, atol=atol)


def test_quantile_fractions_are_per_critic_midpoints():
    np.testing.assert_allclose(tqc.quantile_fractions(4), [0.125, 0.375, 0.625, 0.875])
    # Each critic's m-th atom is pulled to the tau_m quantile of the targets (not the pooled atoms'):
    # with one critic and a constant target, every atom's gradient has the same sign and size.
    q = jnp.zeros((2, 1, 4))
    g = jax.grad(tqc.quantile_huber_loss)(q, jnp.full((1, 3), 0.5), jnp.ones((1, 3), bool))
    np.testing.assert_allclose(np.asarray(g[0]), np.asarray(g[1]))
    np.testing.assert_allclose(np.asarray(g[0, 0]), -0.5 * np.asarray(tqc.quantile_fractions(4)) / 4, rtol=1e-6)


def test_truncated_target_matches_sorted_numpy():
    rng = np.random.default_rng(1)
    n_critics, batch, m, drop = 3, 16, 7, 2
    next_q = rng.normal(size=(n_critics, batch, m)).astype(np.float32)
    next_q[0, 0, :] = next_q[1, 0, 0]  # ties among the dropped atoms
    reward = rng.normal(size=batch).astype(np.float32)
    done = (rng.random(batch) < 0.3).astype(np.float32)
    next_logp = rng.normal(size=batch).astype(np.float32)
    target, keep = tqc.truncated_target(jnp.asarray(next_q), jnp.asarray(reward), jnp.asarray(done),
                                        jnp.asarray(next_logp), 0.2, 0.99, drop)
    target, keep = np.asarray(target), np.asarray(keep)
    assert keep.sum(axis=1).tolist() == [n_critics * (m - drop)] * batch
    expected = np_truncated_target(next_q, reward, done, next_logp, 0.2, 0.99, drop)
    kept = np.sort(np.where(keep, target, np.inf), axis=1)[:, : n_critics * (m - drop)]
    np.testing.assert_allclose(kept, np.sort(expected, axis=1), rtol=1e-5, atol=1e-6)
    # the masked loss equals the reference loss on the sorted, truncated target
    q = rng.normal(size=(n_critics, batch, m)).astype(np.float32)
    for loss_fn in (tqc.quantile_huber_loss, tqc.quantile_huber_loss_reference):
        loss = loss_fn(jnp.asarray(q), jnp.asarray(target), jnp.asarray(keep))
        assert float(loss) == pytest.approx(np_quantile_huber(q, expected), rel=1e-5)


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    mean, log_std = jnp.array([[0.3, -1.2]]), jnp.array([[-0.5, 0.4]])
    action, logp = tqc.squashed_sample(mean, log_std, jax.random.PRNGKey(0))
    a = np.asarray(action, np.float64)[0]
    u = np.arctanh(a)
    std = np.exp(np.asarray(log_std, np.float64)[0])
    gauss = -0.5 * ((u - np.asarray(mean)[0]) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    assert float(logp[0]) == pytest.approx(np.sum(gauss - np.log(1 - a**2)), rel=1e-4)


def train(state, buffer, n_updates, aux=None, aux_step=None, obs=None, deterministic=False):
    """``n_updates`` fused updates through the online loop's one dispatch, on copies (it donates its inputs);
    ``-> (state, aux, action, metrics)``."""
    state, aux, buffer = jax.tree.map(jnp.copy, (state, aux, buffer))
    obs = np.zeros((1, buffer.data["obs"].shape[1]), np.float32) if obs is None else obs
    state, aux, _, action, metrics, _ = online.train_and_act(
        state, aux, buffer, transitions=None, obs=obs, key=jax.random.PRNGKey(9), n_updates=n_updates,
        with_metrics=True, aux_step=aux_step, deterministic=deterministic)
    return state, aux, action, metrics


def test_update_changes_everything_and_train_matches_repeated_updates():
    cfg = tqc.TQCConfig(hidden=(32, 32), batch_size=16, n_critics=3)
    state = tqc.init(jax.random.PRNGKey(0), 4, 2, cfg)
    buf = replay.init(100, 4, 2)
    rng = np.random.default_rng(0)
    buf = replay.add(buf, {"obs": rng.normal(size=(50, 4)), "action": rng.uniform(-1, 1, (50, 2)),
                           "reward": rng.normal(size=50), "next_obs": rng.normal(size=(50, 4)),
                           "done": np.zeros(50)})
    assert int(buf.size) == 50 and int(buf.ptr) == 50
    one, _, _, metrics = train(state, buf, n_updates=1)
    for name in ("actor_params", "critic_params", "target_critic_params"):
        changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), getattr(state, name), getattr(one, name))
        assert all(jax.tree.leaves(changed)), name
    assert float(one.log_alpha) != float(state.log_alpha) and int(one.step) == 1
    assert set(metrics) >= {"critic_loss", "actor_loss", "alpha", "entropy"}
    # a loop of 3 updates in one dispatch equals 3 single updates
    looped, *_ = train(state, buf, n_updates=3)
    stepped = state
    for _ in range(3):
        stepped, *_ = train(stepped, buf, n_updates=1)
    for a, b in zip(jax.tree.leaves(looped.actor_params), jax.tree.leaves(stepped.actor_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # polyak: target = (1 - rho) target + rho online
    expected = jax.tree.map(lambda t, o: (1 - cfg.polyak) * t + cfg.polyak * o,
                            state.target_critic_params, one.critic_params)
    for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(one.target_critic_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)


def _relabel_with_next_obs_sum(aux, batch):
    """An auxiliary learner: reward := sum of next_obs (a function of the batch), count the batches seen."""
    count, total = aux
    batch = {**batch, "reward": jnp.sum(batch["next_obs"], axis=1)}
    return (count + 1, total + jnp.sum(batch["reward"])), batch, {"aux_reward": jnp.mean(batch["reward"])}


def test_an_auxiliary_learner_rewrites_every_sampled_batch_and_rides_the_update_loop():
    cfg = tqc.TQCConfig(hidden=(32, 32), batch_size=16)
    state = tqc.init(jax.random.PRNGKey(3), 4, 2, cfg)
    rng = np.random.default_rng(3)
    data = {"obs": rng.normal(size=(40, 4)), "action": rng.uniform(-1, 1, (40, 2)), "reward": rng.normal(size=40),
            "next_obs": rng.normal(size=(40, 4)), "done": np.zeros(40)}
    stored = replay.add(replay.init(64, 4, 2), data)
    relabelled = replay.add(replay.init(64, 4, 2), {**data, "reward": data["next_obs"].sum(axis=1)})
    aux0 = (jnp.zeros((), jnp.int32), jnp.zeros(()))
    obs = jnp.asarray(rng.normal(size=(2, 4)), jnp.float32)
    with_aux, (count, total), action, metrics = train(state, stored, 3, aux0, _relabel_with_next_obs_sum, obs,
                                                      deterministic=True)
    plain, *_ = train(state, relabelled, n_updates=3)
    # the same keys sample the same rows: training on rewritten batches = training on rewritten data
    for a, b in zip(jax.tree.leaves(with_aux), jax.tree.leaves(plain), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert int(count) == 3 and "aux_reward" in metrics and "critic_loss" in metrics
    # the aux total is the sum of the rewards of the three sampled batches, recomputed by hand
    key, expected = state.key, 0.0
    for _ in range(3):
        key, k_batch = jax.random.split(key)
        rows = np.asarray(replay.sample(stored, k_batch, 16)["next_obs"])
        expected += rows.sum()
        key = jax.random.split(key, 3)[0]  # the update's own split of the state key
    np.testing.assert_allclose(float(total), expected, rtol=1e-5)
    # the same dispatch then acts with the updated policy
    np.testing.assert_allclose(np.asarray(action), np.asarray(tqc.act(plain, obs, jax.random.PRNGKey(9), True)),
                               rtol=1e-5, atol=1e-6)


def test_metrics_on_demand_do_not_change_the_update():
    cfg = tqc.TQCConfig(hidden=(16,), batch_size=8)
    state = tqc.init(jax.random.PRNGKey(2), 3, 1, cfg)
    rng = np.random.default_rng(1)
    batch = {"obs": rng.normal(size=(8, 3)), "action": rng.uniform(-1, 1, (8, 1)), "reward": rng.normal(size=8),
             "next_obs": rng.normal(size=(8, 3)), "done": np.zeros(8)}
    batch = {k: jnp.asarray(v, jnp.float32) for k, v in batch.items()}
    with_value, m1 = tqc.update(state, batch, True)
    without, m0 = tqc.update(state, batch, False)
    for a, b in zip(jax.tree.leaves(with_value), jax.tree.leaves(without)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert all(float(v) == 0.0 for v in m0.values()), m0  # metrics cost reductions: only on demand
    assert float(m1["critic_loss"]) > 0.0 and float(m1["alpha"]) == 1.0 and float(m1["entropy"]) != 0.0
    # the reported actor loss is the one the gradient came from: recomputed here from its parts
    actor, critic = tqc.nets(cfg, 1)
    noise = jax.random.normal(jax.random.split(state.key)[1], (2, 8, 1))[1]
    mean, log_std = actor.apply({"params": state.actor_params}, batch["obs"])
    action, log_prob = tqc.squash(mean, log_std, noise)
    q = critic.apply({"params": state.critic_params}, batch["obs"], action)
    expected = np.mean(np.asarray(log_prob) - np.asarray(q).mean(axis=(0, 2)))  # alpha = 1 at init
    np.testing.assert_allclose(float(m1["actor_loss"]), expected, rtol=1e-5)
    np.testing.assert_allclose(float(m1["entropy"]), -np.asarray(log_prob).mean(), rtol=1e-5)


def test_a_decaying_step_size_falls_linearly_to_its_final_share_then_holds():
    """Adam's step on a constant gradient is the step size itself (m_hat / sqrt(v_hat) = 1): lr * (1 - 0.9 k / 10)."""
    cfg = tqc.TQCConfig(learning_rate=1e-3, lr_final=0.1, decay_updates=10)
    opt = tqc._optimiser(cfg)
    params = {"w": jnp.zeros(3)}
    opt_state = opt.init(params)
    for k in range(14):
        updates, opt_state = opt.update({"w": jnp.ones(3)}, opt_state, params)
        expected = 1e-3 * (1.0 - 0.9 * min(k, 10) / 10)
        np.testing.assert_allclose(-np.asarray(updates["w"]), expected, rtol=1e-4)
    constant = tqc._optimiser(tqc.TQCConfig(learning_rate=1e-3))
    updates, _ = constant.update({"w": jnp.ones(3)}, constant.init(params), params)
    np.testing.assert_allclose(-np.asarray(updates["w"]), 1e-3, rtol=1e-4)
    with pytest.raises(ValueError, match="decay_updates"):  # a decay needs its horizon
        tqc.init(jax.random.PRNGKey(0), 4, 2, tqc.TQCConfig(lr_final=0.5))


def test_a_step_size_decayed_to_zero_freezes_the_learner_after_its_horizon():
    cfg = tqc.TQCConfig(hidden=(16,), batch_size=16, lr_final=0.0, decay_updates=3)
    state = tqc.init(jax.random.PRNGKey(0), 4, 2, cfg)
    rng = np.random.default_rng(0)
    buf = replay.add(replay.init(64, 4, 2), {
        "obs": rng.normal(size=(50, 4)), "action": rng.uniform(-1, 1, (50, 2)), "reward": rng.normal(size=50),
        "next_obs": rng.normal(size=(50, 4)), "done": np.zeros(50)})
    at_horizon, *_ = train(state, buf, n_updates=3)
    later, *_ = train(at_horizon, buf, n_updates=4)
    for name in ("actor_params", "critic_params", "log_alpha"):
        moved = jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.any(a != b)), getattr(state, name),
                                             getattr(at_horizon, name)))
        assert all(moved), name  # the first three updates learn
        for a, b in zip(jax.tree.leaves(getattr(at_horizon, name)), jax.tree.leaves(getattr(later, name))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-9)  # step 0 from the 4th on
    assert int(later.step) == 7


def test_the_online_phases_fill_the_decay_horizon_with_the_runs_update_count():
    config = online.OnlineConfig(total_steps=300, learning_starts=99, utd=0.5)
    assert config.n_updates == 100
    assert tqc.with_decay_horizon(tqc.TQCConfig(lr_final=0.2), config.n_updates).decay_updates == 100
    assert tqc.with_decay_horizon(tqc.TQCConfig(lr_final=0.2, decay_updates=7), 100).decay_updates == 7
    assert tqc.with_decay_horizon(tqc.TQCConfig(), 100).decay_updates == 0  # constant: nothing to fill


def test_replay_ring_wraps_and_keeps_insertion_order():
    buf = replay.init(4, 1, 1)
    for i in range(6):
        buf = replay.add(buf, {"obs": [[i]], "action": [[0]], "reward": [float(i)], "next_obs": [[i]], "done": [0]})
    assert int(buf.size) == 4
    np.testing.assert_array_equal(np.asarray(replay.valid(buf)["reward"]), [2, 3, 4, 5])
    batch = replay.sample(buf, jax.random.PRNGKey(0), 64)
    assert set(np.asarray(batch["reward"]).tolist()) <= {2.0, 3.0, 4.0, 5.0}


def test_tqc_learns_pendulum_within_15k_steps():
    """Seeded: evaluations every 2500 steps; the run stops at the first mean return >= -300."""
    envs = online.make_vector_env([lambda: gym.make("Pendulum-v1")])
    eval_env = gym.make("Pendulum-v1")
    agent = tqc.init(jax.random.PRNGKey(0), 3, 1, tqc.TQCConfig())
    config = online.OnlineConfig(total_steps=15_000, learning_starts=1_000, buffer_size=15_000,
                                 report_every=2_500)
    hooks = online.Hooks(
        evaluate=lambda a, step: online.evaluate_returns(eval_env, a, episodes=5, seed=10_000),
        should_stop=lambda m: m.get("eval/return_mean", -np.inf) >= -300,
    )
    result = online.run_online(envs, agent, config, hooks, eval_every=2_500, seed=0)
    assert result.step <= 15_000
    assert result.metrics["eval/return_mean"] >= -300, result.metrics
