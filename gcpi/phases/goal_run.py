"""The goal phase's run (:mod:`gcpi.phases.goal`): its rewards, goal samplers and training loop.

Apart from the phase's module so that the config it validates imports neither JAX nor MuJoCo: ``goal.run``
imports this module when a run starts, and every name here is also ``gcpi.phases.goal.<name>``.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from gcpi._fields import ConfigKeyError
from gcpi.algorithms import networks, replay, tqc
from gcpi.algorithms.representation.encoder import EncoderParams, encode
from gcpi.data.artifacts import load_encoder
from gcpi.data.store import Dataset
from gcpi.envs import (
    ACT_DIM,
    OBS_DIM,
    POSITION_DIMS,
    EnvConfig,
    GoalConditioned,
    at_rest,
    state_distance_reward,
    uniform_goals,
    xy_distance_reward,
)
from gcpi.phases import goal_online, guides
from gcpi.phases.context import RunContext
from gcpi.phases.evaluation import GoalEvaluator, Policy, tqc_policy
from gcpi.phases.goal import ONLINE_REWARDS, GoalConfig, GoalSections, required_keys
from gcpi.phases.goal_buffers import DiscernBuffer, GoalDistances
from gcpi.phases.online import (
    Hooks,
    Snapshot,
    make_vector_env,
    restore_snapshot,
    run_online,
    snapshot_state,
)

# -- rewards ---------------------------------------------------------------------------------------


RandomRepresentation = networks.MLP
"""The thesis' random representation: ReLU layers ``repr_hidden`` then a linear ``repr_dim`` head (3x256 by
default), randomly initialised and never trained."""

Reward = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``reward(state, next_state, goal) -> (N,)`` on host arrays."""


def distance_rule(kind: str, z: Any, z_next: Any, z_goal: Any, xp: Any = np) -> Any:
    """The reward of ``kind`` from the representations of s, s' and g (``xp``: numpy or jax.numpy)."""
    if kind == "squared":
        diff = z_next - z_goal  # (N, d)
        return -xp.sum(diff * diff, axis=-1)  # (N,) eq. 2.11
    if kind == "distance":
        return -xp.linalg.norm(z_next - z_goal, axis=-1)  # (N,)
    # TLDR: how much closer to the goal the step came
    return xp.linalg.norm(z_goal - z, axis=-1) - xp.linalg.norm(z_goal - z_next, axis=-1)  # (N,)


Features = Callable[[Any, jax.Array], jax.Array]
"""``features(params, states) -> f(states)``: a reward space's map, hashable (a static argument of jit)."""


def xy_features(params: None, states: jax.Array) -> jax.Array:
    """The x, y position (the first two dimensions)."""
    return states[..., :2]


def state_features(params: None, states: jax.Array) -> jax.Array:
    """The full state."""
    return states


def encoder_and_state(params: EncoderParams, states: jax.Array, *, weight: float) -> jax.Array:
    """The encoder's ``f(s)`` and ``weight * s`` side by side: a distance in this space adds the encoder's
    squared distance and ``weight^2`` times the state's (``goal.state_weight``)."""
    return jnp.concatenate([encode(params, states), weight * states], axis=-1)


def representation(kind: str, state_dim: int, config: GoalConfig, seed: int,
                   encoder: EncoderParams | None) -> tuple[Features, Any]:
    """The map ``f`` of a reward space and its parameters (None for x,y and the state)."""
    if kind == "xy":
        return xy_features, None
    if kind == "state":
        return state_features, None
    if kind == "random":
        net = RandomRepresentation(tuple(config.repr_hidden), config.repr_dim)
        return net.apply, net.init(jax.random.PRNGKey(seed + 7919), jnp.zeros((1, state_dim)))
    if encoder is None:
        raise ValueError("goal.reward = encoder needs goal.encoder")
    if config.state_weight > 0:
        return partial(encoder_and_state, weight=float(config.state_weight)), encoder
    return encode, encoder


