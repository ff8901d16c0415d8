"""The one online TQC loop every phase reuses: step N envs, record, reward, insert, update, evaluate.

Speed (DESIGN.md, performance rules): the replay buffer lives on the device and each env step costs
one dispatch, ``_train_and_act``: it splits the loop's key, writes the previous step's transitions
into the buffer in place, runs the step's ``utd * n_envs`` updates (batches sampled inside the jit)
and then computes the actions for the current observations with the updated policy (host arrays go
straight into the jit: no eager ``jnp`` op per step). Agent, auxiliary state and buffer are donated
from step to step, so arrays handed to a hook are valid during the call only (evaluations and
checkpoints get copies of their own). The host copies back only the actions. (A separate insert
dispatch cost ~5% of the loop's time.) There is no policy lag: the update at step t has seen every
transition up to t-1 and the env steps with its result. (Stepping the env while the update runs,
with a one-step policy lag, was measured twice and rejected: on two cores the env thread competes
with the XLA threads, and the gain was at most 3% of the loop's steps/s, not worth a change to the
algorithm.)

Hooks let a phase shape the loop without copying it:

* ``reward_fn(batch) -> (N,)`` replaces the env reward (goal distance, ...);
* ``aux`` / ``aux_step`` / ``observe``: a learner riding beside the agent (the explorer's intrinsic
  motivation). ``aux`` is its state (a pytree, carried in the snapshot), ``aux_step`` runs on every
  sampled batch inside the update's jit (:data:`tqc.AuxStep`: it may rewrite the batch's reward and
  train on it), ``observe(aux, batch) -> (aux, reward)`` runs once per env step and gives the reward
  that is stored with the transition (it replaces ``reward_fn``);
* ``on_transition(batch)`` sees every transition as host arrays (the explorer records through it);
* ``evaluate(agent, step) -> metrics`` runs every ``eval_every`` env steps;
* ``on_report(metrics, step)`` and ``on_checkpoint(snapshot)`` reach the platform (an evaluation is
  reported once, at its step; periodic reports carry the training metrics);
* ``should_stop(metrics) -> bool`` ends the run early (checked after every env step's periodic work).

No Ray, no MLflow, no files here: those belong to the platform behind the callbacks.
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

from gcpi._fields import option
from gcpi.algorithms import replay, tqc

Batch = dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class OnlineConfig:
    """Loop settings; the defaults are the thesis' single-env setup."""

    total_steps: int = option(1_000_000, "env steps to train, summed over envs", ge=0)
    n_envs: int = option(1, "parallel envs (gymnasium vector env)", ge=1)
    learning_starts: int = option(5_000, "env steps of uniform random actions before the first update", ge=0)
    utd: float = option(1.0, "gradient updates per env step", ge=0.0)
    buffer_size: int = option(1_000_000, "replay buffer capacity, transitions", ge=1)
    eval_every: int = option(0, "env steps between evaluations; 0 = never", ge=0)
    report_every: int = option(1_000, "env steps between reports", ge=1)
    checkpoint_every: int = option(0, "env steps between checkpoints; 0 = never", ge=0)

    def __post_init__(self) -> None:
        if self.n_envs < 1 or self.total_steps < 0 or self.learning_starts < 0 or self.utd < 0:
            raise ValueError("need n_envs >= 1 and non-negative total_steps, learning_starts, utd")


@dataclasses.dataclass
class Snapshot:
    """Everything needed to continue a run except the env's physics (envs are reset on resume)."""

    agent: tqc.TQCState
    buffer: replay.ReplayBuffer | None  # None in checkpoints of a loop told not to copy it (checkpoint_buffer)
    step: int
    episodes: int
    key: jax.Array
    rng_state: dict[str, Any]
    owed_updates: float = 0.0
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
        "owed_updates": float(snapshot.owed_updates),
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
        owed_updates=float(state["owed_updates"]),
        aux=aux,
    )


def buffer_from_rows(
    capacity: int, obs_dim: int, act_dim: int, rows: Mapping[str, np.ndarray], ptr: int | None = None
) -> replay.ReplayBuffer:
    """A device buffer holding ``rows`` (field -> array, at most ``capacity``) in slots 0..n-1."""
    size = len(rows["reward"])
    if size > capacity:
        raise ValueError(f"{size} rows do not fit a buffer of capacity {capacity}")
    template = replay.init(capacity, obs_dim, act_dim)
    data = {k: template.data[k].at[:size].set(jnp.asarray(rows[k])) if size else template.data[k]
            for k in replay.FIELDS}
    return replay.ReplayBuffer(data=data, ptr=jnp.asarray(size % capacity if ptr is None else ptr, jnp.int32),
                               size=jnp.asarray(size, jnp.int32))


