"""Running statistics for intrinsic motivation: observation normalisation and reward scaling.

* ``RunningMeanStd``: per-dimension mean and variance of a stream of batches, combined exactly with
  Chan et al.'s parallel algorithm. As in the RND authors' code (OpenAI baselines' ``RunningMeanStd``)
  the statistics start as a pseudo-sample of weight ``INITIAL_COUNT = 1e-4`` with mean 0 and variance
  1, so that normalising before any update is the identity and the first update does not divide by
  zero. After n real samples the mean is ``sum(x) / (n + 1e-4)``: off by a relative 1e-4 / n.
  The count is float32: past ~1.6e7 samples it rounds, and the statistics then behave like a moving
  average with a weight of ~1e-7 per sample instead of the exact mean, which is harmless.
* ``RunningAverage``: the scale of the intrinsic reward. Thesis 2.4: "RND divides the intrinsic
  reward by its running average". An exponential moving average of the raw novelty, bias-corrected
  as in Adam (``value / (1 - decay^t)``), so it follows the novelty as the predictor learns. Chosen
  over the RND paper's std of the cumulative discounted intrinsic return, which was measured first
  (PointMaze U, TQC): its all-time statistics keep the first, untrained predictor's novelties (about
  100x the later ones), so the reward shrank to ~1e-4 per step, the entropy term drowned it and
  coverage stalled (0.53 after 12k steps). PPO (the RND paper's learner) normalises advantages and
  does not mind; a max-entropy off-policy learner does.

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


# -- intrinsic reward scale (thesis 2.4) ----------------------------------------------------------


@struct.dataclass
class RunningAverage:
    """Exponential moving average of a stream of batch means, with Adam's bias correction."""

    value: jax.Array
    weight: jax.Array  # 1 - decay^t: the mass the average has gathered
    decay: float = struct.field(pytree_node=False)


def average_init(decay: float = 0.99) -> RunningAverage:
    """An empty average; ``decay`` per update (the average spans about ``1 / (1 - decay)`` updates)."""
    return RunningAverage(value=jnp.zeros((), jnp.float32), weight=jnp.zeros((), jnp.float32), decay=float(decay))


@jax.jit
def average_update(state: RunningAverage, x: jax.Array) -> RunningAverage:
    """Fold in the mean of the batch ``x``: ``v <- decay v + (1 - decay) mean(x)``."""
    d = state.decay
    return state.replace(value=d * state.value + (1 - d) * jnp.mean(jnp.asarray(x, jnp.float32)),
                         weight=d * state.weight + (1 - d))


def average(state: RunningAverage) -> jax.Array:
    """The bias-corrected average ``value / weight``; 1 before the first update."""
    return jnp.where(state.weight > 0, state.value / jnp.maximum(state.weight, 1e-30), 1.0)


def scaled(state: RunningAverage, rewards: jax.Array) -> jax.Array:
    """``rewards / (average + 1e-8)``: no mean subtracted, the bonus stays positive."""
    return rewards / (average(state) + EPS)
