"""The goal phase (thesis 5.3.2-5.3.3): goal-conditioned TQC rewarded by distance in a representation.

The agent sees [state, goal] and learns online. Its reward is a distance rule on ``f``: ``-||f(s') -
f(g)||^2`` (eq. 2.11; the default), ``-||f(s') - f(g)||``, or TLDR's progress ``||f(g) - f(s)|| -
||f(g) - f(s')||``, with ``f`` the x, y position, the full state, a random 3x256 net (thesis 4.1) or a
frozen encoder rebuilt from a represent run's ``encoder`` artifact, or an encoder trained online from the
replay buffer while the agent learns (``simclr``, ``inverse_dynamics``: thesis 4.2,
:mod:`gcpi.phases.goal_online`). The encoder's reward is computed on
the device inside every update (an :data:`~gcpi.algorithms.tqc.AuxStep` riding the fused step), from
the batch's own (s, s', g), so a goal a transition is relabelled with gets its right reward; the host
computes the same reward once per step for the stored transition and the episode return.

Training goals: one evaluation goal, all of them (both for development only: such runs are tagged
``privileged``), states the agent visited (a reservoir sample, or DISCERN's goal buffer, thesis 4.3:
:mod:`gcpi.phases.goal_buffers`), full states of the dataset (thesis 5.3; the default), or
dataset states and evaluation goals half and half. A dataset goal is taken at rest by default (its
velocities set to zero, ``goal.goals_at_rest``): deviation from the thesis, which keeps every
dimension, so that every goal is a state the agent can reach *and hold*, as the evaluation goals are;
the moving pose of the dataset stays. Measured on the demo (PointMaze U, 150k steps, seeds 0 and 1):
headline success 0.83 / 0.50 at rest against 0.50 / 0.33 with the dataset's velocities (final distance
0.94 / 1.06 against 1.57 / 1.76). The dataset states used are those of episodes that never
escaped through a wall or turned over (:func:`gcpi.phases.guides.followable_rows`).

Hindsight goals (``goal.hindsight``, beyond the thesis, off by default): that share of every update
batch takes as its goal a state its own episode reached later (HER's "future" strategy), at rest like
the dataset goals, rewarded on the device.

The state beside the encoder (``goal.state_weight`` w > 0, beyond the thesis, off by default): the reward
space is ``[f(s), w s]``, so a distance in it adds ``w^2 ||s' - g||^2`` to the encoder's squared one: the
encoder's shape of the maze, and a sharp minimum at the goal itself (nothing privileged). At w = 1 it lost
the goals behind the block on the tuning seeds (``docs/experiments.md``): off by default.

The reward rule and the step size's decay (``tqc.lr_final``) stay the thesis' by default (the square at a
constant step size), as does the demo. What each of these options was measured to do is in
``docs/experiments.md``.

Subgoals (``subgoals.method``): ``trajectory`` guides the agent along the dataset trajectory nearest to
its goal (thesis 5.3.3, :mod:`gcpi.phases.guides`); ``policy`` asks a high-level policy pre-trained on
(state, goal, subgoal) tuples of the dataset for a subgoal every step. The agent is then conditioned
and rewarded on its current subgoal. Evaluation is the baseline's (7 goals x 10 episodes, success from
the first action on, :mod:`gcpi.phases.evaluation`), with the same guide. ``phase: baseline`` is this
phase with the baseline's section (:mod:`gcpi.phases.baseline`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from gcpi._fields import MAX_WIDTH, ConfigKeyError, option, section, widths
from gcpi.algorithms.configs import HighLevelConfig, TQCConfig
from gcpi.algorithms.representation.configs import EncoderConfig, InverseDynamicsConfig, SimCLRConfig
from gcpi.analysis.curves import goal_column_title
from gcpi.envs import EnvConfig, free_cell_centres
from gcpi.phases.configs import EvaluationConfig, OnlineConfig
from gcpi.phases.context import RunContext
from gcpi.phases.phase import Column, Phase

ONLINE_REWARDS = ("simclr", "inverse_dynamics")
"""Rewards whose encoder trains online from the replay buffer (thesis 4.2; :mod:`gcpi.phases.goal_online`)."""
EVAL_GOAL_SETS = ("eval_goal", "eval_goals", "dataset+eval_goals")
"""Goal settings that train on the evaluation goals (privileged: for development, not a result)."""


@dataclasses.dataclass(frozen=True)
class GoalConfig:
    """What the agent is rewarded in and trained towards (the ``goal`` section)."""

    reward: Literal["xy", "state", "random", "encoder", "simclr", "inverse_dynamics"] = option(
        "encoder", "reward space f: x,y | full state | a random 3x256 net | the encoder of goal.encoder | an "
        "encoder trained online from the replay buffer by SimCLR or inverse dynamics (thesis 4.2: the "
        "encoder, simclr and inverse_dynamics sections)")
    distance: Literal["squared", "distance", "tldr"] = option(
        "squared", "reward rule: -||f(s')-f(g)||^2 (eq. 2.11) | -||f(s')-f(g)|| | ||f(g)-f(s)|| - ||f(g)-f(s')|| (TLDR)")
    encoder: str = option("", "run:<represent run id>/encoder or an encoder directory (reward encoder, subgoals)",
                          max_length=4096)
    goals: Literal["eval_goal", "eval_goals", "visited", "discern", "dataset", "dataset+eval_goals"] = option(
        "dataset", "training goals: the evaluation goal `goal` | all evaluation goals | visited states | DISCERN's "
        "goal buffer of visited states (thesis 4.3: goal.discern, discern_size, p_replace) | dataset "
        "states (thesis 5.3) | dataset states and evaluation goals, half and half")
    goal: tuple[float, float] = option((8.0, 0.0), "x, y of the evaluation goal when goals = eval_goal")
    goals_at_rest: bool = option(True, "dataset goals with zero velocities (a pose the agent can hold)")
    state_weight: float = option(
        0.0, "encoder reward only: the full state, times this, appended to the encoder's features, so the "
        "reward adds the state's sharp minimum at the goal to the encoder's shape of the maze (beyond the "
        "thesis); 0 = the encoder alone", ge=0.0, le=1000.0)
    hindsight: float = option(
        0.0, "share of each update batch whose goal is a state reached later in the same episode (HER's "
        "future strategy, beyond the thesis; at rest when goals_at_rest); 0 = off", ge=0.0, le=1.0)
    repr_every: int = option(
        1, "online rewards (simclr, inverse_dynamics): the encoder learns on every n-th update batch, the others "
        "only reward in it (1 = every batch; more trades the encoder's updates for speed)", ge=1, le=1_000_000)
    repr_hidden: tuple[int, ...] = widths((256, 256), "hidden widths of the random representation net")
    repr_dim: int = option(
        256, "output size of the random representation net (its third 256 layer)", ge=1, le=MAX_WIDTH)
    # a host array of 29-d float32 states: 1.2 GB at 10^7 (DISCERN keeps 1024)
    goal_buffer_size: int = option(
        100_000, "visited states kept as goals when goals = visited", ge=1, le=10_000_000)
    discern: Literal["random", "diverse"] = option(
        "random", "goals = discern: random (a full buffer replaces a random goal with p_replace) | diverse (with "
        "p_replace where the new state lies farther from the buffer's mean than that goal, else p_add_non_diverse)")
    discern_size: int = option(1024, "goals = discern: the buffer's size (thesis: 1024)", ge=1, le=1_000_000)
    p_replace: float = option(0.001, "goals = discern: the probability of a replacement (thesis: 0.001)", ge=0.0,
                              le=1.0)
    p_add_non_diverse: float = option(
        0.001, "goals = discern, diverse: the probability of replacing a goal by a state no farther from the mean "
        "(thesis: 0.001)", ge=0.0, le=1.0)


@dataclasses.dataclass(frozen=True)
class GoalDataConfig:
    """The exploration dataset goals and subgoal trajectories come from (the ``data`` section)."""

    dataset: str = option("", "run:<explore run id>/dataset or a dataset directory (dataset goals, subgoals)",
                          max_length=4096)
    verify: bool = option(True, "hash every shard on open (false: trust the files)")


@dataclasses.dataclass(frozen=True)
class SubgoalConfig:
    """Subgoals that guide the agent to far goals (the ``subgoals`` section; thesis 5.3.3)."""

    method: Literal["none", "trajectory", "policy"] = option(
        "none", "none | trajectory (the nearest dataset trajectory, pruned) | policy (a pre-trained high-level policy)")
    every: int = option(50, "every n-th state of the trajectory is a candidate subgoal (thesis: 50)", ge=1,
                        le=100_000)
    plot: bool = option(True, "draw figure 5.31 (trajectory, subgoals, a rollout) for each evaluation goal")


@dataclasses.dataclass(frozen=True)
class GoalSections:
    """The goal phase's experiment: maze, learner, loop, evaluation, goals and rewards, dataset, subgoals."""

    env: EnvConfig = section(EnvConfig)
    tqc: TQCConfig = section(TQCConfig)
    train: OnlineConfig = section(OnlineConfig)
    evaluation: EvaluationConfig = section(EvaluationConfig)
    goal: GoalConfig = section(GoalConfig)
    data: GoalDataConfig = section(GoalDataConfig)
    subgoals: SubgoalConfig = section(SubgoalConfig)
    high_level: HighLevelConfig = section(HighLevelConfig)
    encoder: EncoderConfig = section(EncoderConfig)
    simclr: SimCLRConfig = section(SimCLRConfig)
    inverse_dynamics: InverseDynamicsConfig = section(InverseDynamicsConfig)

    def __post_init__(self) -> None:
        check_goal(self.env, self.goal.goals, self.goal.goal, ("goal", "goal"))


