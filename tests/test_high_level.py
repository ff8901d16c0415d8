"""The high-level policy pi(sg | s, g) (thesis 5.3.3): eq. 5.6 by hand, de-normalisation, a pure update that
learns a nonlinear subgoal map, msgpack round trips, pinned matmul precision."""

from __future__ import annotations

import dataclasses
import re

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_mlp

from gcpi.algorithms import high_level as hl

D = 4
# states of the synthetic task: very different offsets and scales per dimension, as in AntMaze
OFFSET = np.array([3.0, -2.0, 0.5, 10.0])
SCALE = np.array([4.0, 1.0, 0.1, 2.0])


def _task(rng: np.random.Generator, n: int) -> dict[str, jax.Array]:
    """``n`` tuples: s, g uniform in a box; sg = the midpoint of s and g plus a nonlinear term.

    The nonlinear term is ``0.3 * scale * sin(2 (u - v)) * roll(v)`` in the box's unit coordinates ``u``,
    ``v`` of s and g: it holds 8% of the targets' variance, which is what the best *linear* predictor
    of sg from (s, g) is left with (least squares on 200k tuples: 0.0799 of the variance)."""
    s = OFFSET + SCALE * rng.uniform(-1, 1, (n, D))
    g = OFFSET + SCALE * rng.uniform(-1, 1, (n, D))
    u, v = (s - OFFSET) / SCALE, (g - OFFSET) / SCALE
    sg = (s + g) / 2 + 0.3 * SCALE * np.sin(2.0 * (u - v)) * np.roll(v, 1, axis=-1)
    return {"state": jnp.asarray(s, jnp.float32), "goal": jnp.asarray(g, jnp.float32),
            "subgoal": jnp.asarray(sg, jnp.float32)}


def _stats(batch: dict[str, jax.Array]) -> tuple[np.ndarray, np.ndarray]:
    states = np.concatenate([np.asarray(batch["state"]), np.asarray(batch["goal"])])
    return states.mean(0), states.std(0)


def _np_loss(params, mean, std, batch) -> float:
    """Eq. 5.6 in float64 numpy: normalise s and g, the MLP, de-normalise, squared L2 norm, batch mean."""
    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    std = np.where(std < 1e-8, 1.0, std)
    s, g, sg = (np.asarray(batch[k], np.float64) for k in ("state", "goal", "subgoal"))
    out = mean + std * np_mlp(params, np.concatenate([(s - mean) / std, (g - mean) / std], axis=-1))
    return float(np.mean(np.sum((sg - out) ** 2, axis=-1)))


def test_the_config_carries_the_thesis_defaults_and_checks_itself():
    cfg = hl.HighLevelConfig()
    assert (cfg.hidden, cfg.learning_rate, cfg.batch_size) == ((256, 256, 256), 3e-4, 512)
    assert (cfg.train_tuples, cfg.test_tuples, cfg.epochs, cfg.matmul_precision) == (
        50_000_000, 5_000_000, 1, "float32")
    assert all(f.metadata["doc"] for f in dataclasses.fields(hl.HighLevelConfig))
    assert hl.HighLevelConfig(hidden=[8, 8]).hidden == (8, 8)
    with pytest.raises(ValueError, match="matmul_precision must be one of"):
        hl.HighLevelConfig(matmul_precision="highest")
    with pytest.raises(ValueError, match="shape"):
        hl.init(jax.random.PRNGKey(0), D, np.zeros(D), np.ones(D + 1))


def test_the_loss_is_eq_5_6_in_the_raw_state_space():
    rng = np.random.default_rng(0)
    batch = _task(rng, 64)
    mean, std = _stats(batch)
    std[2] = 0.0  # a dimension constant in the dataset is divided by 1
    state = hl.init(jax.random.PRNGKey(1), D, mean, std, hl.HighLevelConfig(hidden=(32, 16, 8)))
    assert float(state.std[2]) == 1.0
    args = (batch["state"], batch["goal"], batch["subgoal"])
    got = float(hl.loss(state.params, state.mean, state.std, *args))
    want = _np_loss(state.params, mean, std, batch)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(float(hl.evaluate(state, batch)), want, rtol=1e-5)
    _, metrics = hl.update(state, batch)  # the reported loss is the pre-step loss
    np.testing.assert_allclose(float(metrics["loss"]), want, rtol=1e-5)


def test_predict_de_normalises_the_network_output():
    rng = np.random.default_rng(1)
    batch = _task(rng, 16)
    mean, std = _stats(batch)
    std[1] = 1e-9
    state = hl.init(jax.random.PRNGKey(2), D, mean, std, hl.HighLevelConfig(hidden=(16, 16)))
    last = f"Dense_{len(state.params) - 1}"
    head = {"kernel": jnp.zeros_like(state.params[last]["kernel"]), "bias": jnp.zeros_like(state.params[last]["bias"])}
    zero = state.replace(params={**state.params, last: head})
    pred = np.asarray(hl.predict(zero, batch["state"], batch["goal"]))
    np.testing.assert_allclose(pred, np.broadcast_to(mean, (16, D)), rtol=1e-6)  # a zero net predicts the mean
    bias = jnp.asarray([1.0, -2.0, 0.5, 3.0])
    shifted = state.replace(params={**state.params, last: {**head, "bias": bias}})
    pred = np.asarray(hl.predict_jit(shifted, batch["state"], batch["goal"]))
    floored = np.where(std < 1e-8, 1.0, std)
    np.testing.assert_allclose(pred, np.broadcast_to(mean + floored * np.asarray(bias), (16, D)), rtol=1e-6)
    # and the general case against numpy
    want = mean + floored * np_mlp(state.params, np.concatenate(
        [(np.asarray(batch["state"]) - mean) / floored, (np.asarray(batch["goal"]) - mean) / floored], axis=-1))
    np.testing.assert_allclose(np.asarray(hl.predict(state, batch["state"], batch["goal"])), want, rtol=1e-4,
                               atol=1e-5)


