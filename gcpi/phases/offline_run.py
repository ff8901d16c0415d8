"""The offline phase's run (:mod:`gcpi.phases.offline`): the learners behind one interface, the relabelled
batches, the epochs of dispatches, the evaluations and the policy artifact.

Apart from the phase's module so that the config it validates imports neither JAX nor MuJoCo:
``offline.run`` imports this module when a run starts.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from gcpi._fields import ConfigKeyError
from gcpi.algorithms import tqc
from gcpi.algorithms.offline import cql, gcivl, iql
from gcpi.algorithms.representation.encoder import EncoderParams
from gcpi.data.artifacts import load_encoder
from gcpi.data.store import Dataset
from gcpi.envs import ACT_DIM, OBS_DIM, POSITION_DIMS
from gcpi.phases import guides
from gcpi.phases.context import RunContext
from gcpi.phases.evaluation import GoalEvaluator
from gcpi.phases.goal_run import Features, distance_rule, representation
from gcpi.phases.offline import OfflineSections, required_keys
from gcpi.phases.represent_learners import EpochOrder, seed_slice, update_rng
from gcpi.phases.schedule import Schedule
from gcpi.phases.seeds import drain, per_seed

# -- the learners ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class OfflineLearner:
    """A learner of :mod:`gcpi.algorithms.offline` as the phase's loop drives it."""

    init: Callable[[jax.Array], Any]  # PRNG key -> one seed's state
    update: Callable[[Any, dict, jax.Array], tuple[Any, dict]]  # pure: (state, batch, with_metrics)
    act: Callable[[Any, jax.Array], jax.Array]  # jitted: (state, obs) -> deterministic actions in [-1, 1]
    batch_size: int


def _iql_update(state: iql.IQLState, batch: dict[str, jax.Array], with_metrics: jax.Array
                ) -> tuple[iql.IQLState, dict[str, jax.Array]]:
    """IQL's update with the loop's signature; its metrics cost nothing worth skipping. ``q_data_mean`` is
    its ``q_mean``: the name every learner's Q at the dataset's actions goes by here."""
    del with_metrics
    state, metrics = iql.update(state, batch)
    return state, {**{k: v for k, v in metrics.items() if k != "q_mean"}, "q_data_mean": metrics["q_mean"]}


def _gcivl_update(state: gcivl.GCIVLState, batch: dict[str, jax.Array], with_metrics: jax.Array
                  ) -> tuple[gcivl.GCIVLState, dict[str, jax.Array]]:
    """GCIVL's update with the loop's signature. It has no Q: ``v_mean`` stands for the values."""
    del with_metrics
    return gcivl.update(state, batch)


def batch_size(config: OfflineSections) -> int:
    """Dataset transitions per update of the configured learner."""
    own = {"iql": config.iql.batch_size, "gcivl": config.gcivl.batch_size}
    return own.get(config.offline.learner, config.tqc.batch_size)  # cql and tqc: the tqc section's


def make_learner(config: OfflineSections, obs_dim: int, act_dim: int, n_updates: int) -> OfflineLearner:
    """The configured learner for ``[s, g]`` observations of ``obs_dim`` (``n_updates``: the run's length,
    the horizon of a decaying step size)."""
    if config.offline.learner == "gcivl":
        cfg = config.gcivl
        return OfflineLearner(init=lambda key: gcivl.init(key, obs_dim, act_dim, cfg), update=_gcivl_update,
                              act=gcivl.act, batch_size=cfg.batch_size)
    if config.offline.learner == "iql":
        cfg = config.iql
        return OfflineLearner(init=lambda key: iql.init(key, obs_dim, act_dim, cfg), update=_iql_update,
                              act=iql.act, batch_size=cfg.batch_size)
    tqc_cfg = tqc.with_decay_horizon(config.tqc, n_updates)
    cql_cfg = config.cql if config.offline.learner == "cql" else dataclasses.replace(config.cql, alpha=0.0)
    return OfflineLearner(init=lambda key: cql.init(key, obs_dim, act_dim, tqc_cfg, cql_cfg),
                          update=cql.update, act=cql.act, batch_size=tqc_cfg.batch_size)


# -- inputs and goals --------------------------------------------------------------------------------


