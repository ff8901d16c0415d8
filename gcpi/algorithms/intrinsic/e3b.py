"""Exploration via Elliptical Episodic Bonuses (Henaff et al., 2022), as in thesis section 5.1.

* Which state is scored. An episode is ``s_0`` (the reset state), ``s_1``, ... The transition
  ``(s_t, a_t, s_{t+1})`` is scored at its ``s' = s_{t+1}``: raw bonus
  ``b = phi(s_{t+1})^T C_t^{-1} phi(s_{t+1})``, ``C_t = lambda I + sum_{i=0..t} phi(s_i) phi(s_i)^T``
  over every earlier state of the episode, the reset state included (lambda = 0.1): thesis 5.1's
  ``r_E3B(s_t) = phi(s_t)^T C_{t-1}^{-1} phi(s_t)`` with ``s_t`` the state the step reached, a
  generalised ``1 / N_e(s)``. The reset state ``s_0`` is no transition's ``s'``, so it is never
  rewarded (the authors' bonus 0 for it), but it enters ``C`` before ``s_1`` is scored
  (``episodic_bonus(..., first)``). This follows the E3B authors' actor (facebookresearch/e3b,
  ``e3b_minihack/src/utils.py``, ``act``): after an episode ends, ``C^-1`` is reset, the reset
  observation's embedding goes through the rank-one update and then ``if step == 0: b = 0``.
  Deviations, and why: thesis 5.1 sums ``C`` from the episode's first state, which so scores
  against ``lambda I`` alone (the raw bonus was ~6000 there); the authors' code is followed
  instead. Their actor embeds the observation *before* the env step and stores that bonus as the
  step's reward (the reward of ``a_t`` is the bonus of ``s_t``, one step late, as in the thesis'
  NovelD+E3B formula ``r_E3B(s_t)`` beside ``r_RND(s_{t+1})``; an episode's final state, hidden by
  their auto-resetting env, is never scored); here the reward of ``a_t`` is the bonus of the state
  ``a_t`` reached, final states included, as for RND's ``r(s')``.
* Each env keeps ``C^{-1}`` itself, ``cinv: (N, d, d)``, starting at ``I / lambda`` and updated by the
  Sherman-Morrison rank-one formula ``C^{-1} <- C^{-1} - (C^{-1} phi)(C^{-1} phi)^T / (1 + phi^T C^{-1} phi)``
  after the bonus is read (``bonus_and_update``; ``fold`` for a state that gets no bonus): O(d^2)
  per step, no inverse ever taken. ``reset`` puts finished envs back to ``I / lambda``.
* Scale. The raw bonus spans orders of magnitude (measured in the AntMaze when it was used raw:
  ~6000 at an episode's first step, ~69 per step on average, against ~1 for the normalised RND
  reward; velocity dimensions dominate ``phi``), so the agent gets ``b / std(b)``: the raw bonus
  divided by the running (population) standard deviation of every raw bonus so far, mean not
  subtracted (the bonus stays positive). The authors' learner does the same with
  ``--reward_norm int``, their README's setting (``e3b_minihack/src/algos/e3b.py``, ``learn``:
  ``model.update_running_moments(intrinsic_rewards); std = model.get_running_std();
  intrinsic_rewards /= std``; in ``e3b_minihack/src/models.py`` ``get_running_std`` is
  ``sqrt(reward_m2 / reward_count)``). Here the statistics (``E3BState.bonus_stats``, an exact
  ``normalizer.RunningMeanStd``) take in each raw bonus once, when its step is taken
  (``observe_bonus``), as theirs take in each bonus once; the division (``scaled_bonus``) is
  applied when a batch is sampled, so the whole batch shares the current scale.
* ``phi`` is an encoder (2x256 ReLU, then linear to ``feature_dim``) trained, as in the E3B paper,
  with an inverse-dynamics objective: a head predicts ``a_t`` from ``concat(phi(s_t), phi(s_{t+1}))``.
  The paper's actions were discrete (cross-entropy); the maze actions are continuous in [-1, 1], so
  the head regresses them with MSE.
* ``feature_dim = 256``: the E3B paper uses an embedding as wide as the encoder's hidden layers (1024
  there); here that is 256. ``C^{-1}`` costs d^2 floats per env (256 KiB) and an O(d^2) update per step.

Off-policy rule: the bonus is episodic (it depends on the states of the episode so far, which a
sampled batch does not carry), so the raw bonus is computed when the step is taken and stored with
the transition; only its scale is applied at sampling time. Lifelong bonuses that depend on the
current predictor (RND, NovelD) are recomputed on each sampled batch instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms.intrinsic import normalizer
from gcpi.algorithms.intrinsic.configs import E3BConfig
from gcpi.algorithms.intrinsic.normalizer import RunningMeanStd
from gcpi.algorithms.networks import MLP, pinned_precision


@struct.dataclass
class E3BState:
    """Encoder and inverse-dynamics head parameters, their Adam state, an update counter and the
    running statistics of the raw bonuses (their std scales the reward)."""

    encoder_params: dict
    inverse_params: dict
    opt_state: optax.OptState
    step: jax.Array
    bonus_stats: RunningMeanStd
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
        bonus_stats=normalizer.init(()),
        config=config,
        act_dim=act_dim,
    )


@jax.jit
@pinned_precision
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
@pinned_precision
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
def fold(cinv: jax.Array, phi: jax.Array, mask: jax.Array) -> jax.Array:
    """``phi`` enters ``C`` (the rank-one update) where ``mask`` ``(N,)`` is True; no bonus is read."""
    return jnp.where(jnp.asarray(mask, bool)[:, None, None], bonus_and_update(cinv, phi)[1], cinv)


@jax.jit
def reset(cinv: jax.Array, done_mask: jax.Array, ridge: float = 0.1) -> jax.Array:
    """``C^{-1}`` back to ``I / lambda`` for the envs where ``done_mask`` ``(N,)`` is True; others unchanged."""
    fresh = jnp.eye(cinv.shape[-1], dtype=cinv.dtype) / ridge
    return jnp.where(jnp.asarray(done_mask, bool)[:, None, None], fresh, cinv)


@jax.jit
@pinned_precision
def episodic_bonus(
    state: E3BState, cinv: jax.Array, obs: jax.Array, next_obs: jax.Array, first: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One env step of ``N`` envs: the raw bonuses ``(N,)`` of ``next_obs`` and the new ``cinv``.

    Where ``first[i]``, ``obs[i]`` is its episode's reset state: it enters ``C`` first, with bonus 0
    (no transition has it as ``s'``). The embedding of ``obs`` is computed only on such steps."""
    first = jnp.asarray(first, bool)
    cinv = jax.lax.cond(jnp.any(first), lambda c: fold(c, embed(state, obs), first), lambda c: c, cinv)
    return bonus_and_update(cinv, embed(state, next_obs))


@jax.jit
def observe_bonus(state: E3BState, bonus: jax.Array) -> E3BState:
    """Fold raw bonuses (each env step's, once) into the statistics whose std scales the reward."""
    return state.replace(bonus_stats=normalizer.update(state.bonus_stats, bonus))


@jax.jit
def scaled_bonus(state: E3BState, bonus: jax.Array) -> jax.Array:
    """The reward: raw bonus / running std of the raw bonuses (``sqrt(var + 1e-8)``, mean not subtracted)."""
    return bonus / normalizer.std(state.bonus_stats)
