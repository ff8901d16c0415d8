"""The represent phase's run (:mod:`gcpi.phases.represent`): the dataset, the GMM, the learners' loop, the
scores and the encoder artifacts.

Apart from the phase's module so that the config it validates imports neither JAX nor scikit-learn:
``represent.run`` imports this module when a run starts, and every name here is also
``gcpi.phases.represent.<name>``.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np
from scipy.spatial.distance import cdist

from gcpi._durable import sha256_file
from gcpi.algorithms.representation import gmm as gmm_lib
from gcpi.algorithms.representation import negatives
from gcpi.algorithms.representation.encoder import EncoderParams
from gcpi.algorithms.representation.gmm import GaussianMixtureArrays
from gcpi.analysis import retention
from gcpi.analysis.geodesic import Distance, representation_metrics, xy_distance
from gcpi.analysis.heatmaps import distance_heatmaps
from gcpi.data.artifacts import load_gmm, save_encoder, save_gmm
from gcpi.data.store import Dataset
from gcpi.envs import EnvConfig
from gcpi.envs.layouts import Layout
from gcpi.phases import represent_learners as rl
from gcpi.phases.context import RunContext
from gcpi.phases.represent import DataConfig, RepresentSections
from gcpi.phases.schedule import Schedule
from gcpi.phases.seeds import drain, per_seed

# -- inputs ------------------------------------------------------------------------------------------


def open_dataset(config: DataConfig, ctx: RunContext) -> tuple[Dataset, EnvConfig]:
    """The referenced dataset, and the env config its manifest records."""
    if not config.dataset:
        raise ValueError("data.dataset is required: run:<explore run id>/dataset or a dataset directory")
    ds = Dataset(ctx.resolve(config.dataset), verify=config.verify)
    spec = ds.manifest.get("env") or {}
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    env = EnvConfig(**{k: v for k, v in spec.items() if k in known})
    if len(ds) == 0:
        raise ValueError(f"dataset {ds.root} holds no transitions")
    return ds, env


def dataset_record(config: DataConfig, ds: Dataset) -> dict[str, Any]:
    """What an artifact records of the dataset it was made from."""
    run = ds.manifest.get("run") or {}
    return {"reference": config.dataset, "path": str(ds.root), "run_id": run.get("run_id"),
            "n_transitions": len(ds), "n_episodes": ds.n_episodes,
            "manifest_sha256": sha256_file(ds.root / "manifest.json")}


def sample_rows(n: int, size: int, seed: int, stream: int) -> np.ndarray:
    """``min(n, size)`` sorted distinct rows of ``n``, seeded by ``(seed, stream)``."""
    if size >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, stream]).choice(n, size=size, replace=False))


def plausible_rows(ds: Dataset, size: int) -> np.ndarray:
    """A fixed subsample of rows whose states are ones an agent holds in the maze: not escaped through a
    wall, not turned over (a random ant spent 11% of 300k steps on its back, all in one episode; such
    states at grid points would judge the representation on poses no goal has). All rows if none is."""
    every = np.arange(len(ds))
    bad = np.zeros(len(ds), bool)
    for flag in ("escaped", "flipped"):
        if flag in ds.fields:
            bad |= ds.gather(flag, every).astype(bool)
    good = every[~bad] if not bad.all() else every
    return good[sample_rows(len(good), size, 0, 2)]


# -- the GMM --------------------------------------------------------------------------------------


def _fit_gmm(config: RepresentSections, ctx: RunContext, ds: Dataset, saved: dict[str, Any] | None,
             show_progress: bool = True) -> tuple[gmm_lib.GMMFit, dict[str, float]]:
    """Fit every grid point (checkpointed after each) on one seeded subsample; the best by BIC first."""
    cfg = config.gmm
    states = ds.gather("obs", sample_rows(len(ds), cfg.max_samples, ctx.seed, 3)).astype(np.float64)
    done: dict[str, Any] = dict((saved or {}).get("fits", {}))
    grid = cfg.grid()
    fits = []
    for i, (k, cov) in enumerate(grid):
        key = f"{k}_{cov}"
        if key not in done:
            fit = gmm_lib.fit_one(states, k, cov, ctx.seed, cfg)
            arrays = {n: v for n, v in fit.model.to_arrays().items() if n != "covariance_type"}
            done[key] = {"bic": fit.bic, "converged": int(fit.converged), "n_iter": fit.n_iter,
                         "n_components": k, "covariance_type": cov, "arrays": arrays}
            ctx.report({f"gmm/bic/{key}": fit.bic, f"gmm/converged/{key}": float(fit.converged)}, i + 1)
            ctx.save_checkpoint({"fits": done}, i + 1)
        if show_progress:  # (not before training: a progress bar keeps its first total)
            ctx.progress(i + 1, len(grid), {})
        entry = done[key]
        model = GaussianMixtureArrays.from_arrays({"covariance_type": entry["covariance_type"], **entry["arrays"]})
        fits.append(gmm_lib.GMMFit(int(entry["n_components"]), str(entry["covariance_type"]), float(entry["bic"]),
                                   bool(entry["converged"]), int(entry["n_iter"]), model))
    fits.sort(key=lambda f: f.bic)
    bics = {f"gmm/bic/{f.n_components}_{f.covariance_type}": f.bic for f in fits}
    return fits[0], {**bics, "gmm/bic": fits[0].bic, "gmm/n_components": float(fits[0].n_components)}


def _run_gmm(config: RepresentSections, ctx: RunContext, ds: Dataset) -> dict[str, float]:
    """``method: gmm``: the grid's best mixture as the ``gmm/`` artifact, every BIC as a metric."""
    best, metrics = _fit_gmm(config, ctx, ds, ctx.load_checkpoint())
    with tempfile.TemporaryDirectory(prefix="gcpi-gmm-") as tmp:
        directory = save_gmm(Path(tmp) / "gmm", best.model, {
            "bic": best.bic, "converged": best.converged, "grid_bic": {k.split("/")[-1]: v for k, v in metrics.items()
                                                                       if k.startswith("gmm/bic/")},
            "dataset": dataset_record(config.data, ds), "seed": ctx.seed, "max_samples": config.gmm.max_samples})
        for path in sorted(directory.iterdir()):
            ctx.log_artifact(path, "gmm")
    ctx.report(metrics, len(config.gmm.grid()))
    return metrics