def make_reward(config: GoalConfig, state_dim: int, seed: int, encoder: EncoderParams | None = None) -> Reward:
    """``r(s, s', g)`` of the config's reward space and rule (thesis eq. 2.10/2.11), on host arrays."""
    kind, rule = config.reward, config.distance
    if kind in ("xy", "state"):
        if rule == "squared":  # the baseline's functions, bit for bit
            simple = xy_distance_reward if kind == "xy" else state_distance_reward
            return lambda s, s_next, g: simple(s_next, g)
        cut = 2 if kind == "xy" else state_dim
        return lambda s, s_next, g: distance_rule(rule, s[..., :cut], s_next[..., :cut], g[..., :cut], np)
    features, params = representation(kind, state_dim, config, seed, encoder)
    f = partial(features, params)
    # one jit over (s, s', g): f(s) is dead code (removed) unless the rule is TLDR's
    reward = jax.jit(lambda s, s_next, g: distance_rule(rule, f(s), f(s_next), f(g), jnp))
    return lambda s, s_next, g: np.asarray(reward(s, s_next, g))  # host arrays straight into the jit


def reward_step(aux: Any, batch: dict[str, jax.Array], *, state_dim: int, rule: str,
                features: Features) -> tuple[Any, dict[str, jax.Array], dict[str, jax.Array]]:
    """The :data:`~gcpi.algorithms.tqc.AuxStep` that rewards a sampled batch on the device: the reward of
    (s, s', g) read from the batch's own observations, in the space ``features(aux, .)`` (``aux``: the
    frozen encoder or random net's parameters, never trained)."""
    s, goal = batch["obs"][:, :state_dim], batch["obs"][:, state_dim:]  # (B, D) each
    s_next = batch["next_obs"][:, :state_dim]  # (B, D)
    z, z_next, z_goal = (features(aux, x) for x in (s, s_next, goal))  # (B, z_dim) each
    reward = distance_rule(rule, z, z_next, z_goal, jnp)  # (B,)
    return aux, {**batch, "reward": reward}, {}


def hindsight_sample(buffer: replay.ReplayBuffer, key: jax.Array, batch_size: int, *, share: float, stride: int,
                     horizon: int, state_dim: int, rest_from: int | None) -> dict[str, jax.Array]:
    """A :data:`~gcpi.algorithms.tqc.Sampler`: uniform rows, a ``share`` of them relabelled with a goal
    reached later in their own episode (HER's "future" strategy, Andrychowicz et al. 2017; the reward
    is recomputed by :func:`reward_step` after it). ``rest_from``: the first velocity dimension, zeroed in
    the relabelled goals (None: kept), so that they are poses at rest like the dataset goals."""
    k_rows, k_future, k_share = jax.random.split(key, 3)
    idx = replay.sample_rows(buffer, k_rows, batch_size)  # (B,)
    batch = replay.gather(buffer, idx)
    later = replay.future_rows(buffer, k_future, idx, stride, horizon)  # (B,)
    reached = buffer.data["next_obs"][later, :state_dim]  # (B, D) a state the episode went on to reach
    if rest_from is not None:
        reached = reached.at[:, rest_from:].set(0.0)
    relabel = jax.random.uniform(k_share, (batch_size, 1)) < share  # (B, 1)
    goal = jnp.where(relabel, reached, batch["obs"][:, state_dim:])  # (B, D)
    return {**batch, "obs": batch["obs"].at[:, state_dim:].set(goal),
            "next_obs": batch["next_obs"].at[:, state_dim:].set(goal)}


# -- goals -----------------------------------------------------------------------------------------


class VisitedStates:
    """Goals drawn from the states visited so far: a uniform reservoir sample of fixed capacity."""

    def __init__(self, capacity: int, state_dim: int, rng: np.random.Generator) -> None:
        self.states = np.zeros((capacity, state_dim), np.float32)
        self.seen, self.rng = 0, rng

    def add(self, states: np.ndarray) -> None:
        for s in states:  # reservoir sampling (Algorithm R): every visited state kept with equal chance
            slot = self.seen if self.seen < len(self.states) else int(self.rng.integers(self.seen + 1))
            if slot < len(self.states):
                self.states[slot] = s
            self.seen += 1

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return self.states[rng.integers(min(self.seen, len(self.states)))].copy()

    def state_dict(self) -> dict[str, Any]:
        return {"states": self.states[: min(self.seen, len(self.states))].copy(), "seen": self.seen,
                "rng": json.dumps(self.rng.bit_generator.state)}

    def load(self, state: dict[str, Any]) -> None:
        kept = np.asarray(state["states"])
        self.states[: len(kept)] = kept
        self.seen = int(state["seen"])
        self.rng.bit_generator.state = json.loads(state["rng"])


