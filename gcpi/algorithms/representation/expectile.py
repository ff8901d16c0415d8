"""Temporal distance by expectile value learning: the value objective of HILP (Park, Kreiman, Levine
2024, "Foundation Policies with Hilbert Representations": its Hilbert-representation objective, an IQL
expectile loss on a metric value), beyond the thesis. (Equations are written out below rather than
numbered: the paper's numbering was not checked against its PDF.)

* A goal-conditioned value in the form of a metric: ``V(s, g) = -||phi(s) - phi(g)||``, so the
  representation ``z = phi(s)`` *is* the distance the goal phase rewards; ``||.||`` is floored at
  ``sqrt(1e-6)`` as in the authors' code (the norm's gradient is undefined at 0).
* Reward ``r = -1`` until the goal is reached, then 0 with the bootstrap masked (``m = 0``): ``reached``
  means ``g`` is the state ``s`` itself. With an optimal fit, ``-V(s, g) = (1 - gamma^k) / (1 - gamma)``
  for a shortest path of ``k`` steps.
* Expectile TD (IQL's expectile loss, applied to V alone): with ``tau = expectile``,
  ``L(phi) = E[ |tau - 1(adv < 0)| (r + gamma m V_bar(s', g) - V(s, g))^2 ]``; the expectile near 1
  makes V the *best* (shortest) path in the data rather than the behaviour's average.
* Double V as in the authors' code: two independent ``phi`` networks ``phi_1, phi_2`` and their Polyak
  targets ``phi_bar_i``. Per network ``q_i = r + gamma m V_bar_i(s', g)``; the expectile's sign comes
  from one shared advantage ``adv = r + gamma m min_i V_bar_i(s', g) - mean_i V_bar_i(s, g)``; the loss
  is the sum of the two networks' losses. ``encode`` returns ``phi_1`` (the code's ``get_phi``),
  ``distance`` the mean of both networks' ``-V`` (the code's value).
* Hindsight goals (the authors' ``GCDataset``): with probability ``p_trajgoal`` a future state of the
  same episode, ``k >= 1`` steps ahead, ``k ~ Geometric(1 - gamma)`` clipped to the episode's last
  state (or uniform over the rest of the episode with ``geometric_goals=False``); with ``p_randomgoal``
  a random dataset state; with ``p_currgoal`` the state itself (``reached``). Defaults are HILP's
  (0.625 / 0.375 / 0).
* Adam; the targets track the online networks by Polyak averaging *of the parameters before the
  step*, as in the authors' ``update`` (``tqc.py`` averages the parameters after it).

**Horizon and training length.** ``-V`` flattens out beyond ~``1 / (1 - gamma)`` steps (its slope per
step is ``gamma^k``: 0.37 at k = 100 for HILP's 0.99, 0.05 at k = 300), and geometric goals rarely lie
farther, so the order of states farther apart drowns in the fit's error. Choose ``discount`` so that
``1 / (1 - gamma)`` exceeds the longest shortest path, in env steps, that the distance must order (e.g.
0.999 for paths up to ~1000 steps; the thesis' episodes are 1000 steps). And TD carries a distance
about one step per target time constant ``1 / polyak``, so a k-step distance needs roughly
``k / polyak`` updates or more. Measured on a 60-cell random-walk chain (discount 0.99, 64x64
networks, batch 256): after 6000 updates the order of the states beyond 20 steps has Spearman 0.12 at
HILP's polyak 0.005 and 1.00 at 0.05; at 0.005 it reaches 1.00 after 20000 updates. Issue 13's probe
(0.99: no bend around the U-maze's wall, ratio 0.97) may have met either limit.

Deviations from the authors' code, and why:
* Networks are ``networks.MLP`` (ReLU, no LayerNorm) instead of GELU + LayerNorm layers: one network
  family for the whole project; ``hidden`` defaults to HILP's 3x512, ``latent_dim`` to its 32.
* Optional input normalisation ``(s - mean) / std`` with fixed dataset statistics given to ``init``
  (identity by default, as HILP): the maze state's dimensions differ in scale by orders of magnitude.
  :func:`encoder_state_dict` exports ``phi_1`` with these statistics in the format of the represent
  phase's encoder, so the goal phase rebuilds ``f`` without this config.
* Trajectory goals are ``s_{t+k}``, ``k >= 1``, up to and including the episode's final state (the
  ``next_obs`` of its last row); the authors' goals stop at the last row's ``obs`` and turn into the
  current state there. The skill policy HILP trains on top of ``phi`` is not part of this learner.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gcpi.algorithms.networks import MLP, pinned_precision
from gcpi.algorithms.representation.configs import ExpectileConfig

N_VALUES = 2
"""The double V of the authors' code: two ``phi`` networks (and two targets)."""
_MIN_SQUARED = 1e-6  # the floor under ||phi(s) - phi(g)||^2 in the authors' code
MIN_STD = 1e-8
"""A dataset std below this is replaced by 1 (a constant dimension), the rule of ``representation.encoder``."""