def check_goal(env: EnvConfig, goals: str, goal: tuple[float, float], key: tuple[str, str]) -> None:
    """``goal`` is one of the maze's evaluation goals when the agent trains on that one goal."""
    if goals != "eval_goal":
        return
    centres = free_cell_centres(env.maze)
    if not np.isclose(centres, goal).all(axis=1).any():
        listed = " ".join(f"({x:g},{y:g})" for x, y in centres)
        raise ConfigKeyError(key, f"not an evaluation goal of {env.maze}; expected one of {listed}")


def required_keys(config: Any) -> tuple[tuple[str, str], ...]:
    """The encoder for an encoder reward or subgoals; the dataset for dataset goals or subgoals."""
    guided = config.subgoals.method != "none"
    keys = [("goal", "encoder")] if config.goal.reward == "encoder" or guided else []
    if config.goal.goals.startswith("dataset") or guided:
        keys.append(("data", "dataset"))
    return tuple(keys)


def ignored(config: GoalSections) -> dict[str, str]:
    """The keys and sections this configuration does not read, each with why (``Phase.ignores``)."""
    cfg, method, out = config.goal, config.subgoals.method, {}
    dataset_goals = cfg.goals.startswith("dataset")
    if cfg.reward != "encoder" and method == "none":
        out["goal.encoder"] = f"read by the encoder reward or subgoals only, not goal.reward {cfg.reward}"
    if cfg.goals != "eval_goal":
        out["goal.goal"] = f"read when goal.goals is eval_goal only, not {cfg.goals}"
    if not dataset_goals and cfg.hindsight == 0 and method != "policy":
        out["goal.goals_at_rest"] = f"read by dataset or hindsight goals only, not goal.goals {cfg.goals}"
    if cfg.reward != "encoder":
        out["goal.state_weight"] = f"read by the encoder reward only, not goal.reward {cfg.reward}"
    if cfg.reward != "random":
        for key in ("repr_hidden", "repr_dim"):
            out[f"goal.{key}"] = f"read by the random reward only, not goal.reward {cfg.reward}"
    out.update(_online_ignored(cfg.reward))
    if cfg.goals != "visited":
        out["goal.goal_buffer_size"] = f"read when goal.goals is visited only, not {cfg.goals}"
    if cfg.goals != "discern":
        for key in ("discern", "discern_size", "p_replace", "p_add_non_diverse"):
            out[f"goal.{key}"] = f"read when goal.goals is discern only, not {cfg.goals}"
    elif cfg.discern == "random":
        out["goal.p_add_non_diverse"] = "read by the diverse DISCERN buffer only, not goal.discern random"
    if not dataset_goals and method == "none":
        out["data"] = f"read by dataset goals or subgoals only, not goal.goals {cfg.goals}"
    if method == "none":
        out["subgoals.every"] = "read by subgoals only (subgoals.method is none)"
    if method != "trajectory":
        out["subgoals.plot"] = f"read by trajectory subgoals only, not subgoals.method {method}"
    if method != "policy":
        out["high_level"] = f"read by policy subgoals only, not subgoals.method {method}"
    return out