def open_inputs(config: OfflineSections, ctx: RunContext) -> tuple[Dataset, EncoderParams | None]:
    """The dataset (checked against the env before its shards are hashed) and the encoder of an encoder reward."""
    for part, key in required_keys(config):
        if getattr(getattr(config, part), key) == "":
            raise ValueError(f"{part}.{key} is required by these settings")
    state_dim = OBS_DIM[config.env.agent]
    ds = Dataset(ctx.resolve(config.data.dataset), verify=False)
    maze = (ds.manifest.get("env") or {}).get("maze")
    if ds.obs_dim != state_dim or maze != config.env.maze:
        raise ConfigKeyError(("data", "dataset"), f"{ds.obs_dim}-d states of maze {maze}, but the env is "
                             f"{config.env.agent} ({state_dim}-d) in {config.env.maze}")
    if len(ds) == 0:
        raise ConfigKeyError(("data", "dataset"), f"{ds.root} holds no transitions")
    if config.data.verify:
        ds.verify()
    encoder = None
    if config.goal.reward == "encoder":
        encoder, _ = load_encoder(ctx.resolve(config.goal.encoder))
        if encoder.mean.shape[-1] != state_dim:
            raise ConfigKeyError(("goal", "encoder"), f"an encoder of {encoder.mean.shape[-1]}-d states, the "
                                 f"dataset's are {state_dim}-d")
    return ds, encoder


