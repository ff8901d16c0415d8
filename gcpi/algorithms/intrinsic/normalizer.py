"""Running statistics for intrinsic motivation: observation normalisation and reward scaling.

* ``RunningMeanStd``: per-dimension mean and (population) variance of a stream of batches, combined
  with Chan et al.'s parallel update, exact over any run length. As in the RND authors' code (OpenAI
  baselines' ``RunningMeanStd``) the statistics start as a pseudo-sample of weight ``INITIAL_COUNT =
  1e-4`` with mean 0 and variance 1, so that normalising before any update is the identity and the
  first update does not divide by zero. After n real samples the mean is ``sum(x) / (n + 1e-4)``:
  off by a relative 1e-4 / n.

  Why not plain float32 (the RND authors' statistics are float64 numpy on the host; a jax device
  runs without x64): a float32 count stops growing at 2^24 samples (2^26 in blocks of 4), after
  which the variance only grows (measured: std 2.08x the true one after 1e8 samples of N(0, 1));
  and even with an exact count, once n is large each update's increment ``(n_batch / n) * delta``
  falls below half a float32 ulp of the mean and is rounded away (one row per update, a mean
  near 3: past ~2e7 samples), so the statistics stop following a drifting state distribution
  (measured: a drifting mean 26% off after 1e8 samples). The thesis' dataset run is 1e8 env
  steps. So here the count is an exact integer in two int32 words (``count + 2^30 count_hi``: no
  overflow before 2^61 samples), and mean and variance are each a float32 pair ``value +
  value_lo`` to which every increment is added by compensated summation built on Knuth's TwoSum
  (an error-free transformation): the rounding error of each addition is kept in ``_lo`` and
  added back, so no increment is lost. Readers use ``mean`` and ``var`` (the
  pair's leading float32; ``_lo`` is below half its ulp). Measured (``tests/test_intrinsic.py``):
  after 1e8 samples fed one or four rows at a time (1.1e9 in 512-row batches), stationary and
  drifting, the count is exact and mean and std are within 5e-8 of numpy's float64 moments; the
  float32 version's std was 2.09x the truth there. The cost is some thirty elementwise float32
  operations per update, inside the caller's jit (~0.05 us per update in a scan on this CPU; no
  measurable change in ``motivation.observe``'s per-step time).
* ``RunningAverage``: the scale of the intrinsic reward. Thesis 2.4: "RND divides the intrinsic
  reward by its running average". An exponential moving average of the raw novelty, bias-corrected
  as in Adam (``value / (1 - decay^t)``), so it follows the novelty as the predictor learns. Chosen
  over the RND paper's std of the cumulative discounted intrinsic return, which was measured first
  (PointMaze U, TQC): its all-time statistics keep the first, untrained predictor's novelties (about
  100x the later ones), so the reward shrank to ~1e-4 per step, the entropy term drowned it and
  coverage stalled (0.53 after 12k steps). PPO (the RND paper's learner) normalises advantages and
  does not mind; a max-entropy off-policy learner does. (An EMA does not suffer the all-time
  statistics' rounding: its weights stay near ``1 - decay``.)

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

COUNT_BASE = 2**30
"""The low count word holds the samples modulo this; the high word counts its multiples."""


@struct.dataclass
class RunningMeanStd:
    """Mean, (population) variance and exact sample count of everything seen so far.

    ``mean + mean_lo`` and ``var + var_lo`` are compensated float32 pairs; the count is
    ``count + COUNT_BASE * count_hi`` real samples (``n_samples``), the pseudo-sample not included."""

    mean: jax.Array
    var: jax.Array
    mean_lo: jax.Array
    var_lo: jax.Array
    count: jax.Array  # int32: real samples modulo COUNT_BASE
    count_hi: jax.Array  # int32: real samples // COUNT_BASE


def init(shape: tuple[int, ...] = ()) -> RunningMeanStd:
    """Statistics of per-sample shape ``shape``: the pseudo-sample only (mean 0, variance 1, no sample)."""
    zeros = jnp.zeros(shape, jnp.float32)
    return RunningMeanStd(mean=zeros, var=jnp.ones(shape, jnp.float32), mean_lo=zeros, var_lo=zeros,
                          count=jnp.zeros((), jnp.int32), count_hi=jnp.zeros((), jnp.int32))


def n_samples(stats: RunningMeanStd) -> int:
    """The exact number of real samples folded in (on the host: a Python int)."""
    return int(stats.count) + COUNT_BASE * int(stats.count_hi)


def _weight(count: jax.Array, count_hi: jax.Array) -> jax.Array:
    """Samples plus the pseudo-sample, as float32 (its rounding, < 6e-8 relative, does not accumulate)."""
    return count_hi.astype(jnp.float32) * COUNT_BASE + count.astype(jnp.float32) + INITIAL_COUNT


def _two_sum(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``s, e`` with ``s = fl(a + b)`` and ``s + e == a + b`` exactly (Knuth's TwoSum, any magnitudes)."""
    s = a + b
    b_part = s - a
    return s, (a - (s - b_part)) + (b - b_part)


def _add(hi: jax.Array, lo: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The compensated pair ``hi + lo`` plus ``x``, renormalised so that ``|lo| <= ulp(hi) / 2``."""
    s, e = _two_sum(hi, x)
    return _two_sum(s, lo + e)


@jax.jit
def update(stats: RunningMeanStd, batch: jax.Array) -> RunningMeanStd:
    """Fold a batch ``(B, *shape)`` into the statistics (Chan et al.'s combination of moments).

    In increment form, with ``w = B / (n + B)``: ``mean += w delta`` and
    ``var += w (var_B - var + (1 - w) delta^2)``, ``delta = mean_B - mean``; each increment is added
    to its compensated pair, so none is rounded away however large ``n`` grows."""
    batch = jnp.asarray(batch, jnp.float32).reshape((-1, *stats.mean.shape))
    n = batch.shape[0]
    if n == 0:
        return stats
    if n >= COUNT_BASE:
        raise ValueError(f"a batch of {n} samples exceeds the count word ({COUNT_BASE})")
    low = stats.count + n  # < 2^31: no int32 overflow
    count, count_hi = low % COUNT_BASE, stats.count_hi + low // COUNT_BASE
    before, after = _weight(stats.count, stats.count_hi), _weight(count, count_hi)
    w, keep = n / after, before / after
    batch_mean = jnp.mean(batch, axis=0)
    batch_var = jnp.mean(jnp.square(batch - batch_mean), axis=0)
    delta = (batch_mean - stats.mean) - stats.mean_lo
    mean, mean_lo = _add(stats.mean, stats.mean_lo, w * delta)
    var, var_lo = _add(stats.var, stats.var_lo, w * (batch_var - stats.var + keep * jnp.square(delta)))
    return RunningMeanStd(mean=mean, var=var, mean_lo=mean_lo, var_lo=var_lo, count=count, count_hi=count_hi)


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