def dataset_goals(ds: Dataset, rows: np.ndarray, agent: str, rest: bool) -> Callable[[np.random.Generator], np.ndarray]:
    """A sampler of full dataset states (of ``rows``), at rest if ``rest``."""

    def sample(rng: np.random.Generator) -> np.ndarray:
        state = ds.gather("obs", rows[rng.integers(len(rows))][None])[0]
        return at_rest(agent, state) if rest else state

    return sample


def mixed(first: Callable[[np.random.Generator], np.ndarray], second: Callable[[np.random.Generator], np.ndarray]
          ) -> Callable[[np.random.Generator], np.ndarray]:
    """Half the goals from each sampler."""
    return lambda rng: first(rng) if rng.random() < 0.5 else second(rng)


# -- the phase -------------------------------------------------------------------------------------


@dataclasses.dataclass
class Inputs:
    """What the run reads before it trains: the dataset, its followable rows and the encoder."""

    dataset: Dataset | None = None
    rows: np.ndarray | None = None
    encoder: EncoderParams | None = None


def open_inputs(config: GoalSections, ctx: RunContext) -> Inputs:
    """The dataset and encoder the config needs (see :func:`required_keys`), checked against the env.

    The dataset's maze and state size are checked before its shards are hashed (minutes at 10^8 rows)."""
    for part, key in required_keys(config):
        if getattr(getattr(config, part), key) == "":
            raise ValueError(f"{part}.{key} is required by these settings")
    inputs = Inputs()
    state_dim = OBS_DIM[config.env.agent]
    if config.data.dataset:
        ds = Dataset(ctx.resolve(config.data.dataset), verify=False)
        maze = (ds.manifest.get("env") or {}).get("maze")
        if ds.obs_dim != state_dim or maze != config.env.maze:
            raise ConfigKeyError(("data", "dataset"), f"{ds.obs_dim}-d states of maze {maze}, but the env is "
                                 f"{config.env.agent} ({state_dim}-d) in {config.env.maze}")
        if len(ds) == 0:
            raise ConfigKeyError(("data", "dataset"), f"{ds.root} holds no transitions")
        if config.data.verify:
            ds.verify()
        inputs.dataset, inputs.rows = ds, guides.followable_rows(ds)
    if config.goal.encoder:
        inputs.encoder, _ = load_encoder(ctx.resolve(config.goal.encoder))
        if inputs.encoder.mean.shape[-1] != state_dim:
            raise ConfigKeyError(("goal", "encoder"), f"an encoder of {inputs.encoder.mean.shape[-1]}-d states, the "
                                 f"env's are {state_dim}-d")
    return inputs


def goal_buffer(config: GoalSections, state_dim: int, seed: int) -> VisitedStates | DiscernBuffer | None:
    """The buffer of visited states training goals are drawn from, where ``goal.goals`` keeps one."""
    cfg = config.goal
    if cfg.goals == "visited":
        return VisitedStates(cfg.goal_buffer_size, state_dim, np.random.default_rng(seed + 1))
    if cfg.goals == "discern":
        return DiscernBuffer(cfg.discern_size, state_dim, cfg.discern, cfg.p_replace, cfg.p_add_non_diverse,
                             np.random.default_rng(seed + 1))
    return None


def goal_sampler(config: GoalSections, inputs: Inputs, eval_goals: np.ndarray,
                 visited: VisitedStates | DiscernBuffer | None):
    """The training goals' sampler of the config (see :class:`GoalConfig`)."""
    env_cfg, cfg = config.env, config.goal
    if cfg.goals == "eval_goal":
        return uniform_goals(env_cfg.goal_state(*cfg.goal)[None])
    if cfg.goals == "eval_goals":
        return uniform_goals(eval_goals)
    if cfg.goals in ("visited", "discern"):
        assert visited is not None

        def sampler(rng: np.random.Generator) -> np.ndarray:
            # Before anything was visited the only known state is the start: the first goal is "stay".
            return visited.sample(rng) if visited.seen else env_cfg.goal_state(0.0, 0.0)

        return sampler
    from_data = dataset_goals(inputs.dataset, inputs.rows, env_cfg.agent, cfg.goals_at_rest)
    return from_data if cfg.goals == "dataset" else mixed(from_data, uniform_goals(eval_goals))


