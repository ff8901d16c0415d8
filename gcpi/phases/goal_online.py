"""The goal phase's online representation reward (thesis 4.2): an encoder trained while the agent learns.

``goal.reward: simclr`` or ``inverse_dynamics`` trains the represent phase's own learner
(:mod:`gcpi.algorithms.representation.simclr`, :mod:`~gcpi.algorithms.representation.inverse_dynamics`,
their ``update`` unchanged) on the transitions of the agent's replay buffer, inside the fused step: every
TQC update's batch is first one update of the encoder -- SimCLR's positives are the batch's own
(s_t, s_t+1) pairs (thesis 4.2: batches of 512 pairs, the TQC batch of the thesis), inverse dynamics
regresses the batch's actions -- and then the batch is rewarded in the encoder just updated, from its own
(s, s', g). So the reward always comes from the current encoder and no extra host round trip is made; the
host's reward of a stored transition (and the episode return) uses the encoder of the last dispatch.

The encoder sees the raw state: its input statistics are mean 0 and std 1. There is no dataset to take
them from (the represent phase normalises by its dataset's), and statistics of a growing buffer would move
the map under the agent; the thesis does not normalise here.

Figure 4.6's measure rides along as ``repr_start_goal_distance``: the mean ``||f(start) - f(g)||`` from the
start state (0, 0) to the seven evaluation goals, in the current encoder, averaged over each report's
updates. SimCLR without tanh makes it grow without bound (the "ever-growing representations").
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gcpi.algorithms.representation import encoder, inverse_dynamics, simclr
from gcpi.algorithms.representation.configs import EncoderConfig, InverseDynamicsConfig, SimCLRConfig
from gcpi.phases.goal import ONLINE_REWARDS


@struct.dataclass
class OnlineEncoder:
    """The online learner's state and the states figure 4.6 measures: the start, then the goals."""

    learner: simclr.SimCLRState | inverse_dynamics.InverseDynamicsState
    references: jax.Array  # (1 + G, D): the start state, then the G evaluation goals
    batches: jax.Array  # () int32: update batches seen, for goal.repr_every
    last: dict[str, jax.Array]  # the last encoder update's metrics (reported on the batches that skip it)


def init(method: str, key: jax.Array, state_dim: int, act_dim: int, encoder_config: EncoderConfig,
         simclr_config: SimCLRConfig, inverse_config: InverseDynamicsConfig, start: np.ndarray,
         goals: np.ndarray) -> OnlineEncoder:
    """A fresh online learner of ``method`` on raw ``state_dim``-d states (mean 0, std 1)."""
    mean, std = jnp.zeros(state_dim), jnp.ones(state_dim)
    if method == "simclr":
        learner = simclr.init(key, mean, std, simclr_config, encoder_config)
    elif method == "inverse_dynamics":
        learner = inverse_dynamics.init(key, mean, std, act_dim, inverse_config, encoder_config)
    else:
        raise ValueError(f"no online representation {method!r}; expected one of {', '.join(ONLINE_REWARDS)}")
    references = jnp.asarray(np.concatenate([np.asarray(start)[None], np.asarray(goals)]), jnp.float32)
    row = jnp.zeros((2, state_dim))
    shapes = jax.eval_shape(lambda: _learn(learner, row, jnp.zeros((2, act_dim)), row)[1])
    last = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    return OnlineEncoder(learner=learner, references=references, batches=jnp.zeros((), jnp.int32), last=last)


def start_goal_distance(params: encoder.EncoderParams, references: jax.Array) -> jax.Array:
    """Figure 4.6: the mean ``||f(start) - f(g)||`` over the goals (``references``: the start, then the goals)."""
    z = encoder.encode(params, references)  # (1 + G, z_dim)
    return jnp.mean(jnp.linalg.norm(z[1:] - z[0], axis=-1))


def _learn(learner: Any, s: jax.Array, action: jax.Array, s_next: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
    """One update of the represent phase's learner on a batch of transitions."""
    if isinstance(learner, simclr.SimCLRState):
        return simclr.update(learner, {"anchor": s, "positive": s_next})
    return inverse_dynamics.update(learner, {"obs": s, "action": action, "next_obs": s_next})


def reward_step(aux: OnlineEncoder, batch: dict[str, jax.Array], *, state_dim: int, rule: str, every: int = 1
                ) -> tuple[OnlineEncoder, dict[str, jax.Array], dict[str, jax.Array]]:
    """The :data:`~gcpi.algorithms.tqc.AuxStep`: one encoder update on the batch's transitions (on every
    ``every``-th batch; the others keep the encoder), then the batch's reward in the encoder as it now is
    (the goal phase's ``distance_rule`` of (s, s', g)).

    ``every`` > 1 trades the encoder's updates for speed: one SimCLR update on 512 pairs costs about 1.8
    TQC updates of the thesis' size on a CPU (``benchmarks/online_reward_speed.py``)."""
    from gcpi.phases.goal_run import distance_rule  # the frozen rewards' rule, not a copy

    s, goal = batch["obs"][:, :state_dim], batch["obs"][:, state_dim:]  # (B, D) each
    s_next = batch["next_obs"][:, :state_dim]  # (B, D)
    if every == 1:
        learner, metrics = _learn(aux.learner, s, batch["action"], s_next)
    else:  # lax.cond runs one branch: a skipping batch keeps the encoder and reports its last update's metrics
        learner, metrics = jax.lax.cond(aux.batches % every == 0,
                                        lambda learner: _learn(learner, s, batch["action"], s_next),
                                        lambda learner: (learner, aux.last), aux.learner)
    params = learner.encoder
    z, z_next, z_goal = (encoder.encode(params, x) for x in (s, s_next, goal))  # (B, z_dim) each
    reward = distance_rule(rule, z, z_next, z_goal, jnp)  # (B,)
    new = aux.replace(learner=learner, batches=aux.batches + 1, last=metrics)
    growth = start_goal_distance(params, aux.references)  # figure 4.6
    return new, {**batch, "reward": reward}, {**metrics, "repr_start_goal_distance": growth}


def host_reward(params: encoder.EncoderParams, s: jax.Array, s_next: jax.Array, goal: jax.Array, *, rule: str
                ) -> jax.Array:
    """The reward of stored transitions (host arrays in) in the encoder ``params``: ``(N,)``."""
    from gcpi.phases.goal_run import distance_rule

    return distance_rule(rule, *(encoder.encode(params, x) for x in (s, s_next, goal)), jnp)


def state_dict(aux: OnlineEncoder) -> dict[str, Any]:
    """The learner's state for a checkpoint (encoder, head, Adam moments, update count) and the batch count."""
    import flax.serialization

    return {**flax.serialization.to_state_dict(aux.learner), "batches": np.asarray(aux.batches),
            "last": {k: np.asarray(v) for k, v in aux.last.items()}}


def restore(template: OnlineEncoder, state: dict[str, Any]) -> OnlineEncoder:
    """The inverse of :func:`state_dict`, into a fresh ``template`` of the same configuration."""
    import flax.serialization

    learner = {k: v for k, v in state.items() if k not in ("batches", "last")}
    return template.replace(learner=flax.serialization.from_state_dict(template.learner, learner),
                            batches=jnp.asarray(state["batches"], jnp.int32),
                            last={k: jnp.asarray(state["last"][k], v.dtype) for k, v in template.last.items()})