def _negative_source(config: RepresentSections, ctx: RunContext, ds: Dataset, stats: rl.Stats, layout: Layout,
                     saved: dict[str, Any] | None) -> tuple[rl.NegativeSource | None, dict[str, Any]]:
    """The temporal distance's negatives; a GMM fitted here is kept in the checkpoint (not fitted twice)."""
    cfg = config.represent
    if cfg.negatives == "none":
        return None, {}
    box = negatives.widen_bounds(stats.low, stats.high, cfg.negatives_widen)
    box = negatives.Box(box.low.astype(np.float32), box.high.astype(np.float32))  # the states' dtype
    model, kept = None, {}
    if cfg.negatives == "gmm":
        if saved is not None and "gmm_best" in saved:
            model = GaussianMixtureArrays.from_arrays(saved["gmm_best"])
        elif cfg.gmm_model:
            model, _ = load_gmm(ctx.resolve(cfg.gmm_model))
        else:  # ``saved`` may hold the grid points fitted before a crash
            model = _fit_gmm(config, ctx, ds, saved, show_progress=False)[0].model
        arrays = model.to_arrays()
        kept = {"gmm_best": {**arrays, "covariance_type": model.covariance_type}}
        if model.n_features != ds.obs_dim:
            raise ValueError(f"the GMM scores {model.n_features}-d states, the dataset's are {ds.obs_dim}-d")
    source = rl.NegativeSource(cfg.negatives, cfg.n_negatives, len(ds), layout, box, cfg.negatives_keep, model)
    return source, kept


def make_learner(config: RepresentSections, ds: Dataset, stats: rl.Stats,
                 negative_source: rl.NegativeSource | None) -> rl.Learner:
    """The configured method as a :class:`~gcpi.phases.represent_learners.Learner`."""
    method = config.represent.method
    if method == "simclr":
        return rl.simclr_learner(ds, stats, config.simclr, config.encoder)
    if method == "inverse_dynamics":
        return rl.inverse_dynamics_learner(ds, stats, config.inverse_dynamics, config.encoder)
    if method == "expectile":
        return rl.expectile_learner(ds, stats, config.expectile)
    return rl.temporal_distance_learner(ds, stats, config.temporal_distance, config.encoder, negative_source)


