"""CQL(H) on TQC: the penalty against numpy, alpha = 0 is TQC bit for bit, where the gradient goes, and
conservative values on a tiny offline bandit."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi.algorithms import tqc
from gcpi.algorithms.offline import cql

SMALL = tqc.TQCConfig(hidden=(32, 32), batch_size=16, n_critics=2, n_quantiles=5, drop_per_critic=1)


def np_logsumexp(x, axis):
    top = np.max(x, axis=axis, keepdims=True)
    return np.squeeze(top, axis) + np.log(np.sum(np.exp(x - top), axis=axis))


def np_cql_gaps(q_random, q_policy, q_next, logp_policy, logp_next, q_data, act_dim, temperature):
    """Reference, one critic and one state at a time: T logsumexp over the 3N importance-weighted values."""
    n_critics, batch, _ = q_random.shape
    gaps = np.zeros(n_critics)
    for c in range(n_critics):
        for b in range(batch):
            weighted = np.concatenate([q_random[c, b] - act_dim * np.log(0.5), q_policy[c, b] - logp_policy[b],
                                       q_next[c, b] - logp_next[b]])
            gaps[c] += temperature * np_logsumexp(weighted / temperature, 0) - q_data[c, b]
    return gaps / batch


def np_squashed_log_prob(action, mean, log_std):
    """log pi(a) of a tanh-squashed Gaussian by the change of variables, in float64 (not ``tqc.squash``)."""
    a, mean, std = (np.asarray(x, np.float64) for x in (action, mean, np.exp(log_std)))
    u = np.arctanh(a)
    gauss = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    return np.sum(gauss - np.log1p(-(a**2)), axis=-1)


def make_batch(rng, batch, obs_dim, act_dim):
    data = {"obs": rng.normal(size=(batch, obs_dim)), "action": rng.uniform(-1, 1, (batch, act_dim)),
            "reward": rng.normal(size=batch), "next_obs": rng.normal(size=(batch, obs_dim)),
            "done": (rng.random(batch) < 0.2)}
    return {k: jnp.asarray(v, jnp.float32) for k, v in data.items()}


@pytest.mark.parametrize(("temperature", "act_dim"), [(1.0, 2), (0.3, 3), (4.0, 1)])
def test_the_gap_is_the_importance_sampled_logsumexp_minus_the_data_value(temperature, act_dim):
    rng = np.random.default_rng(0)
    n_critics, batch, n = 3, 7, 4
    q_random, q_policy, q_next = (rng.normal(size=(n_critics, batch, n)) * 3 for _ in range(3))
    logp_policy, logp_next = rng.normal(size=(batch, n)) * 2, rng.normal(size=(batch, n)) * 2
    q_data = rng.normal(size=(n_critics, batch))
    args = [jnp.asarray(x, jnp.float32) for x in (q_random, q_policy, q_next, logp_policy, logp_next, q_data)]
    gaps = cql.cql_gaps(*args, act_dim, temperature)
    expected = np_cql_gaps(q_random, q_policy, q_next, logp_policy, logp_next, q_data, act_dim, temperature)
    assert gaps.shape == (n_critics,)
    np.testing.assert_allclose(np.asarray(gaps), expected, rtol=1e-5)


def test_the_penalty_values_the_sampled_actions_at_s_with_their_own_log_probs():
    """The hook's pieces recomputed independently: each proposal's actions valued at s one critic call at a
    time, the policy samples' log-probs from the change of variables under pi(.|s) and pi(.|s')."""
    obs_dim, act_dim, n, batch_size = 3, 2, 5, 16
    state = cql.init(jax.random.PRNGKey(1), obs_dim, act_dim, SMALL, cql.CQLConfig(alpha=2.0, n_actions=n))
    agent = state.tqc
    batch = make_batch(np.random.default_rng(1), batch_size, obs_dim, act_dim)
    actor, critic = tqc.nets(SMALL, act_dim)
    key = tqc.penalty_key(agent.key)

    @jax.jit  # eager flax is slow: one program for everything the hook computes
    def hook():
        quantiles = critic.apply({"params": agent.critic_params}, batch["obs"], batch["action"])
        sampled = cql.sampled_q(critic, agent.critic_params, actor, agent.actor_params, batch["obs"],
                                batch["next_obs"], key, n)
        penalty = cql.ConservativePenalty(state.config)(critic, agent.critic_params, quantiles, actor,
                                                        agent.actor_params, batch, key)
        policies = [actor.apply({"params": agent.actor_params}, obs) for obs in (batch["obs"], batch["next_obs"])]
        return quantiles, sampled, penalty, policies

    q_at = jax.jit(lambda a: jnp.mean(critic.apply({"params": agent.critic_params}, batch["obs"], a), axis=-1))
    quantiles, (q_random, q_policy, q_next, logp, logp_next), (penalty, metrics), policies = hook()
    assert q_random.shape == (2, batch_size, n) and logp.shape == (batch_size, n)
    # the actions themselves, drawn as the penalty draws them
    k_uniform, k_noise = jax.random.split(key)
    uniform = jax.random.uniform(k_uniform, (batch_size, n, act_dim), minval=-1.0, maxval=1.0)
    noise = np.asarray(jax.random.normal(k_noise, (2, batch_size, n, act_dim)), np.float64)
    assert np.all(np.abs(np.asarray(uniform)) <= 1.0)
    for i in range(n):
        np.testing.assert_allclose(np.asarray(q_random)[:, :, i], np.asarray(q_at(uniform[:, i])), rtol=1e-5, atol=1e-6)
    for which, (got_q, got_logp) in enumerate([(q_policy, logp), (q_next, logp_next)]):  # pi(s), pi(s')
        mean, log_std = (np.asarray(x, np.float64)[:, None] for x in policies[which])
        actions = np.tanh(mean + np.exp(log_std) * noise[which])  # (B, N, A), float64
        np.testing.assert_allclose(np.asarray(got_logp), np_squashed_log_prob(actions, mean, log_std),
                                   rtol=1e-4, atol=1e-4)
        for i in range(n):  # valued at s, whichever state the action came from
            q = q_at(jnp.asarray(actions[:, i], jnp.float32))
            np.testing.assert_allclose(np.asarray(got_q)[:, :, i], np.asarray(q), rtol=1e-5, atol=1e-6)
    # the hook's penalty and metrics from these pieces: alpha * the gaps summed over critics
    q_data = np.asarray(quantiles, np.float64).mean(axis=-1)
    gaps = np_cql_gaps(*(np.asarray(x, np.float64) for x in (q_random, q_policy, q_next, logp, logp_next)), q_data,
                       act_dim, 1.0)
    np.testing.assert_allclose(float(penalty), 2.0 * gaps.sum(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["cql_penalty"]), 2.0 * gaps.sum(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["cql_gap"]), gaps.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["q_data_mean"]), q_data.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["q_random_mean"]), np.asarray(q_random).mean(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["q_policy_mean"]), np.asarray(q_policy).mean(), rtol=1e-5)


def tree_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_alpha_zero_is_tqc_bit_for_bit():
    rng = np.random.default_rng(2)
    batches = [make_batch(rng, 16, 4, 2) for _ in range(3)]
    plain = tqc.init(jax.random.PRNGKey(3), 4, 2, SMALL)
    offline = cql.init(jax.random.PRNGKey(3), 4, 2, SMALL, cql.CQLConfig(alpha=0.0))
    for batch in batches:
        plain, plain_metrics = tqc.update(plain, batch)
        offline, metrics = cql.update(offline, batch, True)  # explicit, so the False below shares its compile
    assert tree_equal(plain, offline.tqc) and int(offline.tqc.step) == 3
    assert all(np.array_equal(np.asarray(plain_metrics[k]), np.asarray(metrics[k])) for k in plain_metrics)
    # the diagnostics are there at alpha = 0 (and the penalty, which is not in the loss, is 0)
    assert float(metrics["cql_penalty"]) == 0.0
    assert float(metrics["cql_gap"]) != 0.0 and float(metrics["q_random_mean"]) != 0.0
    np.testing.assert_allclose(float(metrics["q_data_mean"]), float(metrics["q_mean"]), rtol=1e-5)
    # metrics on demand only
    _, quiet = cql.update(offline, batches[0], False)
    assert all(float(v) == 0.0 for v in quiet.values())


def lse_gap(critic, critic_params, actor, actor_params, batch, key, n, act_dim):
    """Q(s, a_data) - LSE on fixed samples (the actor's and the key's), averaged over critics."""
    q_random, q_policy, q_next, logp, logp_next = cql.sampled_q(
        critic, critic_params, actor, actor_params, batch["obs"], batch["next_obs"], key, n)
    q_data = jnp.mean(critic.apply({"params": critic_params}, batch["obs"], batch["action"]), axis=-1)
    return -float(jnp.mean(cql.cql_gaps(q_random, q_policy, q_next, logp, logp_next, q_data, act_dim, 1.0)))


def test_the_penalty_lowers_sampled_actions_values_and_leaves_the_actor_alone():
    obs_dim, act_dim, n = 4, 2, 4
    batch = make_batch(np.random.default_rng(4), 16, obs_dim, act_dim)
    state = cql.init(jax.random.PRNGKey(5), obs_dim, act_dim, SMALL, cql.CQLConfig(alpha=100.0, n_actions=n))
    after, metrics = cql.update(state, batch)
    plain, _ = tqc.update(state.tqc, batch)
    actor, critic = tqc.nets(SMALL, act_dim)
    gap = partial(lse_gap, critic, actor=actor, actor_params=state.tqc.actor_params, batch=batch,
                  key=tqc.penalty_key(state.tqc.key), n=n, act_dim=act_dim)
    before = gap(state.tqc.critic_params)
    assert gap(after.tqc.critic_params) > before + 1e-3  # Q(s, a_data) - LSE grows ...
    assert gap(after.tqc.critic_params) > gap(plain.critic_params) + 1e-3  # ... by more than TQC's step moves it
    np.testing.assert_allclose(-float(metrics["cql_gap"]), before, rtol=1e-5)  # the metric is the pre-step gap
    # the actor and the temperature take TQC's step exactly: the penalty trains the critics only
    assert tree_equal((after.tqc.actor_params, after.tqc.actor_opt, after.tqc.log_alpha),
                      (plain.actor_params, plain.actor_opt, plain.log_alpha))
    # ... and leaves TQC's key chain alone: its own draws are the same with or without a penalty
    assert np.array_equal(np.asarray(after.tqc.key), np.asarray(plain.key))


def bandit(rng, size):
    """One state, one action dimension; the dataset's actions lie in [0.3, 0.5]; reward = the action (done)."""
    action = rng.uniform(0.3, 0.5, (size, 1))
    obs = np.zeros((size, 1))
    return {"obs": obs, "action": action, "reward": action[:, 0], "next_obs": obs, "done": np.ones(size)}


