"""Truncated Quantile Critics (Kuznetsov et al., 2020), the core learner of every GC-pi phase.

Reads top to bottom: config, networks, losses (the fast quantile Huber loss and its autodiff
reference), one update, one update on a sampled batch, acting. The loop that fuses an env step's
insert, updates and action into one dispatch sits beside the online loop that calls it
(:func:`gcpi.phases.online.train_and_act`).

* ``n_critics`` critics (a ``vmap``-ed ensemble), each with ``n_quantiles`` atoms.
* Target: pool every target critic's atoms, drop the ``drop_per_critic * n_critics`` largest (a
  top-k mask: the same set a sort keeps, far cheaper), subtract the entropy term and bootstrap:
  ``y = r + gamma (1 - done) (z - alpha log pi)``.
* Each critic regresses its own quantile fractions ``tau_m = (2m + 1) / (2M)`` onto all kept target
  atoms with the quantile Huber loss (kappa = 1): the loss of the paper, per critic, summed.
* Actor: tanh-squashed Gaussian, log-std clipped to [-20, 2], maximises the mean atom minus
  ``alpha log pi``; ``log alpha`` is learned with target entropy ``-|A|``.
* Critic and actor losses use the critics as they are before the step (the TQC authors' code does
  the same), so both gradients come from one backward pass.
* Adam everywhere; Polyak averaging of the target critics after every update.
* Optional: a ``critic_penalty`` (:data:`CriticPenalty`; CQL's, :mod:`gcpi.algorithms.offline.cql`) is
  added to the critic loss in the same backward pass; without one the traced update is plain TQC's.
* Optional beyond the thesis (constant step size): ``lr_final`` < 1 decays every Adam step size
  linearly to ``lr_final * learning_rate`` over ``decay_updates`` updates (then holds it), so the
  last policy is a settled one rather than a snapshot of a swinging one; the online phases fill
  ``decay_updates`` with the run's own update count.
* Every matrix product of ``update`` and ``act`` runs at ``matmul_precision`` (default full float32),
  pinned when they are traced (``pinned_precision``): on recent NVIDIA GPUs JAX's default lets float32
  dots run as TF32 (a 10-bit mantissa), so a GPU worker would otherwise not compute what the CPU tests
  check. The intrinsic learners (RND, E3B) pin theirs the same way.

The state is one pytree (``TQCState``); the config rides along as static data, so
``update(state, batch)`` and ``act(state, obs, key)`` are plain jitted functions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms import replay
from gcpi.algorithms.configs import MatmulPrecision, TQCConfig, check_matmul_precision  # noqa: F401 (re-exported)
from gcpi.algorithms.networks import MLP, pinned_precision

# -- networks -------------------------------------------------------------------------------------


class Critic(nn.Module):
    """Quantiles Z(s, a) of one critic: ``(..., n_quantiles)``."""

    hidden: Sequence[int]
    n_quantiles: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.n_quantiles)(jnp.concatenate([obs, action], axis=-1))


class CriticEnsemble(nn.Module):
    """``n_critics`` independent critics evaluated as one vmapped network: ``(n_critics, ..., M)``."""

    hidden: Sequence[int]
    n_quantiles: int
    n_critics: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=0,
            out_axes=0,
            axis_size=self.n_critics,
        )
        # The inputs are broadcast over the critic axis rather than shared (in_axes=None): XLA then
        # keeps the critic axis leading in every layer, where a shared input makes it run the first
        # layer as one (B, C*H) matmul and transpose every activation and gradient back (~4% of an
        # update on CPU).
        obs, action = (jnp.broadcast_to(x, (self.n_critics, *x.shape)) for x in (obs, action))
        return ensemble(self.hidden, self.n_quantiles, name="critics")(obs, action)


class Actor(nn.Module):
    """Mean and clipped log-std of the pre-tanh Gaussian policy."""

    hidden: Sequence[int]
    act_dim: int
    log_std_min: float
    log_std_max: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden, 2 * self.act_dim)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


def squashed_sample(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A tanh-squashed Gaussian sample and its log-probability (with the tanh Jacobian)."""
    return squash(mean, log_std, jax.random.normal(key, mean.shape, mean.dtype))