def device_reward(config: GoalSections, inputs: Inputs, seed: int) -> tuple[tqc.AuxStep | None, Any, tqc.Sampler | None]:
    """``(aux_step, aux, sampler)`` of the update batches: the reward recomputed on the device (always for an
    encoder, frozen or trained online; for every space once goals are relabelled) and the hindsight sampler
    (None when off).

    Without relabelling, the x,y, state and random rewards stored with each transition stand: the
    baseline's updates stay those it always made."""
    cfg, env_cfg = config.goal, config.env
    state_dim = OBS_DIM[env_cfg.agent]
    sampler = None
    if cfg.hindsight > 0:
        sampler = partial(hindsight_sample, share=cfg.hindsight, stride=config.train.n_envs,
                          horizon=env_cfg.max_episode_steps, state_dim=state_dim,
                          rest_from=POSITION_DIMS[env_cfg.agent] if cfg.goals_at_rest else None)
    if cfg.reward in ONLINE_REWARDS:  # the encoder learns inside the fused step (thesis 4.2)
        aux = goal_online.init(cfg.reward, jax.random.PRNGKey(seed + 104_729), state_dim, ACT_DIM[env_cfg.agent],
                               config.encoder, config.simclr, config.inverse_dynamics,
                               env_cfg.goal_state(0.0, 0.0), env_cfg.evaluation_goals())
        step = partial(goal_online.reward_step, state_dim=state_dim, rule=cfg.distance, every=cfg.repr_every)
        return step, aux, sampler
    if cfg.hindsight == 0 and cfg.reward != "encoder":
        return None, None, None
    features, params = representation(cfg.reward, state_dim, cfg, seed, inputs.encoder)
    return partial(reward_step, state_dim=state_dim, rule=cfg.distance, features=features), params, sampler


Guide = guides.TrajectoryGuide | guides.PolicyGuide
"""What guides the agent by subgoals (``subgoals.method``), if anything does."""


