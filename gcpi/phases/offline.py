"""Phase 3 offline (thesis 5.3.1): a goal-conditioned policy learned from the exploration dataset alone; the
environment is touched only to evaluate.

Input: a dataset by reference (``data.dataset``: ``run:<explore run id>/dataset`` or a dataset directory)
and, for the encoder reward, an encoder (``goal.encoder``: ``run:<represent run id>/encoder``). The maze
and agent of the ``env`` section must be the dataset's (checked before its shards are hashed).

Learners (``offline.learner``, pure JAX in :mod:`gcpi.algorithms.offline`): ``iql`` (the ``iql``
section), ``cql`` (TQC's critics with the CQL(H) penalty: the ``tqc`` and ``cql`` sections) and ``tqc``
(the same learner without the penalty, as the thesis ran it: ``cql.alpha`` is not read); beyond the
thesis, ``gcivl`` (OGBench's goal-conditioned implicit V-learning, the ``gcivl`` section), which relabels its
own goals (the state itself, its episode's future, random states; at rest when ``goals_at_rest``) and
rewards reaching them (0 at the goal, else -1): the ``goal`` section's reward keys are not read.

Goals and rewards (the ``goal`` section). Each dataset transition ``(s, a, s')`` gets a goal ``g``:

* ``goals: eval_goal`` -- the one evaluation goal ``goal.goal`` ((8, 0), as the thesis' figures 5.24-5.26).
  It trains on an evaluation goal, so such a run is tagged ``gcpi.privileged=true``.
* ``goals: dataset`` -- a state of the same episode reached later (the share ``future``, HER's "future"
  relabelling: ``k`` uniform over the rest of the episode) or a random dataset state of an episode that
  neither escaped nor turned over (the rest, as the goal phase's dataset goals), at rest when
  ``goals_at_rest`` (zero velocities, a pose the agent can hold). Never an evaluation goal.

The reward is the goal phase's: ``goal.reward`` x,y | state | encoder with ``goal.distance``'s rule
(eq. 2.11's square by default), computed on the device from ``(s, s', g)`` by the goal phase's own
functions (:func:`gcpi.phases.goal_run.distance_rule`, :func:`gcpi.phases.goal_run.representation`); the
observation is ``[s, g]``; ``done`` is the dataset's ``terminated``.

Training, as the represent phase: every transition of the dataset once per epoch, in an order fixed by
``(seed, epoch)``; a batch's goal draws come from a generator seeded by ``(seed, update)``, so a batch
depends on its seed and update number alone and a resumed run continues exactly. ``offline.seeds`` seeds
``seed, seed + 1, ...`` train in one ``vmap``; each ``updates_per_dispatch`` updates of every seed are one
host gather and one dispatch.

Reported, at the update count as the step: the learner's losses, ``q_data_mean`` (Q at the dataset's
actions) against ``q_policy_mean`` (Q at the policy's: the overestimation the thesis describes) and their
gap ``q_overestimation``, ``steps_per_s`` (updates), ``samples_per_s`` (transitions, all seeds) and
``epoch``; every ``evaluate_every`` updates and at the end the shared evaluator's metrics on every
evaluation goal (``eval/goal_<x>_<y>/success``, ``final_success``, ``final_distance``, ...; the start cell
shown, never in the headline). With several seeds every metric is the mean over seeds and
``seed_<s>/<metric>`` each seed's.

Output: the model ``policy`` (the first seed's learner state; ``policies/seed_<s>`` each with several).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from gcpi._fields import MAX_STEPS, ConfigKeyError, option, section
from gcpi.algorithms.configs import TQCConfig
from gcpi.algorithms.offline.configs import CQLConfig, GCIVLConfig, IQLConfig
from gcpi.analysis.curves import goal_column_title
from gcpi.envs import EnvConfig
from gcpi.phases.configs import EvaluationConfig
from gcpi.phases.context import RunContext
from gcpi.phases.goal import check_goal
from gcpi.phases.phase import Column, Phase


@dataclasses.dataclass(frozen=True)
class OfflineDataConfig:
    """The exploration dataset the policy learns from (the ``data`` section)."""

    dataset: str = option("", "run:<explore run id>/dataset or a dataset directory (required)", max_length=4096)
    verify: bool = option(True, "hash every shard on open (false: trust the files)")


@dataclasses.dataclass(frozen=True)
class OfflineConfig:
    """Which learner, for how long, how many seeds, and when to report, evaluate and checkpoint."""

    learner: Literal["iql", "cql", "tqc", "gcivl"] = option(
        "iql", "iql (the iql section) | cql (tqc and cql sections) | tqc (offline TQC: CQL without its penalty) | "
        "gcivl (OGBench's goal-reaching learner and reward, beyond the thesis: the gcivl section)")
    epochs: int = option(10, "passes over the dataset's transitions", ge=1, le=100_000)
    seeds: int = option(1, "seeds trained together in one vmap: seed, seed + 1, ...", ge=1, le=64)
    updates_per_dispatch: int = option(50, "K updates per host gather and device dispatch", ge=1, le=10_000)
    report_every: int = option(500, "updates between metric reports", ge=1, le=MAX_STEPS)
    evaluate_every: int = option(0, "updates between evaluations; 0 = only at the end", ge=0, le=MAX_STEPS)
    checkpoint_every: int = option(5000, "updates between checkpoints; 0 = never", ge=0, le=MAX_STEPS)


@dataclasses.dataclass(frozen=True)
class OfflineGoalConfig:
    """The goal each dataset transition is relabelled with and the reward it earns (the ``goal`` section)."""

    reward: Literal["xy", "state", "encoder"] = option(
        "xy", "reward space f: x,y | full state | the encoder of goal.encoder")
    distance: Literal["squared", "distance", "tldr"] = option(
        "squared", "reward rule: -||f(s')-f(g)||^2 (eq. 2.11) | -||f(s')-f(g)|| | ||f(g)-f(s)|| - ||f(g)-f(s')|| (TLDR)")
    encoder: str = option("", "run:<represent run id>/encoder or an encoder directory (the encoder reward)",
                          max_length=4096)
    state_weight: float = option(
        0.0, "encoder reward only: the full state, times this, beside the encoder's features (as the goal "
        "phase's); 0 = the encoder alone", ge=0.0, le=1000.0)
    goals: Literal["eval_goal", "dataset"] = option(
        "dataset", "eval_goal (goal.goal, PRIVILEGED: an evaluation goal, as the thesis' 5.3.1) | dataset "
        "(future states of the same episode and random dataset states)")
    goal: tuple[float, float] = option((8.0, 0.0), "x, y of the goal when goals = eval_goal (thesis: (8, 0))")
    future: float = option(0.5, "dataset goals: the share from the same episode's future (the rest: random "
                           "dataset states)", ge=0.0, le=1.0)
    goals_at_rest: bool = option(True, "dataset goals with zero velocities (a pose the agent can hold)")


@dataclasses.dataclass(frozen=True)
class OfflineSections:
    """The offline phase's experiment: maze, dataset, loop, goals and rewards, evaluation, the learners."""

    env: EnvConfig = section(EnvConfig)
    data: OfflineDataConfig = section(OfflineDataConfig)
    offline: OfflineConfig = section(OfflineConfig)
    goal: OfflineGoalConfig = section(OfflineGoalConfig)
    evaluation: EvaluationConfig = section(EvaluationConfig)
    iql: IQLConfig = section(IQLConfig)
    tqc: TQCConfig = section(TQCConfig)
    cql: CQLConfig = section(CQLConfig)
    gcivl: GCIVLConfig = section(GCIVLConfig)

    def __post_init__(self) -> None:
        check_goal(self.env, self.goal.goals, self.goal.goal, ("goal", "goal"))
        if self.offline.learner == "gcivl" and self.goal.goals != "dataset":
            raise ConfigKeyError(("goal", "goals"), "gcivl relabels its own goals from the dataset: goals must be "
                                 "dataset (its reward is 0 only where the goal is the state itself)")