def squash(mean: jax.Array, log_std: jax.Array, noise: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``squashed_sample`` for given standard-normal ``noise``: tanh(mean + std * noise) and its log-prob."""
    u = mean + jnp.exp(log_std) * noise
    gauss = -0.5 * noise**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
    # log(1 - tanh(u)^2) written stably: 2 (log 2 - u - softplus(-2u)).
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(gauss - log_det, axis=-1)


# -- state ----------------------------------------------------------------------------------------


@struct.dataclass
class TQCState:
    """Everything a TQC learner is: parameters, optimiser states, PRNG key, update counter."""

    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    key: jax.Array
    step: jax.Array
    config: TQCConfig = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def nets(config: TQCConfig, act_dim: int) -> tuple[Actor, CriticEnsemble]:
    """The actor and critic ensemble modules of a config (their parameters live in the state)."""
    actor = Actor(config.hidden, act_dim, config.log_std_min, config.log_std_max)
    critic = CriticEnsemble(config.hidden, config.n_quantiles, config.n_critics)
    return actor, critic


def _optimiser(config: TQCConfig) -> optax.GradientTransformation:
    """Adam at ``learning_rate``, or decayed linearly to ``lr_final`` of it (the count is Adam's own)."""
    if config.lr_final == 1.0:
        return optax.adam(config.learning_rate)
    if config.decay_updates < 1:
        raise ValueError("tqc.lr_final < 1 needs tqc.decay_updates >= 1 (the online phases fill it from "
                         "train.total_steps, train.learning_starts and train.utd)")
    return optax.adam(optax.linear_schedule(
        config.learning_rate, config.learning_rate * config.lr_final, config.decay_updates))


def with_decay_horizon(config: TQCConfig, n_updates: int) -> TQCConfig:
    """``config`` with ``decay_updates = n_updates`` where it decays and ``decay_updates`` is 0 (the run's own)."""
    if config.lr_final == 1.0 or config.decay_updates > 0:
        return config
    return dataclasses.replace(config, decay_updates=max(1, int(n_updates)))


def init(key: jax.Array, obs_dim: int, act_dim: int, config: TQCConfig = TQCConfig()) -> TQCState:
    """A fresh learner for observations of ``obs_dim`` and actions in ``[-1, 1]^act_dim``."""
    actor, critic = nets(config, act_dim)
    k_actor, k_critic, key = jax.random.split(key, 3)
    obs, act = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    actor_params = actor.init(k_actor, obs)["params"]
    critic_params = critic.init(k_critic, obs, act)["params"]
    log_alpha = jnp.asarray(jnp.log(config.init_alpha), jnp.float32)
    opt = _optimiser(config)
    return TQCState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=jax.tree.map(jnp.copy, critic_params),
        log_alpha=log_alpha,
        actor_opt=opt.init(actor_params),
        critic_opt=opt.init(critic_params),
        alpha_opt=opt.init(log_alpha),
        key=key,
        step=jnp.zeros((), jnp.int32),
        config=config,
        act_dim=act_dim,
    )


# -- losses ---------------------------------------------------------------------------------------


def quantile_fractions(n_quantiles: int) -> jax.Array:
    """Midpoint quantile fractions tau_m = (2m + 1) / (2M), m = 0..M-1."""
    return (jnp.arange(n_quantiles, dtype=jnp.float32) + 0.5) / n_quantiles


def _pairwise(quantiles, target, mask, kappa):
    """The quantile weights and clipped TD errors over (critic, batch, quantile) rows and target atoms.

    ``delta = y_k - z_m``; ``weight = |tau_m - 1{delta < 0}|`` on kept atoms, 0 on dropped ones;
    ``clipped = clip(delta, -kappa, kappa)``. Rows are flattened to (C * B * M, K) so that the sums
    over atoms are matrix products, which XLA's CPU backend runs several times faster than its
    reduction loops.
    """
    n_atoms = target.shape[-1]
    tau = quantile_fractions(quantiles.shape[-1])[None, None, :, None]
    delta = target[None, :, None, :] - quantiles[..., None]  # (C, B, M, K)
    weight = jnp.where(delta < 0, 1.0 - tau, tau) * mask[None, :, None, :].astype(delta.dtype)
    clipped = jnp.clip(delta, -kappa, kappa)
    norm = kappa * quantiles.shape[-1] * jnp.sum(mask)
    return delta.reshape(-1, n_atoms), weight.reshape(-1, n_atoms), clipped.reshape(-1, n_atoms), norm


def _huber_value(quantiles, target, mask, kappa):
    """The loss itself: the Huber term is ``c (delta - c / 2)`` with ``c`` the clipped TD error."""
    delta, weight, clipped, norm = _pairwise(quantiles, target, mask, kappa)
    ones = jnp.ones((delta.shape[-1], 1), delta.dtype)
    return jnp.sum((weight * clipped * (delta - 0.5 * clipped)) @ ones) / norm


def _huber_grad(quantiles, target, mask, kappa):
    """d loss / d quantiles: the Huber term's derivative is the clipped TD error."""
    _, weight, clipped, norm = _pairwise(quantiles, target, mask, kappa)
    ones = jnp.ones((weight.shape[-1], 1), weight.dtype)
    return -((weight * clipped) @ ones).reshape(quantiles.shape) / norm


def _huber_value_if(with_value, quantiles, target, mask, kappa):
    return jax.lax.cond(
        with_value, lambda: _huber_value(quantiles, target, mask, kappa), lambda: jnp.zeros((), quantiles.dtype)
    )


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def quantile_huber_loss(
    quantiles: jax.Array, target: jax.Array, mask: jax.Array, kappa: float = 1.0, with_value: jax.Array | bool = True
) -> jax.Array:
    """Quantile Huber loss of per-critic quantiles ``(C, B, M)`` against target atoms ``(B, K)``.

    Only atoms where ``mask`` (B, K) is True count (the truncation). Each critic uses its own
    fractions tau_m; the loss is averaged over batch, quantiles and kept atoms for each critic and
    summed over critics (TQC paper, eq. 11). The gradient flows to ``quantiles`` only, through a
    hand-written VJP (one fused pass; autodiff walks the (C, B, M, K) tensor several times).
    ``with_value=False`` (a traced bool is fine) skips computing the value itself, returning 0:
    the gradient does not need it, and it costs a pass as large as the gradient's.
    """
    return _huber_value_if(with_value, quantiles, target, mask, kappa)


def _qh_fwd(quantiles, target, mask, kappa, with_value):
    value = _huber_value_if(with_value, quantiles, target, mask, kappa)
    return value, (_huber_grad(quantiles, target, mask, kappa), target)


def _qh_bwd(kappa, residuals, g):
    grad, target = residuals
    return g * grad, jnp.zeros_like(target), None, None


quantile_huber_loss.defvjp(_qh_fwd, _qh_bwd)


def quantile_huber_loss_reference(
    quantiles: jax.Array, target: jax.Array, mask: jax.Array, kappa: float = 1.0
) -> jax.Array:
    """``quantile_huber_loss`` as the papers write it, in plain jnp for ``jax.grad`` (the tests' reference).

    TQC eq. 11 with QR-DQN's quantile Huber loss: for critic ``c``, quantile ``theta_m`` (``tau_m`` its
    fraction) and kept target atom ``y_k``, ``u = y_k - theta_m``,
    ``rho(u) = |tau_m - 1{u < 0}| * L_kappa(u) / kappa`` with the Huber ``L_kappa(u) = u^2 / 2`` for
    ``|u| <= kappa``, else ``kappa (|u| - kappa / 2)``. Each critic's loss is the mean of ``rho`` over the
    (batch, quantile, kept atom) triples; the critics' losses are summed. Slow (autodiff walks every
    ``(C, B, M, K)`` tensor again): the learner uses ``quantile_huber_loss``.
    """
    n_quantiles = quantiles.shape[-1]
    tau = quantile_fractions(n_quantiles)[None, None, :, None]  # (1, 1, M, 1)
    u = target[None, :, None, :] - quantiles[:, :, :, None]  # (C, B, M, K): y_k - theta_m
    huber = jnp.where(jnp.abs(u) <= kappa, 0.5 * u**2, kappa * (jnp.abs(u) - 0.5 * kappa))  # (C, B, M, K)
    rho = jnp.abs(tau - (u < 0)) * huber / kappa  # (C, B, M, K)
    kept = mask[None, :, None, :]  # (1, B, 1, K)
    per_critic = jnp.sum(jnp.where(kept, rho, 0.0), axis=(1, 2, 3)) / (n_quantiles * jnp.sum(mask))  # (C,)
    return jnp.sum(per_critic)  # ()


def truncation_mask(pooled: jax.Array, n_drop: int) -> jax.Array:
    """False at the ``n_drop`` largest atoms of each row of ``pooled`` (B, K), True elsewhere.

    Equal to sorting and keeping the smallest ``K - n_drop`` atoms (the loss does not depend on their
    order), at a fraction of a sort's cost on CPU.
    """
    if n_drop == 0:
        return jnp.ones(pooled.shape, bool)
    _, top = jax.lax.top_k(pooled, n_drop)
    dropped = jnp.any(top[..., :, None] == jnp.arange(pooled.shape[-1]), axis=-2)
    return ~dropped


def truncated_target(
    next_quantiles: jax.Array,
    reward: jax.Array,
    done: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array,
    gamma: float,
    drop_per_critic: int,
) -> tuple[jax.Array, jax.Array]:
    """TD target atoms ``(B, C*M)`` from the pooled target quantiles, and the mask of the kept ones.

    The mask drops the ``drop_per_critic * C`` largest pooled atoms of each transition; the kept
    atoms are ``r + gamma (1 - done) (z - alpha log pi(a'|s'))``.
    """
    # Concatenated, not transposed: XLA fuses the target into the loss's (C, B, M, K) loop, where a
    # transposed read costs ~3x the whole loss on CPU (same values, same order).
    pooled = jnp.concatenate(list(next_quantiles), axis=-1)
    n_critics = next_quantiles.shape[0]
    mask = truncation_mask(pooled, drop_per_critic * n_critics)
    soft = pooled - alpha * next_log_prob[:, None]
    return reward[:, None] + gamma * (1.0 - done[:, None]) * soft, mask


# -- update ---------------------------------------------------------------------------------------


CriticPenalty = Callable[
    [CriticEnsemble, dict, jax.Array, Actor, dict, dict[str, jax.Array], jax.Array],
    tuple[jax.Array, dict[str, jax.Array]],
]
"""``penalty(critic, critic_params, quantiles, actor, actor_params, batch, key) -> (penalty, metrics)``: a
term added to the critic loss (CQL's conservative penalty), differentiated with it in the one backward pass.

``critic_params`` are the ones being differentiated; ``quantiles`` ``(C, B, M)`` are theirs at the batch's
``(obs, action)`` (already computed, and differentiable); ``actor_params`` are the pre-step actor's, outside
the gradient (a penalty trains the critics only); ``key`` is the penalty's own (``penalty_key``), so the
keys of the plain update are the same with or without one. Jittable and hashable (a module-level function
or a frozen dataclass with ``__call__``); its metrics join the update's (and are 0 without metrics)."""

PENALTY_SALT = 0x43514C
"""Folded into the update's incoming key for a critic penalty's draws (:func:`penalty_key`)."""


def penalty_key(state_key: jax.Array) -> jax.Array:
    """The PRNG key a critic penalty gets in an update that starts from ``state_key``.

    Folded from the incoming key, not split from the update's own chain, so the plain update's draws (and
    the key it hands on) are the same whether or not a penalty rides on it.
    """
    return jax.random.fold_in(state_key, PENALTY_SALT)


@pinned_precision
def _update(
    state: TQCState, batch: dict[str, jax.Array], with_metrics: jax.Array | bool = True,
    critic_penalty: CriticPenalty | None = None,
) -> tuple[TQCState, dict[str, jax.Array]]:
    cfg = state.config
    actor, critic = nets(cfg, state.act_dim)
    opt = _optimiser(cfg)
    target_entropy = -float(state.act_dim) if cfg.target_entropy is None else cfg.target_entropy
    # One draw for both policy samples (s' for the target, s for the actor loss): on CPU every
    # jax.random call is a loop of its own inside the update.
    key, k_noise = jax.random.split(state.key)
    noise = jax.random.normal(k_noise, (2, batch["obs"].shape[0], state.act_dim))
    alpha = jnp.exp(state.log_alpha)

    # Target: the truncated mixture of the target critics' atoms at (s', a' ~ pi(s')).
    next_mean, next_log_std = actor.apply({"params": state.actor_params}, batch["next_obs"])
    next_action, next_log_prob = squash(next_mean, next_log_std, noise[0])
    next_q = critic.apply({"params": state.target_critic_params}, batch["next_obs"], next_action)
    target, keep = truncated_target(
        next_q, batch["reward"], batch["done"], next_log_prob, alpha, cfg.gamma, cfg.drop_per_critic
    )
    target = jax.lax.stop_gradient(target)

    # Critic and actor losses on the same batch, both with the critics as they are before this step
    # (as in the TQC authors' implementation), differentiated in one backward pass.
    # A critic penalty (if any) joins the critic loss here, so its gradient rides the same backward pass.
    def losses(critic_params, actor_params):
        quantiles = critic.apply({"params": critic_params}, batch["obs"], batch["action"])
        critic_loss = quantile_huber_loss(quantiles, target, keep, cfg.huber_kappa, False)  # the gradient only
        penalty_metrics: dict[str, jax.Array] = {}
        if critic_penalty is not None:
            penalty, penalty_metrics = critic_penalty(
                critic, critic_params, quantiles, actor, state.actor_params, batch, penalty_key(state.key))
            critic_loss = critic_loss + penalty
        mean, log_std = actor.apply({"params": actor_params}, batch["obs"])
        action, log_prob = squash(mean, log_std, noise[1])
        q = critic.apply({"params": jax.lax.stop_gradient(critic_params)}, batch["obs"], action)
        actor_loss = jnp.mean(alpha * log_prob - jnp.mean(q, axis=(0, 2)))
        return critic_loss + actor_loss, (log_prob, quantiles, actor_loss, penalty_metrics)

    (critic_grads, actor_grads), (log_prob, quantiles, actor_loss, penalty_metrics) = jax.grad(
        losses, argnums=(0, 1), has_aux=True)(state.critic_params, state.actor_params)
    updates, critic_opt = opt.update(critic_grads, state.critic_opt, state.critic_params)
    critic_params = optax.apply_updates(state.critic_params, updates)
    updates, actor_opt = opt.update(actor_grads, state.actor_opt, state.actor_params)
    actor_params = optax.apply_updates(state.actor_params, updates)

    # Temperature: drive the policy entropy towards the target.
    entropy_gap = jax.lax.stop_gradient(log_prob + target_entropy)
    alpha_loss, alpha_grad = jax.value_and_grad(lambda la: -la * jnp.mean(entropy_gap))(state.log_alpha)
    updates, alpha_opt = opt.update(alpha_grad, state.alpha_opt, state.log_alpha)
    log_alpha = optax.apply_updates(state.log_alpha, updates)

    target_critic_params = optax.incremental_update(critic_params, state.target_critic_params, cfg.polyak)
    new_state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=target_critic_params,
        log_alpha=log_alpha,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        alpha_opt=alpha_opt,
        key=key,
        step=state.step + 1,
    )

    # The metrics cost reductions of their own (the gradients need none of these values), so they
    # are computed only when asked for: ~5% of an update on CPU.
    def report() -> dict[str, jax.Array]:
        return {
            "critic_loss": _huber_value(quantiles, target, keep, cfg.huber_kappa),
            "actor_loss": actor_loss,  # its reduction drops out of the steps without metrics
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "entropy": -jnp.mean(log_prob),
            "q_mean": jnp.mean(quantiles),
            **penalty_metrics,
        }

    def zeros() -> dict[str, jax.Array]:
        return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(report))

    metrics = jax.lax.cond(with_metrics, report, zeros)
    return new_state, metrics


