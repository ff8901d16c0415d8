"""Temporal distance (thesis eq. 2.15 and 5.2.2, after Mendonca et al., 2021), with negative states.

* A batch is one episode: its states ``s_{t_1}, ..., s_{t_L}`` (all of a 1000-step episode in the
  thesis, "every state pairing results in a 1000x1000 matrix"). Every ordered pair ``(i, j)`` of them
  is a term of eq. 2.15, the squared representation distance regressed onto the steps between them::

      d_ij = ||f(s_{t_i}) - f(s_{t_j})||^2,   term_ij = | d_ij - |t_i - t_j| |

  (the diagonal is in the matrix with target 0, as in the thesis' L x L matrix).
* Negatives (thesis 5.2.2): ``M`` states ``n_1..n_M`` (cheated, random, uniform or GMM-scored; the
  samplers are ``negatives``') are "added to the current batch and every proper state gets a target
  distance of 1000 timesteps" to them: each pair (episode state, negative) is a term
  ``| ||f(s_{t_i}) - f(n_m)||^2 - D |`` with ``D = negative_distance``. Both orders ``(i, m)`` and
  ``(m, i)`` are entries of the batch's matrix, as ``(i, j)`` and ``(j, i)`` are, so each such pair
  counts twice; two negatives get no target (two unreachable states need not be far apart), so the
  negative-negative block is left out. The loss is the mean over the matrix's entries::

      L = (sum_ij term_ij + 2 w sum_im |d_im - D|) / (L^2 + 2 L M)

  ``w = negative_weight`` (1 = the thesis: one entry, one term) scales the negatives' terms alone.
  Mendonca et al.'s code (orybkin/lexa, ``get_dynamical_distance_loss``) instead adds the mean over
  negatives to the mean over positives (equal halves); ``w`` can emulate that (``w = L / 2M``).
* Episodes of different lengths: a batch has a fixed number of rows ``n_states`` (one compile); the
  sampler (:func:`episode_indices`) takes every state of an episode no longer than that, padding the
  rest (``valid = False``: no term), and a random subset (uniform without replacement, sorted) of a
  longer one. The thesis' episodes are all 1000 steps with ``n_states = 1000``: every state, no padding.
* Adam (3e-4) on the encoder; no projection head (the loss is on ``z`` itself).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gcpi.algorithms.networks import pinned_precision
from gcpi.algorithms.representation import encoder
from gcpi.algorithms.representation.configs import MAX_STATES, TemporalDistanceConfig  # noqa: F401 (re-exported)
from gcpi.algorithms.representation.encoder import EncoderConfig, EncoderParams


@struct.dataclass
class TemporalDistanceState:
    """Encoder parameters, their Adam state and an update counter."""

    encoder: EncoderParams
    opt_state: optax.OptState
    step: jax.Array
    config: TemporalDistanceConfig = struct.field(pytree_node=False)


def _optimiser(config: TemporalDistanceConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init(
    key: jax.Array, mean: jax.Array, std: jax.Array, config: TemporalDistanceConfig | None = None,
    encoder_config: EncoderConfig | None = None,
) -> TemporalDistanceState:
    """A fresh encoder, its inputs normalised by the dataset's ``mean``, ``std``."""
    config = config or TemporalDistanceConfig()
    enc = encoder.init(key, mean, std, encoder_config)
    return TemporalDistanceState(
        encoder=enc, opt_state=_optimiser(config).init(enc.net), step=jnp.zeros((), jnp.int32), config=config)


# -- the loss -------------------------------------------------------------------------------------


