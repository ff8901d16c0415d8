"""Optuna searches on Ray Tune: a sweep whose ``search`` is ``{algorithm: optuna, metric, mode, num_samples,
space, seed}`` asks Optuna for each trial's values (Ray Tune's ``OptunaSearch``, TPE with a seeded sampler,
or Optuna's grid sampler when every dimension is a grid) and optimises the metric each trial reports.

- The study lives in Optuna RDB storage, by default ``sqlite:///<workdir>/optuna.db`` (any Optuna storage
  URL by ``search.storage``), named after the sweep: ``gcpi resume`` continues the same study, with the
  trials it has. Trials asked after the driver's last snapshot, which Tune forgets when it restores, are
  told FAIL at the end (they never reported), so the study holds each trial once.
- Seeds: the objective is one trial's score. Seeds are averaged inside that trial (the represent phase
  trains ``represent.seeds`` in one vmap and reports their mean), so a search takes one sweep seed; Tune's
  ``Repeater`` is not used (restoring a search with unfinished repeats is a known Ray Tune problem).
- Pruning (``search.pruner``): Tune's ASHA on the env step, which reads the same intermediate score as
  Optuna; a trial it stops is told PRUNED to Optuna, KILLED + ``gcpi.pruned = true`` in MLflow.
- At the end: the best values, score and run are printed and tagged on the parent run, the best
  trial's config is logged as ``best/best.yaml`` (``gcpi run`` runs it), and Optuna's optimisation history
  and parameter importances are logged as ``best/*.png``.

The values of a ``choice`` or ``grid`` that are not plain scalars (a list, a mapping) travel through
Optuna as their JSON text and are decoded before they reach the config.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator, model_validator

from gcpi._fields import ConfigKeyError
from gcpi.platform import tags as tagname
from gcpi.platform.config.models import (
    MAX_TRIALS,
    FiniteFloat,
    Search,
    Seed,
    SweepConfig,
    reserved_search_key,
)
from gcpi.platform.services.workdir import redacted, url_credential

_SCALARS = (bool, int, float, str, type(None))


class Pruner(BaseModel):
    """Early stopping of hopeless trials."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algorithm: Literal["none", "asha"] = Field("none", description="none, or Tune's ASHA on the env step")
    grace_period: StrictInt = Field(1, ge=1, description="env steps a trial runs before it can be stopped")
    max_t: StrictInt | None = Field(None, ge=1, description="env steps of the last rung (a trial that reaches it "
                                    "runs on to its end)")
    reduction_factor: FiniteFloat = Field(3.0, gt=1, le=100, description="1 / the share kept at each rung")