update = jax.jit(_update, static_argnames="critic_penalty")
"""One TQC update on a batch: ``update(state, batch, with_metrics=True, critic_penalty=None) -> (state,
metrics)``; the metrics (losses, alpha, entropy, mean quantile, the penalty's) are all 0 unless
``with_metrics`` (traced is fine). ``critic_penalty`` (static, a :data:`CriticPenalty`) adds a term to the
critic loss; without one the update is plain TQC."""


AuxStep = Callable[[Any, dict[str, jax.Array]], tuple[Any, dict[str, jax.Array], dict[str, jax.Array]]]
"""``aux_step(aux, batch) -> (aux, batch, metrics)``: a learner riding on the agent's batches.

It sees every sampled batch before the TQC update, may rewrite it (an intrinsic reward recomputed
with the current predictor: the off-policy rule for RND/NovelD) and may train on it (the RND
predictor on the agent's batches). ``aux`` is any pytree; the function must be jittable and hashable
(a module-level function or a ``functools.partial`` of one)."""


Sampler = Callable[[replay.ReplayBuffer, jax.Array, int], dict[str, jax.Array]]
"""``sampler(buffer, key, batch_size) -> batch``: how a batch is drawn (default :func:`replay.sample`;
hindsight relabelling draws its goals here). Jittable and hashable, like an :data:`AuxStep`."""


