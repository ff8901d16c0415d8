"""Matmul precision: every dot the learners trace carries the configured precision (CPU, from StableHLO).

On recent NVIDIA GPUs JAX's default precision lets float32 dots run as TF32, so unpinned learners
would compute something else on a GPU worker than these CPU tests check. A CPU ignores the setting,
so the tests read the lowered StableHLO, where an unpinned dot says ``precision = [DEFAULT, DEFAULT]``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi.algorithms import replay, tqc
from gcpi.algorithms.intrinsic import e3b, motivation, rnd
from gcpi.phases import online
from gcpi.platform.config.loading import ConfigError, from_dict

# config value -> the precision StableHLO prints for it
HLO_NAME = {"float32": "HIGHEST", "tensorfloat32": "HIGH", "bfloat16": "DEFAULT"}
# an outer jax.default_matmul_precision context the learner's own setting must override
OTHER = {"float32": "bfloat16", "tensorfloat32": "float32", "bfloat16": "float32"}

_DOT = re.compile(r"stablehlo\.dot(?:_general)?\b")
_PRECISION = re.compile(r"precision = \[(\w+), (\w+)\]")

OBS, ACT, BATCH = 5, 2, 8


def dot_precisions(lowered: jax.stages.Lowered) -> list[tuple[str, ...]]:
    """The operand precisions of every dot in a lowered function's StableHLO (``()`` where none is set)."""
    found = []
    for line in lowered.as_text().splitlines():
        if _DOT.search(line):
            match = _PRECISION.search(line)
            found.append(match.groups() if match else ())
    return found


def assert_pinned(lowered: jax.stages.Lowered, precision: str, at_least: int) -> None:
    dots = dot_precisions(lowered)
    assert len(dots) >= at_least, f"expected at least {at_least} dots, found {len(dots)}"
    expected = (HLO_NAME[precision],) * 2
    assert all(d == expected for d in dots), f"{sum(d != expected for d in dots)} of {len(dots)} dots not {expected}"


def _batch(rng: np.random.Generator, n: int = BATCH) -> dict[str, jax.Array]:
    data = {"obs": rng.normal(size=(n, OBS)), "action": rng.uniform(-1, 1, (n, ACT)), "reward": rng.normal(size=n),
            "next_obs": rng.normal(size=(n, OBS)), "done": np.zeros(n)}
    return {k: jnp.asarray(v, jnp.float32) for k, v in data.items()}


def _settings() -> list[tuple[str | None, str]]:
    """(config value, None for the default config; the precision its dots must carry)."""
    return [(None, "float32")] + [(p, p) for p in typing.get_args(tqc.MatmulPrecision)]


def _outer(configured: str | None, expected: str) -> contextlib.AbstractContextManager:
    """The default config is lowered as a user would (no context); a set value under a contrary context."""
    return jax.default_matmul_precision(OTHER[expected]) if configured else contextlib.nullcontext()


def _kw(configured: str | None) -> dict[str, str]:
    return {} if configured is None else {"matmul_precision": configured}


@pytest.mark.parametrize(("configured", "expected"), _settings())
def test_tqc_update_act_and_fused_step_pin_every_dot(configured, expected):
    cfg = tqc.TQCConfig(hidden=(16, 16), batch_size=BATCH, **_kw(configured))
    state = tqc.init(jax.random.PRNGKey(0), OBS, ACT, cfg)
    rng = np.random.default_rng(0)
    batch = _batch(rng)
    buffer = replay.add(replay.init(32, OBS, ACT), _batch(rng, 16))
    obs, key = batch["obs"][:2], jax.random.PRNGKey(1)
    with _outer(configured, expected):
        # a traced with_metrics keeps both branches of the metrics cond in the program
        assert_pinned(tqc.update.lower(state, batch, jnp.asarray(True)), expected, at_least=20)
        assert_pinned(tqc.act.lower(state, obs, key), expected, at_least=3)
        assert_pinned(tqc.act.lower(state, obs, key, deterministic=True), expected, at_least=3)
        # the online loop's one dispatch per env step: insert, updates, act
        step = online.train_and_act.lower(state, None, buffer, transitions=_batch(rng, 2), obs=obs, key=key,
                                          n_updates=2, with_metrics=True)
        assert_pinned(step, expected, at_least=23)


