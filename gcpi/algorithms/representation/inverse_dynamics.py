"""Inverse dynamics (Pathak et al., 2017) as a representation learner (thesis 4.2).

* ``z_t = f(s_t)`` (:mod:`encoder`) and a head ``g`` (one hidden layer of 256, as the ICM inverse
  model) predicts the action from both ends of a transition: ``a_hat = g([z_t, z_{t+1}])``.
* Loss: the MSE ``mean_{b, k} (a_hat - a_t)^2`` over the batch and the action's dimensions; the encoder
  is trained through the head (Adam, 3e-4). The maze actions are continuous in [-1, 1], so the head
  regresses them (ICM's discrete actions had a cross-entropy); E3B's ``phi`` is trained the same way.
* The later phases use ``z = f(s)``; the head is discarded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms.networks import MLP, pinned_precision
from gcpi.algorithms.representation import encoder
from gcpi.algorithms.representation.configs import InverseDynamicsConfig
from gcpi.algorithms.representation.encoder import EncoderConfig, EncoderParams


@struct.dataclass
class InverseDynamicsState:
    """Encoder and head parameters, their Adam state and an update counter."""

    encoder: EncoderParams
    head_params: dict
    opt_state: optax.OptState
    step: jax.Array
    config: InverseDynamicsConfig = struct.field(pytree_node=False)


def _optimiser(config: InverseDynamicsConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init(
    key: jax.Array, mean: jax.Array, std: jax.Array, act_dim: int, config: InverseDynamicsConfig | None = None,
    encoder_config: EncoderConfig | None = None,
) -> InverseDynamicsState:
    """A fresh encoder (inputs normalised by the dataset's ``mean``, ``std``) and a head for ``act_dim`` actions."""
    config = config or InverseDynamicsConfig()
    encoder_config = encoder_config or EncoderConfig()
    k_enc, k_head = jax.random.split(key)
    enc = encoder.init(k_enc, mean, std, encoder_config)
    head_params = MLP(config.head_hidden, act_dim).init(k_head, jnp.zeros((1, 2 * encoder_config.z_dim)))["params"]
    return InverseDynamicsState(
        encoder=enc, head_params=head_params, opt_state=_optimiser(config).init((enc.net, head_params)),
        step=jnp.zeros((), jnp.int32), config=config,
    )


def predict(enc: EncoderParams, head_params: dict, obs: jax.Array, next_obs: jax.Array) -> jax.Array:
    """``a_hat = g([f(s_t), f(s_t+1)])``: ``(B, act_dim)``."""
    z = jnp.concatenate([encoder.encode(enc, obs), encoder.encode(enc, next_obs)], axis=-1)  # (B, 2 z_dim)
    return encoder.apply_net(head_params, z)  # (B, act_dim)


def _loss(params: tuple[dict, dict], state: InverseDynamicsState, batch: dict[str, jax.Array]) -> jax.Array:
    a_hat = predict(state.encoder.replace(net=params[0]), params[1], batch["obs"], batch["next_obs"])  # (B, A)
    return jnp.mean(jnp.square(a_hat - batch["action"]))  # MSE over batch and action dims


@jax.jit
@pinned_precision
def update(
    state: InverseDynamicsState, batch: dict[str, jax.Array]
) -> tuple[InverseDynamicsState, dict[str, jax.Array]]:
    """One Adam step on the MSE of ``batch``'s ``obs``, ``action``, ``next_obs`` (``(B, ...)`` each)."""
    params = (state.encoder.net, state.head_params)
    loss, grads = jax.value_and_grad(_loss)(params, state, batch)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, params)
    net, head_params = optax.apply_updates(params, updates)
    new_state = state.replace(
        encoder=state.encoder.replace(net=net), head_params=head_params, opt_state=opt_state, step=state.step + 1
    )
    return new_state, {"inverse_loss": loss}
