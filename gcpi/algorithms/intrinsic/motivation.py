"""One intrinsic motivation for the explorer: RND, NovelD, E3B or NovelD+E3B behind two functions.

The explore phase drives TQC with it through the online loop's two hooks:

* ``observe(learners, obs, next_obs, done, warm)`` once per env step (host loop): folds the step's
  states into the running statistics, computes the bonus that must be **stored** with the transition
  (E3B's raw episodic bonus of ``s'``, from the per-env ``C^-1`` of the episode's earlier states) and
  the reward the agent would get for the step right now (for the metrics and the dataset). ``warm =
  False`` during the first ``rnd.warmup_steps`` random steps: no RND reward yet (the observation
  statistics warm up; E3B's ``C^-1``, bonus and bonus statistics move as always). An episode's reset
  state enters its ``C`` with bonus 0 (E3B authors' code): the phase's vector env resets in the same
  step, so the reset state is the ``obs`` of the call after the one whose ``done`` ended the episode
  (and of the very first call, and of the first call after ``new_episodes``); ``Motivation.first``
  remembers which envs those are, and that ``obs`` is folded into ``C`` before ``next_obs`` is scored.
* ``on_batch(learners, batch)`` on every batch TQC samples (:data:`gcpi.algorithms.tqc.AuxStep`, inside
  the update scan): **recomputes** the reward a lifelong bonus gives with the current predictor (RND:
  ``r(s')``; NovelD: ``max[r(s') - alpha r(s), beta]``), scales the stored E3B bonus by the current
  running std of the raw bonuses (E3B: ``b / std(b)``; NovelD+E3B: the fresh NovelD term times that),
  then trains the predictor (RND's MSE on ``s'``) and/or the E3B encoder (inverse dynamics) on the
  same batch: the learners train on the agent's batches.

So the replay buffer's (and the dataset's) ``reward`` field holds: the raw E3B bonus for ``e3b`` and
``noveld_e3b`` (training divides it by the running std of the raw bonuses, and for ``noveld_e3b``
multiplies it by the fresh NovelD term); the step-time reward for ``rnd`` and ``noveld`` (informative
only: it is recomputed on every sampled batch).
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
    """The learners of one method (``None`` where unused), each env's E3B ``C^-1`` and which envs'
    next ``obs`` is an episode's reset state, not yet in ``C``."""

    rnd: RNDState | None
    e3b: E3BState | None
    cinv: jax.Array | None
    first: jax.Array | None  # (n_envs,) bool
    method: str = struct.field(pytree_node=False)
    noveld: NovelDConfig = struct.field(pytree_node=False)


def init(
    key: jax.Array, method: str, obs_dim: int, act_dim: int, n_envs: int,
    rnd_config: RNDConfig | None = None, noveld_config: NovelDConfig | None = None,
    e3b_config: E3BConfig | None = None,
) -> Motivation:
    """Fresh learners for ``method`` on ``obs_dim`` states, ``act_dim`` actions and ``n_envs`` envs.

    A config left ``None`` is its default. Every env starts an episode: its first ``obs`` is a reset state."""
    rnd_config, noveld_config = rnd_config or RNDConfig(), noveld_config or NovelDConfig()
    e3b_config = e3b_config or E3BConfig()
    if method not in METHODS:
        raise ValueError(f"unknown intrinsic method {method!r}; expected one of {', '.join(METHODS)}")
    k_rnd, k_e3b = jax.random.split(key)
    episodic = uses_e3b(method)
    return Motivation(
        rnd=rnd.init(k_rnd, obs_dim, rnd_config) if uses_rnd(method) else None,
        e3b=e3b.init(k_e3b, obs_dim, act_dim, e3b_config) if episodic else None,
        cinv=e3b.episode_init(n_envs, e3b_config.feature_dim, e3b_config.ridge) if episodic else None,
        first=jnp.ones((n_envs,), bool) if episodic else None,
        method=method,
        noveld=noveld_config,
    )


def _lifelong(learners: Motivation, obs: jax.Array, novelty_next: jax.Array) -> jax.Array:
    """The RND or NovelD reward of transitions, from the raw novelty of ``s'`` and the current scale."""
    r_next = normalizer.scaled(learners.rnd.reward_scale, novelty_next)
    if learners.method == "rnd":
        return r_next
    r_now = rnd.reward(learners.rnd, obs)
    return noveld.noveld_reward(r_next, r_now, learners.noveld.alpha, learners.noveld.beta)


