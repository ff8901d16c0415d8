"""Running statistics for intrinsic motivation: observation normalisation and reward scaling.

* ``RunningMeanStd``: per-dimension mean and variance of a stream of batches, combined exactly with
  Chan et al.'s parallel algorithm. As in the RND authors' code (OpenAI baselines' ``RunningMeanStd``)
  the statistics start as a pseudo-sample of weight ``INITIAL_COUNT = 1e-4`` with mean 0 and variance
  1, so that normalising before any update is the identity and the first update does not divide by
  zero. After n real samples the mean is ``sum(x) / (n + 1e-4)``: off by a relative 1e-4 / n.
  The count is float32: past ~1.6e7 samples it rounds, and the statistics then behave like a moving
  average with a weight of ~1e-7 per sample instead of the exact mean, which is harmless.
* ``RewardScale``: the RND paper's normalisation of the intrinsic reward. Each env keeps a discounted
  intrinsic return ``ret <- gamma * ret + r`` that is never reset at episode ends (RND treats the
  intrinsic reward as non-episodic); the reward is divided by the running std of those returns, with
  no mean subtracted (subtracting a mean would turn a positive novelty bonus into a penalty for
  familiar states and change what the agent is asked to seek; dividing only sets its scale).

Pure functions of arrays; every one of them can be jitted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

INITIAL_COUNT = 1e-4
"""Weight of the (mean 0, variance 1) pseudo-sample the statistics start from (RND authors' code)."""

EPS = 1e-8
"""Added to the variance before its square root."""


@struct.dataclass
class RunningMeanStd:
    """Mean, (population) variance and sample count of everything seen so far."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init(shape: tuple[int, ...] = ()) -> RunningMeanStd:
    """Statistics of per-sample shape ``shape``: mean 0, variance 1, count ``INITIAL_COUNT``."""
    return RunningMeanStd(
        mean=jnp.zeros(shape, jnp.float32),
        var=jnp.ones(shape, jnp.float32),
        count=jnp.asarray(INITIAL_COUNT, jnp.float32),
    )


@jax.jit
def update(stats: RunningMeanStd, batch: jax.Array) -> RunningMeanStd:
    """Fold a batch ``(B, *shape)`` into the statistics (Chan et al.'s exact combination of moments)."""
    batch = jnp.asarray(batch, jnp.float32).reshape((-1, *stats.mean.shape))
    n = jnp.asarray(batch.shape[0], jnp.float32)
    batch_mean = jnp.mean(batch, axis=0)
    batch_var = jnp.mean(jnp.square(batch - batch_mean), axis=0)
    delta = batch_mean - stats.mean
    total = stats.count + n
    mean = stats.mean + delta * (n / total)
    m2 = stats.var * stats.count + batch_var * n + jnp.square(delta) * (stats.count * n / total)
    return RunningMeanStd(mean=mean, var=m2 / total, count=total)


def std(stats: RunningMeanStd) -> jax.Array:
    """``sqrt(var + EPS)``."""
    return jnp.sqrt(stats.var + EPS)


def normalize(stats: RunningMeanStd, x: jax.Array, clip: float = 5.0) -> jax.Array:
    """``clip((x - mean) / sqrt(var + 1e-8), -clip, clip)``."""
    return jnp.clip((x - stats.mean) / std(stats), -clip, clip)


# -- intrinsic reward scale (RND paper) ---------------------------------------------------------


@struct.dataclass
class RewardScale:
    """Per-env discounted intrinsic return ``ret`` (never reset) and the running statistics of it."""

    ret: jax.Array
    stats: RunningMeanStd
    gamma: float = struct.field(pytree_node=False)


def reward_scale_init(n_envs: int, gamma: float = 0.99) -> RewardScale:
    """A scale for ``n_envs`` parallel envs: zero returns, unit variance."""
    return RewardScale(ret=jnp.zeros((n_envs,), jnp.float32), stats=init(()), gamma=float(gamma))


@jax.jit
def scale_update(state: RewardScale, rewards: jax.Array) -> RewardScale:
    """Advance the returns by one step's rewards ``(n_envs,)`` (or ``(T, n_envs)``, T steps) and fold them in."""
    rewards = jnp.asarray(rewards, jnp.float32)

    def step(s: RewardScale, r: jax.Array) -> tuple[RewardScale, None]:
        ret = s.ret * s.gamma + r
        return s.replace(ret=ret, stats=update(s.stats, ret)), None

    if rewards.ndim == 1:
        return step(state, rewards)[0]
    return jax.lax.scan(step, state, rewards)[0]


def scaled(state: RewardScale, rewards: jax.Array) -> jax.Array:
    """``rewards / sqrt(var(ret) + 1e-8)``: no mean subtraction."""
    return rewards / std(state.stats)