class Relabeller:
    """The goal of every sampled transition for the GC-pi reward (see :mod:`gcpi.phases.offline`): the fixed
    evaluation goal, or a later state of its own episode (``future`` share) or a random state of a followable
    episode, all read from ``next_obs`` (a state the data reached), at rest when asked."""

    def __init__(self, config: OfflineSections, ds: Dataset) -> None:
        cfg = config.goal
        self.fixed = config.env.goal_state(*cfg.goal).astype(np.float32) if cfg.goals == "eval_goal" else None
        self.future = cfg.future
        self.rest_from = POSITION_DIMS[config.env.agent] if cfg.goals_at_rest else None
        self.random_rows = guides.followable_rows(ds) if self.fixed is None else None
        self.starts = np.asarray(ds.episode_starts, np.int64)
        self.ends = self.starts + np.asarray(ds.episode_lengths, np.int64)

    def left(self, index: np.ndarray) -> np.ndarray:
        """The states after ``s_t`` in its episode (``s_{t+1} .. s_T``) of each transition row ``index``."""
        return self.ends[np.searchsorted(self.starts, index, side="right") - 1] - index

    def random(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Rows of random states of followable episodes."""
        return self.random_rows[rng.integers(len(self.random_rows), size=shape)]

    def rows(self, rng: np.random.Generator, index: np.ndarray) -> np.ndarray:
        """The rows whose ``next_obs`` is each transition's goal (``index``: the transitions' rows)."""
        k = 1 + np.floor(rng.random(index.shape) * self.left(index)).astype(np.int64)  # uniform over 1 .. left
        random_rows = self.random(rng, index.shape)
        return np.where(rng.random(index.shape) < self.future, index + k - 1, random_rows)

    def plan(self, rng: np.random.Generator, index: np.ndarray) -> tuple[dict[str, tuple[str, np.ndarray]], dict]:
        """What one update's goals gather (batch key -> (field, rows)) and draw on the host."""
        return ({} if self.fixed is not None else {"goal": ("next_obs", self.rows(rng, index))}), {}

    def at_rest(self, goals: np.ndarray) -> np.ndarray:
        if self.rest_from is not None:
            goals[..., self.rest_from:] = 0.0
        return goals

    def assemble(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The batch's ``goal`` (the fixed one broadcast, or the gathered states at rest)."""
        if self.fixed is not None:
            batch["goal"] = np.broadcast_to(self.fixed, batch["obs"].shape)
        else:
            batch["goal"] = self.at_rest(batch["goal"])
        return batch


class GoalReachingRelabeller(Relabeller):
    """GCIVL's goals (OGBench's ``GCDataset``): value goals the state itself (``p_curgoal``: reward 0, the
    episode ends), a state ``k ~ Geometric(1 - discount)`` steps later in its episode (``p_trajgoal``) or a
    random state of a followable episode (``p_randomgoal``); actor goals a later state of its episode,
    uniform. At rest when asked, as the GC-pi goals (the evaluation goals are at rest)."""

    def __init__(self, config: OfflineSections, ds: Dataset) -> None:
        super().__init__(config, ds)
        self.config = config.gcivl

    def plan(self, rng: np.random.Generator, index: np.ndarray) -> tuple[dict[str, tuple[str, np.ndarray]], dict]:
        cfg, left = self.config, self.left(index)
        geometric = np.ceil(np.log1p(-rng.random(index.shape)) / np.log(cfg.discount)).astype(np.int64)
        future = index + np.clip(geometric, 1, left) - 1  # next_obs of this row is s_{t+k}
        kind = rng.choice(3, size=index.shape, p=[cfg.p_curgoal, cfg.p_trajgoal, cfg.p_randomgoal])
        here = np.where(kind == 0, index, self.random(rng, index.shape))  # obs of this row: s_t or a random state
        actor = index + np.floor(rng.random(index.shape) * left).astype(np.int64)  # uniform over s_{t+1} .. s_T
        return ({"future_goal": ("next_obs", future), "here_goal": ("obs", here), "actor_goal": ("next_obs", actor)},
                {"kind": kind.astype(np.int8)})

    def assemble(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Value and actor goals, the sparse reward (0 where the value goal is the state, else -1) and the mask."""
        kind = batch.pop("kind")
        future, here = batch.pop("future_goal"), batch.pop("here_goal")
        success = (kind == 0).astype(np.float32)
        batch["value_goal"] = self.at_rest(np.where((kind == 1)[..., None], future, here))
        batch["actor_goal"] = self.at_rest(batch["actor_goal"])
        batch["reward"], batch["mask"] = success - 1.0, 1.0 - success
        batch.pop("done")
        return batch


def relabeller(config: OfflineSections, ds: Dataset) -> Relabeller:
    """The goals of the configured learner: GCIVL's own, or the GC-pi reward's."""
    return GoalReachingRelabeller(config, ds) if config.offline.learner == "gcivl" else Relabeller(config, ds)


def chunk_batches(ds: Dataset, order: EpochOrder, relabel: Relabeller, seeds: list[int], start: int,
                  count: int) -> dict[str, np.ndarray]:
    """The batches of updates ``start .. start + count - 1`` for every seed, ``(S, K, B, ...)``: one gather
    per field over all of them. A batch is a function of its seed and update number alone."""
    rows = np.stack([np.stack([order.units_of(seed, u) for u in range(start, start + count)]) for seed in seeds])
    plans = [relabel.plan(update_rng(seed, u), rows[i, u - start])  # seed-major, as rows.reshape(-1)
             for i, seed in enumerate(seeds) for u in range(start, start + count)]
    flat = rows.reshape(-1)
    batch = {field: ds.gather(field, flat).reshape(*rows.shape, -1) for field in ("obs", "action", "next_obs")}
    batch["done"] = ds.gather("terminated", flat).reshape(rows.shape).astype(np.float32)
    first_gathers, first_extras = plans[0]
    for key, (field, _) in first_gathers.items():
        every = np.concatenate([gathers[key][1] for gathers, _ in plans])
        batch[key] = ds.gather(field, every).reshape(*rows.shape, -1)
    for key in first_extras:
        batch[key] = np.stack([extras[key] for _, extras in plans]).reshape(rows.shape)
    return relabel.assemble(batch)


# -- one dispatch ----------------------------------------------------------------------------------


def _one_update(update: Callable, features: Features, rule: str, aux: Any, state: Any,
                xs: tuple[dict[str, jax.Array], jax.Array]) -> tuple[Any, dict[str, jax.Array]]:
    """Reward one relabelled batch in the space ``features(aux, .)`` and take one learner update on
    ``[s, g]`` (metrics only where ``with_metrics``)."""
    batch, with_metrics = xs
    if "value_goal" in batch:  # a goal-reaching learner's batch (GCIVL): its goals and sparse reward are set
        state, metrics = update(state, batch, with_metrics)
        return state, {**metrics, "reward_mean": jnp.mean(batch["reward"])}
    s, s_next, goal = batch["obs"], batch["next_obs"], batch["goal"]  # (B, D) each
    reward = distance_rule(rule, features(aux, s), features(aux, s_next), features(aux, goal), jnp)  # (B,)
    learner_batch = {"obs": jnp.concatenate([s, goal], axis=-1), "action": batch["action"], "reward": reward,
                     "next_obs": jnp.concatenate([s_next, goal], axis=-1), "done": batch["done"]}
    state, metrics = update(state, learner_batch, with_metrics)
    return state, {**metrics, "reward_mean": jnp.mean(reward)}


@partial(jax.jit, static_argnums=(0, 1, 2))
def train_chunk(update: Callable, features: Features, rule: str, states: Any, aux: Any,
                batches: dict[str, jax.Array]) -> tuple[Any, dict[str, jax.Array]]:
    """K updates of S seeds in one dispatch: ``vmap`` over seeds of a ``lax.scan`` over updates. The metrics,
    ``(S,)`` each, are the last update's (the only one that computes them: TQC's cost ~5% of an update)."""
    count = batches["obs"].shape[1]
    last = jnp.arange(count) == count - 1  # (K,)
    step = partial(_one_update, update, features, rule, aux)

    def one_seed(state: Any, seed_batches: dict[str, jax.Array]) -> tuple[Any, dict[str, jax.Array]]:
        state, metrics = jax.lax.scan(step, state, (seed_batches, last))
        return state, jax.tree_util.tree_map(lambda m: m[-1], metrics)

    return jax.vmap(one_seed)(states, batches)


# -- the phase -------------------------------------------------------------------------------------


def run(config: OfflineSections, ctx: RunContext) -> dict[str, float]:
    """Learn the goal-conditioned policy offline on the referenced dataset, evaluate it on every goal, log it."""
    cfg, env_cfg = config.offline, config.env
    state_dim, act_dim = OBS_DIM[env_cfg.agent], ACT_DIM[env_cfg.agent]
    ds, encoder = open_inputs(config, ctx)
    seeds = [ctx.seed + i for i in range(cfg.seeds)]
    order = EpochOrder(len(ds), batch_size(config))
    total = cfg.epochs * order.per_epoch
    learner = make_learner(config, 2 * state_dim, act_dim, total)
    features, aux = representation(config.goal.reward, state_dim, config.goal, ctx.seed, encoder)
    relabel = relabeller(config, ds)

    # (1) every seed's learner, or the checkpoint's
    states = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[learner.init(jax.random.PRNGKey(s)) for s in seeds])
    saved, update = ctx.load_checkpoint(), 0
    if saved is not None and "learner" in saved:
        states = flax.serialization.from_state_dict(states, saved["learner"])
        update = int(saved["update"])
    evaluator = GoalEvaluator(env_cfg, env_cfg.evaluation_goals(), config.evaluation, ctx.seed)

    def evaluate(states: Any, step: int) -> dict[str, float]:
        per_goal = []
        for i in range(len(seeds)):
            agent = seed_slice(states, i)
            per_goal.append(evaluator(lambda obs, agent=agent: np.asarray(learner.act(agent, obs))))
        metrics = {f"eval/{k}": v for k, v in per_seed(per_goal, seeds).items()}
        ctx.report(metrics, step)
        return metrics

    # (2) epochs of dispatches: report, evaluate and checkpoint on the schedule
    schedule = Schedule(start=update, report=cfg.report_every, evaluate=cfg.evaluate_every,
                        checkpoint=cfg.checkpoint_every)
    pending: list[tuple[int, dict[str, Any]]] = []
    clock, since, latest = time.monotonic(), update, {}
    try:
        if update == 0 and cfg.evaluate_every:  # the curves start from the initial policy
            evaluate(states, 0)
        while update < total:
            k = min(cfg.updates_per_dispatch, total - update)
            batch = chunk_batches(ds, order, relabel, seeds, update, k)
            states, metrics = train_chunk(learner.update, features, config.goal.distance, states, aux, batch)
            pending.append((k, metrics))  # async: the next gather overlaps this dispatch
            update += k
            if schedule.due("report", update) or update == total:
                latest |= _report(ctx, pending, seeds, (update, total, order.per_epoch), since, clock,
                                  learner.batch_size)
                clock, since = time.monotonic(), update
            if schedule.due("evaluate", update) and update < total:
                evaluate(states, update)
            if schedule.due("checkpoint", update) and update < total:
                ctx.save_checkpoint({"update": update, "learner": flax.serialization.to_state_dict(states)}, update)
        latest |= evaluate(states, update)
    finally:
        evaluator.close()

    # (3) the policy
    for i, s in enumerate(seeds):
        state = {"agent": flax.serialization.to_state_dict(seed_slice(states, i)), "learner": cfg.learner}
        names = (["policy"] if i == 0 else []) + ([f"policies/seed_{s}"] if len(seeds) > 1 else [])
        for name in names:
            ctx.log_model(state, name)
    return latest


def _report(ctx: RunContext, pending: list, seeds: list[int], where: tuple[int, int, int], since: int,
            clock: float, batch_size: int) -> dict[str, float]:
    """The learner's metrics since the last report, Q's overestimation, the rates; reported and returned
    (``where``: the update count, the run's total and the updates per epoch)."""
    update, total, per_epoch = where
    metrics = drain(pending, seeds, "a smaller learning rate, or for IQL a smaller iql.beta")
    for prefix in [""] + [f"seed_{s}/" for s in seeds if len(seeds) > 1]:
        if f"{prefix}q_policy_mean" in metrics and f"{prefix}q_data_mean" in metrics:
            metrics[f"{prefix}q_overestimation"] = metrics[f"{prefix}q_policy_mean"] - metrics[f"{prefix}q_data_mean"]
    rate = (update - since) / max(time.monotonic() - clock, 1e-9)
    metrics |= {"steps_per_s": rate, "samples_per_s": rate * batch_size * len(seeds), "epoch": update / per_epoch}
    ctx.progress(update, total, metrics)
    ctx.report(metrics, update)
    return metrics
