"""Exploration via Elliptical Episodic Bonuses (Henaff et al., 2022), as in thesis section 5.1.

* Within one episode, ``r_E3B(s_t) = phi(s_t)^T C_{t-1}^{-1} phi(s_t)`` with
  ``C_{t-1} = sum_{i<t} phi(s_i) phi(s_i)^T + lambda I`` (lambda = 0.1): a generalised ``1 / N_e(s)``.
  Each env keeps ``C^{-1}`` itself, ``cinv: (N, d, d)``, starting at ``I / lambda`` and updated by the
  Sherman-Morrison rank-one formula ``C^{-1} <- C^{-1} - (C^{-1} phi)(C^{-1} phi)^T / (1 + phi^T C^{-1} phi)``
  after the bonus is read (``bonus_and_update``): O(d^2) per step, no inverse ever taken.
  ``reset`` puts finished envs back to ``I / lambda`` at each episode start.
* ``phi`` is an encoder (2x256 ReLU, then linear to ``feature_dim``) trained, as in the E3B paper,
  with an inverse-dynamics objective: a head predicts ``a_t`` from ``concat(phi(s_t), phi(s_{t+1}))``.
  The paper's actions were discrete (cross-entropy); the maze actions are continuous in [-1, 1], so
  the head regresses them with MSE.
* ``feature_dim = 256``: the E3B paper uses an embedding as wide as the encoder's hidden layers (1024
  there); here that is 256. ``C^{-1}`` costs d^2 floats per env (256 KiB) and an O(d^2) update per step.

Off-policy rule: the bonus is episodic (it depends on the states of the episode so far, which a
sampled batch does not carry), so it is computed when the step is taken and stored with the
transition; the phase feeds ``phi`` of the state the step reached. Lifelong bonuses that depend on
the current predictor (RND, NovelD) are recomputed on each sampled batch instead.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi._fields import option
from gcpi.algorithms.tqc import MLP


@dataclasses.dataclass(frozen=True)
class E3BConfig:
    """E3B (the ``e3b`` section): encoder size and ridge are the thesis' (5.1)."""

    hidden: tuple[int, ...] = option((256, 256), "hidden widths of the encoder phi")
    feature_dim: int = option(256, "size d of phi(s), and of the per-env d x d inverse matrix", ge=1)
    inverse_hidden: tuple[int, ...] = option((256,), "hidden widths of the inverse-dynamics head")
    ridge: float = option(0.1, "lambda: C starts at lambda I", gt=0.0)
    learning_rate: float = option(3e-4, "Adam step size of encoder and inverse-dynamics head", gt=0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "inverse_hidden", tuple(int(h) for h in self.inverse_hidden))


@struct.dataclass
class E3BState:
    """Encoder and inverse-dynamics head parameters, their Adam state and an update counter."""

    encoder_params: dict
    inverse_params: dict
    opt_state: optax.OptState
    step: jax.Array
    config: E3BConfig = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def _nets(config: E3BConfig, act_dim: int) -> tuple[MLP, MLP]:
    return MLP(config.hidden, config.feature_dim), MLP(config.inverse_hidden, act_dim)


def _optimiser(config: E3BConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init(key: jax.Array, obs_dim: int, act_dim: int, config: E3BConfig = E3BConfig()) -> E3BState:
    """A fresh encoder for ``obs_dim`` observations and an inverse head for ``act_dim`` actions."""
    encoder, inverse = _nets(config, act_dim)
    k_enc, k_inv = jax.random.split(key)
    encoder_params = encoder.init(k_enc, jnp.zeros((1, obs_dim)))["params"]
    inverse_params = inverse.init(k_inv, jnp.zeros((1, 2 * config.feature_dim)))["params"]
    return E3BState(
        encoder_params=encoder_params,
        inverse_params=inverse_params,
        opt_state=_optimiser(config).init((encoder_params, inverse_params)),
        step=jnp.zeros((), jnp.int32),
        config=config,
        act_dim=act_dim,
    )


@jax.jit
def embed(state: E3BState, obs: jax.Array) -> jax.Array:
    """``phi(obs)``: ``(B, feature_dim)``."""
    return _nets(state.config, state.act_dim)[0].apply({"params": state.encoder_params}, obs)


def _inverse_loss(params: tuple[dict, dict], state: E3BState, obs, action, next_obs) -> jax.Array:
    encoder, inverse = _nets(state.config, state.act_dim)
    phi = encoder.apply({"params": params[0]}, obs)
    phi_next = encoder.apply({"params": params[0]}, next_obs)
    predicted = inverse.apply({"params": params[1]}, jnp.concatenate([phi, phi_next], axis=-1))
    return jnp.mean(jnp.square(predicted - action))


@jax.jit
def update(
    state: E3BState, obs: jax.Array, action: jax.Array, next_obs: jax.Array
) -> tuple[E3BState, dict[str, jax.Array]]:
    """One Adam step of encoder and head on the inverse-dynamics MSE of a batch of transitions."""
    params = (state.encoder_params, state.inverse_params)
    loss, grads = jax.value_and_grad(_inverse_loss)(params, state, obs, action, next_obs)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, params)
    encoder_params, inverse_params = optax.apply_updates(params, updates)
    new_state = state.replace(
        encoder_params=encoder_params, inverse_params=inverse_params, opt_state=opt_state, step=state.step + 1
    )
    return new_state, {"inverse_loss": loss}


# -- the episodic bonus ---------------------------------------------------------------------------


def episode_init(n_envs: int, d: int, ridge: float = 0.1) -> jax.Array:
    """``C^{-1} = I / lambda`` for each of ``n_envs`` envs: ``(n_envs, d, d)``."""
    return jnp.broadcast_to(jnp.eye(d, dtype=jnp.float32) / ridge, (n_envs, d, d))


@jax.jit
def bonus_and_update(cinv: jax.Array, phi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Bonus ``phi^T C^{-1} phi`` per env with ``C^{-1}`` before ``phi`` is added, then the rank-one update."""
    u = jnp.einsum("nij,nj->ni", cinv, phi)  # C^{-1} phi (C^{-1} is symmetric)
    bonus = jnp.sum(phi * u, axis=-1)
    cinv = cinv - u[:, :, None] * u[:, None, :] / (1.0 + bonus)[:, None, None]
    return bonus, cinv


@jax.jit
def reset(cinv: jax.Array, done_mask: jax.Array, ridge: float = 0.1) -> jax.Array:
    """``C^{-1}`` back to ``I / lambda`` for the envs where ``done_mask`` ``(N,)`` is True; others unchanged."""
    fresh = jnp.eye(cinv.shape[-1], dtype=cinv.dtype) / ridge
    return jnp.where(jnp.asarray(done_mask, bool)[:, None, None], fresh, cinv)


@jax.jit
def episodic_bonus(state: E3BState, cinv: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``bonus_and_update(cinv, embed(state, obs))``: one env step's bonuses ``(N,)`` and the new ``cinv``."""
    return bonus_and_update(cinv, embed(state, obs))