def scale_action(action: np.ndarray, space: gym.spaces.Box) -> np.ndarray:
    """Map policy actions in [-1, 1] onto the env's box."""
    low, high = space.low, space.high
    return (low + (action + 1.0) * 0.5 * (high - low)).astype(space.dtype)


@partial(jax.jit, static_argnames=("with_metrics", "aux_step"), donate_argnums=(0, 1, 2))
def _train_and_act(agent, aux, buffer, transitions, obs, key, n_updates, with_metrics, aux_step):
    """One env step's device work in one dispatch: split the loop's key, insert, update, act.

    The agent, the auxiliary state and the buffer are donated: the insert writes one row in place
    and the updated parameters reuse their old memory. ``with_metrics`` is static: the steps
    between reports compile without the metrics' reductions (~5% of an update on CPU; a second
    compilation for the report steps). (Eagerly, ``jax.random.split`` and unpacking its result
    cost three dispatches per step, and ``jnp.asarray(obs)`` one more.)
    """
    key, k_act = jax.random.split(key)
    agent, aux, buffer, action, metrics = tqc.train_aux_and_act(
        agent, aux, buffer, obs, k_act, n_updates, with_metrics, False, aux_step, transitions)
    return agent, aux, buffer, action, metrics, key


def _owned(tree: Any) -> Any:
    """A copy of ``tree``'s arrays that the loop may donate (the caller's arrays stay valid)."""
    return jax.tree.map(jnp.copy, tree)


def _final_next_obs(next_obs: np.ndarray, done: np.ndarray, infos: Mapping[str, Any]) -> np.ndarray:
    """The true s' for every env: the final observation where an episode just ended (same-step reset)."""
    if not done.any() or "final_obs" not in infos:
        return next_obs
    real = next_obs.copy()
    for i in np.flatnonzero(done):
        real[i] = infos["final_obs"][i]
    return real