def _observe(
    learners: Motivation, obs: jax.Array, next_obs: jax.Array, done: jax.Array, warm: bool
) -> tuple[Motivation, dict[str, jax.Array]]:
    out: dict[str, jax.Array] = {}
    n = obs.shape[0]
    stored = jnp.zeros((n,), jnp.float32)
    if learners.rnd is not None:
        learners = learners.replace(rnd=rnd.observe(learners.rnd, next_obs))
        if warm:
            out["novelty"] = rnd.novelty(learners.rnd, next_obs)  # raw error: a metric, and for the reward
    if learners.e3b is not None:
        bonus, cinv = e3b.episodic_bonus(learners.e3b, learners.cinv, obs, next_obs, learners.first)
        done = jnp.asarray(done, bool)
        cinv = e3b.reset(cinv, done, learners.e3b.config.ridge)  # the next call's obs starts a fresh episode
        state = e3b.observe_bonus(learners.e3b, bonus)  # the scale takes in the step's bonuses first
        learners = learners.replace(e3b=state, cinv=cinv, first=done)
        out["e3b_bonus"] = stored = bonus  # raw: training scales it by the then-current std
        episodic = e3b.scaled_bonus(state, bonus)
    if learners.method == "e3b":
        reward = episodic
    elif warm:
        reward = _lifelong(learners, obs, out["novelty"])
        if learners.method == "noveld_e3b":
            reward = noveld.combined_reward(reward, episodic)
    else:
        reward = jnp.zeros((n,), jnp.float32)
    if learners.method in ("rnd", "noveld"):
        stored = reward  # only informative: ``on_batch`` recomputes it from the current predictor
    return learners, {"stored": stored, "reward": reward, **out}


observe = jax.jit(_observe, static_argnames="warm")
"""``observe(learners, obs, next_obs, done, warm) -> (learners, out)``: one env step of ``n_envs`` envs.

``out["stored"]`` goes into the replay buffer's reward field (see the module docstring),
``out["reward"]`` is the step's reward as the agent sees it now; ``out["novelty"]`` (RND's raw
squared error) and ``out["e3b_bonus"]`` (the raw E3B bonus) where the method has them. ``done``
resets the finished envs' ``C^-1`` after their last bonus; their next ``obs`` (the reset state)
enters the fresh ``C`` at the next call."""


def on_batch(
    learners: Motivation, batch: dict[str, jax.Array]
) -> tuple[Motivation, dict[str, jax.Array], dict]:
    """The :data:`~gcpi.algorithms.tqc.AuxStep`: the batch's reward formed anew, then the learners trained."""
    metrics: dict[str, jax.Array] = {}
    episodic = e3b.scaled_bonus(learners.e3b, batch["reward"]) if learners.e3b is not None else None
    if learners.rnd is not None:  # the scale first takes in this batch's novelties, then the reward is formed
        novelty_next = rnd.novelty(learners.rnd, batch["next_obs"])
        learners = learners.replace(rnd=rnd.update_scale(learners.rnd, novelty_next))
        fresh = _lifelong(learners, batch["obs"], novelty_next)
        reward = noveld.combined_reward(fresh, episodic) if learners.method == "noveld_e3b" else fresh
        state, rnd_metrics = rnd.update(learners.rnd, batch["next_obs"])
        learners = learners.replace(rnd=state)
        metrics.update(rnd_metrics)
    else:
        reward = episodic
    batch = {**batch, "reward": reward}
    if learners.e3b is not None:
        state, e3b_metrics = e3b.update(learners.e3b, batch["obs"], batch["action"], batch["next_obs"])
        learners = learners.replace(e3b=state)
        metrics.update(e3b_metrics)
    metrics["intrinsic_reward"] = jnp.mean(batch["reward"])
    return learners, batch, metrics


def new_episodes(learners: Motivation) -> Motivation:
    """Every env starts a new episode (e.g. after a resume): ``C^-1`` back to ``I / lambda``, the next
    ``obs`` of every env a reset state."""
    if learners.cinv is None:
        return learners
    n_envs, d = learners.cinv.shape[0], learners.cinv.shape[-1]
    return learners.replace(cinv=e3b.episode_init(n_envs, d, learners.e3b.config.ridge),
                            first=jnp.ones((n_envs,), bool))
