"""One intrinsic motivation for the explorer: RND, NovelD, E3B or NovelD+E3B behind two functions.

The explore phase drives TQC with it through the online loop's two hooks:

* ``observe(m, obs, next_obs, done, warm)`` once per env step (host loop): folds the step's states
  into the running statistics, computes the bonus that must be **stored** with the transition (E3B's
  episodic bonus, from the per-env ``C^-1`` before ``s'`` is added) and the reward the agent would
  get for the step right now (for the metrics and the dataset). ``warm = False``
  during the first ``rnd.warmup_steps`` random steps: no RND reward yet (the observation statistics
  warm up; E3B's ``C^-1`` and bonus move as always). The episode's reset state is not folded into
  ``C``: the first bonus of an episode is scored against ``lambda I`` (thesis 5.1 sums from ``s_1``).
* ``on_batch(m, batch)`` on every batch TQC samples (:data:`gcpi.algorithms.tqc.AuxStep`, inside the
  update scan): **recomputes** the reward a lifelong bonus gives with the current predictor (RND:
  ``r(s')``; NovelD: ``max[r(s') - alpha r(s), beta]``; NovelD+E3B: that times the stored E3B bonus),
  then trains the predictor (RND's MSE on ``s'``) and/or the E3B encoder (inverse dynamics) on the
  same batch: the learners train on the agent's batches.

So the replay buffer's (and the dataset's) ``reward`` field holds: the E3B bonus for ``e3b`` (used as
is) and ``noveld_e3b`` (the factor the fresh NovelD term is multiplied by); the step-time reward for
``rnd`` and ``noveld`` (informative only: it is recomputed on every sampled batch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from gcpi.algorithms.intrinsic import e3b, normalizer, noveld, rnd
from gcpi.algorithms.intrinsic.e3b import E3BConfig, E3BState
from gcpi.algorithms.intrinsic.noveld import NovelDConfig
from gcpi.algorithms.intrinsic.rnd import RNDConfig, RNDState

METHODS = ("rnd", "noveld", "e3b", "noveld_e3b")
"""The intrinsic rewards of thesis 5.1."""


def uses_rnd(method: str) -> bool:
    """Whether ``method`` needs the RND target/predictor (a lifelong, recomputed bonus)."""
    return method in ("rnd", "noveld", "noveld_e3b")


def uses_e3b(method: str) -> bool:
    """Whether ``method`` needs the E3B encoder and per-env ``C^-1`` (an episodic, stored bonus)."""
    return method in ("e3b", "noveld_e3b")


@struct.dataclass
class Motivation:
    """The learners of one method (``None`` where unused) and each env's E3B ``C^-1``."""

    rnd: RNDState | None
    e3b: E3BState | None
    cinv: jax.Array | None
    method: str = struct.field(pytree_node=False)
    noveld: NovelDConfig = struct.field(pytree_node=False)


def init(
    key: jax.Array, method: str, obs_dim: int, act_dim: int, n_envs: int,
    rnd_config: RNDConfig | None = None, noveld_config: NovelDConfig | None = None,
    e3b_config: E3BConfig | None = None,
) -> Motivation:
    """Fresh learners for ``method`` on ``obs_dim`` states, ``act_dim`` actions and ``n_envs`` envs.

    A config left ``None`` is its default."""
    rnd_config, noveld_config = rnd_config or RNDConfig(), noveld_config or NovelDConfig()
    e3b_config = e3b_config or E3BConfig()
    if method not in METHODS:
        raise ValueError(f"unknown intrinsic method {method!r}; expected one of {', '.join(METHODS)}")
    k_rnd, k_e3b = jax.random.split(key)
    return Motivation(
        rnd=rnd.init(k_rnd, obs_dim, rnd_config) if uses_rnd(method) else None,
        e3b=e3b.init(k_e3b, obs_dim, act_dim, e3b_config) if uses_e3b(method) else None,
        cinv=e3b.episode_init(n_envs, e3b_config.feature_dim, e3b_config.ridge) if uses_e3b(method) else None,
        method=method,
        noveld=noveld_config,
    )


