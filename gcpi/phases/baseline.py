"""The baseline phase (thesis 4.1): goal-conditioned TQC with simple rewards, no prior exploration.

The agent sees [state, goal] and is rewarded ``-||f(s') - f(g)||^2`` with f the x, y position, the
full state, or a randomly initialised 3x256 net (eq. 2.10/2.11). Training goals are the one
evaluation goal (figure 4.1: (8, 0)), all evaluation goals (figure 4.2), or states the agent has
visited. Every ``evaluation.every`` env steps (and at the end) the deterministic policy runs
``evaluation.episodes`` episodes per evaluation goal (success from the first action on; the headline
leaves the start cell out, :mod:`gcpi.phases.evaluation`); checkpoints every ``train.checkpoint_every``
steps hold the agent, its replay buffer, RNGs and counters, so a killed run continues exactly.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from typing import Any, Literal

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from gcpi._fields import MAX_WIDTH, ConfigKeyError, option, section, widths
from gcpi.algorithms import tqc
from gcpi.algorithms.tqc import TQCConfig
from gcpi.analysis.curves import goal_title
from gcpi.envs import (
    ACT_DIM,
    OBS_DIM,
    EnvConfig,
    GoalConditioned,
    free_cell_centres,
    state_distance_reward,
    uniform_goals,
    xy_distance_reward,
)
from gcpi.phases.context import RunContext
from gcpi.phases.evaluation import EvaluationConfig, GoalEvaluator, tqc_policy
from gcpi.phases.online import (
    Hooks,
    OnlineConfig,
    Snapshot,
    make_vector_env,
    restore_snapshot,
    run_online,
    snapshot_state,
)
from gcpi.phases.phase import Column, Phase


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """What the goal-conditioned agent is rewarded in and trained towards (the ``baseline`` section)."""

    reward: Literal["xy", "state", "random"] = option(
        "xy", "reward space of r = -||f(s') - f(g)||^2: x,y | full state | a random 3x256 net")
    goals: Literal["eval_goal", "eval_goals", "states"] = option(
        "eval_goal", "training goals: the one evaluation goal `goal` | all evaluation goals | visited states")
    goal: tuple[float, float] = option((8.0, 0.0), "x, y of the evaluation goal when goals = eval_goal")
    repr_hidden: tuple[int, ...] = widths((256, 256), "hidden widths of the random representation net")
    repr_dim: int = option(
        256, "output size of the random representation net (its third 256 layer)", ge=1, le=MAX_WIDTH)
    # a host array of 29-d float32 states: 1.2 GB at 10^7 (DISCERN keeps 1024)
    goal_buffer_size: int = option(
        100_000, "visited states kept as goals when goals = states", ge=1, le=10_000_000)


@dataclasses.dataclass(frozen=True)
class BaselineSections:
    """The baseline phase's experiment: the maze, the learner, the loop, the evaluation, the task."""

    env: EnvConfig = section(EnvConfig)
    tqc: TQCConfig = section(TQCConfig)
    train: OnlineConfig = section(OnlineConfig)
    evaluation: EvaluationConfig = section(EvaluationConfig)
    baseline: BaselineConfig = section(BaselineConfig)

    def __post_init__(self) -> None:
        if self.baseline.goals == "eval_goal":
            centres = free_cell_centres(self.env.maze)
            if not np.isclose(centres, self.baseline.goal).all(axis=1).any():
                listed = " ".join(f"({x:g},{y:g})" for x, y in centres)
                raise ConfigKeyError(("baseline", "goal"),
                                     f"not an evaluation goal of {self.env.maze}; expected one of {listed}")


# -- rewards and goals ----------------------------------------------------------------------------


RandomRepresentation = tqc.MLP
"""The thesis' random representation: ReLU layers ``repr_hidden`` then a linear ``repr_dim`` head (3x256 by
default), randomly initialised and never trained."""


