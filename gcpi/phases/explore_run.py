"""The explore phase's run (:mod:`gcpi.phases.explore`): the host bookkeeping, the dataset and the loop.

Apart from the phase's module so that the config it validates imports neither JAX nor MuJoCo:
``explore.run`` imports this module when a run starts, and every name here is also
``gcpi.phases.explore.<name>``.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from gcpi.algorithms import replay, tqc
from gcpi.algorithms.intrinsic import motivation
from gcpi.analysis.coverage import Coverage
from gcpi.analysis.maps import coverage_curve, plot_density, plot_visitation
from gcpi.data.store import Dataset, DatasetWriter, schema
from gcpi.envs import ACT_DIM, OBS_DIM
from gcpi.envs.layouts import Layout
from gcpi.envs.maze import is_flipped
from gcpi.phases.context import RunContext
from gcpi.phases.explore import REWARD_FIELD, ExploreSections
from gcpi.phases.online import (
    Batch,
    Hooks,
    OnlineConfig,
    Snapshot,
    buffer_from_rows,
    make_vector_env,
    restore_snapshot,
    run_online,
    snapshot_state,
)
from gcpi.phases.schedule import Schedule

# -- bookkeeping on the host ----------------------------------------------------------------------


class EpisodeFlags:
    """Which episode each env is in, and the escapes and flips counted over episodes and steps."""

    def __init__(self, n_envs: int) -> None:
        self.next_episode = n_envs
        self.env_episode = np.arange(n_envs, dtype=np.int64)
        self.escaped_now = np.zeros(n_envs, bool)  # this env's current episode escaped already
        self.flipped_now = np.zeros(n_envs, bool)
        self.counts = {"escapes": 0, "flips": 0, "escaped_steps": 0, "flipped_steps": 0}

    def step(self, escaped: np.ndarray, flipped: np.ndarray, done: np.ndarray) -> None:
        """Count one env step's flags; the envs where ``done`` start a new episode."""
        self.counts["escapes"] += int(np.count_nonzero(escaped & ~self.escaped_now))
        self.counts["flips"] += int(np.count_nonzero(flipped & ~self.flipped_now))
        self.counts["escaped_steps"] += int(np.count_nonzero(escaped))
        self.counts["flipped_steps"] += int(np.count_nonzero(flipped))
        self.escaped_now |= escaped
        self.flipped_now |= flipped
        for i in np.flatnonzero(done):
            self.env_episode[i] = self.next_episode
            self.next_episode += 1
            self.escaped_now[i] = self.flipped_now[i] = False

    def restart(self) -> None:
        """All envs start new episodes (a resume)."""
        n = len(self.env_episode)
        self.env_episode = self.next_episode + np.arange(n, dtype=np.int64)
        self.next_episode += n
        self.escaped_now[:] = self.flipped_now[:] = False

    def state_dict(self) -> dict[str, Any]:
        return {"next_episode": self.next_episode, **self.counts}

    def load(self, state: dict[str, Any]) -> None:
        self.next_episode = int(state["next_episode"])
        self.counts = {k: int(state[k]) for k in self.counts}
        self.restart()


class MeansSinceReport:
    """Means of named per-step values (the intrinsic reward, RND's novelty, ...) since the last report."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}  # values per key (RND's novelty starts after its warm-up)

    def add(self, values: dict[str, np.ndarray]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(np.sum(v))
            self.counts[k] = self.counts.get(k, 0) + int(np.size(v))

    def drain(self, prefix: str) -> dict[str, float]:
        """``{prefix + key: mean}`` since the last call."""
        means = {f"{prefix}{k}": v / max(self.counts[k], 1) for k, v in self.sums.items()}
        self.sums, self.counts = {}, {}
        return means


def _aux_state_dict(learners: motivation.Motivation) -> dict[str, Any]:
    """The learners' trained state for a checkpoint (each env's C^-1 is not kept: the envs restart)."""
    parts = {"rnd": learners.rnd, "e3b": learners.e3b}
    return {k: flax.serialization.to_state_dict(v) for k, v in parts.items() if v is not None}


def _aux_restore(template: motivation.Motivation, state: dict[str, Any]) -> motivation.Motivation:
    parts = {k: flax.serialization.from_state_dict(getattr(template, k), state[k]) for k in state}
    return motivation.new_episodes(template.replace(**parts))  # the envs restart: fresh episodic C^-1


def _buffer_from_tail(root: Path, capacity: int, obs_dim: int, act_dim: int) -> replay.ReplayBuffer:
    """The replay buffer of a resumed run: the dataset's last ``capacity`` transitions."""
    ds = Dataset(root, verify="lazy")  # its own data: hash only the tail shards the buffer reads
    index = np.arange(max(len(ds) - capacity, 0), len(ds))
    rows = {k: ds.gather(k, index) for k in ("obs", "action", "next_obs", "reward")}
    rows["done"] = ds.gather("terminated", index).astype(np.float32)
    return buffer_from_rows(capacity, obs_dim, act_dim, rows)


