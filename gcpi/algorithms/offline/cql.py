"""Conservative Q-Learning (Kumar, Zhou, Tucker, Levine 2020, "Conservative Q-Learning for Offline
Reinforcement Learning"), CQL(H), as a penalty on the project's TQC critics.

The thesis ran CQL "on top of an SAC-style algorithm" with 4 sampled actions instead of 10, and plain TQC
is "the previously used CQL setup without the Q-value regularizer": so this learner is ``tqc.update``
with a :data:`tqc.CriticPenalty`, and with ``alpha = 0`` it *is* TQC (the penalty is not computed; the
parameters are bit-identical to ``tqc.update``'s).

CQL(H), eq. 4 of the paper, adds to each critic's loss

    alpha * E_{s ~ D} [ log sum_a exp Q(s, a)  -  E_{a ~ D(.|s)} Q(s, a) ],

with the log-sum-exp over continuous actions estimated by importance sampling (the paper's appendix F
writes ``log(1/2N sum_unif exp Q / Unif + 1/2N sum_pi(.|s) exp Q / pi)``; the authors' code,
``min_q_version = 3``, and the reimplementation's ``cql_importance_sample`` add pi(.|s') samples and drop
the ``1/N`` weights), as both codes compute it: for each state ``s`` of the batch, ``N = n_actions``
actions from each of three proposals, all valued at ``s``:

    a ~ U[-1, 1]^A   (log density A log 1/2),   a ~ pi(.|s),   a ~ pi(.|s')   (log density log pi(a|.)),

    LSE(s) = T * logsumexp_{3N samples} ( (Q(s, a_i) - log mu(a_i)) / T ),      T = ``temperature``,

    gap_c = mean_batch [ LSE_c(s) - Q_c(s, a_data) ],      penalty = alpha * sum_c gap_c.

Here ``Q_c`` is critic ``c``'s mean atom (TQC's Q). The gaps are summed over the critics, as the
reference sums ``cql_min_qf1_loss + cql_min_qf2_loss`` into one loss (and as TQC sums its critics'
quantile losses). The sampled actions and their log-probabilities are constants (stop-gradient): the
penalty trains the critics only, and the actor's update is plain TQC's.

Checked against the authors' code, ``aviralkumar2907/CQL`` ``d4rl/rlkit/torch/sac/cql.py``
(``CQLTrainer.train_from_torch``, ``min_q_version == 3``), and the reimplementation the authors point to,
``young-geng/CQL`` ``SimpleSAC/conservative_sac.py`` (``ConservativeSAC.train``, ``cql_importance_sample``)
with ``SimpleSAC/model.py``. Same as both: uniform, pi(s) and pi(s') samples valued at ``s``; fresh
samples per state; the log-densities subtracted before the division by ``T``; no ``log 3N`` normaliser
(a constant: it moves the penalty's value, not its gradient); the data action outside the logsumexp in
the importance-sampled branch; the batch mean of ``LSE - Q(s, a_data)``; the weight ``alpha`` fixed
(their ``cql_lagrange = False``; the reimplementation's default ``cql_min_q_weight = 5``); the penalty's
pi(s) samples drawn apart from the actor loss's (here from ``tqc.penalty_key``, folded from the update's
incoming key), from the pre-step policy, valued by the pre-step critics.

Deviations, with reasons:

* The critics are TQC's distributional ensemble: Q is each critic's mean atom, the Bellman term is TQC's
  truncated quantile Huber loss with the entropy term in the target (the references' MSE to a min-of-two
  target, by default without it), and the actor maximises the mean atom (not the min of two critics): the
  thesis' setup is CQL on its TQC.
* ``n_actions`` defaults to the thesis' 4 (the references: 10).
* The weight's scale is not the references': their Bellman term is an MSE (pull on Q: ``2 (Q - y)`` per
  transition), TQC's is the quantile Huber loss averaged over atoms (pull on the mean atom about
  ``(Q - y) / 2`` within ``kappa``, at most ``kappa / 2`` beyond). The same ``alpha`` thus weighs the
  penalty at least 4x more against the Bellman term here; the penalty itself (and its gradient) is theirs.
* No behaviour-cloning warm-up of the actor (the authors' ``policy_eval_start``), no Lagrange variant of
  alpha, no max-backup, no clipping of the gap (the reimplementation's ``cql_clip_diff_*``, default off):
  not in the thesis' setup. The actor's step size is TQC's (the authors' AntMaze script: 1e-4).

With ``alpha = 0`` the update is ``tqc.update`` unchanged; the CQL metrics are then diagnostics only:
the same estimate on the pre-step critics, computed outside the gradient and only when metrics are asked
for (``cql_penalty`` is 0).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from gcpi.algorithms import tqc
from gcpi.algorithms.offline.configs import CQLConfig
from gcpi.algorithms.tqc import Actor, CriticEnsemble, TQCConfig, TQCState

__all__ = ["CQLConfig", "CQLState", "ConservativePenalty", "act", "cql_gaps", "init", "sampled_q", "update"]


@struct.dataclass
class CQLState:
    """The TQC learner (parameters, optimisers, key, step) and the CQL penalty's config (static)."""

    tqc: TQCState
    config: CQLConfig = struct.field(pytree_node=False)


