"""Phase 1, prior intrinsic exploration (thesis 5.1): TQC on a pure intrinsic reward records a dataset.

The agent sees the state only and is rewarded by RND, NovelD, E3B or NovelD+E3B
(:mod:`gcpi.algorithms.intrinsic.motivation`); ``method: random`` is the control (uniform random
actions, no learner). ``train.learning_starts`` random steps come first (at least ``rnd.warmup_steps``
for the RND methods: they warm up the observation statistics). Every transition goes into the run's
dataset (:mod:`gcpi.data.store`) at ``<workdir>/datasets/<run id>``, with episode ids, x, y (in
``obs``), escape and flip flags. ``ctx.log_dataset`` publishes it (a snapshot with every plot, the
final one at the end): the run's ``dataset/`` artifact holds the manifest and a ``location.json``
(the data's URI relative to the workdir and its storage, the manifest's sha256, the counts), the
platform uploads it to a remote storage and logs it as the run's MLflow dataset (schema, counts), so
a later phase opens ``Dataset(ctx.resolve("run:<id>/dataset"))`` on any node, or after the workdir moved.

Reported over env steps: ``explore/coverage`` (fraction of the maze's free area visited on a
``resolution``-unit x, y grid), ``explore/cells_reached``, ``explore/escapes`` / ``explore/flips``
(episodes in which the agent got outside every free cell / turned over) and the steps spent so,
``intrinsic/novelty`` (RND's raw squared error of s'), ``intrinsic/e3b_bonus``, ``intrinsic/reward``
(the reward the agent gets at the step), ``dataset/transitions``, ``steps_per_s`` and the learners'
losses. Every ``explore.plot_every`` steps and at the end the visitation map (coloured by the
episode of first visit, thesis figures 5.1-5.5), the density map (figure 5.6) and the coverage curve
are logged under ``plots/``.

Crash safety. A checkpoint first seals the dataset's current shard, then saves the agent, the
intrinsic learners, RNGs, counters, the coverage grid, each env's unfinished episode and the
dataset's position (sealed shards). Resuming rolls the dataset back to that position (shards sealed
later are deleted: the resumed run takes those steps again), writes the unfinished episodes as
truncated at the checkpoint (the envs restart; a physics state is not checkpointed) and rebuilds the
replay buffer from the dataset's tail: the buffer is not checkpointed twice. So the dataset holds
exactly one transition per env step taken, with no gap and no duplicate. (The metrics the first
attempt logged between its last checkpoint and the crash stay in the ledger; the platform logs each
step once.)
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from gcpi._fields import MAX_STEPS, ConfigKeyError, option, section
from gcpi.algorithms.configs import TQCConfig
from gcpi.algorithms.intrinsic.configs import E3BConfig, NovelDConfig, RNDConfig
from gcpi.envs import EnvConfig
from gcpi.envs.layouts import CELL
from gcpi.phases.configs import OnlineConfig
from gcpi.phases.context import RunContext
from gcpi.phases.phase import Column, Phase


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """What drives the explorer and how its dataset and maps are kept (the ``explore`` section)."""

    method: Literal["rnd", "noveld", "e3b", "noveld_e3b", "random"] = option(
        "rnd", "intrinsic reward: rnd | noveld | e3b | noveld_e3b | random (the control)")
    # at most 100 bins per cell side: 10^6 bins of the large maze
    resolution: float = option(
        0.5, "side of the coverage grid's bins, units (must divide the 4-unit cell)", ge=CELL / 100, le=CELL)
    plot_every: int = option(
        100_000, "env steps between refreshes of the maps; 0 = only at the end", ge=0, le=MAX_STEPS)
    # 10^8 transitions of ~270 bytes are a 27 GB shard (the thesis' 100M-step dataset is 26 GB in all)
    shard_size: int = option(
        1_000_000, "transitions per dataset shard (a checkpoint also seals one)", ge=1, le=100_000_000)

    def __post_init__(self) -> None:
        per_cell = CELL / self.resolution if self.resolution > 0 else 0.0  # Coverage's test: whole bins
        if abs(per_cell - round(per_cell)) > 1e-9 or round(per_cell) < 1:
            raise ConfigKeyError(("resolution",), f"{self.resolution} does not divide the {CELL:g}-unit cell "
                                 f"into whole bins (use {CELL:g} / n: 4, 2, 1, 0.5, 0.25, ...)")


@dataclasses.dataclass(frozen=True)
class ExploreSections:
    """The explore phase's experiment: the maze, the agent, the loop, the method and its learners."""

    env: EnvConfig = section(EnvConfig)
    tqc: TQCConfig = section(TQCConfig)
    train: OnlineConfig = section(OnlineConfig)
    explore: ExploreConfig = section(ExploreConfig)
    rnd: RNDConfig = section(RNDConfig)
    noveld: NovelDConfig = section(NovelDConfig)
    e3b: E3BConfig = section(E3BConfig)