# -- evaluation -------------------------------------------------------------------------------------


def representation_distance(params: EncoderParams) -> Distance:
    """The plain Euclidean distance ``||f(a) - f(b)||`` between states, ``(K, M)``: what the scores read."""
    f = rl.encode_fn(params)
    return lambda a, b: cdist(f(a), f(b))


class Evaluator:
    """Scores and heatmaps of each seed's encoder on one fixed subsample of the dataset's states (the
    same for every run and seed on the dataset, so their scores compare)."""

    def __init__(self, ds: Dataset, env: EnvConfig, eval_states: int, title: str) -> None:
        self.states = ds.gather("obs", plausible_rows(ds, eval_states))
        self.maze, self.title = env.maze, title
        self.goal_pose = env.goal_state(0.0, 0.0)  # the standing goal pose; the maps vary x, y

    def xy_scores(self) -> dict[str, float]:
        """The bar to beat: the same scores for the raw x, y distance."""
        return {f"xy/{k}": v for k, v in representation_metrics(xy_distance, self.states, self.maze).items()}

    def scores(self, params: EncoderParams) -> dict[str, float]:
        return representation_metrics(representation_distance(params), self.states, self.maze)

    def heatmaps(self, params: EncoderParams, path: Path, label: str) -> Path:
        distance_heatmaps(representation_distance(params), self.goal_pose, path, self.maze,
                          title=f"{self.title}: {label}")
        return path


def _probe(config: RepresentSections, ds: Dataset, params: EncoderParams, seed: int,
           ctx: RunContext, suffix: str) -> dict[str, float]:
    """The retention probe on a seeded subsample, split by episodes; its curves as artifacts."""
    rows = sample_rows(len(ds), config.retention.max_states, seed, 4)
    states = ds.gather("obs", rows)
    result = retention.probe(rl.encode_fn(params)(states), states, config.retention, seed,
                             groups=ds.episode_of(rows))
    with tempfile.TemporaryDirectory(prefix="gcpi-retention-") as tmp:
        title = f"{ctx.name}: information retention{suffix.replace('_', ' ')}"
        for path in (retention.plot_curves(result.curves, Path(tmp) / f"curves{suffix}.png", title),
                     retention.write_curves_csv(result.curves, Path(tmp) / f"curves{suffix}.csv")):
            ctx.log_artifact(path, "retention")
    return result.final


# -- the phase --------------------------------------------------------------------------------------