def _open_dataset(root: Path, saved: dict[str, Any] | None, config: ExploreSections,
                  ctx: RunContext) -> DatasetWriter:
    """The run's dataset: new; emptied (a start that died before its first checkpoint); or rolled back to
    the checkpoint ``saved``, with the episodes unfinished there written as truncated (the envs restart)."""
    env_cfg = config.env
    obs_dim, act_dim = OBS_DIM[env_cfg.agent], ACT_DIM[env_cfg.agent]
    if saved is None:
        if (root / "manifest.json").exists():
            return DatasetWriter.open(root, keep_shards=0)
        return DatasetWriter(
            root, obs_dim, act_dim, shard_size=config.explore.shard_size,
            env_spec={**dataclasses.asdict(env_cfg), "obs_dim": obs_dim, "act_dim": act_dim},
            run={"run_id": ctx.run_id, "phase": "explore", "method": config.explore.method, "seed": ctx.seed,
                 "name": ctx.name, "reward": REWARD_FIELD[config.explore.method]})
    writer = DatasetWriter.open(root, keep_shards=int(saved["dataset"]["shards"]))
    for episode in saved["running"].values():
        episode = {k: np.array(v) for k, v in episode.items()}
        episode["truncated"][-1] = True
        writer.add_episode(episode)
    writer.flush()
    step = int(saved["online"]["step"])
    if writer.n_transitions != step:
        raise RuntimeError(f"dataset {root} holds {writer.n_transitions} transitions but the checkpoint is at "
                           f"step {step}: the two do not belong together")
    return writer


def dataset_root(ctx: RunContext) -> Path:
    """Where a run's dataset lives: ``<workdir>/datasets/<run id>`` (stable across resumes)."""
    return Path(ctx.workdir) / "datasets" / ctx.run_id


# -- the phase --------------------------------------------------------------------------------------


