"""Experiment and sweep files: YAML (safe_load) into typed pydantic models, ``--set`` overrides, errors
that name the file, the line and the key (DESIGN.md, platform conventions).

Each section mirrors a frozen dataclass next to the code it configures (``section_model``): names, types,
defaults, bounds and docs come from there, once. ``load_run`` reads an experiment file into a ``RunConfig``;
``load_sweep`` reads a sweep file into a ``SweepConfig`` and ``expand_trials`` lists its trials.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import os
import typing
from collections.abc import Collection, Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictInt,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails, to_jsonable_python

from gcpi.algorithms.intrinsic.e3b import E3BConfig
from gcpi.algorithms.intrinsic.noveld import NovelDConfig
from gcpi.algorithms.intrinsic.rnd import RNDConfig
from gcpi.algorithms.tqc import TQCConfig
from gcpi.envs import EnvConfig, free_cell_centres
from gcpi.phases.baseline import BaselineConfig
from gcpi.phases.evaluation import EvaluationConfig
from gcpi.phases.explore import ExploreConfig
from gcpi.phases.online import OnlineConfig

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
PHASE_SECTIONS = {"baseline": "baseline", "explore": "explore"}  # each phase -> the RunConfig section that configures it
Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)


class ConfigError(Exception):
    """A bad config, located: ``str(err)`` is one line, ``file:line: key: message``."""

    def __init__(self, file: str, line: int | None, key: str, message: str) -> None:
        super().__init__(file, line, key, message)
        self.file, self.line, self.key, self.message = file, line, key, " ".join(message.split())

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


class _FieldError(ValueError):
    """A validator's error about a key below the validated value (``loc`` relative to it)."""

    def __init__(self, loc: Loc, message: str) -> None:
        super().__init__(message)
        self.loc = loc


# -- sections from dataclasses --------------------------------------------------------------------


class Section(BaseModel):
    """A config section: the pydantic mirror of a frozen dataclass (built by ``section_model``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    dataclass: ClassVar[type]

    def to_dataclass(self, **changes: Any) -> Any:
        """The dataclass instance (its ``__post_init__`` checks run); ``changes`` set fields left out."""
        return self.dataclass(**{name: getattr(self, name) for name in type(self).model_fields} | changes)

    @model_validator(mode="after")
    def _cross_field(self) -> Section:
        self.to_dataclass()  # the dataclass' own checks; a ValueError lands on this section
        return self


def section_model(dc: type, exclude: Collection[str] = ()) -> type[Section]:
    """A ``Section`` model with the dataclass' fields (less ``exclude``): types, defaults, docs, bounds."""
    hints = typing.get_type_hints(dc)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(dc):
        if f.name in exclude:
            continue
        kwargs = {k: f.metadata[k] for k in ("ge", "gt", "le", "lt") if k in f.metadata}
        if f.default is not dataclasses.MISSING:
            kwargs["default"] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            kwargs["default_factory"] = f.default_factory
        if hints[f.name] in (int, bool):
            kwargs["strict"] = True  # no "3" -> 3, true -> 1 or 3.0 -> 3
        fields[f.name] = (hints[f.name], Field(description=f.metadata.get("doc"), **kwargs))
    name = dc.__name__.removesuffix("Config") + "Section"
    model = create_model(name, __base__=Section, __module__=__name__, __doc__=_first_line(dc), **fields)
    model.dataclass = dc
    return model


def _first_line(obj: Any) -> str:
    lines = (obj.__doc__ or "").strip().splitlines()
    return lines[0] if lines else ""


EnvSection = section_model(EnvConfig)
TQCSection = section_model(TQCConfig)
OnlineSection = section_model(OnlineConfig, exclude={"eval_every"})  # cadence: evaluation.every
EvaluationSection = section_model(EvaluationConfig)
BaselineSection = section_model(BaselineConfig)
ExploreSection = section_model(ExploreConfig)
RNDSection = section_model(RNDConfig)
NovelDSection = section_model(NovelDConfig)
E3BSection = section_model(E3BConfig)


# -- the experiment -------------------------------------------------------------------------------