def _online_ignored(reward: str) -> dict[str, str]:
    """The online encoder's sections and the keys it does not read (it trains on each update's batch)."""
    if reward not in ONLINE_REWARDS:
        return {name: f"read by the online rewards (goal.reward simclr, inverse_dynamics) only, not {reward}"
                for name in ("encoder", *ONLINE_REWARDS, "goal.repr_every")}
    other = ONLINE_REWARDS[1 - ONLINE_REWARDS.index(reward)]
    batch = "the online encoder trains on each TQC update's own batch (tqc.batch_size)"
    out = {other: f"read by goal.reward {other} only, not {reward}", f"{reward}.batch_size": batch}
    if reward == "simclr":
        out["simclr.max_k"] = "the online SimCLR's positives are the batch's own (s_t, s_t+1)"
    return out


def run_tags(config: GoalSections) -> dict[str, str]:
    """Runs that train on the evaluation goals are privileged (development runs, not results)."""
    return {"privileged": "true", "trains_on": "eval_goals"} if config.goal.goals in EVAL_GOAL_SETS else {}


def run(config: GoalSections, ctx: RunContext) -> dict[str, float]:
    """Train the goal-conditioned TQC and evaluate it on the maze's evaluation goals; log it as ``policy``."""
    from gcpi.phases.goal_run import train  # JAX and MuJoCo load here, not when a config is validated

    return train(config, ctx, "policy")


PHASE = Phase(
    config=GoalSections,
    run=run,
    title="final evaluation: success per goal (x,y within the success radius)",
    columns=(Column("eval/goal_*/success", goal_column_title), Column("eval/success", "mean, start cell out"),
             Column("eval/final_success", "final, start cell out")),
    headline=(Column("eval/success", "success"), Column("eval/final_distance", "final dist")),
    description="goal-conditioned TQC rewarded in a learned representation, dataset goals (thesis 5.3)",
    label=("goal.reward", "goal.goals", "subgoals.method"),
    tags=run_tags,
    required=required_keys,
    inputs={"data.dataset": "dataset", "goal.encoder": "encoder"},
    outputs=("policy",),
    ignores=ignored,
)


def __getattr__(name: str) -> Any:
    """The rest of the phase (rewards, goal samplers, ``train``...) from :mod:`gcpi.phases.goal_run`, imported
    on first use: ``goal.make_reward`` and ``from gcpi.phases.goal import VisitedStates`` work as ever."""
    if name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from gcpi.phases import goal_run

    return getattr(goal_run, name)