@partial(jax.jit, static_argnames="n_updates")
def train_offline(state, data, key, n_updates):
    def body(_, carry):
        state, key = carry
        key, k_rows = jax.random.split(key)
        rows = jax.random.randint(k_rows, (state.tqc.config.batch_size,), 0, data["obs"].shape[0])
        state, _ = cql._update(state, jax.tree.map(lambda x: x[rows], data), False)
        return state, key

    return jax.lax.fori_loop(0, n_updates, body, (state, key))[0]


def q_curve(state, actions):
    """Q(s, a) (mean over critics and atoms) at the bandit's one state, for each action in ``actions``."""
    _, critic = tqc.nets(state.tqc.config, 1)
    a = jnp.asarray(actions, jnp.float32)[:, None]
    return np.asarray(critic.apply({"params": state.tqc.critic_params}, jnp.zeros((len(actions), 1)), a)).mean(
        axis=(0, 2))


def test_cql_values_out_of_distribution_actions_below_the_datasets_on_an_offline_bandit():
    """Offline TQC extrapolates Q = a past the data (its best action is one it never saw); CQL's Q drops
    off outside the data's actions (and bends inside them: CQL(H) shapes Q towards the data's density)."""
    data = {k: jnp.asarray(v, jnp.float32) for k, v in bandit(np.random.default_rng(6), 512).items()}
    cfg = tqc.TQCConfig(hidden=(32, 32), batch_size=32, n_critics=2, n_quantiles=5, drop_per_critic=0,
                        learning_rate=1e-3)
    inside = np.linspace(0.3, 0.5, 9)
    outside = np.concatenate([np.linspace(-1.0, -0.2, 9), np.linspace(0.8, 1.0, 5)])
    margins = {}
    for alpha in (0.0, 5.0):
        state = cql.init(jax.random.PRNGKey(7), 1, 1, cfg, cql.CQLConfig(alpha=alpha))
        state = train_offline(state, data, jax.random.PRNGKey(8), 300)
        q_in, q_out = q_curve(state, inside), q_curve(state, outside)
        if alpha == 0.0:
            np.testing.assert_allclose(q_in, inside, atol=0.1)  # it learned: Q = r = a on the data
        margins[alpha] = float(q_in.mean() - q_out.max())
    assert margins[5.0] > 2.0, margins  # CQL: every OOD action valued well below the dataset's
    assert margins[5.0] > margins[0.0] + 2.0, margins  # (offline TQC here: about -0.45, Q(1) > Q(data))
