"""Phase 2, offline representation learning (thesis 5.2): an encoder ``z = f(s)`` learned on an
exploration dataset, judged by numbers (geodesic score, leakage, wall ratio, retention) and heatmaps.

Input: a dataset by reference (``data.dataset``: ``run:<explore run id>/dataset`` or a dataset
directory), hashed on open; the maze comes from the dataset's manifest, not from an ``env`` section.
``represent.method`` picks the learner: ``simclr``, ``temporal_distance`` (with ``negatives``: none,
cheated, random, uniform or gmm), ``inverse_dynamics``, ``expectile`` (HILP's distance, beyond the
thesis), or ``gmm`` (fit the ``gmm`` section's grid and keep the best by BIC; no encoder).

Training, as the thesis: every unit of the dataset once per epoch (a transition; an episode for the
temporal distance), for ``epochs`` epochs. ``represent.seeds`` seeds ``seed, seed + 1, ...`` train in one
``vmap``; each K = ``updates_per_dispatch`` updates of all seeds are one host gather and one dispatch
(:mod:`gcpi.phases.represent_learners`). A batch depends on its seed and update number alone, so a
resumed run continues exactly where its checkpoint left it.

Reported, at the update count as the step: the learner's losses (``simclr_*``, ``temporal_*``,
``inverse_loss``, ``expectile_loss``...), ``steps_per_s`` (updates), ``samples_per_s`` (states encoded,
all seeds) and ``epoch``. Every ``evaluate_every`` updates and at the end, the scores of
:func:`gcpi.analysis.geodesic.representation_metrics` for the plain Euclidean distance
``||f(a) - f(b)||``: ``geodesic_score`` (mean and per reference), ``geodesic_gain`` (the score's gain
over raw x, y's: 0 = x, y, 1 = the geodesic; the search's objective), ``leakage``, and on the U-maze
``wall_ratio`` and ``wall_ratio_squared`` (of the squared distance the goal phase rewards), each
distance the mean over the dataset states nearest the two points; the same scores of raw x, y once as
``xy/...`` (the bar to beat); and the heatmaps of figures 5.7-5.17 (other dimensions from the standing
goal pose) under ``plots/``. At the end the information-retention probe (5.2.3) gives
``retention/...`` with its curves under ``retention/``.
With several seeds every metric is the mean over seeds and ``seed_<s>/<metric>`` each seed's.

Output: ``encoder/`` (:mod:`gcpi.data.artifacts`: parameters, architecture, normalisation, the dataset
reference, sha256), from which the goal phase rebuilds ``f``; with several seeds also
``encoders/seed_<s>/``. A GMM run leaves ``gmm/``, its BICs as ``gmm/bic/<k>_<covariance>``.

Cheated negatives read the maze layout: such runs are tagged ``gcpi.privileged=true``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from gcpi._fields import MAX_STEPS, ConfigKeyError, option, section
from gcpi.algorithms.representation import negatives
from gcpi.algorithms.representation.configs import (
    EncoderConfig,
    ExpectileConfig,
    GMMConfig,
    InverseDynamicsConfig,
    SimCLRConfig,
    TemporalDistanceConfig,
)
from gcpi.analysis.configs import RetentionConfig
from gcpi.phases.context import RunContext
from gcpi.phases.phase import Column, Phase


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """The dataset the representation learns from (the ``data`` section)."""

    dataset: str = option("", "run:<explore run id>/dataset or a dataset directory (required)", max_length=4096)
    verify: bool = option(True, "hash every shard on open (false: trust the files; for a dataset you just wrote)")
    eval_states: int = option(
        100_000, "dataset states (a seeded subsample) the scores take their non-x,y dimensions from", ge=1,
        le=MAX_STEPS)


@dataclasses.dataclass(frozen=True)
class RepresentConfig:
    """Which learner, for how long, how many seeds, and when to report, score and checkpoint."""

    method: Literal["simclr", "temporal_distance", "inverse_dynamics", "expectile", "gmm"] = option(
        "temporal_distance", "simclr | temporal_distance | inverse_dynamics | expectile | gmm (fit the grid only)")
    negatives: Literal["none", "cheated", "random", "uniform", "gmm"] = option(
        "none", "temporal distance only: none | cheated (PRIVILEGED: x,y in the walls) | random (dataset "
        "states) | uniform (widened box) | gmm (the least likely of uniform samples)")
    n_negatives: int = option(50, "negatives per batch (thesis: 50; 10 cheated)", ge=1, le=16_384)
    negatives_keep: float = option(0.2, "gmm negatives: the share of uniform samples kept", gt=0.0, le=1.0)
    negatives_widen: float = option(0.1, "uniform and gmm negatives: the box widened by this share of each range",
                                    ge=0.0, le=10.0)
    gmm_model: str = option(
        "", "gmm negatives (read for those only): run:<id>/gmm of a GMM run, or empty to fit the gmm section's "
        "grid here", max_length=4096)
    epochs: int = option(10, "passes over the dataset (thesis: 100 to 300)", ge=1, le=100_000)
    seeds: int = option(1, "seeds trained together in one vmap: seed, seed + 1, ...", ge=1, le=64)
    updates_per_dispatch: int = option(16, "K updates per host gather and device dispatch", ge=1, le=10_000)
    report_every: int = option(100, "updates between metric reports", ge=1, le=MAX_STEPS)
    evaluate_every: int = option(0, "updates between scores and heatmaps; 0 = only at the end", ge=0, le=MAX_STEPS)
    checkpoint_every: int = option(1000, "updates between checkpoints; 0 = never", ge=0, le=MAX_STEPS)
    probe_retention: bool = option(True, "train the information-retention decoder at the end (5.2.3)")


@dataclasses.dataclass(frozen=True)
class RepresentSections:
    """The represent phase's experiment: the dataset, the run, the encoder and each learner's section."""

    data: DataConfig = section(DataConfig)
    represent: RepresentConfig = section(RepresentConfig)
    encoder: EncoderConfig = section(EncoderConfig)
    simclr: SimCLRConfig = section(SimCLRConfig)
    temporal_distance: TemporalDistanceConfig = section(TemporalDistanceConfig)
    inverse_dynamics: InverseDynamicsConfig = section(InverseDynamicsConfig)
    expectile: ExpectileConfig = section(ExpectileConfig)
    gmm: GMMConfig = section(GMMConfig)
    retention: RetentionConfig = section(RetentionConfig)

    def __post_init__(self) -> None:
        cfg = self.represent
        if cfg.negatives != "none" and cfg.method != "temporal_distance":
            raise ConfigKeyError(("represent", "negatives"),
                                 f"negatives are for method temporal_distance, not {cfg.method}")


LEARNER_SECTIONS = ("simclr", "temporal_distance", "inverse_dynamics", "expectile")
"""The sections of the learners ``represent.method`` picks from (each read by its own method only)."""


def ignored(config: RepresentSections) -> dict[str, str]:
    """The keys and sections this configuration does not read, each with why (``Phase.ignores``)."""
    cfg, out = config.represent, {}
    for name in LEARNER_SECTIONS:
        if cfg.method != name:
            out[name] = f"read by represent.method {name} only, not {cfg.method}"
    if cfg.negatives == "none":
        out["represent.n_negatives"] = "read with negatives only (represent.negatives is none)"
    if cfg.negatives != "gmm":
        out["represent.gmm_model"] = f"read by gmm negatives only, not represent.negatives {cfg.negatives}"
        out["represent.negatives_keep"] = f"read by gmm negatives only, not represent.negatives {cfg.negatives}"
    if cfg.negatives not in ("uniform", "gmm"):
        out["represent.negatives_widen"] = f"read by uniform and gmm negatives only, not {cfg.negatives}"
    if cfg.method != "gmm" and (cfg.negatives != "gmm" or cfg.gmm_model):
        why = "a GMM given by represent.gmm_model" if cfg.gmm_model else f"represent.method {cfg.method}"
        out["gmm"] = f"the GMM grid is fitted for method gmm or gmm negatives without a gmm_model, not with {why}"
    return out


def run_tags(config: RepresentSections) -> dict[str, str]:
    """Cheated negatives read the layout: the run is privileged (for diagnosis, not a result)."""
    return {"privileged": "true"} if config.represent.negatives in negatives.PRIVILEGED else {}


# -- the phase --------------------------------------------------------------------------------------


def run(config: RepresentSections, ctx: RunContext) -> dict[str, float]:
    """Learn the representation offline on the referenced dataset, score it and log the encoder."""
    from gcpi.phases import represent_run  # JAX and scikit-learn load here, not when a config is validated

    return represent_run.run(config, ctx)


PHASE = Phase(
    config=RepresentSections,
    run=run,
    title="representation: geodesic score (Spearman, per reference) and gain, leakage, wall ratio, retention",
    columns=(Column("geodesic_score", "geodesic", ".3f"), Column("geodesic_gain", "geodesic gain", ".3f"),
             Column("geodesic_score/*", lambda m: m.split("/")[-1].replace("_", ","), ".3f"),
             Column("leakage", "leakage", ".3f"), Column("wall_ratio", "wall ratio", ".2f"),
             Column("wall_ratio_squared", "wall ratio d^2", ".2f"), Column("xy/geodesic_score", "x,y geodesic", ".3f"),
             Column("retention/test_mse", "retention mse", ".4f"), Column("gmm/bic", "GMM BIC", ".4g")),
    headline=(Column("geodesic_score", "geodesic", ".3f"), Column("geodesic_gain", "geodesic gain", ".3f"),
              Column("leakage", "leakage", ".3f"), Column("wall_ratio", "wall ratio", ".2f")),
    description="offline representation on an exploration dataset (thesis 5.2)",
    label=("represent.method", "represent.negatives"),
    tags=run_tags,
    required=(("data", "dataset"),),
    inputs={"data.dataset": "dataset", "represent.gmm_model": "gmm"},
    outputs=("encoder", "gmm"),
    ignores=ignored,
)


def __getattr__(name: str) -> Any:
    """The rest of the phase (``open_dataset``, ``Evaluator``, the loop...) from :mod:`gcpi.phases.represent_run`,
    imported on first use: ``represent.open_dataset`` works as ever."""
    if name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from gcpi.phases import represent_run

    return getattr(represent_run, name)