def sampled_update(
    state: TQCState, buffer: replay.ReplayBuffer, with_metrics: jax.Array | bool = False, aux: Any = None,
    aux_step: AuxStep | None = None, sampler: Sampler | None = None,
) -> tuple[TQCState, Any, dict[str, jax.Array]]:
    """One update on a batch sampled from the device ``buffer`` (by ``sampler``); ``aux_step`` sees the
    batch first.

    Traceable, not jitted: the building block of the loop that fuses an env step's updates
    (:func:`gcpi.phases.online.train_and_act`). ``-> (state, aux, metrics)``, the TQC metrics and the
    auxiliary learner's together (all TQC metrics 0 unless ``with_metrics``).
    """
    key, k_batch = jax.random.split(state.key)
    batch = (sampler or replay.sample)(buffer, k_batch, state.config.batch_size)
    aux_metrics: dict[str, jax.Array] = {}
    if aux_step is not None:
        aux, batch, aux_metrics = aux_step(aux, batch)
    state, metrics = _update(state.replace(key=key), batch, with_metrics)
    return state, aux, {**metrics, **aux_metrics}


# -- acting ---------------------------------------------------------------------------------------


@pinned_precision
def _act(state: TQCState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    actor, _ = nets(state.config, state.act_dim)
    mean, log_std = actor.apply({"params": state.actor_params}, obs)
    if deterministic:
        return jnp.tanh(mean)
    return squashed_sample(mean, log_std, key)[0]


act = jax.jit(_act, static_argnames="deterministic")
"""Actions in ``[-1, 1]`` for a batch of observations (sampled, or the tanh-mean if deterministic)."""