@dataclasses.dataclass
class GoalRun:
    """One goal run's state between the online loop's hooks (its methods): the reward, the goal buffer, the
    guide, figure 4.6's history, every evaluation's distance to each goal and the step of the last one."""

    config: GoalSections
    ctx: RunContext
    reward: Reward | None  # on the host, for frozen rewards; None for an online encoder's (see observe)
    visited: VisitedStates | DiscernBuffer | None
    guide: Guide | None
    evaluator: GoalEvaluator
    growth: list[tuple[int, float]]  # figure 4.6: (step, mean z distance start -> goals), online rewards
    evaluations: np.ndarray  # (n, 1 + goals): the step, then the final distance to each goal (evaluator.labels)
    evaluated_at: int = -1

    def __post_init__(self) -> None:
        self.state_dim = OBS_DIM[self.config.env.agent]
        discern = isinstance(self.visited, DiscernBuffer)
        self.distances = GoalDistances(self.config.train.n_envs, self.state_dim) if discern else None
        self.online = self.config.goal.reward in ONLINE_REWARDS
        self.online_reward = jax.jit(partial(goal_online.host_reward, rule=self.config.goal.distance))

    def reward_of(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """The stored transition's reward in a frozen space."""
        obs, next_obs, d = batch["obs"], batch["next_obs"], self.state_dim
        return self.reward(obs[:, :d], next_obs[:, :d], next_obs[:, d:])

    def observe(self, aux: goal_online.OnlineEncoder, batch: dict[str, np.ndarray]) -> tuple[Any, np.ndarray]:
        """The stored transition's reward in the online encoder of the last dispatch."""
        obs, next_obs, d = batch["obs"], batch["next_obs"], self.state_dim
        reward = self.online_reward(aux.learner.encoder, obs[:, :d], next_obs[:, :d], next_obs[:, d:])
        return aux, np.asarray(reward)

    def on_transition(self, batch: dict[str, np.ndarray]) -> None:
        if self.visited is not None:
            self.visited.add(batch["next_obs"][:, : self.state_dim])
        if self.distances is not None:
            self.distances.add(batch)

    def on_report(self, metrics: dict[str, float], step: int) -> None:
        if "train/repr_start_goal_distance" in metrics:
            self.growth.append((step, metrics["train/repr_start_goal_distance"]))
        if self.distances is not None and any(k.startswith("train/") for k in metrics):  # figure 4.7
            metrics = {**metrics, **self.distances.metrics(), **self.visited.metrics(self.config.env.maze)}
        self.ctx.progress(step, self.config.train.total_steps, metrics)  # first: a trial's ETA needs the total
        self.ctx.report(metrics, step)

    def on_checkpoint(self, snapshot: Snapshot) -> None:
        state = {"online": snapshot_state(snapshot)}
        if self.online:
            state["online_encoder"] = goal_online.state_dict(snapshot.aux)
            state["growth"] = np.asarray(self.growth, np.float64).reshape(-1, 2)
        state["evaluations"] = self.evaluations
        if self.visited is not None:
            state["visited"] = self.visited.state_dict()
        if self.guide is not None:
            state.update(self.guide.state_dict())
        self.ctx.save_checkpoint(state, snapshot.step)

    def policy_of(self, agent: tqc.TQCState) -> Policy:
        """The agent's policy, guided by the subgoals where there is a guide."""
        policy = tqc_policy(agent)
        return guides.guided(self.guide, policy, self.state_dim) if self.guide is not None else policy

    def evaluate(self, agent: tqc.TQCState, step: int) -> dict[str, float]:
        self.evaluated_at = step
        metrics = self.evaluator(self.policy_of(agent))
        row = [step, *(metrics[f"{label}/final_distance"] for label in self.evaluator.labels)]
        self.evaluations = np.vstack([self.evaluations[self.evaluations[:, 0] != step], row])
        return metrics

    def hooks(self, envs: Any, aux_step: tqc.AuxStep | None, sample: tqc.Sampler | None) -> Hooks:
        """The online loop's hooks of this run."""
        view = guides.training_view(self.guide, envs, self.state_dim) if self.guide is not None else None
        return Hooks(reward=None if self.online else self.reward_of, observe=self.observe if self.online else None,
                     on_transition=self.on_transition, evaluate=self.evaluate, on_report=self.on_report,
                     on_checkpoint=self.on_checkpoint, aux_step=aux_step, sample=sample, view=view)

    def finish(self, result: Any, model_name: str) -> dict[str, float]:
        """The final metrics (the final policy always evaluated), the model and the figures."""
        metrics = dict(result.metrics)
        if isinstance(self.visited, DiscernBuffer):  # the final buffer's size and coverage (figure 4.7)
            metrics.update(self.visited.metrics(self.config.env.maze))
        if self.evaluated_at != result.step:
            final = {f"eval/{k}": v for k, v in self.evaluate(result.agent, result.step).items()}
            self.ctx.report(final, result.step)
            metrics.update(final)
        self.ctx.log_model({"agent": flax.serialization.to_state_dict(result.agent)}, model_name)
        _log_goal_figure(self.evaluations, self.evaluator.labels, self.ctx)
        if self.online and self.growth:
            _log_growth_figure(self.growth, self.config.goal.reward, bool(self.config.encoder.tanh), self.ctx)
        if isinstance(self.guide, guides.TrajectoryGuide) and self.config.subgoals.plot:
            _log_subgoal_figures(self.guide, lambda: self.policy_of(result.agent), self.config.env,
                                 self.evaluator.goals, self.ctx)
        return metrics


def train(config: GoalSections, ctx: RunContext, model_name: str) -> dict[str, float]:
    """The phase's run, its final agent logged as the model ``model_name``."""
    env_cfg, online_cfg, seed = config.env, config.train, ctx.seed
    state_dim = OBS_DIM[env_cfg.agent]
    eval_goals = env_cfg.evaluation_goals()
    inputs = open_inputs(config, ctx)
    online = config.goal.reward in ONLINE_REWARDS
    reward = None if online else make_reward(config.goal, state_dim, seed, inputs.encoder)
    visited = goal_buffer(config, state_dim, seed)
    agent = tqc.init(jax.random.PRNGKey(seed), 2 * state_dim, ACT_DIM[env_cfg.agent],
                     tqc.with_decay_horizon(config.tqc, online_cfg.n_updates))

    # the reward's parameters ride in the loop's auxiliary state: a resumed snapshot must carry them too
    aux_step, aux, sample = device_reward(config, inputs, seed)
    saved = ctx.load_checkpoint()
    resume, growth, evaluations = None, [], None
    if saved is not None and "online" in saved:
        if online:
            aux = goal_online.restore(aux, saved["online_encoder"])
            growth = [(int(a), float(b)) for a, b in np.asarray(saved["growth"]).reshape(-1, 2)]
        resume = restore_snapshot(saved["online"], agent, aux=aux)
        evaluations = saved.get("evaluations")  # a checkpoint of before it held none: the curve restarts here
        if visited is not None:
            visited.load(saved["visited"])
    guide = guides.make_guide(config, inputs, eval_goals, ctx, saved)  # may pre-train: before any env opens

    sampler = goal_sampler(config, inputs, eval_goals, visited)
    envs = make_vector_env([lambda: GoalConditioned(env_cfg.make(), sampler) for _ in range(online_cfg.n_envs)])
    evaluator = GoalEvaluator(env_cfg, eval_goals, config.evaluation, seed)
    if evaluations is None:
        evaluations = np.zeros((0, 1 + len(evaluator.labels)))
    try:
        run = GoalRun(config, ctx, reward, visited, guide, evaluator, growth, np.asarray(evaluations, np.float64))
        if resume is None and config.evaluation.every:  # the curves start from the initial (random) policy
            ctx.report({f"eval/{k}": v for k, v in run.evaluate(agent, 0).items()}, 0)
        result = run_online(envs, agent, online_cfg, run.hooks(envs, aux_step, sample),
                            eval_every=config.evaluation.every, seed=seed, resume=resume, aux=aux)
        return run.finish(result, model_name)
    finally:
        envs.close()
        evaluator.close()


def _log_goal_figure(evaluations: np.ndarray, labels: list[str], ctx: RunContext) -> None:
    """The run's own distance to each evaluation goal over training (the thesis' figures; a sweep's parent shows
    the mean over its seeds), as ``figures/goal_distances.png`` and its ``.csv``."""
    from gcpi.analysis.curves import plot_goal_distances

    steps = evaluations[:, 0].astype(np.int64)
    history = {f"eval/{label}/final_distance": list(zip(steps.tolist(), evaluations[:, 1 + g].tolist(), strict=True))
               for g, label in enumerate(labels)}
    with tempfile.TemporaryDirectory(prefix="gcpi-goals-") as tmp:
        table = Path(tmp) / "goal_distances.csv"
        table.write_text(",".join(["step", *labels]) + "\n"
                         + "".join(f"{s}," + ",".join(f"{d:.6g}" for d in row[1:]) + "\n"
                                   for s, row in zip(steps, evaluations, strict=True)))
        ctx.log_artifact(plot_goal_distances({ctx.name or "this run": [history]}, Path(tmp) / "goal_distances.png",
                                             title=f"{ctx.name}: final distance to each goal"), "figures")
        ctx.log_artifact(table, "figures")


def _log_growth_figure(growth: list[tuple[int, float]], method: str, tanh: bool, ctx: RunContext) -> None:
    """Figure 4.6: the mean z distance from the start to the evaluation goals over training, log scale."""
    from matplotlib.figure import Figure

    from gcpi.analysis.maps import save_figure

    fig = Figure(figsize=(5, 3.2), layout="constrained")
    ax = fig.add_subplot()
    steps, distance = zip(*growth, strict=True)
    ax.plot(steps, distance)
    ax.set_xlabel("env step")
    ax.set_ylabel("mean ||f(start) - f(goal)||")
    ax.set_yscale("log")
    ax.set_title(f"{method} online{', tanh' if tanh else ''}: start to the evaluation goals")
    with tempfile.TemporaryDirectory(prefix="gcpi-growth-") as tmp:
        table = Path(tmp) / "representation_growth.csv"
        table.write_text("step,start_goal_distance\n" + "".join(f"{a},{b:.6g}\n" for a, b in growth))
        ctx.log_artifact(save_figure(fig, Path(tmp) / "representation_growth.png"), "figures")
        ctx.log_artifact(table, "figures")


def _log_subgoal_figures(guide: guides.TrajectoryGuide, policy: Callable[[], Policy], env_cfg: EnvConfig, eval_goals: np.ndarray,
                         ctx: RunContext) -> None:
    """Figure 5.31 per evaluation goal: the chosen trajectory, its pruned subgoals, a guided rollout."""
    from gcpi.analysis.subgoal_maps import plot_subgoal_rollout

    with tempfile.TemporaryDirectory(prefix="gcpi-subgoals-") as tmp:  # the workdir is every run's
        for goal in eval_goals[1:]:  # the start cell's goal has no way to show
            trajectory, subgoals = guide.explain(goal)
            rollout = guides.rollout(env_cfg, policy(), goal)
            label = "_".join(f"{v:g}" for v in goal[:2])
            path = plot_subgoal_rollout(env_cfg.maze, trajectory, subgoals, rollout, goal,
                                        Path(tmp) / f"subgoals_{label}.png",
                                        title=f"goal ({label.replace('_', ', ')})")
            ctx.log_artifact(path, "subgoals")