class OptunaSpec(BaseModel):
    """``search:`` of an Optuna sweep."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algorithm: Literal["optuna"] = Field(description="optuna")
    metric: str = Field(min_length=1, max_length=250, description="the reported metric to optimise")
    mode: Literal["max", "min"] = Field(description="max or min")
    num_samples: StrictInt = Field(ge=1, le=MAX_TRIALS, description="trials of the study")
    space: dict[str, Search] = Field(min_length=1, description="dotted experiment key -> dimension")
    seed: Seed = Field(0, description="seeds Optuna's sampler")
    storage: str | None = Field(None, max_length=4096,
                                description="an Optuna storage URL, or env:VAR to read it from the environment "
                                            "(default sqlite:///<workdir>/optuna.db)")
    pruner: Pruner = Field(default_factory=Pruner, description="early stopping")

    @field_validator("space")
    @classmethod
    def _searchable(cls, space: dict[str, Search]) -> dict[str, Search]:
        for key, dim in space.items():
            if problem := reserved_search_key(key):
                raise ConfigKeyError((key,), problem)
            for value in dim.choice or dim.grid or ():
                try:
                    json.dumps(value, allow_nan=False)
                except (TypeError, ValueError):
                    raise ConfigKeyError((key,), f"{value!r} cannot be searched (not JSON)") from None
        return space

    @field_validator("storage")
    @classmethod
    def _no_secret(cls, storage: str | None) -> str | None:
        """A credential in the URL would be logged with the sweep (params, tags, the sweep file) and pickled by
        Tune: it comes from the environment (``env:VAR``), resolved only where the study is opened."""
        if storage and storage.startswith("env:") and not re.fullmatch(r"env:[A-Za-z_][A-Za-z0-9_]*", storage):
            raise ValueError(f"{storage!r} is no env:VAR_NAME reference (a variable name: letters, digits, _)")
        if storage and not storage.startswith("env:") and (what := url_credential(storage)) is not None:
            raise ValueError(f"the URL {redacted(storage)} holds {what}, which the ledger would record and Tune "
                             "would pickle: put the URL in an environment variable and give env:VAR_NAME")
        return storage

    def storage_reference(self, workdir_root: Path) -> str:
        """What the study's storage is known by outside the process that opens it: ``env:VAR``, the URL given
        (credential-free), or the workdir's SQLite URL."""
        return self.storage if self.storage is not None else f"sqlite:///{workdir_root / 'optuna.db'}"

    def storage_url(self, workdir_root: Path) -> str:
        """The study's storage: the URL given, the one the ``env:`` variable holds, or the workdir's SQLite."""
        return resolve_storage(self.storage_reference(workdir_root))

    @model_validator(mode="after")
    def _all_grid_or_none(self) -> OptunaSpec:
        grids = [k for k, d in self.space.items() if d.grid is not None]
        if grids and len(grids) < len(self.space):
            raise ConfigKeyError(("space", grids[0]), "Optuna samples a grid on its own: give every dimension as "
                                                      "a grid, or this one as a choice")
        return self

    @property
    def is_grid(self) -> bool:
        return all(d.grid is not None for d in self.space.values())

    def grid_size(self) -> int:
        return math.prod(len(d.grid or ()) for d in self.space.values())


class OptunaSweepConfig(SweepConfig):
    """A sweep file whose ``search`` is an Optuna study (see the module docstring)."""

    search: OptunaSpec = Field(description="{algorithm: optuna, metric, mode, num_samples, space, seed}")

    @field_validator("search")
    @classmethod
    def _searchable(cls, search: OptunaSpec) -> OptunaSpec:  # replaces SweepConfig's check of grid keys
        return search

    @model_validator(mode="after")
    def _bounded(self) -> OptunaSweepConfig:  # replaces SweepConfig's count of grid trials
        if len(self.seeds) != 1:
            raise ConfigKeyError(("seeds",), "an Optuna search scores one trial per config: give one seed here and "
                                             "average seeds inside the trial (a phase that trains several "
                                             "seeds in one vmap, and reports their mean)")
        if self.search.is_grid and self.search.num_samples > self.search.grid_size():
            raise ConfigKeyError(("search", "num_samples"), f"the grid has {self.search.grid_size()} points, "
                                                            f"fewer than num_samples {self.search.num_samples}")
        return self


def resolve_storage(reference: str) -> str:
    """The URL a storage reference stands for: the value of ``$VAR`` for ``env:VAR`` (read now, in the process
    that connects), else the reference itself. A KeyError names the variable when it is unset."""
    if not reference.startswith("env:"):
        return reference
    name = reference.removeprefix("env:")
    if not os.environ.get(name):
        raise KeyError(f"search.storage is {reference}, but ${name} is not set in this environment")
    return os.environ[name]


def is_optuna(data: Any) -> bool:
    """Whether a sweep file's raw data asks for an Optuna search."""
    return isinstance(data, dict) and isinstance(data.get("search"), dict) and "algorithm" in data["search"]


# -- values -----------------------------------------------------------------------------------------