@dataclasses.dataclass
class ExploreRun:
    """One explore run's state between the online loop's hooks (its methods): the dataset being written, the
    coverage grid, each env's episode flags, the intrinsic rewards' means, the coverage history and the env
    steps taken (the RND warm-up's clock)."""

    config: ExploreSections
    ctx: RunContext
    writer: DatasetWriter
    coverage: Coverage
    flags: EpisodeFlags
    history: dict[str, list[float]]
    step: int
    intrinsic: MeansSinceReport = dataclasses.field(default_factory=MeansSinceReport)
    latest: dict[str, float] = dataclasses.field(default_factory=dict)  # the last report's metrics

    def __post_init__(self) -> None:
        agent = self.config.env.agent
        self.n, self.obs_dim, self.act_dim = self.config.train.n_envs, OBS_DIM[agent], ACT_DIM[agent]
        self.layout = Layout.get(self.config.env.maze)
        self.plots = Schedule(start=self.step, plot=self.config.explore.plot_every)

    def observe(self, learners: motivation.Motivation, batch: Batch) -> tuple[motivation.Motivation, np.ndarray]:
        """The learners' intrinsic reward of a step's transitions (the one stored), their means kept."""
        done = np.logical_or(batch["terminated"], batch["truncated"])
        # host arrays straight into the jit: its C++ dispatch copies them (jnp.asarray costs a dispatch each)
        learners, out = motivation.observe(learners, batch["obs"], batch["next_obs"], done,
                                           warm=self.step >= self.config.rnd.warmup_steps)
        out = jax.device_get(out)  # one transfer: the stored reward and the metrics
        self.step += self.n
        self.intrinsic.add({k: v for k, v in out.items() if k != "stored"})
        return learners, out["stored"]

    def on_transition(self, batch: Batch) -> None:
        """Record a step's transitions, with whether each escaped the maze or turned the ant over."""
        next_obs = batch["next_obs"]
        escaped = ~np.asarray(self.layout.is_free(next_obs[:, :2]), bool)
        flipped = is_flipped(next_obs) if self.config.env.agent == "ant" else np.zeros(self.n, bool)
        self.writer.add({"obs": batch["obs"], "action": batch["action"], "next_obs": next_obs,
                         "reward": batch["reward"], "terminated": batch["terminated"],
                         "truncated": batch["truncated"], "escaped": escaped, "flipped": flipped})
        self.coverage.add(next_obs[:, :2], self.flags.env_episode)
        self.flags.step(escaped, flipped, np.logical_or(batch["terminated"], batch["truncated"]))

    def on_report(self, metrics: dict[str, float], step: int) -> None:
        summary = self.coverage.summary()
        self.history["step"].append(float(step))
        self.history["coverage"].append(summary["coverage"])
        self.history["cells"].append(summary["cells_reached"])
        metrics = {**metrics, **{f"explore/{k}": v for k, v in summary.items() if k != "cells_total"},
                   **{f"explore/{k}": float(v) for k, v in self.flags.counts.items()},
                   **self.intrinsic.drain("intrinsic/"),
                   "dataset/transitions": float(self.writer.n_transitions + self.writer.n_running)}
        self.ctx.progress(step, self.config.train.total_steps, metrics)  # first: a trial's ETA needs the total
        self.ctx.report(metrics, step)
        self.latest.update(metrics)
        if self.plots.due("plot", step):
            self.log_plots(step)
            self.log_dataset()

    def on_checkpoint(self, snapshot: Snapshot) -> None:
        self.writer.flush()  # the dataset's sealed part now ends exactly at this step, but for running episodes
        state = {
            "online": snapshot_state(snapshot, with_buffer=False),
            "aux": _aux_state_dict(snapshot.aux) if snapshot.aux is not None else {},
            "dataset": self.writer.position(),
            "running": {str(i): ep for i, ep in self.writer.running_episodes().items()},
            "coverage": self.coverage.state_dict(),
            "flags": self.flags.state_dict(),
            "history": {k: np.asarray(v, np.float64) for k, v in self.history.items()},
        }
        self.ctx.save_checkpoint(state, snapshot.step)

    def log_plots(self, step: int) -> None:
        """The visitation and density maps and the coverage curve so far."""
        cfg = self.config.explore
        title = f"{self.ctx.name} ({cfg.method}, seed {self.ctx.seed}), {step:,} steps"
        with tempfile.TemporaryDirectory(prefix="gcpi-maps-") as tmp:
            plot_visitation(self.coverage, Path(tmp) / "visitation.png", title)
            plot_density(self.coverage, Path(tmp) / "density.png", title)
            coverage_curve(self.history["step"], self.history["coverage"], self.history["cells"],
                           Path(tmp) / "coverage.png", self.coverage.cells_total(), title)
            for name in ("visitation.png", "density.png", "coverage.png"):
                self.ctx.log_artifact(Path(tmp) / name, "plots")

    def log_dataset(self, final: bool = False) -> None:
        """The dataset's sealed part as the run's ``dataset`` artifact (``final``: the whole of it)."""
        manifest = self.writer.manifest  # the sealed part, as manifest.json on disk says
        self.ctx.log_dataset(self.writer.root, "dataset", schema=schema(self.obs_dim, self.act_dim), final=final,
                             profile={"n_transitions": manifest["n_transitions"], "n_episodes": manifest["n_episodes"],
                                      "n_shards": len(manifest["shards"]), "obs_dim": self.obs_dim,
                                      "act_dim": self.act_dim})

    def hooks(self, learning: bool) -> Hooks:
        """The online loop's hooks of this run (``learning``: a motivation learner rewards the steps)."""
        return Hooks(observe=self.observe if learning else None, aux_step=motivation.on_batch if learning else None,
                     on_transition=self.on_transition, on_report=self.on_report, on_checkpoint=self.on_checkpoint)

    def finish(self, result: Any) -> dict[str, float]:
        """Close the dataset (running episodes written as they are), log it whole, the maps and the agent."""
        self.writer.close()
        self.log_plots(result.step)
        self.log_dataset(final=True)
        if self.config.explore.method != "random":
            self.ctx.log_model({"agent": flax.serialization.to_state_dict(result.agent)}, "final_agent")
        return {**result.metrics, **self.latest}