def _next_multiple(step: int, every: int) -> int:
    """The first multiple of ``every`` after ``step``."""
    return (step // every + 1) * every


def make_vector_env(env_fns: list[Callable[[], gym.Env]]) -> gym.vector.VectorEnv:
    """A synchronous vector env that resets finished episodes in the same step (``final_obs`` in info)."""
    return gym.vector.SyncVectorEnv(env_fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def run_online(
    envs: gym.vector.VectorEnv,
    agent: tqc.TQCState,
    config: OnlineConfig,
    *,
    seed: int = 0,
    reward_fn: Callable[[Batch], np.ndarray] | None = None,
    aux: Any = None,
    aux_step: tqc.AuxStep | None = None,
    observe: Callable[[Any, Batch], tuple[Any, np.ndarray]] | None = None,
    on_transition: Callable[[Batch], None] | None = None,
    evaluate: Callable[[tqc.TQCState, int], Mapping[str, float]] | None = None,
    on_report: Callable[[dict[str, float], int], None] | None = None,
    on_checkpoint: Callable[[Snapshot], None] | None = None,
    should_stop: Callable[[dict[str, float]], bool] | None = None,
    resume: Snapshot | None = None,
    checkpoint_buffer: bool = True,
) -> Result:
    """Train ``agent`` online on ``envs`` for ``config.total_steps`` env steps (summed over envs).

    ``checkpoint_buffer=False``: the snapshots passed to ``on_checkpoint`` carry no buffer (no device
    copy of it is made), for a phase that rebuilds the buffer itself.
    """
    n = envs.num_envs
    if n != config.n_envs:
        raise ValueError(f"config.n_envs = {config.n_envs} but the vector env has {n} envs")
    space = envs.single_action_space
    obs_dim = envs.single_observation_space.shape[0]
    act_dim = space.shape[0]

    if resume is None:
        buffer = replay.init(config.buffer_size, obs_dim, act_dim)
        step, episodes, owed = 0, 0, 0.0
        key = jax.random.PRNGKey(seed)
        rng = np.random.default_rng(seed)
        obs, _ = envs.reset(seed=[seed * 1000 + i for i in range(n)])
    else:
        agent, buffer, step, episodes, owed = resume.agent, resume.buffer, resume.step, resume.episodes, resume.owed_updates
        key, aux = resume.key, resume.aux
        rng = np.random.default_rng()
        rng.bit_generator.state = resume.rng_state
        obs, _ = envs.reset(seed=[int(rng.integers(2**31)) for _ in range(n)])
    # Each step donates the agent, the auxiliary state and the buffer to the next: work on copies
    # of the first two, so the caller's arrays stay valid (the buffer is the loop's own, or the
    # resumed snapshot's, which it hands over).
    agent, aux = _owned(agent), _owned(aux)

    pending: Batch | None = None  # the last step's transitions, inserted before the next update
    ep_return = np.zeros(n)
    recent_returns: deque[float] = deque(maxlen=20)
    train_metrics: dict[str, jax.Array] = {}
    last_report = time.perf_counter()
    steps_at_report = step
    # Periodic work sits on a fixed grid of env steps, so a resumed run keeps the schedule of the first.
    next_report = _next_multiple(step, config.report_every)
    next_eval = _next_multiple(step, config.eval_every) if config.eval_every else None
    next_ckpt = _next_multiple(step, config.checkpoint_every) if config.checkpoint_every else None
    latest: dict[str, float] = {}
    # Metrics are computed (a compiled variant of their own) on the updates of the last env steps
    # before a report: as many steps as the gap between two updates (one more, for the rounding of
    # ``owed``) when there are fewer updates than iterations (utd * n_envs < 1), so the report
    # carries the last update's metrics.
    gap = 1 if config.utd * n >= 1 or config.utd == 0 else math.ceil(1 / (config.utd * n)) + 1
    metrics_window = gap * n

    while step < config.total_steps:
        # 1. Insert the previous step's transitions, update and act: one dispatch once learning starts.
        #    The update schedule depends on the step count only, so resuming is exact.
        n_updates = 0
        if step >= config.learning_starts and step > 0:
            owed += config.utd * n
            n_updates = int(owed)
            owed -= n_updates
        if step < config.learning_starts:
            if pending is not None:
                buffer = replay.add_inplace(buffer, pending)
            action = rng.uniform(-1.0, 1.0, size=(n, act_dim)).astype(np.float32)
        else:
            with_metrics = n_updates > 0 and (step + metrics_window >= next_report
                                              or step + metrics_window >= config.total_steps)
            agent, aux, buffer, action, metrics, key = _train_and_act(
                agent, aux, buffer, pending, obs, key, n_updates, with_metrics, aux_step)
            if with_metrics:
                train_metrics = metrics
            action = np.asarray(action)  # waits for the updates: the env steps with the newest policy
        pending = None

        # 2. Step the envs on the host.
        next_obs, env_reward, terminated, truncated, infos = envs.step(scale_action(action, space))
        done = np.logical_or(terminated, truncated)
        batch: Batch = {
            "obs": np.asarray(obs, np.float32),
            "action": action,
            "next_obs": np.asarray(_final_next_obs(next_obs, done, infos), np.float32),
            "env_reward": np.asarray(env_reward, np.float32),
            "terminated": terminated,
            "truncated": truncated,
            "infos": infos,
        }
        if observe is not None:
            aux, reward = observe(aux, batch)
        else:
            reward = reward_fn(batch) if reward_fn is not None else env_reward
        reward = np.asarray(reward, np.float32)
        batch["reward"] = reward
        if on_transition is not None:
            on_transition(batch)
        pending = {
            "obs": batch["obs"],
            "action": action,
            "reward": reward,
            "next_obs": batch["next_obs"],
            "done": terminated.astype(np.float32),
        }
        ep_return += reward
        for i in np.flatnonzero(done):
            recent_returns.append(float(ep_return[i]))
            ep_return[i] = 0.0
            episodes += 1
        obs = next_obs
        step += n

        # 3. Periodic work: evaluation, reports, checkpoints.
        if next_eval is not None and step >= next_eval:
            next_eval += config.eval_every
            if evaluate is not None:
                evals = {f"eval/{k}": float(v) for k, v in evaluate(_owned(agent), step).items()}
                latest.update(evals)
                if on_report is not None:  # evaluations are reported once, at the step they ran
                    on_report(evals, step)
        if step >= next_report or step >= config.total_steps:
            now = time.perf_counter()
            report = {
                "steps_per_s": (step - steps_at_report) / max(now - last_report, 1e-9),
                "episodes": float(episodes),
                **({"episode_return": float(np.mean(recent_returns))} if recent_returns else {}),
                **{f"train/{k}": float(v) for k, v in train_metrics.items()},
            }
            latest.update(report)
            last_report, steps_at_report = now, step
            next_report += config.report_every
            if on_report is not None:
                on_report(report, step)
        if next_ckpt is not None and step >= next_ckpt and on_checkpoint is not None:
            next_ckpt += config.checkpoint_every
            if pending is not None:  # a snapshot holds every transition taken so far
                buffer, pending = replay.add_inplace(buffer, pending), None
            # The loop donates its state to the next step, so the snapshot keeps copies of its own.
            kept = _owned(buffer) if checkpoint_buffer else None
            on_checkpoint(Snapshot(_owned(agent), kept, step, episodes, key, rng.bit_generator.state, owed,
                                   _owned(aux)))
        if should_stop is not None and latest and should_stop(latest):
            break

    if pending is not None:
        buffer = replay.add_inplace(buffer, pending)
    return Result(metrics=latest,
                  snapshot=Snapshot(agent, buffer, step, episodes, key, rng.bit_generator.state, owed, aux))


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