REWARD_FIELD = {
    "rnd": "RND reward at the step (novelty(s') / its running average); training recomputes it",
    "noveld": "NovelD reward at the step; training recomputes it from the current predictor",
    "e3b": "raw E3B episodic bonus of s'; training divides it by the running std of all raw bonuses",
    "noveld_e3b": "raw E3B episodic bonus of s' only: training divides it by the running std of the raw bonuses "
                  "and multiplies it by the recomputed NovelD term",
    "random": "0 (the random control has no reward)",
}
"""What the dataset's ``reward`` field holds, per method (also written into the manifest)."""


INTRINSIC_SECTIONS = {"rnd": ("rnd",), "noveld": ("rnd", "noveld"), "e3b": ("e3b",),
                      "noveld_e3b": ("rnd", "noveld", "e3b"), "random": ()}
"""The learner sections each ``explore.method`` reads (NovelD's novelty is RND's, scored by its own section)."""


def ignored(config: ExploreSections) -> dict[str, str]:
    """The keys and sections this configuration does not read, each with why (``Phase.ignores``)."""
    method = config.explore.method
    out = {name: f"read by explore.method {' or '.join(m for m, read in INTRINSIC_SECTIONS.items() if name in read)} "
                 f"only, not {method}"
           for name in ("rnd", "noveld", "e3b") if name not in INTRINSIC_SECTIONS[method]}
    if method == "random":  # uniform actions throughout: the agent never learns and keeps no buffer
        for name in ("tqc", "train.learning_starts", "train.buffer_size", "train.utd"):
            out[name] = "not read by explore.method random (uniform actions, no learner)"
    return out


# -- the phase --------------------------------------------------------------------------------------


def run(config: ExploreSections, ctx: RunContext) -> dict[str, float]:
    """Explore the maze with intrinsic motivation (or at random), recording every transition."""
    from gcpi.phases import explore_run  # JAX and MuJoCo load here, not when a config is validated

    return explore_run.run(config, ctx)


PHASE = Phase(
    config=ExploreSections,
    run=run,
    title="exploration: free area visited (0.5-unit grid), cells reached, escapes, flips",
    columns=(Column("explore/coverage", "coverage", ".3f"), Column("explore/cells_reached", "cells", ".0f"),
             Column("explore/escapes", "escapes", ".0f"), Column("explore/flips", "flips", ".0f"),
             Column("intrinsic/reward", "intrinsic r", ".3f"), Column("dataset/transitions", "transitions", ".0f")),
    headline=(Column("explore/coverage", "coverage", ".3f"), Column("explore/cells_reached", "cells", ".0f")),
    description="intrinsically motivated TQC records the exploration dataset (thesis 5.1)",
    label=("explore.method",),
    outputs=("dataset",),
    ignores=ignored,
)


def __getattr__(name: str) -> Any:
    """The rest of the phase (``EpisodeFlags``, ``dataset_root``, the loop...) from
    :mod:`gcpi.phases.explore_run`, imported on first use: ``explore.dataset_root`` works as ever."""
    if name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from gcpi.phases import explore_run

    return getattr(explore_run, name)