def test_update_is_pure_and_lowers_the_loss():
    rng = np.random.default_rng(2)
    batch = _task(rng, 128)
    state = hl.init(jax.random.PRNGKey(3), D, *_stats(batch), hl.HighLevelConfig(hidden=(32, 32), learning_rate=1e-3))
    before = jax.tree.map(np.array, state)
    a, ma = hl.update(state, batch)
    b, mb = hl.update(state, batch)
    jax.tree.map(np.testing.assert_array_equal, jax.tree.map(np.asarray, a), jax.tree.map(np.asarray, b))
    np.testing.assert_array_equal(np.asarray(ma["loss"]), np.asarray(mb["loss"]))
    jax.tree.map(np.testing.assert_array_equal, before, jax.tree.map(np.asarray, state))  # input untouched
    assert int(a.step) == 1 and int(state.step) == 0
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(state.mean))  # statistics stay fixed
    np.testing.assert_array_equal(np.asarray(a.std), np.asarray(state.std))
    start = float(hl.evaluate(state, batch))
    s = state
    for _ in range(20):
        s, _ = hl.update(s, batch)
    assert float(hl.evaluate(s, batch)) < 0.5 * start
    # update_many: the same steps in one scan
    stacked = {k: jnp.stack([v] * 20) for k, v in batch.items()}
    many, metrics = hl.update_many(state, stacked)
    assert int(many.step) == 20
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6),
                 jax.tree.map(np.asarray, many.params), jax.tree.map(np.asarray, s.params))
    assert float(metrics["loss"]) < start


def test_it_learns_a_nonlinear_subgoal_map():
    """2x64, the thesis' Adam 3e-4 and batch 512, 3000 updates on fresh tuples; test loss on 20k held-out ones.

    Measured on this CPU: here 1.12% of the targets' total variance after training, 178% fresh (in a probe
    over init seeds 0-2 on other draws: 1.04-1.14% trained, 117-178% fresh), against 8.0% for the best
    linear predictor (the share of the nonlinear term).
    The bar, 2.5% of the variance, is under a third of the linear predictor's, so only a net that learned
    the nonlinear term passes it, with twice the margin over the measured losses."""
    rng = np.random.default_rng(3)
    test = _task(rng, 20_000)
    var = float(np.sum(np.var(np.asarray(test["subgoal"]), axis=0)))  # eq. 5.6 of predicting the targets' mean
    state = hl.init(jax.random.PRNGKey(0), D, *_stats(_task(rng, 100_000)), hl.HighLevelConfig(hidden=(64, 64)))
    fresh = float(hl.evaluate(state, test)) / var
    for _ in range(6):
        chunk = _task(rng, 500 * 512)
        state, _ = hl.update_many(state, {k: v.reshape(500, 512, D) for k, v in chunk.items()})
    trained = float(hl.evaluate(state, test)) / var
    assert int(state.step) == 3000
    assert fresh > 0.5, fresh
    assert trained < 0.025, trained


def test_the_state_dict_round_trips_through_msgpack():
    rng = np.random.default_rng(4)
    batch = _task(rng, 32)
    cfg = hl.HighLevelConfig(hidden=(16, 8), learning_rate=1e-3)
    state = hl.init(jax.random.PRNGKey(5), D, *_stats(batch), cfg)
    for _ in range(3):
        state, _ = hl.update(state, batch)
    saved = flax.serialization.msgpack_restore(flax.serialization.msgpack_serialize(hl.to_state_dict(state)))
    restored = hl.from_state_dict(saved, cfg)
    assert restored.config == cfg and int(restored.step) == 3
    pred = np.asarray(hl.predict(state, batch["state"], batch["goal"]))
    np.testing.assert_array_equal(np.asarray(hl.predict(restored, batch["state"], batch["goal"])), pred)
    np.testing.assert_array_equal(np.asarray(hl.predict(saved, batch["state"], batch["goal"])), pred)  # the dict alone
    # Adam's state came back too: the next update is the same
    (a, ma), (b, mb) = hl.update(state, batch), hl.update(restored, batch)
    jax.tree.map(np.testing.assert_array_equal, jax.tree.map(np.asarray, a), jax.tree.map(np.asarray, b))
    assert float(ma["loss"]) == float(mb["loss"])
    assert hl.from_state_dict(saved).config.hidden == (16, 8)  # widths read from the weights
    with pytest.raises(ValueError, match="does not match"):
        hl.from_state_dict(saved, hl.HighLevelConfig(hidden=(16, 16)))


_DOT = re.compile(r"stablehlo\.dot(?:_general)?\b")


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_every_dot_carries_the_configured_precision(precision):
    hlo_name = {"float32": "HIGHEST", "bfloat16": "DEFAULT"}[precision]
    batch = _task(np.random.default_rng(5), 8)
    state = hl.init(jax.random.PRNGKey(6), D, *_stats(batch), hl.HighLevelConfig(hidden=(8,), matmul_precision=precision))
    other = "bfloat16" if precision == "float32" else "float32"
    with jax.default_matmul_precision(other):
        lowered = [hl.update.lower(state, batch), hl.evaluate.lower(state, batch),
                   hl.predict_jit.lower(state, batch["state"], batch["goal"]),
                   hl.update_many.lower(state, {k: v[None] for k, v in batch.items()})]
    for low in lowered:
        dots = [line for line in low.as_text().splitlines() if _DOT.search(line)]
        assert len(dots) >= 2
        assert all(f"precision = [{hlo_name}, {hlo_name}]" in line for line in dots), low.as_text()[:2000]
