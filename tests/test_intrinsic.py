"""Intrinsic rewards (RND, NovelD, E3B) and their statistics against independent numpy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_mlp

from gcpi.algorithms.intrinsic import combined_reward, e3b, normalizer, noveld, rnd

EPS_COUNT = normalizer.INITIAL_COUNT


def np_stream_moments(x):
    """Mean and variance of the rows of ``x`` pooled with the (mean 0, var 1, weight 1e-4) pseudo-sample."""
    x = np.asarray(x, np.float64)
    n = x.shape[0]
    m, v = x.mean(axis=0), x.var(axis=0)
    total = n + EPS_COUNT
    mean = n * m / total
    var = (EPS_COUNT * 1.0 + n * v + m**2 * EPS_COUNT * n / total) / total
    return mean, var


# -- normalizer ---------------------------------------------------------------------------------


def test_running_mean_std_matches_numpy_on_a_stream():
    rng = np.random.default_rng(0)
    loc, scale = np.array([1.0, -2.0, 5.0]), np.array([0.5, 2.0, 3.0])
    sizes = [1, 7, 32] * 8  # few distinct shapes: each one is a compile
    batches = [(loc + scale * rng.normal(size=(size, 3))).astype(np.float32) for size in sizes]
    stats = normalizer.init((3,))
    for b in batches:
        stats = normalizer.update(stats, jnp.asarray(b))
    data = np.concatenate(batches)
    mean, var = np_stream_moments(data)
    np.testing.assert_allclose(np.asarray(stats.mean), mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), var, rtol=1e-5, atol=1e-5)
    assert normalizer.n_samples(stats) == len(data)
    # the pseudo-sample is negligible: plain numpy moments agree to ~1e-4 / n
    np.testing.assert_allclose(np.asarray(stats.mean), data.mean(axis=0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), data.var(axis=0), rtol=1e-4)
    # one batch of everything gives the same statistics as the stream
    whole = normalizer.update(normalizer.init((3,)), jnp.asarray(data))
    np.testing.assert_allclose(np.asarray(whole.mean), np.asarray(stats.mean), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(whole.var), np.asarray(stats.var), rtol=1e-5)


STREAM_POOL = 2**16
"""Rows in the pool a long stream cycles through (a multiple of every block size below)."""


def _stream_statistics(block: int, passes: int, offsets: np.ndarray, pool: np.ndarray):
    """``normalizer.update`` over ``passes`` passes through ``pool + offsets[g]`` in blocks of ``block``
    rows, in one jitted scan; ``g`` is the pass's group (``len(offsets)`` equal groups of passes)."""
    groups = len(offsets)
    group_of_pass = (np.arange(passes) * groups) // passes

    @jax.jit
    def run(pool, offsets, group_of_pass):
        def one_pass(stats, group):
            def one_block(stats, start):
                rows = jax.lax.dynamic_slice_in_dim(pool, start, block) + offsets[group]
                return normalizer.update(stats, rows), None

            return jax.lax.scan(one_block, stats, jnp.arange(0, STREAM_POOL, block))[0], None

        return jax.lax.scan(one_pass, normalizer.init((pool.shape[1],)), group_of_pass)[0]

    return run(jnp.asarray(pool), jnp.asarray(offsets), jnp.asarray(group_of_pass))


