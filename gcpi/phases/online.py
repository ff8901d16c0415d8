"""The one online TQC loop every phase reuses: step N envs, record, reward, insert, update, evaluate.

Each iteration of :func:`run_online`:

1. **device**, one dispatch (:func:`train_and_act`): write the previous step's transitions into the
   replay buffer in place, run the step's ``utd * n_envs`` updates on batches sampled inside the jit,
   and compute the actions for the current observations with the updated policy (no policy lag).
   Before ``learning_starts`` the actions are uniform random and only the insert runs;
2. **host** (:func:`step_envs`): step the envs, build the transitions (the true ``s'`` where an episode
   ended), reward them through the phase's hooks and hand them to it;
3. **periodic work** on the :class:`~gcpi.phases.schedule.Schedule`'s grids: evaluation, report,
   checkpoint; then the phase may stop the run.

A phase shapes the loop through :class:`Hooks` and never copies it. No Ray, no MLflow, no files here:
those belong to the platform behind the hooks. The speed rules (docs/architecture.md, performance
rules) are kept by the device step: one dispatch per env step, host arrays straight into the jit, agent,
auxiliary state and buffer donated from step to step (so arrays handed to a hook are valid during the
call only; evaluations and checkpoints get copies of their own).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from functools import partial
from typing import Any

import flax.serialization
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from gcpi.algorithms import replay, tqc
from gcpi.phases.configs import OnlineConfig
from gcpi.phases.schedule import Schedule

Batch = dict[str, np.ndarray]


@dataclasses.dataclass
class Snapshot:
    """Everything needed to continue a run except the env's physics (envs are reset on resume)."""

    agent: tqc.TQCState
    buffer: replay.ReplayBuffer | None  # None in checkpoints of a loop told not to copy it (checkpoint_buffer)
    step: int
    episodes: int
    key: jax.Array
    rng_state: dict[str, Any]
    update_credit: float = 0.0  # the fraction of an update carried to the next env step (utd * n < 1)
    aux: Any = None


@dataclasses.dataclass
class Result:
    """What ``run_online`` hands back: the last report and a snapshot (pass as ``resume=`` to continue)."""

    metrics: dict[str, float]
    snapshot: Snapshot

    @property
    def agent(self) -> tqc.TQCState:
        return self.snapshot.agent

    @property
    def buffer(self) -> replay.ReplayBuffer:
        return self.snapshot.buffer

    @property
    def step(self) -> int:
        return self.snapshot.step

    @property
    def episodes(self) -> int:
        return self.snapshot.episodes


def snapshot_state(snapshot: Snapshot, with_buffer: bool = True) -> dict[str, Any]:
    """A snapshot as a nested dict of arrays and numbers (what the platform checkpoints; no pickle).

    The buffer keeps only its valid rows (``with_buffer=False`` leaves it out: a phase that can rebuild
    it, like the explorer from its dataset); numpy's 128-bit generator state travels as a JSON string.
    The auxiliary learner's state is a field of the caller's making: ``snapshot.aux`` is not included.
    """
    state: dict[str, Any] = {"agent": flax.serialization.to_state_dict(snapshot.agent)}
    if with_buffer:
        buf = snapshot.buffer
        size = int(buf.size)
        state["buffer"] = {"data": {k: np.asarray(v[:size]) for k, v in buf.data.items()},
                           "ptr": int(buf.ptr), "size": size, "capacity": buf.capacity,
                           "obs_dim": buf.data["obs"].shape[1], "act_dim": buf.data["action"].shape[1]}
    return {
        **state,
        "step": snapshot.step,
        "episodes": snapshot.episodes,
        "key": np.asarray(snapshot.key),
        "rng_state": json.dumps(snapshot.rng_state),
        "update_credit": float(snapshot.update_credit),
    }


def restore_snapshot(
    state: Mapping[str, Any], agent: tqc.TQCState, buffer: replay.ReplayBuffer | None = None, aux: Any = None
) -> Snapshot:
    """The inverse of :func:`snapshot_state`; ``agent`` is a freshly initialised learner of the same shape.

    ``buffer`` replaces a buffer the state does not hold; ``aux`` is the restored auxiliary state.
    """
    if buffer is None:
        buf = state["buffer"]
        buffer = buffer_from_rows(int(buf["capacity"]), int(buf["obs_dim"]), int(buf["act_dim"]), buf["data"],
                                  int(buf["ptr"]))
    return Snapshot(
        agent=flax.serialization.from_state_dict(agent, state["agent"]),
        buffer=buffer,
        step=int(state["step"]),
        episodes=int(state["episodes"]),
        key=jnp.asarray(state["key"], jnp.uint32),
        rng_state=json.loads(state["rng_state"]),
        update_credit=float(state["update_credit"]),
        aux=aux,
    )