def _lifelong(m: Motivation, obs: jax.Array, novelty_next: jax.Array) -> jax.Array:
    """The RND or NovelD reward of transitions, from the raw novelty of ``s'`` and the current scale."""
    r_next = normalizer.scaled(m.rnd.reward_scale, novelty_next)
    if m.method == "rnd":
        return r_next
    return noveld.noveld_reward(r_next, rnd.reward(m.rnd, obs), m.noveld.alpha, m.noveld.beta)


def _observe(
    m: Motivation, obs: jax.Array, next_obs: jax.Array, done: jax.Array, warm: bool
) -> tuple[Motivation, dict[str, jax.Array]]:
    out: dict[str, jax.Array] = {}
    n = obs.shape[0]
    stored = jnp.zeros((n,), jnp.float32)
    if m.rnd is not None:
        m = m.replace(rnd=rnd.observe(m.rnd, next_obs))
        if warm:
            out["novelty"] = rnd.novelty(m.rnd, next_obs)  # the raw error, as a metric and for the reward
    if m.e3b is not None:
        bonus, cinv = e3b.episodic_bonus(m.e3b, m.cinv, next_obs)
        cinv = e3b.reset(cinv, done, m.e3b.config.ridge)  # the next step starts a fresh episode
        m = m.replace(cinv=cinv)
        out["e3b_bonus"] = stored = bonus
    if m.method == "e3b":
        reward = stored
    elif warm:
        reward = _lifelong(m, obs, out["novelty"]) * (stored if m.method == "noveld_e3b" else 1.0)
    else:
        reward = jnp.zeros((n,), jnp.float32)
    if m.method in ("rnd", "noveld"):
        stored = reward  # only informative: ``on_batch`` recomputes it from the current predictor
    return m, {"stored": stored, "reward": reward, **out}


observe = jax.jit(_observe, static_argnames="warm")
"""``observe(m, obs, next_obs, done, warm) -> (m, out)``: one env step of ``n_envs`` envs.

``out["stored"]`` goes into the replay buffer's reward field (see the module docstring),
``out["reward"]`` is the step's reward as the agent sees it now; ``out["novelty"]`` (RND's raw
squared error) and ``out["e3b_bonus"]`` where the method has them. ``done`` resets the finished
envs' ``C^-1`` after their last bonus."""


def on_batch(m: Motivation, batch: dict[str, jax.Array]) -> tuple[Motivation, dict[str, jax.Array], dict]:
    """The :data:`~gcpi.algorithms.tqc.AuxStep`: the batch's reward recomputed, then the learners trained on it."""
    metrics: dict[str, jax.Array] = {}
    if m.rnd is not None:  # the scale first takes in this batch's novelties, then the reward is formed
        novelty_next = rnd.novelty(m.rnd, batch["next_obs"])
        m = m.replace(rnd=rnd.update_scale(m.rnd, novelty_next))
        fresh = _lifelong(m, batch["obs"], novelty_next)
        reward = noveld.combined_reward(fresh, batch["reward"]) if m.method == "noveld_e3b" else fresh
        batch = {**batch, "reward": reward}
        state, rnd_metrics = rnd.update(m.rnd, batch["next_obs"])
        m = m.replace(rnd=state)
        metrics.update(rnd_metrics)
    if m.e3b is not None:
        state, e3b_metrics = e3b.update(m.e3b, batch["obs"], batch["action"], batch["next_obs"])
        m = m.replace(e3b=state)
        metrics.update(e3b_metrics)
    metrics["intrinsic_reward"] = jnp.mean(batch["reward"])
    return m, batch, metrics


def new_episodes(m: Motivation) -> Motivation:
    """Every env's ``C^-1`` back to ``I / lambda``: all envs start new episodes (e.g. after a resume)."""
    if m.cinv is None:
        return m
    return m.replace(cinv=e3b.episode_init(m.cinv.shape[0], m.cinv.shape[-1], m.e3b.config.ridge))