def _np_stream_reference(passes: int, offsets: np.ndarray, pool: np.ndarray):
    """Float64 mean and variance of the same stream, from the exact moments of each group's rows."""
    groups = len(offsets)
    per_group = np.bincount((np.arange(passes) * groups) // passes, minlength=groups) / passes
    parts = [(pool + off).astype(np.float64) for off in offsets]  # the float32 rows the stream holds
    means = np.array([x.mean(axis=0) for x in parts])
    second = np.array([np.mean(x**2, axis=0) for x in parts])
    mean = per_group @ means
    return mean, per_group @ second - mean**2


@pytest.mark.parametrize("block, passes", [(1, 1526), (4, 1526), (512, 16_800)])
def test_running_mean_std_stays_exact_over_1e8_samples(block, passes):
    """1e8 samples (1.1e9 in 512-row batches: past the count's low word) of N(3, 2^2) in 3 dims, the
    second and third shifted by a mean that drifts by +4 and -8 over the run (in 64 steps), fed in
    the explorer's blocks (1 or 4 envs per step) or the learner's 512-row batches: count exact, mean
    and std within 1e-5 of numpy's float64 moments (measured: 4e-8). The float32 version failed this
    (blocks of 1: count stuck at 2^24, std 2.09x the truth, a drifting mean 16% off; blocks of 4:
    count stuck at 2^26, std 1.25x; 512-row batches: mean and std 1.7e-3 off), and so did an exact
    count without the compensated sums (blocks of 1: std 1.22x, a drifting mean 26% off)."""
    rng = np.random.default_rng(10)
    # 3 dims, not more: XLA on a CPU runs this scan ~30x faster with rows this narrow (measured)
    pool = (3.0 + 2.0 * rng.standard_normal((STREAM_POOL, 3))).astype(np.float32)
    offsets = (np.linspace(0.0, 1.0, 64)[:, None] * np.array([0.0, 4.0, -8.0])).astype(np.float32)
    stats = _stream_statistics(block, passes, offsets, pool)
    mean, var = _np_stream_reference(passes, offsets, pool)
    assert normalizer.n_samples(stats) == passes * STREAM_POOL
    np.testing.assert_allclose(np.asarray(stats.mean, np.float64), mean, rtol=1e-5)
    np.testing.assert_allclose(np.sqrt(np.asarray(stats.var, np.float64)), np.sqrt(var), rtol=1e-5)
    assert abs(mean[0] - 3.0) < 0.02 and abs(np.sqrt(var[0]) - 2.0) < 0.02  # the stationary dimension
    assert var[2] > var[1] > var[0]  # the drift adds its own spread


def test_running_mean_std_count_carries_and_increments_are_not_rounded_away():
    base = normalizer.COUNT_BASE
    stats = normalizer.init((1,)).replace(mean=jnp.array([3.0], jnp.float32), var=jnp.array([4.0], jnp.float32),
                                          count=jnp.asarray(base - 1, jnp.int32), count_hi=jnp.asarray(2, jnp.int32))
    n = 3 * base - 1  # 3.2e9 samples: past int32 and far past float32's 2^24
    new = normalizer.update(stats, jnp.array([[1003.0]], jnp.float32))
    assert normalizer.n_samples(new) == n + 1
    assert int(new.count) == 0 and int(new.count_hi) == 3
    # the increment 1000 / 3.2e9 is a third of the float32 ulp at 3: the compensated pair keeps it exactly
    total = n + 1 + EPS_COUNT
    got_mean = float(new.mean[0]) + float(new.mean_lo[0])
    assert got_mean == pytest.approx(3.0 + 1000.0 / total, rel=1e-13)
    var = 4.0 * (n + EPS_COUNT) / total + 1000.0**2 * (n + EPS_COUNT) / total**2
    assert float(new.var[0]) + float(new.var_lo[0]) == pytest.approx(var, rel=1e-12)
    # readers see the leading float32; an empty batch changes nothing
    unchanged = normalizer.update(new, jnp.zeros((0, 1)))
    jax.tree.map(np.testing.assert_array_equal, unchanged, new)


def test_normalize_standardises_and_clips_to_five():
    rng = np.random.default_rng(1)
    stats = normalizer.update(normalizer.init((2,)), jnp.asarray(rng.normal([3.0, -1.0], [2.0, 0.1], (500, 2))))
    x = np.array([[3.5, -1.05], [100.0, -1.0], [-100.0, 50.0]], np.float32)
    out = np.asarray(normalizer.normalize(stats, jnp.asarray(x)))
    expected = (x - np.asarray(stats.mean)) / np.sqrt(np.asarray(stats.var) + 1e-8)
    np.testing.assert_allclose(out, np.clip(expected, -5.0, 5.0), rtol=1e-5)
    assert out.max() == 5.0 and out.min() == -5.0
    assert np.abs(out[0]).max() < 5.0  # in-range values are not clipped
    # before any data: identity (mean 0, var 1)
    np.testing.assert_allclose(np.asarray(normalizer.normalize(normalizer.init((2,)), x[:1])), x[:1], rtol=1e-6)


def test_running_average_is_the_bias_corrected_ema_of_batch_means():
    rng = np.random.default_rng(2)
    decay = 0.9
    batches = [rng.exponential(scale, size=16).astype(np.float32) for scale in np.linspace(5.0, 0.5, 30)]
    avg = normalizer.average_init(decay)
    assert float(normalizer.average(avg)) == 1.0  # before any data: the identity scale
    value = 0.0
    for t, b in enumerate(batches, start=1):
        avg = normalizer.average_update(avg, jnp.asarray(b))
        value = decay * value + (1 - decay) * b.astype(np.float64).mean()
        np.testing.assert_allclose(float(normalizer.average(avg)), value / (1 - decay**t), rtol=1e-5)
    # it follows the stream: after the scale fell from 5 to 0.5, the average sits near the recent means
    recent = np.mean([b.mean() for b in batches[-10:]])
    assert abs(float(normalizer.average(avg)) - recent) < 0.5 * recent
    probe = np.array([0.5, 1.0, 2.0], np.float32)
    np.testing.assert_allclose(np.asarray(normalizer.scaled(avg, jnp.asarray(probe))),
                               probe / (value / (1 - decay ** len(batches))), rtol=1e-5)


# -- RND ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rnd_state():
    rng = np.random.default_rng(3)
    state = rnd.init(jax.random.PRNGKey(0), obs_dim=8)
    for _ in range(5):  # warm-up: obs statistics away from (0, 1), so normalisation matters
        state = rnd.observe(state, jnp.asarray(rng.normal(2.0, 3.0, (20, 8)), jnp.float32))
    return state


def test_rnd_shapes_and_thesis_sizes(rnd_state):
    cfg = rnd_state.config
    assert cfg.target_hidden == (256,) * 4 and cfg.predictor_hidden == (256,) * 6 and cfg.feature_dim == 512
    assert len(rnd_state.target_params) == 5 and len(rnd_state.predictor_params) == 7
    assert rnd_state.target_params["Dense_4"]["kernel"].shape == (256, 512)
    obs = jnp.zeros((6, 8))
    assert rnd.novelty(rnd_state, obs).shape == (6,)
    assert rnd.reward(rnd_state, obs).shape == (6,)
    assert noveld.reward(rnd_state, obs, obs).shape == (6,)


def test_rnd_novelty_matches_numpy_forward_pass(rnd_state):
    rng = np.random.default_rng(4)
    obs = rng.normal(2.0, 3.0, (7, 8)).astype(np.float32)
    obs[0, 0] = 1e3  # far beyond the clip
    mean, var = np.asarray(rnd_state.obs_stats.mean, np.float64), np.asarray(rnd_state.obs_stats.var, np.float64)
    x = np.clip((obs - mean) / np.sqrt(var + 1e-8), -5.0, 5.0)
    err = np_mlp(rnd_state.target_params, x) - np_mlp(rnd_state.predictor_params, x)
    expected = np.sum(err**2, axis=-1)  # eq. 2.9: squared norm over the features
    np.testing.assert_allclose(np.asarray(rnd.novelty(rnd_state, jnp.asarray(obs))), expected, rtol=1e-4)


def test_rnd_reward_is_novelty_over_its_running_average(rnd_state):
    rng = np.random.default_rng(5)
    state, value, weight = rnd_state, 0.0, 0.0
    decay = state.config.scale_decay
    for _ in range(10):
        batch = jnp.asarray(rng.normal(2.0, 3.0, (4, 8)), jnp.float32)
        raw = np.asarray(rnd.novelty(state, batch), np.float64)
        state = rnd.update_scale(state, rnd.novelty(state, batch))
        value, weight = decay * value + (1 - decay) * raw.mean(), decay * weight + (1 - decay)
    probe = jnp.asarray(rng.normal(2.0, 3.0, (5, 8)), jnp.float32)
    np.testing.assert_allclose(
        np.asarray(rnd.reward(state, probe)), np.asarray(rnd.novelty(state, probe)) / (value / weight), rtol=1e-4
    )


def test_rnd_predictor_learns_visited_states_and_target_stays_fixed():
    rng = np.random.default_rng(0)
    visited = rng.normal(size=(64, 8)).astype(np.float32)
    held_out = rng.normal(size=(256, 8)).astype(np.float32)  # same region, never trained on
    elsewhere = rng.normal(size=(256, 8)).astype(np.float32)
    elsewhere[:, :2] += 4.0  # another part of the "maze": four std away in two coordinates
    state = rnd.init(jax.random.PRNGKey(0), obs_dim=8)
    state = rnd.observe(state, jnp.asarray(visited))
    target_before = jax.tree.map(np.array, state.target_params)
    predictor_before = jax.tree.map(np.array, state.predictor_params)
    before = float(jnp.mean(rnd.novelty(state, visited)))
    losses = []
    for _ in range(400):
        state, metrics = rnd.update(state, jnp.asarray(visited))
        losses.append(float(metrics["rnd_loss"]))
    trained, held, far = (float(jnp.mean(rnd.novelty(state, x))) for x in (visited, held_out, elsewhere))
    # measured from this seed: trained/far ~ 0.085, trained/held ~ 0.31, trained/before ~ 0.05
    assert trained < 0.3 * far
    assert trained < 0.6 * held
    assert trained < 0.2 * before
    assert losses[-1] < 0.2 * losses[0]
    assert int(state.step) == 400
    jax.tree.map(np.testing.assert_array_equal, target_before, jax.tree.map(np.array, state.target_params))
    changed = jax.tree.map(lambda a, b: not np.array_equal(a, b), predictor_before, state.predictor_params)
    assert all(jax.tree.leaves(changed))


# -- NovelD -------------------------------------------------------------------------------------


def test_noveld_formula_on_fixed_numbers():
    nxt = jnp.array([3.0, 1.0, 2.0, 0.5])
    now = jnp.array([2.0, 4.0, 1.0, 0.0])
    np.testing.assert_allclose(np.asarray(noveld.noveld_reward(nxt, now)), [2.0, 0.0, 1.5, 0.5])
    np.testing.assert_allclose(np.asarray(noveld.noveld_reward(nxt, now, 0.5, 0.25)), [2.0, 0.25, 1.5, 0.5])
    np.testing.assert_allclose(np.asarray(noveld.noveld_reward(nxt, now, 1.0, 0.0)), [1.0, 0.0, 1.0, 0.5])
    cfg = noveld.NovelDConfig()
    assert (cfg.alpha, cfg.beta) == (0.5, 0.0)


def test_noveld_plus_e3b_is_the_product():
    nd = noveld.noveld_reward(jnp.array([3.0, 1.0, 2.0, 0.5]), jnp.array([2.0, 4.0, 1.0, 0.0]))
    np.testing.assert_allclose(
        np.asarray(combined_reward(nd, jnp.array([0.5, 2.0, 0.1, 4.0]))), [1.0, 0.0, 0.15, 2.0], rtol=1e-6
    )


def test_noveld_reward_uses_the_normalised_rnd_reward(rnd_state):
    rng = np.random.default_rng(6)
    obs, next_obs = (jnp.asarray(rng.normal(2.0, 3.0, (5, 8)), jnp.float32) for _ in range(2))
    r_next, r_now = np.asarray(rnd.reward(rnd_state, next_obs)), np.asarray(rnd.reward(rnd_state, obs))
    np.testing.assert_allclose(
        np.asarray(noveld.reward(rnd_state, obs, next_obs, 0.5, 0.0)), np.maximum(r_next - 0.5 * r_now, 0.0),
        rtol=1e-5,
    )


# -- E3B ----------------------------------------------------------------------------------------


def np_e3b_bonus(history, phi, ridge):
    """phi^T (sum_{i<t} phi_i phi_i^T + lambda I)^{-1} phi with an explicit inverse, float64."""
    c = ridge * np.eye(len(phi)) + sum((np.outer(h, h) for h in history), np.zeros((len(phi), len(phi))))
    return phi @ np.linalg.inv(c) @ phi


def test_e3b_sherman_morrison_matches_explicit_inverse_over_an_episode_and_reset():
    rng = np.random.default_rng(7)
    n_envs, d, steps, ridge = 3, 16, 50, 0.1
    phis = rng.normal(size=(steps, n_envs, d)).astype(np.float32)
    cinv = e3b.episode_init(n_envs, d, ridge)
    np.testing.assert_allclose(np.asarray(cinv), np.broadcast_to(np.eye(d) / ridge, (n_envs, d, d)), rtol=1e-6)
    history = [[] for _ in range(n_envs)]
    for t in range(steps):
        bonus, cinv = e3b.bonus_and_update(cinv, jnp.asarray(phis[t]))
        phi64 = phis[t].astype(np.float64)
        expected = [np_e3b_bonus(history[n], phi64[n], ridge) for n in range(n_envs)]
        np.testing.assert_allclose(np.asarray(bonus), expected, rtol=1e-4)
        for n in range(n_envs):
            history[n].append(phi64[n])
    # episode ends in env 1 only: its matrix is fresh, the others keep their episode
    before = np.asarray(cinv)
    cinv = e3b.reset(cinv, jnp.array([False, True, False]), ridge)
    np.testing.assert_allclose(np.asarray(cinv[1]), np.eye(d) / ridge, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(cinv)[[0, 2]], before[[0, 2]])
    phi = rng.normal(size=(n_envs, d)).astype(np.float32)
    bonus, cinv = e3b.bonus_and_update(cinv, jnp.asarray(phi))
    phi64 = phi.astype(np.float64)
    assert float(bonus[1]) == pytest.approx(phi64[1] @ phi64[1] / ridge, rel=1e-5)
    for n in (0, 2):
        assert float(bonus[n]) == pytest.approx(np_e3b_bonus(history[n], phi64[n], ridge), rel=1e-4)


def test_e3b_encoder_sizes_and_episodic_bonus():
    state = e3b.init(jax.random.PRNGKey(1), obs_dim=5, act_dim=2)
    cfg = state.config
    assert cfg.hidden == (256, 256) and cfg.ridge == 0.1
    next_obs = jnp.asarray(np.random.default_rng(8).normal(size=(3, 5)), jnp.float32)
    phi = e3b.embed(state, next_obs)
    assert phi.shape == (3, cfg.feature_dim)
    cinv = e3b.episode_init(3, cfg.feature_dim, cfg.ridge)
    obs = jnp.full((3, 5), jnp.nan)  # no episode starts at this step: obs is not embedded at all
    bonus, new_cinv = e3b.episodic_bonus(state, cinv, obs, next_obs, jnp.zeros(3, bool))
    ref_bonus, ref_cinv = e3b.bonus_and_update(cinv, phi)
    np.testing.assert_allclose(np.asarray(bonus), np.asarray(ref_bonus), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(new_cinv), np.asarray(ref_cinv), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(bonus), np.sum(np.asarray(phi) ** 2, axis=-1) / cfg.ridge, rtol=1e-5)


SMALL_E3B = e3b.E3BConfig(hidden=(32,), feature_dim=8, inverse_hidden=(16,))


def test_e3b_reset_state_enters_c_without_a_bonus_as_an_explicit_inverse_says():
    rng = np.random.default_rng(11)
    state = e3b.init(jax.random.PRNGKey(3), obs_dim=5, act_dim=2, config=SMALL_E3B)
    ridge, d = SMALL_E3B.ridge, SMALL_E3B.feature_dim
    obs = rng.normal(size=(3, 5)).astype(np.float32)
    next_obs = (obs + rng.normal(scale=0.3, size=(3, 5))).astype(np.float32)  # s_1 near s_0
    obs[1] = np.nan  # env 1 is mid-episode: its obs is already in C and must not be folded again
    first = np.array([True, False, True])
    bonus, cinv = e3b.episodic_bonus(state, e3b.episode_init(3, d, ridge), jnp.asarray(obs),
                                     jnp.asarray(next_obs), jnp.asarray(first))
    phi_obs = np.asarray(e3b.embed(state, jnp.asarray(obs)), np.float64)
    phi_next = np.asarray(e3b.embed(state, jnp.asarray(next_obs)), np.float64)
    for env in range(3):
        history = [phi_obs[env]] if first[env] else []  # the reset state s_0 enters C; it is never scored
        expected = np_e3b_bonus(history, phi_next[env], ridge)
        assert float(bonus[env]) == pytest.approx(expected, rel=1e-4)
        c = ridge * np.eye(d) + sum(np.outer(h, h) for h in history + [phi_next[env]])
        np.testing.assert_allclose(np.asarray(cinv[env], np.float64), np.linalg.inv(c), rtol=1e-3, atol=1e-4)
    # the reset state made a difference: without it s_1 would have scored |phi|^2 / lambda
    for env in (0, 2):
        assert float(bonus[env]) < 0.9 * phi_next[env] @ phi_next[env] / ridge


def _episode_stream(rng, n_envs, steps, obs_dim, ends):
    """Observations of ``n_envs`` envs under same-step autoreset: ``(obs, next_obs, done)`` per step;
    after ``done`` the env's next ``obs`` is a fresh reset state, else the previous ``next_obs``."""
    obs = rng.normal(size=(n_envs, obs_dim)).astype(np.float32)
    stream = []
    for t in range(steps):
        next_obs = (obs + rng.normal(scale=0.5, size=obs.shape)).astype(np.float32)
        done = np.array([(t, env) in ends for env in range(n_envs)])
        stream.append((obs, next_obs, done))
        obs = np.where(done[:, None], rng.normal(size=obs.shape).astype(np.float32), next_obs)
    return stream


def _np_e3b_stream(phi, stream, ridge, with_reset_state=True):
    """Raw bonuses (T, N) by explicit inverses: each episode's C holds its reset state (unless told
    otherwise) and every s' so far."""
    n_envs = stream[0][0].shape[0]
    history = [[] for _ in range(n_envs)]
    first = np.ones(n_envs, bool)
    raw = []
    for obs, next_obs, done in stream:
        phi_obs, phi_next = phi(obs), phi(next_obs)
        row = []
        for env in range(n_envs):
            if first[env]:
                history[env] = [phi_obs[env]] if with_reset_state else []
            row.append(np_e3b_bonus(history[env], phi_next[env], ridge))
            history[env].append(phi_next[env])
        raw.append(row)
        first = done
    return np.array(raw)


@pytest.mark.parametrize("method", ["e3b", "noveld_e3b"])
def test_e3b_reward_is_the_raw_bonus_over_its_running_std(method):
    from gcpi.algorithms.intrinsic import motivation

    rng = np.random.default_rng(12)
    n_envs, obs_dim, steps = 2, 5, 14
    learners = motivation.init(jax.random.PRNGKey(4), method, obs_dim, 2, n_envs, e3b_config=SMALL_E3B,
                               rnd_config=rnd.RNDConfig(target_hidden=(32,), predictor_hidden=(32,), feature_dim=16))
    stream = _episode_stream(rng, n_envs, steps, obs_dim, ends={(4, 0), (9, 0), (6, 1)})
    phi = lambda x: np.asarray(e3b.embed(learners.e3b, jnp.asarray(x)), np.float64)  # the encoder stays fixed
    raw = _np_e3b_stream(phi, stream, SMALL_E3B.ridge)
    seen = []
    for t, (obs, next_obs, done) in enumerate(stream):
        learners, out = motivation.observe(learners, jnp.asarray(obs), jnp.asarray(next_obs), jnp.asarray(done),
                                           warm=True)
        np.testing.assert_allclose(np.asarray(out["e3b_bonus"]), raw[t], rtol=1e-3)
        np.testing.assert_array_equal(np.asarray(out["stored"]), np.asarray(out["e3b_bonus"]))  # stored raw
        seen.extend(np.asarray(out["e3b_bonus"], np.float64))
        std = np.sqrt(np_stream_moments(np.array(seen)[:, None])[1][0] + 1e-8)  # numpy's running std so far
        if method == "e3b":
            np.testing.assert_allclose(np.asarray(out["reward"]), np.asarray(out["e3b_bonus"]) / std, rtol=1e-4)
    assert normalizer.n_samples(learners.e3b.bonus_stats) == steps * n_envs
    # the reset states mattered: without them each episode's first bonus would have been far higher
    starts = (np.array([0, 5, 10]), np.array([0, 0, 0])), (np.array([0, 7]), np.array([1, 1]))
    without = _np_e3b_stream(phi, stream, SMALL_E3B.ridge, with_reset_state=False)
    for t, env in starts:
        assert np.all(without[t, env] > 1.5 * raw[t, env])
    # on a sampled batch the stored raw bonuses are divided by the std of every bonus seen
    batch = {"obs": jnp.asarray(rng.normal(size=(8, obs_dim)), jnp.float32),
             "action": jnp.asarray(rng.uniform(-1, 1, size=(8, 2)), jnp.float32),
             "next_obs": jnp.asarray(rng.normal(size=(8, obs_dim)), jnp.float32),
             "reward": jnp.asarray(raw.ravel()[:8], jnp.float32), "done": jnp.zeros(8, jnp.float32)}
    _, out, _ = motivation.on_batch(learners, batch)
    scaled = raw.ravel()[:8] / std
    if method == "noveld_e3b":  # the fresh NovelD term (its scale's first update: the batch mean) times it
        nov_next = np.asarray(rnd.novelty(learners.rnd, batch["next_obs"]), np.float64)
        nov_now = np.asarray(rnd.novelty(learners.rnd, batch["obs"]), np.float64)
        scaled = np.maximum(nov_next - 0.5 * nov_now, 0.0) / nov_next.mean() * scaled
    np.testing.assert_allclose(np.asarray(out["reward"]), scaled, rtol=1e-4)


def test_new_episodes_makes_every_next_obs_a_reset_state():
    from gcpi.algorithms.intrinsic import motivation

    rng = np.random.default_rng(13)
    learners = motivation.init(jax.random.PRNGKey(5), "e3b", 5, 2, 2, e3b_config=SMALL_E3B)
    for obs, next_obs, done in _episode_stream(rng, 2, 3, 5, ends=set()):
        learners, _ = motivation.observe(learners, jnp.asarray(obs), jnp.asarray(next_obs), jnp.asarray(done),
                                         warm=True)
    assert not np.asarray(learners.first).any()
    learners = motivation.new_episodes(learners)
    assert np.asarray(learners.first).all()
    np.testing.assert_array_equal(np.asarray(learners.cinv), np.asarray(e3b.episode_init(2, 8, SMALL_E3B.ridge)))
    obs, next_obs = (rng.normal(size=(2, 5)).astype(np.float32) for _ in range(2))
    _, out = motivation.observe(learners, jnp.asarray(obs), jnp.asarray(next_obs), jnp.zeros(2, bool), warm=True)
    phi = lambda x: np.asarray(e3b.embed(learners.e3b, jnp.asarray(x)), np.float64)
    for env in range(2):
        expected = np_e3b_bonus([phi(obs)[env]], phi(next_obs)[env], SMALL_E3B.ridge)
        assert float(out["e3b_bonus"][env]) == pytest.approx(expected, rel=1e-3)


def test_e3b_inverse_dynamics_loss_decreases_on_a_linear_task():
    rng = np.random.default_rng(9)
    obs_dim, act_dim, n = 6, 2, 256
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    next_obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    weights = rng.normal(size=(2 * obs_dim, act_dim)) / np.sqrt(2 * obs_dim)
    action = (np.concatenate([obs, next_obs], axis=1) @ weights).astype(np.float32)  # linear in (s, s')
    state = e3b.init(jax.random.PRNGKey(2), obs_dim, act_dim)
    encoder_before = jax.tree.map(np.array, state.encoder_params)
    losses = []
    for _ in range(200):
        state, metrics = e3b.update(state, jnp.asarray(obs), jnp.asarray(action), jnp.asarray(next_obs))
        losses.append(float(metrics["inverse_loss"]))
    assert losses[-1] < 0.1 * losses[0]
    assert int(state.step) == 200
    changed = jax.tree.map(lambda a, b: not np.array_equal(a, b), encoder_before, state.encoder_params)
    assert all(jax.tree.leaves(changed))  # the encoder is trained by the inverse-dynamics loss
