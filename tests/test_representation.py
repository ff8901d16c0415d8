"""Representation learners (SimCLR, temporal distance, inverse dynamics): losses against independent
numpy implementations, learning on toy data, determinism, and the memory SimCLR's docstring states."""

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_mlp
from scipy.stats import spearmanr

from gcpi.algorithms.representation import encoder, inverse_dynamics, simclr
from gcpi.algorithms.representation import temporal_distance as td
from gcpi.data import Dataset, DatasetWriter

nt_xent = jax.jit(simclr.nt_xent, static_argnames=("temperature", "similarity", "with_accuracy"))


def np_encode(enc, obs, tanh=False):
    """f(s) in float64: normalise by the stored statistics, the MLP, optional tanh."""
    x = (np.asarray(obs, np.float64) - np.asarray(enc.mean, np.float64)) / np.asarray(enc.std, np.float64)
    y = np_mlp(enc.net, x)
    return np.tanh(y) if tanh else y


def np_nt_xent(u_anchor, u_positive, tau, similarity):
    """Eqs. 2.12-2.14 written out: the 2N states interleaved as (2k-1, 2k), loops over i and k."""
    n = len(u_anchor)
    u = np.empty((2 * n, u_anchor.shape[1]))
    u[0::2], u[1::2] = u_anchor, u_positive  # rows 2k, 2k+1 (0-based) are a positive pair

    def sim(a, b):
        if similarity == "cosine":
            return a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        return -np.sqrt(np.sum((a - b) ** 2))

    def ell(i, j):
        den = sum(np.exp(sim(u[i], u[k]) / tau) for k in range(2 * n) if k != i)
        return -np.log(np.exp(sim(u[i], u[j]) / tau) / den)

    loss = sum(ell(2 * k, 2 * k + 1) + ell(2 * k + 1, 2 * k) for k in range(n)) / (2 * n)
    pos = [sim(u[2 * k], u[2 * k + 1]) for k in range(n)]
    neg = [sim(u[i], u[k]) for i in range(2 * n) for k in range(2 * n) if k != i and k != (i ^ 1)]
    nearest = [max((k for k in range(2 * n) if k != i), key=lambda k: sim(u[i], u[k])) == (i ^ 1)
               for i in range(2 * n)]
    return loss, np.mean(pos), np.mean(neg), np.mean(nearest)


# -- the encoder -----------------------------------------------------------------------------------


def test_the_encoder_normalises_by_the_dataset_statistics_and_rebuilds_from_its_params_alone():
    mean, std = np.array([1.0, -2.0, 3.0]), np.array([2.0, 0.5, 0.0])  # the last dim is constant
    for tanh in (False, True):
        enc = encoder.init(jax.random.PRNGKey(0), mean, std, encoder.EncoderConfig(hidden=(16, 8), z_dim=5, tanh=tanh))
        np.testing.assert_array_equal(np.asarray(enc.std), [2.0, 0.5, 1.0])  # a constant dim is divided by 1
        obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32) * 3
        z = np.asarray(encoder.encode(enc, jnp.asarray(obs)))
        np.testing.assert_allclose(z, np_encode(enc, obs, tanh), rtol=1e-5, atol=1e-5)
        if tanh:
            assert (np.abs(z) <= 1).all()
        assert encoder.architecture(enc) == {"obs_dim": 3, "hidden": [16, 8], "z_dim": 5, "tanh": tanh}
        # a checkpoint of the params alone (msgpack, no pickle, no config) gives back the same f
        restored = encoder.from_state_dict(flax.serialization.msgpack_restore(
            flax.serialization.msgpack_serialize(encoder.to_state_dict(enc))))
        np.testing.assert_array_equal(np.asarray(encoder.encode(restored, jnp.asarray(obs))), z)
        assert encoder.architecture(restored) == encoder.architecture(enc)