@pytest.mark.parametrize(("configured", "expected"), _settings())
def test_intrinsic_learners_pin_every_dot(configured, expected):
    rnd_state = rnd.init(jax.random.PRNGKey(0), OBS, rnd.RNDConfig(
        target_hidden=(8, 8), predictor_hidden=(8, 8, 8), feature_dim=4, **_kw(configured)))
    e3b_state = e3b.init(jax.random.PRNGKey(1), OBS, ACT, e3b.E3BConfig(
        hidden=(8,), feature_dim=4, inverse_hidden=(8,), **_kw(configured)))
    batch = _batch(np.random.default_rng(1))
    cinv = e3b.episode_init(BATCH, 4)
    with _outer(configured, expected):
        assert_pinned(rnd.novelty.lower(rnd_state, batch["obs"]), expected, at_least=6)
        assert_pinned(rnd.reward.lower(rnd_state, batch["obs"]), expected, at_least=6)
        assert_pinned(rnd.update.lower(rnd_state, batch["obs"]), expected, at_least=12)
        assert_pinned(e3b.embed.lower(e3b_state, batch["obs"]), expected, at_least=2)
        assert_pinned(e3b.update.lower(e3b_state, batch["obs"], batch["action"], batch["next_obs"]), expected,
                      at_least=8)
        # the encoder's dots (one function body, called for s' and, at an episode's first step, for s)
        # and the Sherman-Morrison products C^-1 phi of the fold and of the bonus
        first = jnp.arange(BATCH) % 2 == 0
        assert_pinned(e3b.episodic_bonus.lower(e3b_state, cinv, batch["obs"], batch["next_obs"], first), expected,
                      at_least=4)


def test_the_explore_step_pins_every_dot_by_default():
    """The exploration phase's device work (TQC with NovelD+E3B riding on each batch) with default configs."""
    agent = tqc.init(jax.random.PRNGKey(0), OBS, ACT, tqc.TQCConfig(hidden=(16,), batch_size=BATCH))
    m = motivation.init(jax.random.PRNGKey(1), "noveld_e3b", OBS, ACT, 2,
                        rnd.RNDConfig(target_hidden=(8,), predictor_hidden=(8,), feature_dim=4),
                        e3b_config=e3b.E3BConfig(hidden=(8,), feature_dim=4, inverse_hidden=(8,)))
    rng = np.random.default_rng(2)
    buffer = replay.add(replay.init(32, OBS, ACT), _batch(rng, 16))
    obs, next_obs = _batch(rng, 2)["obs"], _batch(rng, 2)["next_obs"]
    step = online.train_and_act.lower(agent, m, buffer, transitions=None, obs=obs, key=jax.random.PRNGKey(3),
                                      n_updates=2, with_metrics=True, aux_step=motivation.on_batch)
    assert_pinned(step, "float32", at_least=30)
    assert_pinned(motivation.observe.lower(m, obs, next_obs, jnp.zeros(2, bool), True), "float32", at_least=5)


def test_the_precision_option_is_one_documented_literal_in_every_config():
    names = typing.get_args(tqc.MatmulPrecision)
    assert names == ("float32", "tensorfloat32", "bfloat16")
    for config in (tqc.TQCConfig, rnd.RNDConfig, e3b.E3BConfig):
        hints = typing.get_type_hints(config)
        assert typing.get_args(hints["matmul_precision"]) == names, config
        assert config().matmul_precision == "float32"
        assert {f.name: f for f in dataclasses.fields(config)}["matmul_precision"].metadata["doc"]
        with pytest.raises(ValueError, match="matmul_precision must be one of"):
            config(matmul_precision="highest")


def test_yaml_sets_the_precision_per_section_and_rejects_unknown_names():
    cfg = from_dict({"phase": "explore", "tqc": {"matmul_precision": "tensorfloat32"},
                     "rnd": {"matmul_precision": "bfloat16"}})
    assert (cfg.tqc.matmul_precision, cfg.rnd.matmul_precision, cfg.e3b.matmul_precision) == (
        "tensorfloat32", "bfloat16", "float32")
    with pytest.raises(ConfigError, match="e3b.matmul_precision"):
        from_dict({"phase": "explore", "e3b": {"matmul_precision": "tf32"}})