def init(
    key: jax.Array, obs_dim: int, act_dim: int, tqc_config: TQCConfig | None = None,
    cql_config: CQLConfig | None = None,
) -> CQLState:
    """A fresh learner: ``tqc.init`` with the same key (so ``alpha = 0`` starts as TQC would), plus the penalty."""
    return CQLState(tqc=tqc.init(key, obs_dim, act_dim, tqc_config or TQCConfig()), config=cql_config or CQLConfig())


# -- the penalty ----------------------------------------------------------------------------------


def cql_gaps(
    q_random: jax.Array, q_policy: jax.Array, q_next_policy: jax.Array, log_p_policy: jax.Array,
    log_p_next: jax.Array, q_data: jax.Array, act_dim: int, temperature: float,
) -> jax.Array:
    """Each critic's CQL(H) gap ``mean_b [T logsumexp((Q - log mu) / T) - Q(s, a_data)]``: ``(C,)``.

    ``q_random``, ``q_policy``, ``q_next_policy`` ``(C, B, N)``: Q(s, .) at the uniform, pi(s) and pi(s')
    samples; ``log_p_policy``, ``log_p_next`` ``(B, N)``: the policy samples' log-probabilities;
    ``q_data`` ``(C, B)``: Q at the dataset's actions. The uniform box ``[-1, 1]^A`` has log density
    ``A log(1/2)``. A pure function of the values, so the tests check it against numpy directly.
    """
    log_uniform = act_dim * math.log(0.5)
    scores = jnp.concatenate(
        [q_random - log_uniform, q_next_policy - log_p_next, q_policy - log_p_policy], axis=-1)  # (C, B, 3N)
    soft_max = temperature * jax.nn.logsumexp(scores / temperature, axis=-1)  # (C, B)
    return jnp.mean(soft_max - q_data, axis=-1)  # (C,)