def test_squared_distances_match_numpy_far_from_the_origin():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(6, 4)) + 1e3, rng.normal(size=(5, 4)) + 1e3
    expected = ((a[:, None] - b[None]) ** 2).sum(-1)
    got = np.asarray(encoder.squared_distances(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
    np.testing.assert_allclose(got, expected, rtol=1e-3, atol=1e-3)


# -- SimCLR ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("similarity", ["cosine", "euclidean"])
@pytest.mark.parametrize("tau", [0.01, 0.05, 0.5, 1.5])  # 0.01: the row-max shift
def test_nt_xent_matches_numpy(similarity, tau):
    rng = np.random.default_rng(2)
    u_a, u_p = rng.normal(size=(6, 5)), rng.normal(size=(6, 5))
    u_p[:3] = u_a[:3] + 0.1 * rng.normal(size=(3, 5))  # some near positives: accuracy between 0 and 1
    loss, m = nt_xent(jnp.asarray(u_a, jnp.float32), jnp.asarray(u_p, jnp.float32), tau, similarity)
    ref = np_nt_xent(u_a, u_p, tau, similarity)
    np.testing.assert_allclose(float(loss), ref[0], rtol=1e-5)
    np.testing.assert_allclose([float(m["positive_similarity"]), float(m["negative_similarity"])], ref[1:3],
                               rtol=1e-5, atol=1e-6)
    assert float(m["accuracy"]) == pytest.approx(ref[3]) and 0 < ref[3] < 1


@pytest.mark.parametrize("similarity", ["cosine", "euclidean"])
def test_nt_xent_with_repeated_states_matches_numpy_and_has_finite_gradients(similarity):
    rng = np.random.default_rng(3)
    u_a, u_p = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    u_a[3] = u_a[1]  # the same state twice among the anchors
    u_p[2] = u_a[2]  # a positive identical to its anchor
    u_p[4] = u_a[0]  # a positive identical to another pair's anchor
    loss, m = nt_xent(jnp.asarray(u_a, jnp.float32), jnp.asarray(u_p, jnp.float32), 0.2, similarity)
    ref = np_nt_xent(u_a, u_p, 0.2, similarity)
    np.testing.assert_allclose(float(loss), ref[0], rtol=1e-5)
    np.testing.assert_allclose([float(m["positive_similarity"]), float(m["negative_similarity"])], ref[1:3],
                               rtol=1e-5, atol=1e-6)
    grads = jax.jit(jax.grad(lambda a, p: simclr.nt_xent(a, p, 0.2, similarity)[0], argnums=(0, 1)))(
        jnp.asarray(u_a, jnp.float32), jnp.asarray(u_p, jnp.float32))
    assert all(np.isfinite(np.asarray(g)).all() for g in grads)


@pytest.mark.parametrize("similarity", ["cosine", "euclidean"])
def test_simclr_metrics_are_nt_xent_of_the_projected_batch(similarity):
    """The whole path of ``update``'s loss (``metrics`` shares it): normalisation, encoder, head, then
    NT-Xent, against numpy."""
    rng = np.random.default_rng(4)
    config = simclr.SimCLRConfig(similarity=similarity, temperature=0.3, projection_hidden=(32,), projection_dim=8)
    state = simclr.init(jax.random.PRNGKey(1), np.array([0.5, -1.0, 2.0]), np.array([1.0, 2.0, 0.5]), config,
                        encoder.EncoderConfig(hidden=(32, 32), z_dim=6, tanh=True))
    batch = {"anchor": rng.normal(size=(8, 3)).astype(np.float32), "positive": rng.normal(size=(8, 3)).astype(np.float32)}
    batch["positive"][5] = batch["anchor"][2]  # a repeated state
    m = simclr.metrics(state, batch)
    head = lambda s: np_mlp(state.head_params, np_encode(state.encoder, s, tanh=True))
    ref = np_nt_xent(head(batch["anchor"]), head(batch["positive"]), 0.3, similarity)
    np.testing.assert_allclose(float(m["simclr_loss"]), ref[0], rtol=1e-4)
    np.testing.assert_allclose(float(m["simclr_positive_similarity"]), ref[1], rtol=1e-4, atol=1e-5)


LINE = np.array([[1.0, 0.5, -0.3]])
"""The toy SimCLR data: states on a line in 3-D."""


def line_pairs(rng, n, step=5e-5):
    """``n`` positive pairs on the line: ``s_{t+k} = s_t + k * step`` along it, ``k`` in {1, 2}."""
    x, k = rng.uniform(-1, 1, size=(n, 1)), rng.integers(1, 3, size=(n, 1))
    return {"anchor": (x * LINE).astype(np.float32), "positive": ((x + k * step) * LINE).astype(np.float32)}


def test_simclr_learns_to_put_each_positive_nearest_on_a_line():
    config = simclr.SimCLRConfig(temperature=0.1, learning_rate=1e-3, batch_size=128)
    state = simclr.init(jax.random.PRNGKey(0), np.zeros(3), np.full(3, 0.5), config)
    held_out = line_pairs(np.random.default_rng(99), 256)
    before = float(simclr.metrics(state, held_out)["simclr_accuracy"])
    rng = np.random.default_rng(0)
    for _ in range(80):
        state, _ = simclr.update(state, line_pairs(rng, config.batch_size))
    after = simclr.metrics(state, held_out)
    assert before < 0.1  # a random encoder's cosine puts most positives behind other states
    assert float(after["simclr_accuracy"]) >= 0.9, after
    assert float(after["simclr_positive_similarity"]) > float(after["simclr_negative_similarity"]) + 0.5


# -- temporal distance ----------------------------------------------------------------------------


def np_temporal_loss(z, time, valid, z_neg=None, distance=1000.0, weight=1.0):
    """The thesis' batch matrix written out: rows and columns are [episode states; negatives], each
    entry with a target (|t_i - t_j| between episode states, ``distance`` between an episode state and a
    negative, none between two negatives or for padding) is one term; the mean over those entries."""
    z_all = z if z_neg is None else np.concatenate([z, z_neg])
    n, m = len(z), 0 if z_neg is None else len(z_neg)
    total = count = 0.0
    for a in range(n + m):
        for b in range(n + m):
            if a < n and b < n:
                if not (valid[a] and valid[b]):
                    continue
                target, w = abs(float(time[a]) - float(time[b])), 1.0
            elif (a < n) != (b < n):
                if not valid[min(a, b)]:
                    continue
                target, w = distance, weight
            else:
                continue
            total += w * abs(np.sum((z_all[a] - z_all[b]) ** 2) - target)
            count += 1
    return total / count


@pytest.mark.parametrize("negatives", [0, 4])
@pytest.mark.parametrize("weight", [1.0, 0.3])
def test_temporal_distance_loss_matches_numpy(negatives, weight):
    rng = np.random.default_rng(5)
    z = rng.normal(size=(9, 3)) * 4
    time = np.array([0, 1, 2, 5, 6, 9, 13, 0, 0])
    valid = np.array([True] * 7 + [False] * 2)  # two padding rows
    z_neg = rng.normal(size=(negatives, 3)) * 20 if negatives else None
    loss, m = td.temporal_distance_loss(
        jnp.asarray(z, jnp.float32), jnp.asarray(time), jnp.asarray(valid),
        None if z_neg is None else jnp.asarray(z_neg, jnp.float32), 250.0, weight)
    np.testing.assert_allclose(float(loss), np_temporal_loss(z, time, valid, z_neg, 250.0, weight), rtol=1e-4)
    np.testing.assert_allclose(float(m["pair_error"]), np_temporal_loss(z[:7], time[:7], valid[:7]), rtol=1e-4)


def test_temporal_distance_update_reports_the_loss_of_the_encoded_episode_and_negatives():
    rng = np.random.default_rng(6)
    state = td.init(jax.random.PRNGKey(2), np.zeros(2), np.ones(2), td.TemporalDistanceConfig(n_states=12),
                    encoder.EncoderConfig(hidden=(16,), z_dim=4))
    batch = td.episode_batch(rng, rng.normal(size=(10, 2)), 12, negatives=rng.normal(size=(3, 2)))
    _, m = td.update(state, batch)
    z, z_neg = np_encode(state.encoder, batch["obs"]), np_encode(state.encoder, batch["negatives"])
    expected = np_temporal_loss(z, batch["time"], batch["valid"], z_neg, 1000.0, 1.0)
    np.testing.assert_allclose(float(m["temporal_loss"]), expected, rtol=1e-4)


def test_an_episode_gives_all_its_states_or_an_even_sorted_subset_and_every_pair():
    rng = np.random.default_rng(7)
    time, valid = td.episode_indices(rng, 5, 8)  # a short episode: every state, then padding
    np.testing.assert_array_equal(time[valid], np.arange(5))
    assert valid.sum() == 5 and len(time) == 8
    time, valid = td.episode_indices(rng, 1000, 100)  # a long one: 100 distinct steps, sorted
    assert valid.all() and len(np.unique(time)) == 100 and (np.diff(time) > 0).all() and time.max() < 1000
    counts = np.bincount(np.concatenate([td.episode_indices(rng, 10, 5)[0] for _ in range(2000)]), minlength=10)
    assert counts.min() > 0.8 * counts.mean()  # uniform over the episode
    i, j, target = td.pair_indices(np.array([0, 3, 4, 0]), np.array([True, True, True, False]))
    assert len(i) == 9 and sorted(zip(i, j, target))[:4] == [(0, 0, 0), (0, 1, 3), (0, 2, 4), (1, 0, 3)]


def hairpin(p):
    """A corridor (0,0) -> (8,0) -> (8,1) -> (0,1) at arc length ``p``: its two arms one unit apart."""
    p = np.clip(p, 0, 17)
    return np.where((p < 8)[:, None], np.stack([p, 0 * p], 1),
                    np.where((p < 9)[:, None], np.stack([8 + 0 * p, p - 8], 1), np.stack([17 - p, 1 + 0 * p], 1)))


def walk(rng, length=200):
    """A 1-D random walk along the hairpin (forward steps uniform in [0, 0.17]), with a little noise."""
    p = np.concatenate([[0.0], np.cumsum(rng.uniform(0.0, 0.17, size=length - 1))])
    return (hairpin(p) + rng.normal(scale=0.02, size=(length, 2))).astype(np.float32)


def spearman_to_steps(points):
    i, j = np.triu_indices(len(points), 1)
    return spearmanr(((points[i] - points[j]) ** 2).sum(-1), j - i).statistic


def test_temporal_distance_learns_squared_distances_ranked_like_the_steps_around_a_hairpin():
    config = td.TemporalDistanceConfig(n_states=200, learning_rate=1e-3)
    state = td.init(jax.random.PRNGKey(0), np.array([4.0, 0.5]), np.array([3.0, 0.5]), config)
    held_out = walk(np.random.default_rng(99))
    z = lambda s: np.asarray(encoder.encode(s.encoder, jnp.asarray(held_out)))
    raw, before = spearman_to_steps(held_out), spearman_to_steps(z(state))
    rng = np.random.default_rng(0)
    for _ in range(150):
        state, _ = td.update(state, td.episode_batch(rng, walk(rng), config.n_states))
    after = spearman_to_steps(z(state))
    assert raw < 0.5 and before < 0.9  # the arms are close in x,y: raw distance ranks pairs badly
    assert after >= 0.95, (raw, before, after)


def test_negatives_are_pushed_to_the_negative_distance():
    """Negatives between the hairpin's arms, where no episode goes, end up far from every episode state."""
    def gap(rng, n=20):
        return np.stack([rng.uniform(1, 7, n), np.full(n, 0.5)], 1).astype(np.float32)

    config = td.TemporalDistanceConfig(n_states=200, learning_rate=1e-3, negative_distance=300.0)
    results = {}
    for use_negatives in (False, True):
        state = td.init(jax.random.PRNGKey(0), np.array([4.0, 0.5]), np.array([3.0, 0.5]), config)
        rng = np.random.default_rng(0)
        for _ in range(150):
            negatives = gap(rng) if use_negatives else None
            state, _ = td.update(state, td.episode_batch(rng, walk(rng), config.n_states, negatives))
        probe = td.episode_batch(np.random.default_rng(98), walk(np.random.default_rng(98)), 200,
                                 gap(np.random.default_rng(97)))
        z, z_neg = np_encode(state.encoder, probe["obs"]), np_encode(state.encoder, probe["negatives"])
        results[use_negatives] = np.median(((z[:, None] - z_neg[None]) ** 2).sum(-1))
    assert results[False] < 60 and results[True] > 200, results  # 300 is the target


# -- inverse dynamics -----------------------------------------------------------------------------


def test_inverse_dynamics_update_reports_the_mse_of_the_head_on_both_encodings():
    rng = np.random.default_rng(8)
    state = inverse_dynamics.init(jax.random.PRNGKey(3), np.zeros(3), np.full(3, 2.0), 2,
                                  inverse_dynamics.InverseDynamicsConfig(head_hidden=(16,)),
                                  encoder.EncoderConfig(hidden=(16, 16), z_dim=4))
    batch = {"obs": rng.normal(size=(10, 3)), "next_obs": rng.normal(size=(10, 3)),
             "action": rng.uniform(-1, 1, size=(10, 2))}
    _, m = inverse_dynamics.update(state, {k: v.astype(np.float32) for k, v in batch.items()})
    z = np.concatenate([np_encode(state.encoder, batch["obs"]), np_encode(state.encoder, batch["next_obs"])], 1)
    expected = np.mean((np_mlp(state.head_params, z) - batch["action"]) ** 2)
    np.testing.assert_allclose(float(m["inverse_loss"]), expected, rtol=1e-4)


def linear_system(rng, n, a_matrix, b_matrix):
    """Transitions of ``s' = A s + B a`` with ``s ~ N(0, I)`` and ``a ~ U[-1, 1]``."""
    s, a = rng.normal(size=(n, a_matrix.shape[0])), rng.uniform(-1, 1, size=(n, b_matrix.shape[1]))
    return {"obs": s.astype(np.float32), "action": a.astype(np.float32),
            "next_obs": (s @ a_matrix.T + a @ b_matrix.T).astype(np.float32)}


def test_inverse_dynamics_recovers_the_actions_of_a_linear_system():
    rng = np.random.default_rng(9)
    a_matrix, b_matrix = np.eye(4) + 0.3 * rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    config = inverse_dynamics.InverseDynamicsConfig(learning_rate=1e-3)
    state = inverse_dynamics.init(jax.random.PRNGKey(0), np.zeros(4), np.ones(4), 2, config)
    held_out = linear_system(np.random.default_rng(99), 128, a_matrix, b_matrix)
    for _ in range(150):
        state, _ = inverse_dynamics.update(state, linear_system(rng, 128, a_matrix, b_matrix))
    _, m = inverse_dynamics.update(state, held_out)  # the metric is the loss before the step (one compile)
    assert float(m["inverse_loss"]) < 0.01  # predicting the mean action would score 1/3


# -- fed by the dataset store ------------------------------------------------------------------------


def test_the_learners_train_on_batches_drawn_by_the_dataset_store(tmp_path):
    """The store's samplers feed the learners as they are: ``sample_pairs`` -> SimCLR, one episode ->
    temporal distance (its ``time`` is the stored step), ``sample_transitions`` -> inverse dynamics."""
    rng = np.random.default_rng(12)
    with DatasetWriter(tmp_path / "d", 2, 1, shard_size=64) as writer:
        for length in (40, 25, 60):
            states = walk(rng, length + 1)
            writer.add_episode({
                "obs": states[:-1], "next_obs": states[1:], "action": rng.uniform(-1, 1, (length, 1)).astype(np.float32),
                "reward": np.zeros(length, np.float32), "terminated": np.zeros(length, bool)})
    data = Dataset(tmp_path / "d")
    obs = data.gather("obs", np.arange(len(data)))
    mean, std = obs.mean(axis=0), obs.std(axis=0)
    small = encoder.EncoderConfig(hidden=(16, 16), z_dim=4)
    learners = [
        (simclr.init(jax.random.PRNGKey(0), mean, std, None, small), simclr.update,
         lambda: data.sample_pairs(rng, 16, max_k=3)),
        (td.init(jax.random.PRNGKey(0), mean, std, None, small), td.update,
         lambda: td.episode_batch(rng, next(data.sample_episodes(rng, 1))["obs"], 50, negatives=data.sample_states(rng, 3))),
        (inverse_dynamics.init(jax.random.PRNGKey(0), mean, std, 1, None, small), inverse_dynamics.update,
         lambda: data.sample_transitions(rng, 16)),
    ]
    for state, update, draw in learners:
        for _ in range(3):
            state, metrics = update(state, draw())
        assert int(state.step) == 3 and all(np.isfinite(float(v)) for v in metrics.values()), metrics
    episode = data.episode(2)
    batch = td.episode_batch(rng, episode["obs"], 50)  # 60 states: a subset of 50, at their stored steps
    np.testing.assert_array_equal(batch["obs"], episode["obs"][batch["time"]])
    np.testing.assert_array_equal(batch["time"], episode["step"][batch["time"]])


# -- determinism, seeds and memory ----------------------------------------------------------------


def _leaves(state):
    return [np.asarray(x) for x in jax.tree.leaves(state)]


def test_updates_are_deterministic_for_a_seed():
    rng = np.random.default_rng(10)
    pairs = line_pairs(rng, 16)
    episode = td.episode_batch(rng, walk(rng, 20), 24, negatives=rng.normal(size=(3, 2)))
    transitions = linear_system(rng, 16, np.eye(3), np.ones((3, 1)))
    small = encoder.EncoderConfig(hidden=(16, 16), z_dim=4)
    runs = {
        "simclr": (lambda k: simclr.init(k, np.zeros(3), np.ones(3), None, small), simclr.update, pairs),
        "temporal": (lambda k: td.init(k, np.zeros(2), np.ones(2), None, small), td.update, episode),
        "inverse": (lambda k: inverse_dynamics.init(k, np.zeros(3), np.ones(3), 1, None, small),
                    inverse_dynamics.update, transitions),
    }
    for name, (make, update, batch) in runs.items():
        finals = []
        for seed in (0, 0, 1):
            state = make(jax.random.PRNGKey(seed))
            for _ in range(3):
                state, _ = update(state, batch)
            finals.append(_leaves(state))
        assert all(np.array_equal(a, b) for a, b in zip(finals[0], finals[1])), name
        assert not all(np.array_equal(a, b) for a, b in zip(finals[0], finals[2])), name


def test_vmapped_seeds_give_the_states_of_separate_runs():
    pairs = line_pairs(np.random.default_rng(11), 16)
    small = encoder.EncoderConfig(hidden=(16, 16), z_dim=4)  # as in the determinism test: one compile
    make = lambda k: simclr.init(k, np.zeros(3), np.ones(3), None, small)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    states = jax.jit(jax.vmap(make))(keys)
    step = jax.jit(jax.vmap(simclr.update, in_axes=(0, None)))
    for _ in range(2):
        states, _ = step(states, pairs)
    for s, key in enumerate(keys):
        alone = make(key)
        for _ in range(2):
            alone, _ = simclr.update(alone, pairs)
        # float32 sums in another order under vmap, which Adam's g / sqrt(v) can magnify where a gradient
        # is near 0: 2e-6 (1% of one 3e-4 step) seen on one weight of 32768
        for a, b in zip(_leaves(alone), _leaves(states)):
            np.testing.assert_allclose(b[s], a, rtol=2e-5, atol=5e-6)


@pytest.mark.parametrize(("similarity", "matrices"), [("cosine", 2.2), ("euclidean", 4.2)])
def test_simclr_memory_at_batch_8192_is_what_the_docstring_says(similarity, matrices):
    """XLA's temporaries for one update at N = 8192 (compiled, not run): about 2 (cosine) or 4
    (Euclidean) 2N x 2N float32 matrices, as ``simclr``'s docstring states."""
    n = 8192
    config = simclr.SimCLRConfig(similarity=similarity, projection_hidden=(8,), projection_dim=8)
    state = simclr.init(jax.random.PRNGKey(0), np.zeros(29), np.ones(29), config,
                        encoder.EncoderConfig(hidden=(8,), z_dim=8))
    shape = jax.ShapeDtypeStruct((n, 29), jnp.float32)
    analysis = simclr.update.lower(state, {"anchor": shape, "positive": shape}).compile().memory_analysis()
    matrix = 16 * n * n
    assert matrices - 1.0 < analysis.temp_size_in_bytes / matrix < matrices, analysis.temp_size_in_bytes / matrix