def required_keys(config: Any) -> tuple[tuple[str, str], ...]:
    """The dataset always; the encoder for the encoder reward (GCIVL has its own reward)."""
    encoder = config.goal.reward == "encoder" and config.offline.learner != "gcivl"
    return (("data", "dataset"),) + ((("goal", "encoder"),) if encoder else ())


def ignored(config: OfflineSections) -> dict[str, str]:
    """The keys and sections this configuration does not read, each with why (``Phase.ignores``)."""
    learner, cfg, out = config.offline.learner, config.goal, {}
    out["evaluation.every"] = "the offline phase evaluates every offline.evaluate_every updates"
    for name, readers in (("iql", ("iql",)), ("gcivl", ("gcivl",)), ("tqc", ("cql", "tqc")), ("cql", ("cql",))):
        if learner not in readers:
            out[name] = f"read by offline.learner {' and '.join(readers)} only, not {learner}"
    if learner == "gcivl":  # its own goals and reward
        for key in ("reward", "distance", "encoder", "state_weight", "future"):
            out[f"goal.{key}"] = "gcivl relabels its own goals and rewards reaching them (the gcivl section)"
    elif cfg.reward != "encoder":
        out["goal.encoder"] = f"read by the encoder reward only, not goal.reward {cfg.reward}"
        out["goal.state_weight"] = f"read by the encoder reward only, not goal.reward {cfg.reward}"
    if cfg.goals != "eval_goal":
        out["goal.goal"] = f"read when goal.goals is eval_goal only, not {cfg.goals}"
    else:
        out["goal.future"] = "read by dataset goals only, not goal.goals eval_goal"
        out["goal.goals_at_rest"] = "read by dataset goals only, not goal.goals eval_goal"
    return out


def run_tags(config: OfflineSections) -> dict[str, str]:
    """Runs that train on an evaluation goal are privileged (the thesis' setting; not a GC-pi result)."""
    return {"privileged": "true", "trains_on": "eval_goal"} if config.goal.goals == "eval_goal" else {}


def run(config: OfflineSections, ctx: RunContext) -> dict[str, float]:
    """Learn the goal-conditioned policy offline on the referenced dataset and evaluate it on every goal."""
    from gcpi.phases import offline_run  # JAX and MuJoCo load here, not when a config is validated

    return offline_run.run(config, ctx)


PHASE = Phase(
    config=OfflineSections,
    run=run,
    title="offline, final evaluation: success per goal (x,y within the success radius)",
    columns=(Column("eval/goal_*/final_success", goal_column_title), Column("eval/final_success", "final, start cell out"),
             Column("eval/success", "any time, start cell out"), Column("q_overestimation", "Q pi - Q data")),
    headline=(Column("eval/final_success", "final success"), Column("eval/final_distance", "final dist"),
              Column("q_overestimation", "Q pi - Q data")),
    description="goal-conditioned policy learned offline on an exploration dataset (thesis 5.3.1)",
    label=("offline.learner", "goal.reward", "goal.goals"),
    tags=run_tags,
    required=required_keys,
    inputs={"data.dataset": "dataset", "goal.encoder": "encoder"},
    outputs=("policy",),
    ignores=ignored,
)