class RunConfig(BaseModel):
    """One experiment, what ``gcpi run FILE`` runs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("run", pattern=NAME_PATTERN, description="run name (letters, digits, _ . -)")
    phase: Literal["baseline", "explore"] = Field(
        "baseline", description="the phase to run; its section configures it")
    seed: StrictInt = Field(0, ge=0, description="seed of the run (networks, envs, replay)")
    env: EnvSection = Field(default_factory=EnvSection, description=_first_line(EnvConfig))
    tqc: TQCSection = Field(default_factory=TQCSection, description=_first_line(TQCConfig))
    train: OnlineSection = Field(default_factory=OnlineSection, description=_first_line(OnlineConfig))
    evaluation: EvaluationSection = Field(
        default_factory=EvaluationSection, description=_first_line(EvaluationConfig))
    baseline: BaselineSection = Field(
        default_factory=BaselineSection, description=_first_line(BaselineConfig))
    explore: ExploreSection = Field(default_factory=ExploreSection, description=_first_line(ExploreConfig))
    rnd: RNDSection = Field(default_factory=RNDSection, description=_first_line(RNDConfig))
    noveld: NovelDSection = Field(default_factory=NovelDSection, description=_first_line(NovelDConfig))
    e3b: E3BSection = Field(default_factory=E3BSection, description=_first_line(E3BConfig))

    @model_validator(mode="after")
    def _goal_is_a_free_cell(self) -> RunConfig:
        if self.phase == "baseline" and self.baseline.goals == "eval_goal":
            centres = free_cell_centres(self.env.maze)
            if not np.isclose(centres, self.baseline.goal).all(axis=1).any():
                listed = " ".join(f"({x:g},{y:g})" for x, y in centres)
                raise _FieldError(("baseline", "goal"),
                                  f"not an evaluation goal of {self.env.maze}; expected one of {listed}")
        return self

    def env_config(self) -> EnvConfig:
        return self.env.to_dataclass()

    def tqc_config(self) -> TQCConfig:
        return self.tqc.to_dataclass()

    def online_config(self) -> OnlineConfig:
        """The loop's config, evaluating every ``evaluation.every`` env steps."""
        return self.train.to_dataclass(eval_every=self.evaluation.every)

    def evaluation_config(self) -> EvaluationConfig:
        return self.evaluation.to_dataclass()

    def baseline_config(self) -> BaselineConfig:
        return self.baseline.to_dataclass()

    def explore_config(self) -> ExploreConfig:
        return self.explore.to_dataclass()

    def rnd_config(self) -> RNDConfig:
        return self.rnd.to_dataclass()

    def noveld_config(self) -> NovelDConfig:
        return self.noveld.to_dataclass()

    def e3b_config(self) -> E3BConfig:
        return self.e3b.to_dataclass()

    def phase_config(self) -> Any:
        """The dataclass of the section that configures ``phase``."""
        return getattr(self, PHASE_SECTIONS[self.phase]).to_dataclass()


# -- the sweep ------------------------------------------------------------------------------------

_RANGES = ("uniform", "loguniform", "randint")


class Search(BaseModel):
    """One search dimension: exactly one of its forms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    grid: list[Any] | None = Field(None, min_length=1, description="every value, crossed with other grids")
    choice: list[Any] | None = Field(None, min_length=1, description="a uniform random choice")
    uniform: tuple[float, float] | None = Field(None, description="uniform in [lo, hi)")
    loguniform: tuple[float, float] | None = Field(None, description="log-uniform in [lo, hi), lo > 0")
    randint: tuple[StrictInt, StrictInt] | None = Field(None, description="an integer in [lo, hi]")

    @model_validator(mode="after")
    def _one_form(self) -> Search:
        given = [name for name in type(self).model_fields if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of: {', '.join(type(self).model_fields)}")
        if self.form in _RANGES:
            lo, hi = getattr(self, self.form)
            if not lo < hi:
                raise _FieldError((self.form,), f"need lo < hi, got [{lo}, {hi}]")
            if self.form == "loguniform" and lo <= 0:
                raise _FieldError((self.form,), f"need lo > 0, got {lo}")
        return self

    @property
    def form(self) -> str:
        return next(name for name in type(self).model_fields if getattr(self, name) is not None)

    def draw(self, rng: np.random.Generator) -> Any:
        """A random value (not for grids)."""
        if self.choice is not None:
            return copy.deepcopy(self.choice[int(rng.integers(len(self.choice)))])
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.loguniform is not None:
            return float(np.exp(rng.uniform(*np.log(self.loguniform))))
        if self.randint is not None:
            return int(rng.integers(*self.randint, endpoint=True))
        raise ValueError("grid dimensions are enumerated, not drawn")


class Resources(BaseModel):
    """What each trial reserves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cpu: float = Field(1.0, gt=0, description="CPU cores per trial")
    gpu: float = Field(0.0, ge=0, description="GPUs per trial; fractions share a GPU")