def sampled_q(
    critic: CriticEnsemble, critic_params: dict, actor: Actor, actor_params: dict, obs: jax.Array,
    next_obs: jax.Array, key: jax.Array, n_actions: int,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Q(s, .) at ``n_actions`` uniform, pi(s) and pi(s') samples per state, and the policy samples' log-probs.

    ``-> (q_random, q_policy, q_next_policy, log_p_policy, log_p_next)``, the Q values ``(C, B, N)`` (each
    critic's mean atom), the log-probs ``(B, N)``. The samples are constants (stop-gradient); the Q values
    are differentiable in ``critic_params``. All ``3N`` actions go through the critics in one call.
    """
    batch, act_dim = obs.shape[0], actor.act_dim
    k_uniform, k_noise = jax.random.split(key)
    uniform = jax.random.uniform(k_uniform, (batch, n_actions, act_dim), minval=-1.0, maxval=1.0)
    noise = jax.random.normal(k_noise, (2, batch, n_actions, act_dim))
    mean, log_std = actor.apply({"params": actor_params}, jnp.stack([obs, next_obs]))  # (2, B, A) each
    policy_actions, log_p = jax.lax.stop_gradient(tqc.squash(mean[:, :, None], log_std[:, :, None], noise))
    actions = jnp.concatenate([uniform, policy_actions[0], policy_actions[1]], axis=1)  # (B, 3N, A)
    states = jnp.broadcast_to(obs[:, None], (batch, 3 * n_actions, obs.shape[-1]))
    q = jnp.mean(critic.apply({"params": critic_params}, states, actions), axis=-1)  # (C, B, 3N)
    q_random, q_policy, q_next_policy = jnp.split(q, 3, axis=-1)
    return q_random, q_policy, q_next_policy, log_p[0], log_p[1]


@dataclasses.dataclass(frozen=True)
class ConservativePenalty:
    """CQL(H) as a :data:`tqc.CriticPenalty`: ``alpha * sum_c gap_c`` and its metrics (hashable by value)."""

    config: CQLConfig

    def __call__(
        self, critic: CriticEnsemble, critic_params: dict, quantiles: jax.Array, actor: Actor, actor_params: dict,
        batch: dict[str, jax.Array], key: jax.Array,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        cfg = self.config
        q_random, q_policy, q_next, log_p, log_p_next = sampled_q(
            critic, critic_params, actor, actor_params, batch["obs"], batch["next_obs"], key, cfg.n_actions)
        q_data = jnp.mean(quantiles, axis=-1)  # (C, B)
        gaps = cql_gaps(q_random, q_policy, q_next, log_p, log_p_next, q_data, actor.act_dim, cfg.temperature)
        penalty = cfg.alpha * jnp.sum(gaps)
        metrics = {
            "cql_penalty": penalty,  # what the critic loss gets
            "cql_gap": jnp.mean(gaps),  # per critic, unweighted: LSE - Q(s, a_data)
            "q_data_mean": jnp.mean(q_data),
            "q_policy_mean": jnp.mean(q_policy),  # Q(s, a ~ pi(s))
            "q_random_mean": jnp.mean(q_random),  # Q(s, a ~ U[-1, 1])
        }
        return penalty, jax.tree.map(jax.lax.stop_gradient, metrics)


# -- update and acting ----------------------------------------------------------------------------


def _diagnostics(state: TQCState, batch: dict[str, jax.Array], config: CQLConfig,
                 with_metrics: jax.Array | bool) -> dict[str, jax.Array]:
    """The penalty's metrics on the pre-step critics, outside any gradient, only ``with_metrics`` (else 0)."""
    actor, critic = tqc.nets(state.config, state.act_dim)

    def report() -> dict[str, jax.Array]:
        quantiles = critic.apply({"params": state.critic_params}, batch["obs"], batch["action"])
        return ConservativePenalty(config)(critic, state.critic_params, quantiles, actor, state.actor_params,
                                           batch, tqc.penalty_key(state.key))[1]

    def zeros() -> dict[str, jax.Array]:
        return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(report))

    with jax.default_matmul_precision(state.config.matmul_precision):
        return jax.lax.cond(with_metrics, report, zeros)


def _update(
    state: CQLState, batch: dict[str, jax.Array], with_metrics: jax.Array | bool = True
) -> tuple[CQLState, dict[str, jax.Array]]:
    if state.config.alpha > 0:
        agent, metrics = tqc.update(state.tqc, batch, with_metrics, ConservativePenalty(state.config))
    else:  # plain offline TQC: the penalty stays out of the update
        agent, metrics = tqc.update(state.tqc, batch, with_metrics)
        metrics = {**metrics, **_diagnostics(state.tqc, batch, state.config, with_metrics)}
    return state.replace(tqc=agent), metrics


update = jax.jit(_update)
"""One CQL update on a dataset batch (``obs``, ``action``, ``reward``, ``next_obs``, ``done``):
``update(state, batch, with_metrics=True) -> (state, metrics)``, TQC's metrics and ``cql_penalty``,
``cql_gap``, ``q_data_mean``, ``q_policy_mean``, ``q_random_mean`` (all 0 unless ``with_metrics``)."""


@jax.jit
def act(state: CQLState, obs: jax.Array) -> jax.Array:
    """The deterministic policy's actions ``tanh(mean)`` in ``[-1, 1]`` for a batch of observations."""
    return tqc.act(state.tqc, obs, state.tqc.key, deterministic=True)
