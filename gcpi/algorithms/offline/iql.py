"""Implicit Q-Learning (Kostrikov, Nair & Levine, 2021, "Offline Reinforcement Learning with Implicit
Q-Learning", arXiv:2110.06169), the offline learner of thesis 5.3.1.

No action outside the dataset is ever valued by a loss: V learns an upper expectile of Q over the
dataset's actions, Q regresses onto ``r + gamma V(s')``, and the policy is extracted by advantage-weighted
regression on the dataset's actions.

* Expectile V (paper eq. 5, thesis eq. 5.2-5.3): ``L_V = mean L2^tau(min(Q1', Q2')(s, a) - V(s))`` with
  ``L2^tau(u) = |tau - 1(u < 0)| u^2`` and ``u = Q - V``: positive residuals (Q above V) weigh ``tau``, so
  ``tau > 0.5`` pushes V towards the best actions in the data. ``Q'`` are the target critics.
* Q (paper eq. 6): ``L_Q = mean_B sum_i (r + gamma (1 - done) V(s') - Q_i(s, a))^2`` over the two critics
  (the authors' code sums the critics' squared errors and averages over the batch).
* Actor (paper eq. 7, AWR): ``L_pi = -mean(w log pi(a | s))``, ``w = min(exp(beta (min(Q1', Q2')(s, a) -
  V(s))), max_weight)``, the weight a constant (no gradient). The policy is a diagonal Gaussian whose mean
  is ``tanh`` of an MLP and whose log-std is one state-independent parameter clipped to [-5, 2]; the
  log-likelihood is the Gaussian's own (no tanh Jacobian: the tanh is on the mean, not on the sample).
  The deterministic action is the tanh'd mean, clipped to [-1, 1].
* Order within one update, as in the authors' ``_update_jit``: (1) V steps on the target critics' Q and
  its own pre-step parameters; (2) the actor steps with the target critics' Q and the *new* V; (3) the
  critics step on ``r + gamma (1 - done) V_new(s')``; (4) the target critics move towards the new critics
  by Polyak averaging (``polyak``). The target critics start equal to the critics.
* Adam at ``learning_rate`` for all three; the actor's step size decays by a cosine to 0 over
  ``actor_decay_updates`` updates when that is > 0 (the authors' ``opt_decay_schedule="cosine"``,
  ``cosine_decay_schedule(-actor_lr, max_steps)`` after ``scale_by_adam``: the same steps).
* Matrix products run at ``matmul_precision``, pinned when ``update`` and ``act`` are traced
  (``networks.pinned_precision``).

Checked against the authors' code, github.com/ikostrikov/implicit_q_learning: ``critic.py`` (``loss``,
``update_v``, ``update_q``), ``actor.py`` (``update``: the AWR weights, ``exp_a = min(exp((q - v) *
temperature), 100)``), ``policy.py`` (``NormalTanhPolicy`` with ``state_dependent_std=False``,
``tanh_squash_distribution=False``, ``log_std_min=-5``, ``LOG_STD_MAX = 2``), ``value_net.py``
(``DoubleCritic``, ``ValueCritic``), ``learner.py`` (the update order, ``target_update``, the optimisers),
``evaluation.py`` (acting with ``temperature=0``: the mean, clipped) and ``configs/antmaze_config.py`` (the
defaults of :class:`IQLConfig`). Their ``temperature`` is our ``beta``, their ``tau`` our ``polyak``, their
``masks`` our ``1 - done``.

Deviations from the authors' code, each deliberate:

* Initialisation: the networks are the project's ``networks.MLP`` (flax's default LeCun-normal kernels),
  not the authors' orthogonal(sqrt 2) kernels; the architecture (ReLU hidden layers, linear heads, the
  actor's zero-initialised log-std) is the same. Reusing the project's MLP keeps one network definition.
* ``max_weight`` is a config option (the authors hard-code 100, our default).
* One ``learning_rate`` for the three networks (the authors' ``actor_lr``, ``value_lr`` and ``critic_lr``
  are separate options, 3e-4 each in every one of their configs).
* The actor's cosine decay is off by default (``actor_decay_updates = 0``, a constant step size), where
  the authors' default decays over the run; the offline phase fills the horizon when it wants it.
* No dropout (the authors' ``dropout_rate`` is ``None`` in their AntMaze and MuJoCo configs, 0.1 only in
  the kitchen one), so the update needs no PRNG key and is a deterministic function of ``(state, batch)``.
* The metrics are scalars (the authors log the advantages as a histogram) and add ``q_policy_mean``, the
  critics' Q at the policy's deterministic action, to set against ``q_mean`` on the dataset's actions.
* Reward shaping is the caller's (the authors subtract 1 from AntMaze rewards in ``train_offline.py``).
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
from gcpi.algorithms.offline.configs import IQLConfig
from gcpi.algorithms.tqc import CriticEnsemble

LOG_STD_MIN = -5.0
"""The actor's log-std is clipped below here (the authors' learner passes ``log_std_min=-5``)."""

LOG_STD_MAX = 2.0
"""... and above here (``policy.LOG_STD_MAX``)."""


# -- networks -------------------------------------------------------------------------------------


class Actor(nn.Module):
    """The tanh'd mean ``(..., act_dim)`` and the clipped, state-independent log-std ``(act_dim,)``."""

    hidden: Sequence[int]
    act_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = jnp.tanh(MLP(self.hidden, self.act_dim)(obs))
        log_std = self.param("log_std", nn.initializers.zeros, (self.act_dim,))
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class Value(nn.Module):
    """V(s): ``(...,)``."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1)(obs)[..., 0]


def _nets(config: IQLConfig, act_dim: int) -> tuple[Actor, CriticEnsemble, Value]:
    # The double Q is the TQC ensemble with 2 critics of 1 atom each: two independent MLPs on [obs, action].
    return Actor(config.hidden, act_dim), CriticEnsemble(config.hidden, 1, 2), Value(config.hidden)


def _q(critic: CriticEnsemble, params: dict, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Both critics' Q(s, a): ``(2, B)``."""
    return critic.apply({"params": params}, obs, action)[..., 0]


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    """Log-density of ``action`` under the diagonal Gaussian ``N(mean, exp(log_std)^2)``: ``(B,)``."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


# -- state ----------------------------------------------------------------------------------------


@struct.dataclass
class IQLState:
    """Actor, double Q, target double Q and V parameters, their Adam states, the update counter."""

    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    value_params: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    value_opt: optax.OptState
    step: jax.Array
    config: IQLConfig = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def _optimiser(config: IQLConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def _actor_optimiser(config: IQLConfig) -> optax.GradientTransformation:
    """Adam, its step size decayed by a cosine to 0 over ``actor_decay_updates`` when that is > 0."""
    if config.actor_decay_updates > 0:
        return optax.adam(optax.cosine_decay_schedule(config.learning_rate, config.actor_decay_updates))
    return optax.adam(config.learning_rate)


def init(key: jax.Array, obs_dim: int, act_dim: int, config: IQLConfig | None = None) -> IQLState:
    """A fresh learner for ``obs_dim`` observations and actions in ``[-1, 1]^act_dim`` (default config if None)."""
    return _init(key, obs_dim, act_dim, config or IQLConfig())


@partial(jax.jit, static_argnums=(1, 2, 3))
def _init(key: jax.Array, obs_dim: int, act_dim: int, config: IQLConfig) -> IQLState:
    # Jitted: one compilation instead of the dozens of op-by-op ones of an eager flax init (~5x faster).
    actor, critic, value = _nets(config, act_dim)
    k_actor, k_critic, k_value = jax.random.split(key, 3)
    obs, act = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    actor_params = actor.init(k_actor, obs)["params"]
    critic_params = critic.init(k_critic, obs, act)["params"]
    value_params = value.init(k_value, obs)["params"]
    opt = _optimiser(config)
    return IQLState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=jax.tree.map(jnp.copy, critic_params),
        value_params=value_params,
        actor_opt=_actor_optimiser(config).init(actor_params),
        critic_opt=opt.init(critic_params),
        value_opt=opt.init(value_params),
        step=jnp.zeros((), jnp.int32),
        config=config,
        act_dim=act_dim,
    )


# -- losses ---------------------------------------------------------------------------------------


def expectile_loss(diff: jax.Array, expectile: float) -> jax.Array:
    """``|tau - 1(u < 0)| u^2`` elementwise, ``u = diff = Q - V`` (thesis eq. 5.3): Q above V weighs ``tau``."""
    return jnp.abs(expectile - (diff < 0).astype(diff.dtype)) * diff**2


def awr_weights(advantage: jax.Array, beta: float, max_weight: float) -> jax.Array:
    """``min(exp(beta * A), max_weight)``, a constant of the actor loss (no gradient flows through it)."""
    return jax.lax.stop_gradient(jnp.minimum(jnp.exp(beta * advantage), max_weight))


# -- update ---------------------------------------------------------------------------------------


@pinned_precision
def _update(state: IQLState, batch: dict[str, jax.Array]) -> tuple[IQLState, dict[str, jax.Array]]:
    cfg = state.config
    actor, critic, value = _nets(cfg, state.act_dim)
    opt, actor_opt = _optimiser(cfg), _actor_optimiser(cfg)
    obs, action = batch["obs"], batch["action"]

    # (1) V: the expectile of the target critics' min-Q on the dataset's actions.
    target_q = jax.lax.stop_gradient(jnp.min(_q(critic, state.target_critic_params, obs, action), axis=0))

    def v_loss_fn(params: dict) -> tuple[jax.Array, jax.Array]:
        v = value.apply({"params": params}, obs)
        return jnp.mean(expectile_loss(target_q - v, cfg.expectile)), v

    (v_loss, v), grads = jax.value_and_grad(v_loss_fn, has_aux=True)(state.value_params)
    updates, value_opt = opt.update(grads, state.value_opt, state.value_params)
    value_params = optax.apply_updates(state.value_params, updates)

    # (2) Actor: advantage-weighted regression, the advantage against the V just updated.
    advantage = target_q - value.apply({"params": value_params}, obs)
    weight = awr_weights(advantage, cfg.beta, cfg.max_weight)

    def actor_loss_fn(params: dict) -> jax.Array:
        mean, log_std = actor.apply({"params": params}, obs)
        return -jnp.mean(weight * gaussian_log_prob(mean, log_std, action))

    actor_loss, grads = jax.value_and_grad(actor_loss_fn)(state.actor_params)
    updates, actor_opt_state = actor_opt.update(grads, state.actor_opt, state.actor_params)
    actor_params = optax.apply_updates(state.actor_params, updates)

    # (3) Q: both critics regress onto r + gamma (1 - done) V_new(s').
    next_v = value.apply({"params": value_params}, batch["next_obs"])
    y = jax.lax.stop_gradient(batch["reward"] + cfg.gamma * (1.0 - batch["done"]) * next_v)

    def q_loss_fn(params: dict) -> tuple[jax.Array, jax.Array]:
        q = _q(critic, params, obs, action)
        return jnp.mean(jnp.sum((q - y) ** 2, axis=0)), q

    (q_loss, q), grads = jax.value_and_grad(q_loss_fn, has_aux=True)(state.critic_params)
    updates, critic_opt = opt.update(grads, state.critic_opt, state.critic_params)
    critic_params = optax.apply_updates(state.critic_params, updates)

    # (4) Polyak averaging of the target critics towards the new critics.
    target_critic_params = optax.incremental_update(critic_params, state.target_critic_params, cfg.polyak)

    # Q at the (pre-step) policy's deterministic action, by the (pre-step) critics: against q_mean, the
    # value the critics put on actions the dataset does not hold.
    policy_action = jnp.clip(actor.apply({"params": state.actor_params}, obs)[0], -1.0, 1.0)
    q_policy = _q(critic, state.critic_params, obs, policy_action)

    new_state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=target_critic_params,
        value_params=value_params,
        actor_opt=actor_opt_state,
        critic_opt=critic_opt,
        value_opt=value_opt,
        step=state.step + 1,
    )
    metrics = {
        "v_loss": v_loss,
        "q_loss": q_loss,
        "actor_loss": actor_loss,
        "v_mean": jnp.mean(v),
        "q_mean": jnp.mean(q),
        "q_policy_mean": jnp.mean(q_policy),
        "adv_mean": jnp.mean(advantage),
        "weight_mean": jnp.mean(weight),
    }
    return new_state, metrics


update = jax.jit(_update)
"""One IQL update on a dataset batch: ``update(state, batch) -> (state, metrics)``.

The batch holds float32 ``obs`` (B, D), ``action`` (B, A) in [-1, 1], ``reward`` (B,), ``next_obs`` (B, D)
and ``done`` (B,) (1 = terminal). The metrics are those of the losses as the step computed them (each on
its network's pre-step parameters; the actor and Q losses with the already updated V): ``v_loss``,
``q_loss``, ``actor_loss``, ``v_mean``, ``q_mean`` (both critics, dataset actions), ``q_policy_mean``
(both critics, the policy's deterministic action), ``adv_mean`` and ``weight_mean`` (the clipped AWR
weights)."""


# -- acting ---------------------------------------------------------------------------------------


@pinned_precision
def _act(state: IQLState, obs: jax.Array) -> jax.Array:
    actor, _, _ = _nets(state.config, state.act_dim)
    mean, _ = actor.apply({"params": state.actor_params}, obs)
    return jnp.clip(mean, -1.0, 1.0)


act = jax.jit(_act)
"""The deterministic action (the policy's tanh'd mean, clipped to [-1, 1]) for observations ``(B, D)``."""
