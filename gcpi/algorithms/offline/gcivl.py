"""Goal-conditioned implicit V-learning, GCIVL (Park, Frans, Eysenbach & Levine 2024, "OGBench: Benchmarking
Offline Goal-Conditioned RL", arXiv:2410.20092; the value learner of HIQL, Park et al. 2023, without its
hierarchy): the offline goal-conditioned learner beyond the thesis (issue 27).

IQL's expectile regression on a goal-conditioned *value* alone: no Q, so no action is ever valued, and
goals are relabelled from the data (hindsight), which is what lets it learn from undirected data. The
reward is the goal-reaching one: ``r = 0`` and the episode ends where the value goal is the state itself,
else ``r = -1`` (OGBench's ``gc_negative``), so ``-V(s, g)`` counts the steps to ``g``.

* Values: two V nets ``V_1, V_2`` on ``[s, g]`` and their Polyak targets. With the targets' ``V'``::

      q_i = r + gamma m V'_i(s', g),   A = r + gamma m min(V'_1, V'_2)(s', g) - (V'_1 + V'_2)(s, g) / 2,
      L_V = sum_i mean_B |tau - 1(A < 0)| (q_i - V_i(s, g))^2,

  the expectile's side chosen by the target's advantage ``A`` and its size by each net's own residual
  (the authors' "double DQN"-like split), ``m = 1 - success`` the continuation mask.
* Actor (AWR, on its own goals ``g_a``: future states of the same episode): ``A_a = V(s', g_a) - V(s, g_a)``
  with ``V = (V_1 + V_2) / 2`` of the pre-step values, ``w = min(exp(alpha A_a), max_weight)`` (a constant),
  ``L_pi = -mean(w log N(a; mu(s, g_a), 1))``: a Gaussian of unit standard deviation (the authors'
  ``const_std``) around an untanh'd mean; acting takes the mean, clipped to [-1, 1].
* One update: both losses on the pre-step parameters, one Adam step each, then the target values move
  towards the *pre-step* values by ``polyak`` (the authors' ``target_update`` reads the agent before the
  step).

Checked against the authors' code, ``seohongpark/ogbench`` ``impls/agents/gcivl.py`` (``value_loss``,
``actor_loss``, ``update``, ``get_config``: the defaults of :class:`GCIVLConfig`), ``impls/utils/networks.py``
(``GCValue`` with ``ensemble=True`` and ``layer_norm``, ``GCActor`` with ``const_std``) and
``impls/utils/datasets.py`` (``GCDataset.sample``: value goals current 0.2 / future 0.5 geometric / random
0.3, actor goals future uniform; ``successes = idxs == value_goal_idxs``). Deviations: flax's default
initialisation (the authors' ``variance_scaling(1, fan_avg, uniform)``); one Adam per network instead of one
over both (the same steps: Adam is per parameter and the actor's loss holds the values constant); no image
encoder; the metrics are scalars.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms.networks import MLP, pinned_precision
from gcpi.algorithms.offline.configs import GCIVLConfig

__all__ = ["GCIVLConfig", "GCIVLState", "act", "actor_loss_terms", "init", "update", "value_loss_terms"]


class Values(nn.Module):
    """Two independent V(s, g) nets on ``[s, g]``: ``(2, ...)``."""

    hidden: Sequence[int]
    layer_norm: bool

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        ensemble = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None,
                           out_axes=0, axis_size=2)
        return ensemble(self.hidden, 1, self.layer_norm, name="values")(obs)[..., 0]


@struct.dataclass
class GCIVLState:
    """Actor, the two values and their targets, their Adam states, the update counter."""

    actor_params: dict
    value_params: dict
    target_value_params: dict
    actor_opt: optax.OptState
    value_opt: optax.OptState
    step: jax.Array
    config: GCIVLConfig = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def _nets(config: GCIVLConfig, act_dim: int) -> tuple[MLP, Values]:
    return MLP(config.hidden, act_dim), Values(config.hidden, config.layer_norm)


def init(key: jax.Array, obs_dim: int, act_dim: int, config: GCIVLConfig | None = None) -> GCIVLState:
    """A fresh learner for ``[s, g]`` observations of ``obs_dim`` (state and goal) and actions in [-1, 1]."""
    return _init(key, obs_dim, act_dim, config or GCIVLConfig())


@partial(jax.jit, static_argnums=(1, 2, 3))
def _init(key: jax.Array, obs_dim: int, act_dim: int, config: GCIVLConfig) -> GCIVLState:
    actor, values = _nets(config, act_dim)
    k_actor, k_value = jax.random.split(key)
    obs = jnp.zeros((1, obs_dim))
    actor_params = actor.init(k_actor, obs)["params"]
    value_params = values.init(k_value, obs)["params"]
    opt = optax.adam(config.learning_rate)
    return GCIVLState(actor_params=actor_params, value_params=value_params,
                      target_value_params=jax.tree.map(jnp.copy, value_params), actor_opt=opt.init(actor_params),
                      value_opt=opt.init(value_params), step=jnp.zeros((), jnp.int32), config=config, act_dim=act_dim)


# -- losses ---------------------------------------------------------------------------------------


def value_loss_terms(v: jax.Array, v_target: jax.Array, next_v_target: jax.Array, reward: jax.Array,
                     mask: jax.Array, discount: float, expectile: float) -> jax.Array:
    """``L_V`` from the two values at (s, g) ``v`` and the targets at (s, g) and (s', g), each ``(2, B)``."""
    q = reward + discount * mask * next_v_target  # (2, B): each net's own target
    advantage = reward + discount * mask * jnp.min(next_v_target, axis=0) - jnp.mean(v_target, axis=0)  # (B,)
    weight = jnp.where(advantage >= 0, expectile, 1.0 - expectile)  # (B,)
    return jnp.sum(jnp.mean(weight * (q - v) ** 2, axis=-1))


def actor_loss_terms(mean: jax.Array, action: jax.Array, v: jax.Array, next_v: jax.Array, alpha: float,
                     max_weight: float) -> tuple[jax.Array, jax.Array]:
    """``L_pi`` and the weights: AWR with ``A = V(s', g) - V(s, g)`` (``v``, ``next_v``: ``(2, B)``, averaged) and
    the unit-variance Gaussian's log-density of the dataset ``action`` around ``mean``."""
    advantage = jnp.mean(next_v, axis=0) - jnp.mean(v, axis=0)  # (B,)
    weight = jnp.minimum(jnp.exp(alpha * advantage), max_weight)  # (B,)
    log_prob = jnp.sum(-0.5 * (action - mean) ** 2 - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)  # (B,) std 1
    return -jnp.mean(jax.lax.stop_gradient(weight) * log_prob), weight


# -- update and acting ----------------------------------------------------------------------------


@pinned_precision
def _update(state: GCIVLState, batch: dict[str, jax.Array]) -> tuple[GCIVLState, dict[str, jax.Array]]:
    cfg = state.config
    actor, values = _nets(cfg, state.act_dim)
    opt = optax.adam(cfg.learning_rate)
    s, s_next, action = batch["obs"], batch["next_obs"], batch["action"]
    value_in, next_value_in = (jnp.concatenate([x, batch["value_goal"]], axis=-1) for x in (s, s_next))
    actor_in, next_actor_in = (jnp.concatenate([x, batch["actor_goal"]], axis=-1) for x in (s, s_next))

    v_target = values.apply({"params": state.target_value_params}, value_in)  # (2, B)
    next_v_target = values.apply({"params": state.target_value_params}, next_value_in)  # (2, B)

    def value_loss_fn(params: dict) -> tuple[jax.Array, jax.Array]:
        v = values.apply({"params": params}, value_in)
        return value_loss_terms(v, v_target, next_v_target, batch["reward"], batch["mask"], cfg.discount,
                                cfg.expectile), v

    (value_loss, v), grads = jax.value_and_grad(value_loss_fn, has_aux=True)(state.value_params)
    updates, value_opt = opt.update(grads, state.value_opt, state.value_params)
    value_params = optax.apply_updates(state.value_params, updates)

    v_actor = values.apply({"params": state.value_params}, actor_in)  # pre-step values, no gradient
    next_v_actor = values.apply({"params": state.value_params}, next_actor_in)

    def actor_loss_fn(params: dict) -> tuple[jax.Array, jax.Array]:
        return actor_loss_terms(actor.apply({"params": params}, actor_in), action, v_actor, next_v_actor,
                                cfg.alpha, cfg.max_weight)

    (actor_loss, weight), grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(state.actor_params)
    updates, actor_opt = opt.update(grads, state.actor_opt, state.actor_params)
    actor_params = optax.apply_updates(state.actor_params, updates)

    target_value_params = optax.incremental_update(state.value_params, state.target_value_params, cfg.polyak)
    new_state = state.replace(actor_params=actor_params, value_params=value_params,
                              target_value_params=target_value_params, actor_opt=actor_opt, value_opt=value_opt,
                              step=state.step + 1)
    metrics = {"value_loss": value_loss, "actor_loss": actor_loss, "v_mean": jnp.mean(v), "v_min": jnp.min(v),
               "v_max": jnp.max(v), "weight_mean": jnp.mean(weight),
               "adv_mean": jnp.mean(jnp.mean(next_v_actor, axis=0) - jnp.mean(v_actor, axis=0))}
    return new_state, metrics


update = jax.jit(_update)
"""One GCIVL update: ``update(state, batch) -> (state, metrics)``. The batch holds float32 ``obs`` and
``next_obs`` (B, D), ``action`` (B, A), ``value_goal`` and ``actor_goal`` (B, D), ``reward`` (B,: 0 where the
value goal is the state, else -1) and ``mask`` (B,: 1 - that success). Metrics: ``value_loss``,
``actor_loss``, ``v_mean``/``v_min``/``v_max`` (both values, value goals), ``weight_mean``, ``adv_mean``."""


@jax.jit
@pinned_precision
def act(state: GCIVLState, obs: jax.Array) -> jax.Array:
    """The deterministic action (the policy's mean, clipped to [-1, 1]) for ``[s, g]`` observations ``(B, 2D)``."""
    actor, _ = _nets(state.config, state.act_dim)
    return jnp.clip(actor.apply({"params": state.actor_params}, obs), -1.0, 1.0)
