"""Chained pipelines: ``explore -> represent -> goal`` as one sweep, each seed's chain run in order.

A pipeline sweep lists its stages (``pipeline: [explore, represent]``, each a registered phase, used
once) and configures each under ``stages:`` like a small sweep of its own: ``experiment`` (inline or a
file), ``search``, ``num_samples``, ``search_seed``, ``resources`` and ``inputs``. It expands to one trial
per stage of every *chain*: a seed and one variant of each stage's search, so a stage searched over
three values runs three times on each upstream trial, and the stages before it run once.

A stage's inputs are the keys its phase declares (``Phase.inputs``: dotted key -> the artifact it
wants, e.g. ``data.dataset -> dataset``). Each is, by default, the artifact of the nearest upstream
stage whose phase produces it (``Phase.outputs``), or named in ``inputs``:

- a stage of the same chain: ``data.dataset: explore``;
- a run: ``data.dataset: {run: <run id>}``;
- another sweep's trials: ``data.dataset: {sweep: NAME, select: same-seed | best, metric: KEY, mode: max | min}``
  (``same-seed``: the finished trial of that sweep with this chain's seed; ``best``: the finished trial
  with the best ``metric``).

The driver fills a stage's input keys with ``run:<upstream run id>/<artifact>`` when the upstream
trial has finished (``gcpi.platform.execution.chains.ChainSearcher``), so the phase reads it like any reference.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictInt,
    ValidationError,
    field_validator,
    model_validator,
)

from gcpi._fields import ConfigKeyError
from gcpi.phases import PHASES
from gcpi.platform.config.expansion import (
    check_required,
    check_searched_keys_read,
    expand_trials,
    variant_label,
)
from gcpi.platform.config.models import (
    MAX_TRIALS,
    MAX_VALUES,
    NAME_PATTERN,
    FiniteFloat,
    Resources,
    RunConfig,
    Search,
    Seed,
    SweepConfig,
    path_or_mapping,
    search_key_problem,
    searchable,
    sweep_name,
    unique_seeds,
    validate_experiment,
)
from gcpi.platform.config.references import check_references
from gcpi.platform.config.yaml_source import (
    ConfigError,
    Source,
    apply_overrides,
    error_loc,
    error_message,
    read,
    set_path,
    validate,
)

RUN_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,255}$"


class RunInput(BaseModel):
    """An input taken from one run's artifact."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    run: str = Field(pattern=RUN_ID_PATTERN, description="the MLflow run id whose artifact is used")


class SweepInput(BaseModel):
    """An input taken from a finished trial of another sweep."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    sweep: str = Field(pattern=NAME_PATTERN, max_length=200, description="the sweep's name")
    select: Literal["same-seed", "best"] = Field("same-seed", description="which of its finished trials")
    metric: str | None = Field(None, max_length=250, description="the metric `best` ranks by")
    mode: Literal["max", "min"] = Field("max", description="whether `best` is the largest or the smallest")

    @model_validator(mode="after")
    def _metric_for_best(self) -> SweepInput:
        if self.select == "best" and not self.metric:
            raise ConfigKeyError(("metric",), "select: best needs the metric it ranks by")
        return self


Input = str | RunInput | SweepInput
"""A stage name of the same chain, ``{run: ID}`` or ``{sweep: NAME, select: ..., metric: ...}``."""


class StageConfig(BaseModel):
    """One stage of a pipeline: what a sweep file holds for one experiment, plus its inputs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    experiment: str | dict[str, Any] = Field(
        default_factory=dict, description="the stage's experiment: a path relative to the sweep file, or a mapping")
    search: dict[str, Search] = Field(default_factory=dict, description="dotted experiment key -> dimension")
    num_samples: StrictInt = Field(1, ge=1, le=MAX_VALUES, description="random draws of the non-grid dimensions")
    search_seed: Seed = Field(0, description="seeds the random draws")
    resources: Resources = Field(default_factory=Resources, description="per trial of this stage")
    inputs: dict[str, Any] = Field(default_factory=dict, description="input key -> stage | {run} | {sweep}")

    _path_or_mapping = field_validator("experiment", mode="before")(lambda value: path_or_mapping(value))
    _searchable = field_validator("search")(lambda search: searchable(search))

    @field_validator("inputs")
    @classmethod
    def _inputs(cls, inputs: dict[str, Any]) -> dict[str, Input]:
        """Each input as its form, told apart by its keys (an error names the input's own key)."""
        parsed: dict[str, Input] = {}
        for key, value in inputs.items():
            if isinstance(value, str) and value:
                parsed[key] = value
                continue
            if not isinstance(value, dict):
                raise ConfigKeyError((key,), "expected a stage name, {run: ID} or {sweep: NAME, select: ...}")
            form = RunInput if "run" in value else SweepInput
            try:
                parsed[key] = form.model_validate(value)
            except ValidationError as exc:
                err = exc.errors()[0]
                loc = error_loc(err)
                raise ConfigKeyError((key, *loc), error_message(err, form, loc)) from None
        return parsed


