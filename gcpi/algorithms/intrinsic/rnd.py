"""Random Network Distillation (Burda et al., 2018) as the thesis uses it (sections 2.4 and 5.1).

* A fixed, randomly initialised target ``f(s)`` (4x256 ReLU, then a linear layer to ``feature_dim``)
  and a trained predictor ``f_hat(s)`` (6x256 ReLU, then linear) see the same normalised observation
  ``s_hat = clip((s - mean) / std, -5, 5)``; mean and std are running statistics of every observation
  the agent has seen (``observe``), warmed up by ``warmup_steps`` random steps before learning.
* Novelty = ``||f(s_hat) - f_hat(s_hat)||^2``, the squared norm of eq. 2.9, *summed* over features.
  (The RND code averages over features instead; the reward scale below divides any constant factor
  out, so the two give the same normalised reward.)
* Intrinsic reward ``r = novelty(s') / avg(novelty)``: divided by the running average of the novelty
  (thesis 2.4; ``normalizer.RunningAverage``, and why not the RND paper's return std), updated by
  ``update_scale`` with the novelties of the agent's batches.
* The predictor is trained with Adam on the MSE (mean over batch and features) of its prediction on
  the agent's batches (``update``); the target is never trained.
* The networks' matrix products run at ``matmul_precision`` (default full float32, as on a CPU), pinned
  when ``novelty`` and ``update`` are traced: see ``tqc.MatmulPrecision``.

Off-policy rule: the novelty depends on the current predictor, so a replay learner must not store it.
The phase recomputes ``reward(state, batch["next_obs"])`` each time a batch is sampled (the stored
value would be stale: the predictor has since learned those states). Episodic bonuses (E3B) are the
opposite: computed when the step is taken and stored with the transition.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms.intrinsic import normalizer
from gcpi.algorithms.intrinsic.configs import RNDConfig
from gcpi.algorithms.intrinsic.normalizer import RunningAverage, RunningMeanStd
from gcpi.algorithms.networks import MLP, pinned_precision


@struct.dataclass
class RNDState:
    """Target (fixed) and predictor parameters, the predictor's Adam state, obs and reward statistics."""

    target_params: dict
    predictor_params: dict
    opt_state: optax.OptState
    obs_stats: RunningMeanStd
    reward_scale: RunningAverage
    step: jax.Array
    config: RNDConfig = struct.field(pytree_node=False)


def _nets(config: RNDConfig) -> tuple[MLP, MLP]:
    return MLP(config.target_hidden, config.feature_dim), MLP(config.predictor_hidden, config.feature_dim)


def _optimiser(config: RNDConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init(key: jax.Array, obs_dim: int, config: RNDConfig | None = None) -> RNDState:
    """Fresh networks for ``obs_dim`` observations (the default config where ``None``)."""
    config = config or RNDConfig()
    target, predictor = _nets(config)
    k_target, k_predictor = jax.random.split(key)
    dummy = jnp.zeros((1, obs_dim))
    predictor_params = predictor.init(k_predictor, dummy)["params"]
    return RNDState(
        target_params=target.init(k_target, dummy)["params"],
        predictor_params=predictor_params,
        opt_state=_optimiser(config).init(predictor_params),
        obs_stats=normalizer.init((obs_dim,)),
        reward_scale=normalizer.average_init(config.scale_decay),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def _errors(state: RNDState, predictor_params: dict, obs: jax.Array) -> jax.Array:
    """Squared errors ``(B, feature_dim)`` of the predictor against the target on normalised obs."""
    target, predictor = _nets(state.config)
    x = normalizer.normalize(state.obs_stats, obs, state.config.obs_clip)
    goal = jax.lax.stop_gradient(target.apply({"params": state.target_params}, x))
    return jnp.square(goal - predictor.apply({"params": predictor_params}, x))


@jax.jit
@pinned_precision
def novelty(state: RNDState, obs: jax.Array) -> jax.Array:
    """Raw novelty ``||f(s_hat) - f_hat(s_hat)||^2`` (summed over features) of a batch: ``(B,)``."""
    return jnp.sum(_errors(state, state.predictor_params, obs), axis=-1)


@jax.jit
@pinned_precision
def update(state: RNDState, obs: jax.Array) -> tuple[RNDState, dict[str, jax.Array]]:
    """One Adam step of the predictor on the MSE over a batch of observations ``(B, obs_dim)``."""
    loss, grads = jax.value_and_grad(lambda p: jnp.mean(_errors(state, p, obs)))(state.predictor_params)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, state.predictor_params)
    new_state = state.replace(
        predictor_params=optax.apply_updates(state.predictor_params, updates),
        opt_state=opt_state,
        step=state.step + 1,
    )
    return new_state, {"rnd_loss": loss}


@jax.jit
def observe(state: RNDState, obs: jax.Array) -> RNDState:
    """Fold observations ``(B, obs_dim)`` (each env step's, warm-up included) into the obs statistics."""
    return state.replace(obs_stats=normalizer.update(state.obs_stats, obs))


@jax.jit
def update_scale(state: RNDState, novelties: jax.Array) -> RNDState:
    """Fold a batch of raw novelties into the running average that scales the reward."""
    return state.replace(reward_scale=normalizer.average_update(state.reward_scale, novelties))


@jax.jit
def reward(state: RNDState, next_obs: jax.Array) -> jax.Array:
    """The intrinsic reward ``novelty(s') / avg(novelty)``: ``(B,)``; recompute it per sampled batch."""
    return normalizer.scaled(state.reward_scale, novelty(state, next_obs))