class SweepConfig(BaseModel):
    """A sweep file, what ``gcpi sweep FILE`` runs: an experiment, seeds and search dimensions."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN, description="sweep name: the MLflow experiment and Tune dir")
    experiment: str | dict[str, Any] = Field(
        description="the experiment: a path relative to the sweep file, or an inline mapping")
    seeds: list[typing.Annotated[StrictInt, Field(ge=0)]] = Field(
        default_factory=lambda: [0], min_length=1, description="seeds of every variant")
    search: dict[str, Search] = Field(default_factory=dict, description="dotted experiment key -> dimension")
    num_samples: StrictInt = Field(1, ge=1, description="random draws of the non-grid dimensions")
    search_seed: StrictInt = Field(0, ge=0, description="seeds the random draws")
    resources: Resources = Field(default_factory=Resources, description="per trial")
    max_concurrent: StrictInt = Field(0, ge=0, description="trials at once; 0 = as many as resources allow")
    max_failures: StrictInt = Field(2, ge=0, description="retries of a failed trial")
    stop: dict[str, float] = Field(default_factory=dict, description="Tune stop criteria: metric -> bound")

    _experiment_config: RunConfig | None = PrivateAttr(None)
    _experiment_file: str = PrivateAttr("")
    _source: _Source | None = PrivateAttr(None)

    @field_validator("experiment", mode="before")
    @classmethod
    def _path_or_mapping(cls, value: Any) -> Any:
        if not isinstance(value, (str, dict)):
            # pydantic turns ValueError (not TypeError) into a validation error
            raise ValueError("expected a path to an experiment file or an inline mapping")  # noqa: TRY004
        return value

    @field_validator("seeds")
    @classmethod
    def _unique(cls, seeds: list[int]) -> list[int]:
        for i, seed in enumerate(seeds):
            if seed in seeds[:i]:
                raise _FieldError((i,), f"duplicate seed {seed}")
        return seeds

    @field_validator("search")
    @classmethod
    def _known_keys(cls, search: dict[str, Search]) -> dict[str, Search]:
        for key in search:
            if problem := _search_key_problem(key):
                raise _FieldError((key,), problem)
        return search

    @property
    def experiment_config(self) -> RunConfig:
        """The validated experiment (``load_sweep`` resolves it)."""
        if self._experiment_config is None:
            raise ValueError("the experiment is unresolved; load sweeps with load_sweep")
        return self._experiment_config

    @property
    def experiment_file(self) -> str:
        """The file the experiment came from (the sweep file when inline)."""
        return self._experiment_file

    @property
    def source(self) -> str:
        """The sweep file."""
        return self._source.file if self._source else "<sweep>"


def _search_key_problem(key: str) -> str | None:
    """Why ``key`` is not a searchable dotted key of RunConfig (None when it is)."""
    parts = key.split(".")
    if parts[0] == "seed":
        return "seeds go in `seeds`, not in `search`"
    if parts[0] in ("name", "phase"):
        return f"{parts[0]} cannot be searched"
    model: Any = RunConfig
    for i, part in enumerate(parts):
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return f"not a config key: {'.'.join(parts[:i])} has no sub-keys"
        if part not in model.model_fields:
            return f"not a config key: {part!r} is not one of: {', '.join(model.model_fields)}"
        model = model.model_fields[part].annotation
    return None


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """One trial of a sweep: its index, seed, chosen search values and full config."""

    index: int
    seed: int
    variant: dict[str, Any]
    config: RunConfig


def variant_label(variant: dict[str, Any]) -> str:
    """``baseline.reward=xy, tqc.batch_size=256`` (``default`` when nothing is searched)."""
    text = (f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in variant.items())
    return ", ".join(text) or "default"


def _variants(sweep: SweepConfig) -> list[dict[str, Any]]:
    """Grid points in file order, each with ``num_samples`` draws of the random dimensions."""
    grid = {k: s.grid for k, s in sweep.search.items() if s.grid is not None}
    drawn = {k: s for k, s in sweep.search.items() if s.grid is None}
    rng = np.random.default_rng(sweep.search_seed)
    variants = []
    for point in itertools.product(*grid.values()):
        for _ in range(sweep.num_samples if drawn else 1):
            chosen = dict(zip(grid, point, strict=True)) | {k: s.draw(rng) for k, s in drawn.items()}
            variants.append({k: chosen[k] for k in sweep.search})
    return variants


def expand_trials(sweep: SweepConfig) -> list[TrialSpec]:
    """Every trial, seeds innermost; each config is validated (errors at the search key's line)."""
    base = sweep.experiment_config.model_dump(mode="json")
    trials: list[TrialSpec] = []
    for variant in _variants(sweep):
        for seed in sweep.seeds:
            index = len(trials)
            data = copy.deepcopy(base)
            for key, value in variant.items():
                _set(data, tuple(key.split(".")), copy.deepcopy(value))
            data.update(seed=seed, name=f"{sweep.name}-{index:03d}")
            trials.append(TrialSpec(index, seed, dict(variant), _trial_config(sweep, data, variant)))
    return trials


def _trial_config(sweep: SweepConfig, data: dict[str, Any], variant: dict[str, Any]) -> RunConfig:
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = _loc(err)
        src = sweep._source or _Source("<sweep>", {})
        message = _message(err, RunConfig, loc)
        paths = {key: tuple(key.split(".")) for key in variant}
        # the searched value holding the error, else one below the failing section
        inside = [k for k, p in paths.items() if loc[: len(p)] == p]
        inside = inside or [k for k, p in paths.items() if _overlap(p, loc)]
        if inside:
            raise src.error(("search", max(inside, key=lambda k: len(paths[k]))), message) from None
        where, label = ".".join(map(str, loc)), variant_label(variant)  # a cross-field error of the variant
        message = f"{where}: {message} (variant {label})"
        raise dataclasses.replace(src, overrides={}).error(("search",), message) from None


# -- YAML, locations and errors -------------------------------------------------------------------


@dataclasses.dataclass
class _Source:
    """Where a model's data came from: the file, each key's line, and the ``--set`` overrides."""

    file: str
    lines: dict[Loc, int]
    prefix: Loc = ()  # the data's path inside the file (an inline experiment: ("experiment",))
    overrides: dict[Loc, str] = dataclasses.field(default_factory=dict)

    def error(self, loc: Loc, message: str) -> ConfigError:
        """A ConfigError at ``loc`` (relative to the data): at its override, else its nearest line."""
        for path, text in sorted(self.overrides.items(), key=lambda item: -len(item[0])):
            if _overlap(path, loc):
                return ConfigError("--set", None, text, message)
        full = self.prefix + loc
        line = next((self.lines[full[:n]] for n in range(len(full), -1, -1) if full[:n] in self.lines), None)
        return ConfigError(self.file, line, ".".join(map(str, full)), message)


def _overlap(a: Loc, b: Loc) -> bool:
    """Whether one non-empty path lies inside the other."""
    n = min(len(a), len(b))
    return n > 0 and a[:n] == b[:n]


def _read(path: str | os.PathLike[str], display: str | None = None) -> tuple[Any, dict[Loc, int], str]:
    """(data, key lines, file name) of a YAML file; an empty file is ``{}``."""
    file = display or str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(file, None, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(file, None, "", getattr(exc, "strerror", None) or str(exc)) from None
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark else None
        raise ConfigError(file, line, "", f"YAML syntax error: {problem}") from None
    lines: dict[Loc, int] = {(): 1}
    _record_lines(node, (), lines, file)
    return ({} if data is None else data), lines, file


def _read_mapping(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[Loc, int], str]:
    """``_read``, requiring a mapping at the top level."""
    data, lines, file = _read(path)
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise ConfigError(file, 1, "", f"expected a mapping of keys at the top level, not {kind}")
    return data, lines, file


def _record_lines(node: yaml.Node | None, path: Loc, lines: dict[Loc, int], file: str) -> None:
    """Record the 1-based start line of every mapping key and list item below ``node``."""
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode):
                here = (*path, key.value)
                line = key.start_mark.line + 1
                if here in lines:
                    raise ConfigError(file, line, ".".join(map(str, here)), "duplicate key")
                lines[here] = line
                _record_lines(value, here, lines, file)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[(*path, i)] = item.start_mark.line + 1
            _record_lines(item, (*path, i), lines, file)


def _loc(err: ErrorDetails) -> Loc:
    """The error's path, extended by a ``_FieldError``'s own."""
    error = err.get("ctx", {}).get("error")
    return tuple(err["loc"]) + (error.loc if isinstance(error, _FieldError) else ())


def _model_at(model: Any, path: Loc) -> type[BaseModel] | None:
    """The model class at ``path`` below ``model`` (through fields and dict values), if any."""
    for part in path:
        if isinstance(model, type) and issubclass(model, BaseModel) and part in model.model_fields:
            model = model.model_fields[part].annotation
        elif typing.get_origin(model) is dict:
            model = typing.get_args(model)[1]
        else:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _message(err: ErrorDetails, model: type[BaseModel], loc: Loc) -> str:
    """A concise message for one pydantic error."""
    if err["type"] == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        return f"unknown key (expected one of: {', '.join(parent.model_fields) if parent else ''})"
    if err["type"] == "missing":
        return "required key missing"
    error = err.get("ctx", {}).get("error")
    if isinstance(error, Exception):
        return str(error)
    value = err.get("input")
    got = f" (got {value!r})" if value is None or isinstance(value, (str, int, float)) else ""
    return err["msg"] + got


def _validate(model: type[M], data: Any, src: _Source) -> M:
    """``model`` validated from ``data``; the first error raised as a located ConfigError."""
    if not isinstance(data, dict):
        raise src.error((), f"expected a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = _loc(err)
        raise src.error(loc, _message(err, model, loc)) from None


# -- overrides ------------------------------------------------------------------------------------


def _parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """``a.b=c`` -> (("a", "b"), safe_load("c"))."""
    key, sep, raw = text.partition("=")
    path = tuple(key.strip().split("."))
    if not sep or not all(path):
        raise ConfigError("--set", None, text, "expected KEY=VALUE, a dotted KEY, e.g. tqc.batch_size=256")
    try:
        return path, yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError("--set", None, text, f"bad value: {getattr(exc, 'problem', None) or exc}") from None


def _set(data: dict[str, Any], path: Sequence[str], value: Any) -> None:
    for part in path[:-1]:
        data = data.setdefault(part, {})
    data[path[-1]] = value


def _apply(data: dict[str, Any], overrides: Iterable[tuple[str, tuple[str, ...], Any]]) -> dict[Loc, str]:
    """Apply (text, path, value) overrides in order; returns path -> text of the ones in effect."""
    applied: dict[Loc, str] = {}
    for text, path, value in overrides:
        node: Any = data
        for i, part in enumerate(path[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("--set", None, text, f"{'.'.join(path[: i + 1])} is not a mapping")
        node[path[-1]] = value
        applied = {p: t for p, t in applied.items() if p[: len(path)] != path} | {path: text}
    return applied


# -- loading --------------------------------------------------------------------------------------


def load_run(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> RunConfig:
    """The experiment file at ``path`` with ``--set`` overrides applied, validated."""
    data, lines, file = _read_mapping(path)
    src = _Source(file, lines, overrides=_apply(data, [(t, *_parse_override(t)) for t in overrides]))
    return _validate(RunConfig, data, src)


def load_sweep(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> SweepConfig:
    """The sweep file at ``path``, its experiment resolved and every trial validated.

    Overrides address the sweep (``seeds=[0]``, ``search.tqc.gamma={uniform: [0.9, 0.99]}``); those under
    ``experiment.`` address the experiment (``experiment.train.total_steps=500``).
    """
    data, lines, file = _read_mapping(path)
    parsed = [(t, *_parse_override(t)) for t in overrides]
    inner = [(t, p[1:], v) for t, p, v in parsed if p[0] == "experiment" and len(p) > 1]
    outer = [(t, ("search", ".".join(p[1:])) if p[0] == "search" and len(p) > 2 else p, v)
             for t, p, v in parsed if not (p[0] == "experiment" and len(p) > 1)]
    src = _Source(file, lines, overrides=_apply(data, outer))
    sweep = _validate(SweepConfig, data, src)

    if isinstance(sweep.experiment, dict):
        exp_data, exp_src = copy.deepcopy(sweep.experiment), _Source(file, lines, prefix=("experiment",))
    else:
        target = Path(file).parent / sweep.experiment
        if not target.is_file():
            raise src.error(("experiment",), f"missing reference: no such file {os.path.normpath(target)}")
        exp_data, exp_lines, exp_file = _read(target, os.path.normpath(target))
        if not isinstance(exp_data, dict):
            raise src.error(("experiment",), f"missing reference: {exp_file} is not a mapping of keys")
        exp_src = _Source(exp_file, exp_lines)
    exp_src.overrides = _apply(exp_data, inner)
    sweep._experiment_config = _validate(RunConfig, exp_data, exp_src)
    sweep._experiment_file = exp_src.file
    sweep._source = src
    expand_trials(sweep)  # nothing runs on a bad config: every trial must validate
    return sweep


def from_dict(data: dict[str, Any], file: str = "<dict>") -> RunConfig:
    """A RunConfig from a plain dict (e.g. ``cfg.model_dump(mode="json")`` in a Ray worker)."""
    return _validate(RunConfig, data, _Source(file, {}))


# -- output ---------------------------------------------------------------------------------------


def flatten(model: BaseModel) -> dict[str, str]:
    """Dotted keys -> str values of the whole model (MLflow params): ``{"env.agent": "ant", ...}``."""
    flat: dict[str, str] = {}

    def walk(value: Any, prefix: str) -> None:
        if isinstance(value, dict) and value:
            for key, item in value.items():
                walk(item, f"{prefix}{key}.")
        else:
            flat[prefix[:-1]] = str(value)

    walk(model.model_dump(mode="json"), "")
    return flat


class _Dumper(yaml.SafeDumper):
    """Safe dumper writing lists in flow style (``hidden: [256, 256]``)."""


_Dumper.add_representer(
    list, lambda dumper, value: dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=True))


def _dump(data: Any) -> str:
    return yaml.dump(to_jsonable_python(data), Dumper=_Dumper, sort_keys=False, width=10**9)


def to_yaml(cfg: RunConfig) -> str:
    """The resolved config as YAML; ``load_run`` reads it back to an equal config."""
    return _dump(cfg.model_dump(mode="json"))


_BOUND_SIGNS = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}


def _comment(field: FieldInfo) -> str:
    notes = [f"{sign} {getattr(m, bound)}" for m in field.metadata
             for bound, sign in _BOUND_SIGNS.items() if hasattr(m, bound)]
    if typing.get_origin(field.annotation) is Literal:
        notes.append("one of: " + ", ".join(map(str, typing.get_args(field.annotation))))
    return f"  # {field.description}" + (f" ({'; '.join(notes)})" if notes else "")


def _line(key: str, field: FieldInfo) -> str:
    return _dump({key: field.get_default(call_default_factory=True)}).rstrip("\n") + _comment(field)


def defaults_yaml() -> str:
    """Every key of an experiment file with its default, each commented with its doc (valid YAML)."""
    out = ["# gcpi experiment: every key with its default; a file may give any subset."]
    for name, field in RunConfig.model_fields.items():
        section = _model_at(RunConfig, (name,))
        if section is None:
            out.append(_line(name, field))
            continue
        out.append(f"{name}:  # {field.description}")
        for key, sub in section.model_fields.items():
            out.append("  " + _line(key, sub))
    return "\n".join(out) + "\n"