def make_reward(kind: str, state_dim: int, config: BaselineConfig, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``r(s', g) = -||f(s') - f(g)||^2`` for f = x,y | identity | the random net (thesis eq. 2.10/2.11)."""
    if kind == "xy":
        return xy_distance_reward
    if kind == "state":
        return state_distance_reward
    net = RandomRepresentation(tuple(config.repr_hidden), config.repr_dim)
    params = net.init(jax.random.PRNGKey(seed + 7919), jnp.zeros((1, state_dim)))
    distance = jax.jit(lambda s, g: -jnp.sum((net.apply(params, s) - net.apply(params, g)) ** 2, axis=-1))
    return lambda s, g: np.asarray(distance(s, g))  # host arrays straight into the jit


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


# -- the phase --------------------------------------------------------------------------------------


def run(config: BaselineSections, ctx: RunContext) -> dict[str, float]:
    """Train a goal-conditioned TQC with a simple reward and evaluate it on the maze's evaluation goals."""
    env_cfg, base, eval_cfg = config.env, config.baseline, config.evaluation
    online_cfg, seed = config.train, ctx.seed
    state_dim = OBS_DIM[env_cfg.agent]
    eval_goals = env_cfg.evaluation_goals()
    reward = make_reward(base.reward, state_dim, base, seed)

    visited: VisitedStates | None = None
    if base.goals == "eval_goal":
        sampler = uniform_goals(env_cfg.goal_state(*base.goal)[None])
    elif base.goals == "eval_goals":
        sampler = uniform_goals(eval_goals)
    else:
        visited = VisitedStates(base.goal_buffer_size, state_dim, np.random.default_rng(seed + 1))

        def sampler(rng: np.random.Generator) -> np.ndarray:
            # Before anything was visited the only known state is the start: the first goal is "stay".
            return visited.sample(rng) if visited.seen else env_cfg.goal_state(0.0, 0.0)

    envs = make_vector_env([
        lambda: GoalConditioned(env_cfg.make(), sampler) for _ in range(online_cfg.n_envs)
    ])
    agent = tqc.init(jax.random.PRNGKey(seed), 2 * state_dim, ACT_DIM[env_cfg.agent], config.tqc)
    evaluator = GoalEvaluator(env_cfg, eval_goals, eval_cfg, seed)

    resume = None
    saved = ctx.load_checkpoint()
    if saved is not None:
        resume = restore_snapshot(saved["online"], agent)
        if visited is not None:
            visited.load(saved["visited"])

    def reward_fn(batch: dict[str, np.ndarray]) -> np.ndarray:
        next_obs = batch["next_obs"]
        return reward(next_obs[:, :state_dim], next_obs[:, state_dim:])

    def on_transition(batch: dict[str, np.ndarray]) -> None:
        if visited is not None:
            visited.add(batch["next_obs"][:, :state_dim])

    def on_report(metrics: dict[str, float], step: int) -> None:
        ctx.progress(step, online_cfg.total_steps, metrics)  # first: a trial's ETA needs the total
        ctx.report(metrics, step)

    def on_checkpoint(snapshot: Snapshot) -> None:
        state = {"online": snapshot_state(snapshot)}
        if visited is not None:
            state["visited"] = visited.state_dict()
        ctx.save_checkpoint(state, snapshot.step)

    last_eval = {"step": -1}

    def evaluate(agent: tqc.TQCState, step: int) -> dict[str, float]:
        last_eval["step"] = step
        return evaluator(tqc_policy(agent))

    try:
        if resume is None and eval_cfg.every:  # the curves start from the initial (random) policy
            ctx.report({f"eval/{k}": v for k, v in evaluate(agent, 0).items()}, 0)
        hooks = Hooks(reward=reward_fn, on_transition=on_transition, evaluate=evaluate, on_report=on_report,
                      on_checkpoint=on_checkpoint)
        result = run_online(envs, agent, online_cfg, hooks, eval_every=eval_cfg.every, seed=seed, resume=resume)
        metrics = dict(result.metrics)
        if last_eval["step"] != result.step:  # the final policy is always evaluated
            final = {f"eval/{k}": v for k, v in evaluator(tqc_policy(result.agent)).items()}
            ctx.report(final, result.step)
            metrics.update(final)
        ctx.log_model({"agent": flax.serialization.to_state_dict(result.agent)}, "final_agent")
    finally:
        envs.close()
        evaluator.close()
    return metrics


PHASE = Phase(
    config=BaselineSections,
    run=run,
    title="final evaluation: success per goal (x,y within the success radius)",
    columns=(Column("eval/goal_*/success", goal_title), Column("eval/success", "mean, start cell out")),
    headline=(Column("eval/success", "success"), Column("eval/final_distance", "final dist")),
    description="goal-conditioned TQC with a simple reward (thesis 4.1)",
    label=("baseline.reward", "baseline.goals"),
)