def distributions(spec: OptunaSpec) -> dict[str, Any]:
    """The Optuna distribution of each dimension (non-scalar choices as their JSON text)."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    out: dict[str, Any] = {}
    for key, dim in spec.space.items():
        if dim.choice is not None or dim.grid is not None:
            out[key] = CategoricalDistribution([encode(v) for v in dim.choice or dim.grid or ()])
        elif dim.uniform is not None:
            out[key] = FloatDistribution(*dim.uniform)
        elif dim.loguniform is not None:
            out[key] = FloatDistribution(*dim.loguniform, log=True)
        else:
            out[key] = IntDistribution(*dim.randint)
    return out


def encode(value: Any) -> Any:
    """A choice's value as Optuna holds it: a scalar as itself, anything else as its JSON text."""
    return value if isinstance(value, _SCALARS) else json.dumps(value, sort_keys=True)


def decode(spec: OptunaSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """Optuna's params back to config values (JSON text of non-scalar choices decoded)."""
    values = {}
    for key, value in params.items():
        dim = spec.space[key]
        raw = {encode(v): v for v in dim.choice or dim.grid or ()}
        values[key] = copy.deepcopy(raw[value]) if raw else value
    return values


def edge_variants(spec: OptunaSpec) -> list[dict[str, Any]]:
    """One variant per value a dimension can take at its edges (every choice, lo and hi of a range): what
    ``load_sweep`` validates so that no drawn value can make an invalid config."""
    variants = []
    for key, dim in spec.space.items():
        values = dim.choice or dim.grid or [*(dim.uniform or dim.loguniform or dim.randint or ())]
        variants += [{key: value} for value in values]
    return variants


# -- the end of a study -----------------------------------------------------------------------------


def settle_study(spec: OptunaSpec, study_name: str, storage_url: str) -> Any:
    """The study, its trials left RUNNING (asked after the driver's last snapshot, never run) told FAIL."""
    import optuna
    from optuna.trial import TrialState

    study = optuna.load_study(study_name=study_name, storage=storage_url)
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING)):
        study.tell(trial.number, state=TrialState.FAIL)
    return study


def best_summary(spec: OptunaSpec, study: Any) -> dict[str, Any] | None:
    """The best trial's number, values (decoded) and score, or None when no trial completed."""
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not done:
        return None
    best = study.best_trial
    return {"number": best.number, "values": decode(spec, best.params), "score": float(best.value),
            "trials": len(study.trials), "complete": len(done),
            "pruned": len(study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))),
            "failed": len(study.get_trials(deepcopy=False, states=(TrialState.FAIL,)))}


def plot_study(study: Any, directory: Path) -> list[Path]:
    """Optuna's optimisation history and parameter importances as PNGs in ``directory`` (those it can draw)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ov

    made = []
    for name, plot in (("optimization_history", ov.plot_optimization_history),
                       ("param_importances", ov.plot_param_importances)):
        try:
            axes = plot(study)
        except (ValueError, RuntimeError, ZeroDivisionError):  # importances need 2+ completed trials that differ
            continue
        figure = axes.figure if hasattr(axes, "figure") else axes[0].figure
        figure.set_size_inches(8, 5)
        figure.tight_layout()
        path = directory / f"{name}.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        made.append(path)
    return made


def log_best(mlflow: Any, parent: str, summary: dict[str, Any], best_config_yaml: str, study: Any,
             best_run: str | None) -> None:
    """Tag the parent run with the best trial and log ``best/best.yaml`` and Optuna's plots on it."""
    from gcpi.platform.ledger import tracking

    tags = {tagname.BEST_SCORE: repr(summary["score"]), tagname.BEST_TRIAL: str(summary["number"]),
            tagname.BEST_VALUES: json.dumps(summary["values"]), tagname.STUDY_TRIALS: str(summary["trials"])}
    tags.update({tagname.best(k): json.dumps(v) for k, v in summary["values"].items()})
    if best_run:
        tags[tagname.BEST_RUN_ID] = best_run
    tracking.set_tags(mlflow, parent, tags)
    with tempfile.TemporaryDirectory(prefix="gcpi-best-") as tmp:
        (Path(tmp) / "best.yaml").write_text(best_config_yaml)
        for path in [Path(tmp) / "best.yaml", *plot_study(study, Path(tmp))]:
            mlflow.log_artifact(parent, str(path), "best")