def run(config: ExploreSections, ctx: RunContext) -> dict[str, float]:
    """Explore the maze with intrinsic motivation (or at random), recording every transition."""
    # 1. the loop's schedule, the agent and the motivation learners (none for the random control)
    online_cfg = _schedule(config)
    agent, aux = _learners(config, online_cfg, ctx.seed)
    # 2. the dataset, and a resumed run's state (its buffer read back from the dataset's tail)
    root = dataset_root(ctx)
    saved = ctx.load_checkpoint()
    writer = _open_dataset(root, saved, config, ctx)
    try:
        this, resume = _restored(config, ctx, writer, saved, agent, aux, online_cfg.buffer_size)
    except BaseException:
        writer.abandon()  # as below: the dataset is free at once for the next try
        raise
    # 3. the loop, then the whole dataset, the maps and the agent
    envs = None
    try:
        envs = make_vector_env([config.env.make for _ in range(online_cfg.n_envs)])
        result = run_online(envs, agent, online_cfg, this.hooks(learning=aux is not None), seed=ctx.seed, aux=aux,
                            resume=resume, checkpoint_buffer=False)
        return this.finish(result)
    except BaseException:
        writer.abandon()  # the dataset is free at once for a retry (a crash leaves the same torn shard)
        raise
    finally:
        if envs is not None:
            envs.close()


def _schedule(config: ExploreSections) -> OnlineConfig:
    """The loop's settings: the random control acts uniformly throughout (no learner, no buffer to speak of);
    RND's learning waits for its warm-up."""
    online_cfg: OnlineConfig = config.train
    if config.explore.method == "random":
        return dataclasses.replace(online_cfg, learning_starts=online_cfg.total_steps, buffer_size=online_cfg.n_envs)
    if motivation.uses_rnd(config.explore.method) and online_cfg.learning_starts < config.rnd.warmup_steps:
        return dataclasses.replace(online_cfg, learning_starts=config.rnd.warmup_steps)
    return online_cfg


def _learners(config: ExploreSections, online_cfg: OnlineConfig, seed: int
              ) -> tuple[tqc.TQCState, motivation.Motivation | None]:
    """The TQC agent and, but for the random control, the motivation learners."""
    agent_kind = config.env.agent
    obs_dim, act_dim = OBS_DIM[agent_kind], ACT_DIM[agent_kind]
    agent = tqc.init(jax.random.PRNGKey(seed), obs_dim, act_dim, tqc.with_decay_horizon(config.tqc, online_cfg.n_updates))
    if config.explore.method == "random":
        return agent, None
    return agent, motivation.init(jax.random.PRNGKey(seed + 7919), config.explore.method, obs_dim, act_dim,
                                  online_cfg.n_envs, config.rnd, config.noveld, config.e3b)


def _restored(config: ExploreSections, ctx: RunContext, writer: DatasetWriter, saved: dict[str, Any] | None,
              agent: tqc.TQCState, aux: motivation.Motivation | None, buffer_size: int
              ) -> tuple[ExploreRun, Snapshot | None]:
    """The run's state: fresh, or a resumed run's from its checkpoint ``saved`` (and the loop's snapshot)."""
    maze, agent_kind, n = config.env.maze, config.env.agent, config.train.n_envs
    flags = EpisodeFlags(n)
    if saved is None:
        history: dict[str, list[float]] = {"step": [], "coverage": [], "cells": []}
        return ExploreRun(config, ctx, writer, Coverage(maze, config.explore.resolution), flags, history, 0), None
    buffer = _buffer_from_tail(writer.root, buffer_size, OBS_DIM[agent_kind], ACT_DIM[agent_kind])
    resume = restore_snapshot(saved["online"], agent, buffer=buffer,
                              aux=_aux_restore(aux, saved["aux"]) if aux is not None else None)
    flags.load(saved["flags"])
    history = {k: [float(x) for x in np.atleast_1d(v)] for k, v in saved["history"].items()}
    this = ExploreRun(config, ctx, writer, Coverage.from_state(maze, saved["coverage"]), flags, history, resume.step)
    return this, resume