@struct.dataclass
class ExpectileState:
    """Online and target parameters of both phi networks (stacked on a leading axis of 2), Adam state,
    the fixed input normalisation and the update count."""

    params: dict
    target_params: dict
    opt_state: optax.OptState
    obs_mean: jax.Array
    obs_std: jax.Array
    step: jax.Array
    config: ExpectileConfig = struct.field(pytree_node=False)


def _net(config: ExpectileConfig) -> MLP:
    return MLP(config.hidden, config.latent_dim)


def _optimiser(config: ExpectileConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


@partial(jax.jit, static_argnums=(1, 2))
def _init_params(key: jax.Array, obs_dim: int, config: ExpectileConfig) -> dict:
    """Both phi networks' parameters, stacked on a leading axis (one compiled init, not op by op)."""
    dummy = jnp.zeros((1, obs_dim))
    return jax.vmap(lambda k: _net(config).init(k, dummy)["params"])(jax.random.split(key, N_VALUES))


def init(key: jax.Array, obs_dim: int, config: ExpectileConfig | None = None,
         obs_mean: np.ndarray | None = None, obs_std: np.ndarray | None = None) -> ExpectileState:
    """Fresh networks for ``obs_dim`` states; inputs are normalised by ``(s - obs_mean) / obs_std``
    (identity where ``None``; a std below ``MIN_STD`` counts as 1). Targets start equal to the online networks."""
    config = config or ExpectileConfig()
    params = _init_params(key, obs_dim, config)
    mean = jnp.zeros(obs_dim) if obs_mean is None else jnp.asarray(obs_mean, jnp.float32).reshape(obs_dim)
    std = jnp.ones(obs_dim) if obs_std is None else jnp.asarray(obs_std, jnp.float32).reshape(obs_dim)
    return ExpectileState(
        params=params,
        target_params=jax.tree_util.tree_map(jnp.copy, params),
        opt_state=_optimiser(config).init(params),
        obs_mean=mean,
        obs_std=jnp.where(std < MIN_STD, 1.0, std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


# -- the value and its loss -------------------------------------------------------------------------


def _phi(state: ExpectileState, params: dict, obs: jax.Array) -> jax.Array:
    """Both networks' representations of normalised states ``(B, D)``: ``(2, B, latent_dim)``."""
    x = (obs - state.obs_mean) / state.obs_std
    return jax.vmap(lambda p: _net(state.config).apply({"params": p}, x))(params)


def metric_value(phi_s: jax.Array, phi_g: jax.Array) -> jax.Array:
    """``V = -||phi_s - phi_g||`` over the last axis, the squared norm floored at 1e-6."""
    squared = jnp.sum(jnp.square(phi_s - phi_g), axis=-1)  # (..., )
    return -jnp.sqrt(jnp.maximum(squared, _MIN_SQUARED))


def expectile_loss(adv: jax.Array, diff: jax.Array, expectile: float) -> jax.Array:
    """Elementwise asymmetric square ``|tau - 1(adv < 0)| diff^2`` (IQL's expectile loss)."""
    weight = jnp.where(adv >= 0, expectile, 1.0 - expectile)
    return weight * jnp.square(diff)


def value_loss(state: ExpectileState, params: dict, batch: dict[str, jax.Array]) -> tuple[jax.Array, dict]:
    """HILP's double-V expectile TD loss of ``params`` on a batch (obs, next_obs, goal, reached)."""
    cfg = state.config
    n = batch["obs"].shape[0]
    reached = batch["reached"].astype(jnp.float32)  # (B,)
    reward, mask = reached - 1.0, 1.0 - reached  # (B,): -1 until the goal, 0 there; no bootstrap there
    states = jnp.concatenate([batch["obs"], batch["next_obs"], batch["goal"]])  # (3B, D)
    target_phi = jax.lax.stop_gradient(_phi(state, state.target_params, states))  # (2, 3B, Z)
    phi_s, phi_next, phi_g = target_phi[:, :n], target_phi[:, n:2 * n], target_phi[:, 2 * n:]  # (2, B, Z)
    next_v = metric_value(phi_next, phi_g)  # (2, B): V_bar_i(s', g)
    target_v = metric_value(phi_s, phi_g)  # (2, B): V_bar_i(s, g)
    adv = reward + cfg.discount * mask * jnp.min(next_v, axis=0) - jnp.mean(target_v, axis=0)  # (B,)
    q = reward + cfg.discount * mask * next_v  # (2, B): one TD target per network
    online_phi = _phi(state, params, jnp.concatenate([batch["obs"], batch["goal"]]))  # (2, 2B, Z)
    v = metric_value(online_phi[:, :n], online_phi[:, n:])  # (2, B): V_i(s, g)
    loss = jnp.sum(jnp.mean(expectile_loss(adv, q - v, cfg.expectile), axis=1))  # sum over the 2 networks
    return loss, {"expectile_loss": loss, "v_mean": jnp.mean(v), "v_min": jnp.min(v),
                  "adv_mean": jnp.mean(adv), "accept_prob": jnp.mean(adv >= 0)}


def _update(state: ExpectileState, batch: dict[str, jax.Array]) -> tuple[ExpectileState, dict[str, jax.Array]]:
    grads, metrics = jax.grad(lambda p: value_loss(state, p, batch), has_aux=True)(state.params)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, state.params)
    target = optax.incremental_update(state.params, state.target_params, state.config.polyak)  # pre-step
    return state.replace(
        params=optax.apply_updates(state.params, updates),
        target_params=target,
        opt_state=opt_state,
        step=state.step + 1,
    ), metrics


@jax.jit
@pinned_precision
def update(state: ExpectileState, batch: dict[str, jax.Array]) -> tuple[ExpectileState, dict[str, jax.Array]]:
    """One Adam step on the expectile loss, then the Polyak step of the targets."""
    return _update(state, batch)


@jax.jit
@pinned_precision
def update_many(state: ExpectileState, batches: dict[str, jax.Array]) -> tuple[ExpectileState, dict[str, jax.Array]]:
    """``K`` updates in one dispatch (a ``lax.scan``) over batches stacked on a leading ``K`` axis;
    the metrics are their means over the ``K`` steps."""
    state, metrics = jax.lax.scan(_update, state, batches)
    return state, jax.tree_util.tree_map(jnp.mean, metrics)


@jax.jit
@pinned_precision
def encode(state: ExpectileState, obs: jax.Array) -> jax.Array:
    """The representation ``z = phi_1(s)`` of states ``(B, D)``: ``(B, latent_dim)``."""
    return _phi(state, state.params, obs)[0]


@jax.jit
@pinned_precision
def distance(state: ExpectileState, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The learned temporal distance ``-V(s, g)``, mean over both networks: ``(B,)``."""
    n = obs.shape[0]
    phi = _phi(state, state.params, jnp.concatenate([obs, goal]))  # (2, 2B, Z)
    return -jnp.mean(metric_value(phi[:, :n], phi[:, n:]), axis=0)


def encoder_state_dict(state: ExpectileState) -> dict[str, Any]:
    """``phi_1`` in the represent phase's encoder format (``representation.encoder.to_state_dict``:
    ``net`` = the ``MLP``'s ``Dense_i`` params, ``mean``, ``std``, ``tanh`` = False), as numpy arrays."""
    return {"net": jax.tree_util.tree_map(lambda p: np.asarray(p[0]), state.params),
            "mean": np.asarray(state.obs_mean), "std": np.asarray(state.obs_std), "tanh": np.asarray(False)}


# -- the host-side sampler --------------------------------------------------------------------------


class EpisodeSource(Protocol):
    """What the sampler reads: ``gcpi.data.store.Dataset`` (rows in episode order, episodes whole)."""

    episode_starts: np.ndarray
    episode_lengths: np.ndarray

    def __len__(self) -> int: ...

    def gather(self, name: str, index: np.ndarray) -> np.ndarray: ...


def goal_offsets(rng: np.random.Generator, left: np.ndarray, config: ExpectileConfig) -> np.ndarray:
    """Steps ``k`` in ``1..left`` to a future goal in the same episode (``left`` = states after s_t)."""
    u = rng.random(left.shape)
    if config.geometric_goals:  # k ~ Geometric(1 - gamma) on {1, 2, ...}, as ceil(log(1-u) / log(gamma))
        k = np.ceil(np.log1p(-u) / np.log(config.discount))
    else:
        k = 1 + np.floor(u * left)
    return np.clip(k, 1, left).astype(np.int64)


def sample_batch(source: EpisodeSource, rng: np.random.Generator, batch_size: int, config: ExpectileConfig,
                 index: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """A batch of ``obs`` (s), ``next_obs`` (s'), ``goal`` (g) and ``reached`` (g is s) with HILP's
    hindsight goals; rows ``index`` (e.g. an epoch's permutation) or uniform ones."""
    if index is None:
        index = rng.integers(0, len(source), size=batch_size)
    rows = goal_rows(source, rng, index, config)
    # one gather per field: goal rows from next_obs (episode goals) and from obs (random, current)
    return assemble_goals({"obs": source.gather("obs", rows["index"]),
                           "next_obs": source.gather("next_obs", rows["index"]),
                           "goal_next_obs": source.gather("next_obs", rows["future"]),
                           "goal_obs": source.gather("obs", rows["from_obs"])}, rows["episode_goal"], rows["reached"])


def goal_rows(source: EpisodeSource, rng: np.random.Generator, index: np.ndarray,
              config: ExpectileConfig) -> dict[str, np.ndarray]:
    """The rows :func:`sample_batch` gathers for transitions at ``index``: ``future`` (whose ``next_obs``
    is the episode goal), ``from_obs`` (whose ``obs`` is a random or the current goal), which goal each
    row takes (``episode_goal``) and ``reached``."""
    index = np.asarray(index, np.int64)
    episode = np.searchsorted(source.episode_starts, index, side="right") - 1
    left = source.episode_starts[episode] + source.episode_lengths[episode] - index  # states after s_t
    future = index + goal_offsets(rng, left, config) - 1  # the row whose next_obs is s_{t+k}
    random_row = rng.integers(0, len(source), size=len(index))
    kind = rng.choice(3, size=len(index), p=[config.p_trajgoal, config.p_randomgoal, config.p_currgoal])
    from_obs = np.where(kind == 1, random_row, index)
    return {"index": index, "future": future, "from_obs": from_obs, "episode_goal": kind == 0,
            "reached": (kind != 0) & (from_obs == index)}


def assemble_goals(gathered: dict[str, np.ndarray], episode_goal: np.ndarray, reached: np.ndarray
                   ) -> dict[str, np.ndarray]:
    """A batch from the gathered rows of :func:`goal_rows` (any leading axes): obs, next_obs, goal, reached."""
    goal = np.where(episode_goal[..., None], gathered["goal_next_obs"], gathered["goal_obs"])
    return {"obs": gathered["obs"], "next_obs": gathered["next_obs"], "goal": goal.astype(np.float32),
            "reached": reached}