def run(config: RepresentSections, ctx: RunContext) -> dict[str, float]:
    """Learn the representation offline on the referenced dataset, score it and log the encoder."""
    cfg = config.represent
    ds, env = open_dataset(config.data, ctx)
    if cfg.method == "gmm":
        return _run_gmm(config, ctx, ds)
    seeds = [ctx.seed + i for i in range(cfg.seeds)]
    stats = rl.dataset_stats(ds)
    saved = ctx.load_checkpoint()
    source, kept = _negative_source(config, ctx, ds, stats, Layout.get(env.maze), saved)
    learner = make_learner(config, ds, stats, source)
    longest = int(ds.episode_lengths.max())
    if source is not None and config.temporal_distance.negative_distance < longest:
        warnings.warn(f"temporal_distance.negative_distance {config.temporal_distance.negative_distance:g} is "
                      f"below the longest episode ({longest} steps): negatives sit closer than some pairs of "
                      "one episode (the thesis: 1000 for 1000-step episodes)", stacklevel=2)
    states = jax.vmap(learner.init)(jax.numpy.stack([jax.random.PRNGKey(s) for s in seeds]))
    update = 0
    if saved is not None and "learner" in saved:
        states = flax.serialization.from_state_dict(states, saved["learner"])
        update = int(saved["update"])
    total = cfg.epochs * learner.updates_per_epoch
    evaluator = Evaluator(ds, env, config.data.eval_states, f"{ctx.name} ({cfg.method})")
    baseline = evaluator.xy_scores()
    if update == 0:
        ctx.report(baseline, 0)

    def evaluate(step: int) -> dict[str, float]:
        scores = []
        with tempfile.TemporaryDirectory(prefix="gcpi-heatmaps-") as tmp:
            for i, s in enumerate(seeds):
                params = learner.encoder(rl.seed_slice(states, i))
                scores.append(evaluator.scores(params))
                suffix = f"_seed_{s}" if len(seeds) > 1 else ""
                ctx.log_artifact(evaluator.heatmaps(params, Path(tmp) / f"heatmaps{suffix}.png",
                                                    f"seed {s}, {step:,} updates"), "plots")
        metrics = per_seed(scores, seeds)
        ctx.report(metrics, step)
        return metrics

    order = rl.EpochOrder(learner.units, learner.batch_units)
    schedule = Schedule(start=update, report=cfg.report_every, evaluate=cfg.evaluate_every,
                        checkpoint=cfg.checkpoint_every)
    pending: list[tuple[int, dict[str, Any]]] = []
    clock, since = time.monotonic(), update
    latest: dict[str, float] = {}
    while update < total:
        k = min(cfg.updates_per_dispatch, total - update)
        batch = rl.chunk_batches(learner, ds, order, seeds, update, k)
        states, metrics = rl.train_chunk(learner.update, states, batch)  # async: the next gather overlaps it
        pending.append((k, metrics))
        update += k
        if schedule.due("report", update) or update == total:
            losses = _drain(pending, seeds)
            elapsed = max(time.monotonic() - clock, 1e-9)
            rate = (update - since) / elapsed
            losses |= {"steps_per_s": rate, "samples_per_s": rate * learner.samples * len(seeds),
                       "epoch": update / learner.updates_per_epoch}
            ctx.progress(update, total, losses)
            ctx.report(losses, update)
            latest.update(losses)
            clock, since = time.monotonic(), update
        if schedule.due("evaluate", update) and update < total:
            evaluate(update)
        if schedule.due("checkpoint", update) and update < total:
            ctx.save_checkpoint({"update": update, "learner": flax.serialization.to_state_dict(states), **kept},
                                update)
    latest.update(evaluate(update))
    if cfg.probe_retention:
        finals = [_probe(config, ds, learner.encoder(rl.seed_slice(states, i)), s, ctx,
                         f"_seed_{s}" if len(seeds) > 1 else "") for i, s in enumerate(seeds)]
        probe = per_seed(finals, seeds)
        ctx.report(probe, update)
        latest.update(probe)
    _log_encoders(config, ctx, ds, learner, states, seeds)
    return {**baseline, **latest}


def _drain(pending: list[tuple[int, dict[str, Any]]], seeds: list[int]) -> dict[str, float]:
    """The learner's metrics since the last report: per seed, the mean over updates (one transfer)."""
    return drain(pending, seeds, "a smaller learning rate or, for SimCLR, the cosine similarity or tanh")


def _log_encoders(config: RepresentSections, ctx: RunContext, ds: Dataset, learner: rl.Learner, states: Any,
                  seeds: list[int]) -> None:
    """Each seed's encoder artifact: ``encoder/`` for the first, ``encoders/seed_<s>/`` for all when several."""
    method = config.represent.method
    learner_config = dataclasses.asdict(getattr(config, method))
    record = dataset_record(config.data, ds)
    with tempfile.TemporaryDirectory(prefix="gcpi-encoder-") as tmp:
        for i, s in enumerate(seeds):
            directory = save_encoder(Path(tmp) / f"seed_{s}", learner.encoder(rl.seed_slice(states, i)), {
                "dataset": record, "learner": {"method": method, "negatives": config.represent.negatives,
                                               "config": learner_config}, "seed": s,
                "run": {"run_id": ctx.run_id, "name": ctx.name}})
            targets = (["encoder"] if i == 0 else []) + ([f"encoders/seed_{s}"] if len(seeds) > 1 else [])
            for target in targets:
                for path in sorted(directory.iterdir()):
                    ctx.log_artifact(path, target)