class PipelineConfig(BaseModel):
    """A pipeline sweep file: seeds, the chain of stages and each stage's experiment."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN, max_length=200, description="sweep name: the MLflow experiment and Tune dir")
    seeds: list[Seed] = Field(default_factory=lambda: [0], min_length=1, max_length=MAX_VALUES,
                              description="one chain per seed (and per variant of the searched stages)")
    pipeline: list[str] = Field(min_length=1, max_length=16, description="the stages in order, each a phase")
    stages: dict[str, StageConfig] = Field(default_factory=dict, description="stage -> its experiment and search")
    max_concurrent: StrictInt = Field(0, ge=0, le=MAX_TRIALS, description="trials at once; 0 = as resources allow")
    max_failures: StrictInt = Field(2, ge=0, le=1000, description="retries of a failed stage from its checkpoint")
    stop: dict[str, FiniteFloat] = Field(default_factory=dict, description="Tune stop criteria: metric -> bound")

    _stages: list[SweepConfig] = PrivateAttr(default_factory=list)
    _wiring: list[dict[str, Input]] = PrivateAttr(default_factory=list)
    _source: Source | None = PrivateAttr(None)

    _name = field_validator("name")(lambda name: sweep_name(name))
    _unique_seeds = field_validator("seeds")(lambda seeds: unique_seeds(seeds))

    @field_validator("pipeline")
    @classmethod
    def _registered(cls, stages: list[str]) -> list[str]:
        for i, stage in enumerate(stages):
            if stage not in PHASES:
                raise ConfigKeyError((i,), f"unknown phase {stage!r} (expected one of: {', '.join(PHASES)})")
            if stage in stages[:i]:
                raise ConfigKeyError((i,), f"stage {stage!r} is listed twice")
        return stages

    @model_validator(mode="after")
    def _configured_stages(self) -> PipelineConfig:
        for stage in self.stages:
            if stage not in self.pipeline:
                raise ConfigKeyError(("stages", stage), f"{stage!r} is not a stage of pipeline {self.pipeline}")
        return self

    @property
    def stage_sweeps(self) -> list[SweepConfig]:
        """Each stage as a resolved sweep of its own (``load_pipeline`` resolves them)."""
        if len(self._stages) != len(self.pipeline):
            raise ValueError("the pipeline is unresolved; load it with load_pipeline")
        return self._stages

    @property
    def wiring(self) -> list[dict[str, Input]]:
        """Per stage: input key -> the stage name, run or sweep it comes from."""
        return self._wiring

    @property
    def source(self) -> str:
        return self._source.file if self._source else "<pipeline>"

    def resolved(self, source: Source, stages: list[SweepConfig], wiring: list[dict[str, Input]]) -> Self:
        """A copy of this validated pipeline with its stages resolved (each a sweep of its own, and where each
        stage's inputs come from) and the ``source`` its errors point into: what ``load_pipeline`` returns."""
        copy = self.model_copy()
        copy._source, copy._stages, copy._wiring = source, list(stages), list(wiring)
        return copy

    def error(self, loc: tuple, message: str) -> ConfigError:
        """A ConfigError at ``loc`` of the pipeline file."""
        return (self._source or Source("<pipeline>", {})).error(loc, message)


# -- loading ----------------------------------------------------------------------------------------


def load_pipeline(data: dict[str, Any], lines: dict, file: str,
                  parsed: Sequence[tuple[str, tuple[str, ...], Any]]) -> PipelineConfig:
    """The pipeline sweep ``data`` (read from ``file``) with overrides ``parsed``, every trial validated.

    An override ``stages.<s>.experiment.<key>=...`` reaches into a stage experiment given as a file; one of
    ``stages.<s>.inputs.<dotted key>`` or ``stages.<s>.search.<dotted key>`` sets that one dotted key."""
    parsed = [(text, _dotted_key_path(path), value) for text, path, value in parsed]
    into_files = [(t, p, v) for t, p, v in parsed if _into_stage_file(data, p)]
    src = Source(file, lines, overrides=apply_overrides(data, [o for o in parsed if o not in into_files]))
    pipeline = validate(PipelineConfig, data, src).resolved(src, [], [])
    stages: list[SweepConfig] = []
    wirings: list[dict[str, Input]] = []
    for k, stage in enumerate(pipeline.pipeline):
        spec = pipeline.stages.get(stage, StageConfig())
        inner = [(t, p[3:], v) for t, p, v in into_files if p[1] == stage]
        experiment, exp_src = _stage_experiment(spec, stage, src, file, lines, inner)
        wiring = _wire(pipeline, k, spec, experiment)
        _check_search(experiment, spec, src, stage)
        sweep = SweepConfig(name=f"{pipeline.name}.{stage}", experiment=experiment.model_dump(mode="json"),
                            seeds=pipeline.seeds, search=spec.search, num_samples=spec.num_samples,
                            search_seed=spec.search_seed, resources=spec.resources)
        own = {path[2:]: text for path, text in src.overrides.items() if path[:2] == ("stages", stage)}
        stage_src = Source(file, lines, prefix=("stages", stage), overrides=own)  # override paths: relative
        sweep = sweep.resolved(experiment, exp_src.file, stage_src)
        # nothing runs on a bad config: every trial of every stage must validate, and have the keys its
        # values require (a wired input counts as given)
        searched = [*wiring, *spec.search]  # a wired key is empty here; a searched one is wrong at its search entry
        trials = expand_trials(sweep)
        check_searched_keys_read([t.config for t in trials], list(spec.search), stage_src)
        for trial in trials:
            check_required(trial.config, exp_src, searched=list(wiring))
            check_references(trial.config, exp_src, searched, search=(stage_src, ("search",)))
        stages.append(sweep)
        wirings.append(wiring)
    pipeline = pipeline.resolved(src, stages, wirings)
    if (count := len(expand_pipeline(pipeline))) > MAX_TRIALS:
        raise src.error(("pipeline",), f"the pipeline expands to {count} trials, more than {MAX_TRIALS}")
    return pipeline


def _dotted_key_path(path: tuple[str, ...]) -> tuple[str, ...]:
    """An override's path with a stage's input or search key joined back into the one dotted key it is
    (``stages.represent.inputs.data.dataset`` -> ``("stages", "represent", "inputs", "data.dataset")``)."""
    if len(path) > 4 and path[0] == "stages" and path[2] in ("inputs", "search"):
        return (*path[:3], ".".join(path[3:]))
    return path


def _into_stage_file(data: dict[str, Any], path: tuple[str, ...]) -> bool:
    """Whether an override path addresses the keys of a stage experiment given as a file."""
    if len(path) < 4 or path[0] != "stages" or path[2] != "experiment":
        return False
    stage = (data.get("stages") or {}).get(path[1])
    return isinstance(stage, dict) and isinstance(stage.get("experiment"), str)


def _stage_experiment(spec: StageConfig, stage: str, src: Source, file: str, lines: dict,
                      inner: list) -> tuple[RunConfig, Source]:
    """The stage's experiment (its phase is the stage's), validated, with the source its errors name."""
    where = ("stages", stage, "experiment")
    if isinstance(spec.experiment, dict):
        exp_data, exp_src = copy.deepcopy(spec.experiment), Source(file, lines, prefix=where, overrides={
            p[3:]: t for p, t in src.overrides.items() if p[:3] == where})
    else:
        target = Path(file).parent / spec.experiment
        if not target.is_file():
            raise src.error(where, f"missing reference: no such file {os.path.normpath(target)}")
        exp_data, exp_lines, exp_file = read(target, os.path.normpath(target))
        if not isinstance(exp_data, dict):
            raise src.error(where, f"missing reference: {exp_file} is not a mapping of keys")
        exp_src = Source(exp_file, exp_lines)
        exp_src.overrides = apply_overrides(exp_data, inner)
    phase = exp_data.setdefault("phase", stage)
    if phase != stage:
        raise exp_src.error(("phase",), f"the experiment of stage {stage!r} is of phase {phase!r}")
    return validate_experiment(exp_data, exp_src), exp_src


def _wire(pipeline: PipelineConfig, k: int, spec: StageConfig, experiment: RunConfig) -> dict[str, Input]:
    """Input key -> where it comes from, for stage ``k``: the keys named in ``inputs``, and every other
    input key left empty that an upstream stage's phase produces (the nearest such stage)."""
    stage = pipeline.pipeline[k]
    declared = PHASES[stage].inputs
    wiring: dict[str, Input] = {}
    for key, source in spec.inputs.items():
        if key not in declared:
            raise pipeline.error(("stages", stage, "inputs", key), f"not an input of phase {stage!r} "
                                 f"(its inputs: {', '.join(declared) or 'none'})")
        if isinstance(source, str):
            upstream = pipeline.pipeline[:k]
            if source not in upstream:
                raise pipeline.error(("stages", stage, "inputs", key),
                                     f"{source!r} is not a stage before {stage!r} (those are: {', '.join(upstream) or 'none'})")
            if declared[key] not in PHASES[source].outputs:
                raise pipeline.error(("stages", stage, "inputs", key),
                                     f"stage {source!r} leaves no {declared[key]!r} (it leaves: "
                                     f"{', '.join(PHASES[source].outputs) or 'nothing'})")
        wiring[key] = source
    for key, artifact in declared.items():
        if key in wiring or _value(experiment, key):
            continue
        producer = next((s for s in reversed(pipeline.pipeline[:k]) if artifact in PHASES[s].outputs), None)
        if producer is not None:
            wiring[key] = producer
    return wiring


def _value(config: RunConfig, key: str) -> Any:
    at: Any = config
    for part in key.split("."):
        at = getattr(at, part)
    return at


def _check_search(experiment: RunConfig, spec: StageConfig, src: Source, stage: str) -> None:
    """Every key a stage searches is a config key of its phase."""
    for key in spec.search:
        if problem := search_key_problem(key, type(experiment)):
            raise src.error(("stages", stage, "search", key), problem)


# -- expansion --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StageTrial:
    """One trial of a pipeline: a stage of one chain, its upstream trial and where its inputs come from."""

    index: int
    stage: str
    seed: int
    variant: dict[str, Any]
    chain: str  # e.g. "s0" or "s0 represent.method=simclr": what the chain's trials share
    parent: int | None  # the trial of the stage before, in the same chain
    config: RunConfig
    inputs: dict[str, dict[str, Any]]  # key -> {"trial": index, "artifact": name} | {"external": Input}
    resources: Resources


def expand_pipeline(pipeline: PipelineConfig) -> list[StageTrial]:
    """Every trial, stage by stage; within a stage, in the order of its upstream trials, then variants.

    A stage's variants and seeds are those of its own expansion (``expand_trials``): a chain continues
    with each variant of the stage for the chain's seed."""
    trials: list[StageTrial] = []
    previous: list[StageTrial] = []
    for k, (stage, sweep) in enumerate(zip(pipeline.pipeline, pipeline.stage_sweeps, strict=True)):
        specs = expand_trials(sweep)
        ups: list[StageTrial | None] = previous if k else [None]
        current = []
        for up in ups:
            for spec in specs:
                if up is not None and spec.seed != up.seed:
                    continue
                label = f"{stage}:{variant_label(spec.variant)}" if spec.variant else ""
                chain = up.chain if up is not None else f"s{spec.seed}"
                chain = f"{chain} {label}" if label else chain
                index = len(trials)
                inputs = {key: _input(source, up, trials, PHASES[stage].inputs[key], pipeline)
                          for key, source in pipeline.wiring[k].items()}
                config = spec.config.model_copy(update={"name": f"{pipeline.name}-{index:03d}"})
                trial = StageTrial(index, stage, spec.seed, spec.variant, chain, None if up is None else up.index,
                                   config, inputs, sweep.resources)
                trials.append(trial)
                current.append(trial)
        previous = current
    return trials


def _input(source: Input, up: StageTrial | None, trials: list[StageTrial], artifact: str,
           pipeline: PipelineConfig) -> dict[str, Any]:
    """Where one input of a trial comes from: the upstream trial of stage ``source`` in this chain, or outside."""
    if not isinstance(source, str):
        return {"external": source.model_dump(), "artifact": artifact}
    at = up
    while at is not None and at.stage != source:
        at = trials[at.parent] if at.parent is not None else None
    if at is None:  # _wire checked that the stage is upstream
        raise AssertionError(f"no trial of stage {source!r} upstream in {pipeline.name}")
    return {"trial": at.index, "artifact": artifact}


def with_values(config: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A copy of a trial's config (as a dict) with dotted keys set: its inputs' references, searched values."""
    data = copy.deepcopy(config)
    for key, value in values.items():
        set_path(data, key.split("."), copy.deepcopy(value))
    return data