def temporal_distance_loss(
    z: jax.Array, time: jax.Array, valid: jax.Array, z_negative: jax.Array | None = None,
    negative_distance: float = 1000.0, negative_weight: float = 1.0,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Eq. 2.15 over every pair of one episode's ``z`` ``(L, z_dim)`` at steps ``time`` ``(L,)`` (rows with
    ``valid`` False left out), plus the negatives' terms for ``z_negative`` ``(M, z_dim)``; and metrics."""
    d = encoder.squared_distances(z, z)  # (L, L): ||z_i - z_j||^2
    t = time.astype(jnp.float32)
    target = jnp.abs(t[:, None] - t[None, :])  # (L, L): |t_i - t_j|
    pairs = valid[:, None] & valid[None, :]  # (L, L)
    pair_terms = jnp.where(pairs, jnp.abs(d - target), 0.0)  # (L, L)
    n_pairs = jnp.sum(pairs)
    metrics = {"pair_error": jnp.sum(pair_terms) / n_pairs}
    total, count = jnp.sum(pair_terms), n_pairs.astype(jnp.float32)
    if z_negative is not None and z_negative.shape[0] > 0:
        d_neg = encoder.squared_distances(z, z_negative)  # (L, M): ||z_i - z_neg_m||^2
        neg_terms = jnp.where(valid[:, None], jnp.abs(d_neg - negative_distance), 0.0)  # (L, M)
        n_neg = jnp.sum(valid) * z_negative.shape[0]
        total = total + 2.0 * negative_weight * jnp.sum(neg_terms)  # (i, m) and (m, i)
        count = count + 2.0 * n_neg
        metrics["negative_error"] = jnp.sum(neg_terms) / n_neg
        metrics["negative_sq_distance"] = jnp.sum(jnp.where(valid[:, None], d_neg, 0.0)) / n_neg
    metrics["loss"] = total / count
    return metrics["loss"], metrics


def _loss(net: dict, state: TemporalDistanceState, batch: dict[str, jax.Array]) -> tuple[jax.Array, dict]:
    enc = state.encoder.replace(net=net)
    z = encoder.encode(enc, batch["obs"])  # (L, z_dim)
    negatives = batch.get("negatives")
    z_negative = None if negatives is None else encoder.encode(enc, negatives)  # (M, z_dim)
    valid = batch.get("valid", jnp.ones(z.shape[0], bool))
    c = state.config
    return temporal_distance_loss(z, batch["time"], valid, z_negative, c.negative_distance, c.negative_weight)


@jax.jit
@pinned_precision
def update(
    state: TemporalDistanceState, batch: dict[str, jax.Array]
) -> tuple[TemporalDistanceState, dict[str, jax.Array]]:
    """One Adam step on one episode's batch: ``obs`` ``(L, obs_dim)``, ``time`` ``(L,)``, optional ``valid``
    ``(L,)`` and ``negatives`` ``(M, obs_dim)``."""
    grads, metrics = jax.grad(_loss, has_aux=True)(state.encoder.net, state, batch)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, state.encoder.net)
    new_state = state.replace(
        encoder=state.encoder.replace(net=optax.apply_updates(state.encoder.net, updates)),
        opt_state=opt_state, step=state.step + 1,
    )
    return new_state, {f"temporal_{k}": v for k, v in metrics.items()}


# -- drawing one episode's states (host side) -----------------------------------------------------


def episode_indices(rng: np.random.Generator, length: int, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``(n_states,)`` of the states a batch takes from an episode of ``length`` states, and which
    are real: all of them (padded with ``valid = False``) if ``length <= n_states``, else a sorted
    uniform subset without replacement."""
    if length < 1 or n_states < 1:
        raise ValueError("need length >= 1 and n_states >= 1")
    if length <= n_states:
        steps = np.arange(n_states)
        return np.where(steps < length, steps, 0), steps < length
    return np.sort(rng.choice(length, size=n_states, replace=False)), np.ones(n_states, bool)


def pair_indices(time: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every ordered pair ``(i, j)`` of the valid rows of a batch and its target ``|t_i - t_j|``: the
    terms of eq. 2.15 the loss sums (``L^2`` of them for ``L`` valid rows)."""
    rows = np.flatnonzero(valid)
    i, j = (a.ravel() for a in np.meshgrid(rows, rows, indexing="ij"))
    return i, j, np.abs(time[i] - time[j])


def episode_batch(
    rng: np.random.Generator, obs: Any, n_states: int, negatives: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """One batch from one episode's states ``obs`` ``(length, obs_dim)`` (e.g. ``Dataset.episode(p)["obs"]``)."""
    time, valid = episode_indices(rng, len(obs), n_states)
    batch = {"obs": np.asarray(obs[time], np.float32), "time": time.astype(np.int32), "valid": valid}
    if negatives is not None:
        batch["negatives"] = np.asarray(negatives, np.float32)
    return batch