def buffer_from_rows(
    capacity: int, obs_dim: int, act_dim: int, rows: Mapping[str, np.ndarray], ptr: int | None = None
) -> replay.ReplayBuffer:
    """A device buffer holding ``rows`` (field -> array, at most ``capacity``) in slots 0..n-1."""
    size = len(rows["reward"])
    if size > capacity:
        raise ValueError(f"{size} rows do not fit a buffer of capacity {capacity}")
    template = replay.init(capacity, obs_dim, act_dim)  # a field ``rows`` lacks (``t``) keeps its default
    data = {k: template.data[k].at[:size].set(jnp.asarray(rows[k])) if size and k in rows else template.data[k]
            for k in template.data}
    return replay.ReplayBuffer(data=data, ptr=jnp.asarray(size % capacity if ptr is None else ptr, jnp.int32),
                               size=jnp.asarray(size, jnp.int32))


def scale_action(action: np.ndarray, space: gym.spaces.Box) -> np.ndarray:
    """Map policy actions in [-1, 1] onto the env's box."""
    low, high = space.low, space.high
    return (low + (action + 1.0) * 0.5 * (high - low)).astype(space.dtype)


def make_vector_env(env_fns: list[Callable[[], gym.Env]]) -> gym.vector.VectorEnv:
    """A synchronous vector env that resets finished episodes in the same step (``final_obs`` in info)."""
    return gym.vector.SyncVectorEnv(env_fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


@dataclasses.dataclass(frozen=True)
class Hooks:
    """How a phase shapes the loop; every hook is optional.

    * ``reward(batch) -> (N,)`` replaces the env reward (goal distance, ...);
    * ``observe(aux, batch) -> (aux, reward)``: once per env step, an auxiliary learner riding beside
      the agent (the explorer's intrinsic motivation) folds in the step and gives the reward stored
      with the transition (it replaces ``reward``);
    * ``aux_step``: that learner's :data:`tqc.AuxStep`, run on every sampled batch inside the jit (it
      may rewrite the batch's reward and train on it);
    * ``sample``: a :data:`tqc.Sampler` drawing the update batches from the buffer inside the jit
      (hindsight goals; default uniform rows). Each ``add`` writes one row per env, with ``t``;
    * ``on_transition(batch)`` sees every transition as host arrays (the explorer records through it);
    * ``evaluate(agent, step) -> metrics`` runs every ``eval_every`` env steps;
    * ``on_report(metrics, step)``: periodic reports (training metrics) and each evaluation, once, at
      its step;
    * ``on_checkpoint(snapshot)`` every ``checkpoint_every`` env steps;
    * ``should_stop(latest) -> bool`` ends the run early (checked after each step's periodic work);
    * ``view(obs, started) -> obs``: the observations the policy acts on, from the envs' (``started``
      marks the envs whose episode just began: all of them at the loop's start). A phase guiding the
      agent by subgoals swaps the goal here; it also retargets its envs, so that a transition carries
      the goal it was acted on.
    """

    reward: Callable[[Batch], np.ndarray] | None = None
    observe: Callable[[Any, Batch], tuple[Any, np.ndarray]] | None = None
    aux_step: tqc.AuxStep | None = None
    sample: tqc.Sampler | None = None
    on_transition: Callable[[Batch], None] | None = None
    evaluate: Callable[[tqc.TQCState, int], Mapping[str, float]] | None = None
    on_report: Callable[[dict[str, float], int], None] | None = None
    on_checkpoint: Callable[[Snapshot], None] | None = None
    should_stop: Callable[[dict[str, float]], bool] | None = None
    view: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None


# -- one env step's device work -------------------------------------------------------------------


def _train_loop(agent, aux, buffer, n_updates, with_metrics, aux_step, sampler):
    """``n_updates`` (traced) sampled updates in one while loop; the metrics averaged (zeros for 0).

    The buffer rides in the loop's carry. Read there, it cannot be fused with the insert made just
    before the loop, which is what lets that insert write into the donated buffer in place: where the
    sampling gather reads the freshly inserted buffer directly, XLA fuses the insert into the gather
    and then copies the whole buffer to keep it (tens of ms per step at 1M transitions).
    """

    def body(_, carry):
        agent, aux, buffer, total = carry
        agent, aux, metrics = tqc.sampled_update(agent, buffer, with_metrics, aux, aux_step, sampler)
        return agent, aux, buffer, jax.tree.map(jnp.add, total, metrics)

    shapes = jax.eval_shape(lambda: tqc.sampled_update(agent, buffer, with_metrics, aux, aux_step, sampler)[2])
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    n_updates = jnp.asarray(n_updates, jnp.int32)  # traced bounds: a while loop, never unrolled or removed
    agent, aux, buffer, total = jax.lax.fori_loop(0, n_updates, body, (agent, aux, buffer, zeros))
    count = jnp.maximum(n_updates, 1).astype(jnp.float32)
    return agent, aux, buffer, jax.tree.map(lambda t: t / count, total)


@partial(jax.jit, static_argnames=("with_metrics", "aux_step", "sampler", "deterministic"),
         donate_argnames=("agent", "aux", "buffer"))
def train_and_act(
    agent: tqc.TQCState, aux: Any, buffer: replay.ReplayBuffer, *, transitions: Mapping[str, Any] | None,
    obs: Any, key: jax.Array, n_updates: int | jax.Array, with_metrics: bool = False,
    aux_step: tqc.AuxStep | None = None, sampler: tqc.Sampler | None = None, deterministic: bool = False,
) -> tuple[tqc.TQCState, Any, replay.ReplayBuffer, jax.Array, dict[str, jax.Array], jax.Array]:
    """One env step's device work in one dispatch: insert, update, act; ``-> (agent, aux, buffer, action,
    metrics, key)``.

    ``transitions`` (if not None) are written into the buffer, then ``n_updates`` sampled updates run
    (traced: any count, 0 included, without a recompile) on batches drawn by ``sampler`` (default uniform),
    with ``aux_step`` riding on each batch,
    then ``obs`` gets actions from the updated policy with a key split from ``key`` (the new key is
    returned). Agent, auxiliary state and buffer are donated: the insert writes in place and the
    updated parameters reuse their memory, so the caller must not use the arrays it passed in.
    ``with_metrics`` is static: the steps between reports compile without the metrics' reductions
    (~5% of an update on CPU; the report steps compile a second variant). Metrics are averaged over
    the updates and are 0 unless asked for.
    """
    key, k_act = jax.random.split(key)
    if transitions is not None:
        buffer = replay.add(buffer, transitions)
    agent, aux, buffer, metrics = _train_loop(agent, aux, buffer, n_updates, with_metrics, aux_step, sampler)
    return agent, aux, buffer, tqc.act(agent, obs, k_act, deterministic=deterministic), metrics, key


def _owned(tree: Any) -> Any:
    """A copy of ``tree``'s arrays that the loop may donate (the caller's arrays stay valid)."""
    return jax.tree.map(jnp.copy, tree)


# -- one env step on the host ---------------------------------------------------------------------


def _final_next_obs(next_obs: np.ndarray, done: np.ndarray, infos: Mapping[str, Any]) -> np.ndarray:
    """The true s' for every env: the final observation where an episode just ended (same-step reset)."""
    if not done.any() or "final_obs" not in infos:
        return next_obs
    real = next_obs.copy()
    for i in np.flatnonzero(done):
        real[i] = infos["final_obs"][i]
    return real


def step_envs(envs: gym.vector.VectorEnv, obs: np.ndarray, action: np.ndarray, hooks: Hooks,
              aux: Any) -> tuple[Batch, np.ndarray, Any]:
    """Step the envs with policy ``action`` in [-1, 1]; ``-> (batch, next observations, aux)``.

    ``batch`` holds host arrays ``obs``, ``action``, ``next_obs`` (the true s'), ``env_reward``,
    ``reward`` (from ``hooks.observe`` or ``hooks.reward``, else the env's), ``terminated``,
    ``truncated`` and ``infos``; ``hooks.on_transition`` has seen it.
    """
    next_obs, env_reward, terminated, truncated, infos = envs.step(scale_action(action, envs.single_action_space))
    batch: Batch = {
        "obs": np.asarray(obs, np.float32),
        "action": action,
        "next_obs": np.asarray(_final_next_obs(next_obs, terminated | truncated, infos), np.float32),
        "env_reward": np.asarray(env_reward, np.float32),
        "terminated": terminated,
        "truncated": truncated,
        "infos": infos,
    }
    if hooks.observe is not None:
        aux, reward = hooks.observe(aux, batch)
    else:
        reward = hooks.reward(batch) if hooks.reward is not None else env_reward
    batch["reward"] = np.asarray(reward, np.float32)
    if hooks.on_transition is not None:
        hooks.on_transition(batch)
    return batch, next_obs, aux


def _replay_rows(batch: Batch, episode_step: np.ndarray) -> dict[str, np.ndarray]:
    """The fields of ``batch`` the replay buffer stores (``done``: terminated; a truncation bootstraps),
    with each row's episode step ``t``."""
    return {"obs": batch["obs"], "action": batch["action"], "reward": batch["reward"],
            "next_obs": batch["next_obs"], "done": batch["terminated"].astype(np.float32),
            "t": episode_step.astype(np.float32)}


class _Returns:
    """Undiscounted episode returns: the running sums per env and the last 20 finished episodes."""

    def __init__(self, n_envs: int, episodes: int) -> None:
        self.running, self.recent, self.episodes = np.zeros(n_envs), deque(maxlen=20), episodes

    def add(self, reward: np.ndarray, done: np.ndarray) -> None:
        self.running += reward
        for i in np.flatnonzero(done):
            self.recent.append(float(self.running[i]))
            self.running[i] = 0.0
            self.episodes += 1

    def metrics(self) -> dict[str, float]:
        return {"episodes": float(self.episodes),
                **({"episode_return": float(np.mean(self.recent))} if self.recent else {})}


def _metrics_window(config: OnlineConfig, n_envs: int) -> int:
    """Env steps before a report whose updates compute metrics (a compiled variant of their own).

    One iteration when every iteration updates; with fewer updates than iterations (utd * n_envs < 1)
    as many iterations as the gap between two updates, and one more for the rounding of the update
    credit, so that a report carries the last update's metrics.
    """
    per_iteration = config.utd * n_envs
    gap = 1 if per_iteration >= 1 or per_iteration == 0 else math.ceil(1 / per_iteration) + 1
    return gap * n_envs


# -- the loop -------------------------------------------------------------------------------------


def _start(envs: gym.vector.VectorEnv, agent: tqc.TQCState, config: OnlineConfig, seed: int, aux: Any,
           resume: Snapshot | None) -> tuple[Snapshot, np.random.Generator, np.ndarray]:
    """The snapshot the loop starts from (a fresh one, or ``resume``), its host generator, and the envs'
    first observations (a resumed run resets them with seeds from that generator)."""
    n, act_dim = envs.num_envs, envs.single_action_space.shape[0]
    if resume is None:
        rng = np.random.default_rng(seed)
        buffer = replay.init(config.buffer_size, envs.single_observation_space.shape[0], act_dim)
        fresh = Snapshot(agent, buffer, 0, 0, jax.random.PRNGKey(seed), rng.bit_generator.state, 0.0, aux)
        obs, _ = envs.reset(seed=[seed * 1000 + i for i in range(n)])
        return fresh, rng, obs
    rng = np.random.default_rng()
    rng.bit_generator.state = resume.rng_state
    obs, _ = envs.reset(seed=[int(rng.integers(2**31)) for _ in range(n)])
    return resume, rng, obs


def run_online(
    envs: gym.vector.VectorEnv,
    agent: tqc.TQCState,
    config: OnlineConfig,
    hooks: Hooks = Hooks(),
    *,
    eval_every: int = 0,
    seed: int = 0,
    aux: Any = None,
    resume: Snapshot | None = None,
    checkpoint_buffer: bool = True,
) -> Result:
    """Train ``agent`` online on ``envs`` for ``config.total_steps`` env steps (summed over envs).

    ``aux`` is the state of the learner the hooks ``observe`` and ``aux_step`` drive; ``resume``
    continues from a snapshot (the envs are reset: a physics state is not checkpointed).
    ``checkpoint_buffer=False``: the snapshots given to ``on_checkpoint`` carry no buffer (no device
    copy of it is made), for a phase that rebuilds the buffer itself.
    """
    n = envs.num_envs
    if n != config.n_envs:
        raise ValueError(f"config.n_envs = {config.n_envs} but the vector env has {n} envs")
    act_dim = envs.single_action_space.shape[0]
    start, rng, obs = _start(envs, agent, config, seed, aux, resume)
    if hooks.view is not None:
        obs = hooks.view(obs, np.ones(n, bool))
    step, credit, key = start.step, start.update_credit, start.key
    # The loop donates agent and aux to each step: it works on copies, so the caller's stay valid (the
    # buffer is the loop's own, or the resumed snapshot's, which it hands over).
    agent, aux, buffer = _owned(start.agent), _owned(start.aux), start.buffer
    schedule = Schedule(start=step, report=config.report_every, evaluation=eval_every,
                        checkpoint=config.checkpoint_every)
    window = _metrics_window(config, n)
    returns = _Returns(n, start.episodes)
    episode_step = np.zeros(n, np.int64)  # every env starts an episode here (a resume resets them too)
    pending: Batch | None = None  # the last step's transitions, inserted by the next dispatch
    train_metrics: dict[str, jax.Array] = {}
    latest: dict[str, float] = {}
    clock, steps_at_clock = time.perf_counter(), step

    while step < config.total_steps:
        # 1. Device: insert the last step's transitions, update, act (the update schedule depends on the
        #    step count only, so resuming is exact).
        if step < config.learning_starts:
            if pending is not None:
                buffer = replay.add_inplace(buffer, pending)
            action = rng.uniform(-1.0, 1.0, size=(n, act_dim)).astype(np.float32)
        else:
            if step > 0:
                credit += config.utd * n
            n_updates, credit = int(credit), credit - int(credit)
            report_near = min(schedule.upcoming("report"), config.total_steps) <= step + window
            with_metrics = n_updates > 0 and report_near
            agent, aux, buffer, action, metrics, key = train_and_act(
                agent, aux, buffer, transitions=pending, obs=obs, key=key, n_updates=n_updates,
                with_metrics=with_metrics, aux_step=hooks.aux_step, sampler=hooks.sample)
            train_metrics = metrics if with_metrics else train_metrics
            action = np.asarray(action)  # waits for the updates: the env steps with the newest policy

        # 2. Host: step the envs, reward and record the transitions.
        batch, obs, aux = step_envs(envs, obs, action, hooks, aux)
        if hooks.view is not None:
            obs = hooks.view(obs, batch["terminated"] | batch["truncated"])
        pending = _replay_rows(batch, episode_step)
        episode_step = np.where(batch["terminated"] | batch["truncated"], 0, episode_step + 1)
        returns.add(batch["reward"], batch["terminated"] | batch["truncated"])
        step += n

        # 3. Periodic work.
        if schedule.due("evaluation", step) and hooks.evaluate is not None:
            evals = {f"eval/{k}": float(v) for k, v in hooks.evaluate(_owned(agent), step).items()}
            latest.update(evals)
            if hooks.on_report is not None:  # an evaluation is reported once, at its step
                hooks.on_report(evals, step)
        if schedule.due("report", step) or step >= config.total_steps:
            now = time.perf_counter()
            report = {"steps_per_s": (step - steps_at_clock) / max(now - clock, 1e-9), **returns.metrics(),
                      **{f"train/{k}": float(v) for k, v in train_metrics.items()}}
            clock, steps_at_clock = now, step
            latest.update(report)
            if hooks.on_report is not None:
                hooks.on_report(report, step)
        if schedule.due("checkpoint", step) and hooks.on_checkpoint is not None:
            if pending is not None:  # a snapshot holds every transition taken so far
                buffer, pending = replay.add_inplace(buffer, pending), None
            buffer_copy = _owned(buffer) if checkpoint_buffer else None  # the loop donates its own
            hooks.on_checkpoint(Snapshot(_owned(agent), buffer_copy, step, returns.episodes, key,
                                         rng.bit_generator.state, credit, _owned(aux)))
        if hooks.should_stop is not None and latest and hooks.should_stop(latest):
            break

    if pending is not None:
        buffer = replay.add_inplace(buffer, pending)
    return Result(latest, Snapshot(agent, buffer, step, returns.episodes, key, rng.bit_generator.state, credit, aux))


def evaluate_returns(
    env: gym.Env, agent: tqc.TQCState, episodes: int = 5, seed: int = 0
) -> dict[str, float]:
    """Mean and std of undiscounted returns of the deterministic policy over ``episodes`` episodes."""
    space = env.action_space
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            action = np.asarray(tqc.act(agent, jnp.asarray(obs)[None], jax.random.PRNGKey(0), deterministic=True))[0]
            obs, reward, terminated, truncated, _ = env.step(scale_action(action, space))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns))}
