"""The config models: a section per config dataclass, an experiment model per phase, the sweep file.

Each section mirrors a frozen dataclass next to the code it configures (``section_model``): names,
types, defaults, bounds and docs come from there, once. Each phase's experiment model
(``experiment_model``) has ``name``, ``phase`` and ``seed`` and one section per field of the phase's
config dataclass (``gcpi.phases.PHASES``), so a run carries, validates and logs only its own sections.
``validate_experiment`` reads ``phase`` first, then validates the data against that phase's model.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Collection
from typing import Annotated, Any, ClassVar, Literal, Self

import numpy as np
from pydantic import (
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    StrictInt,
    create_model,
    field_validator,
    model_validator,
)

from gcpi._fields import MAX_SEED, ConfigKeyError
from gcpi.phases import DEFAULT_PHASE, PHASES
from gcpi.platform.config.yaml_source import Source, validate

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"

INT64 = 2**63 - 1
"""The bound of an int field that declares none: what numpy and JAX take without overflow."""

FiniteFloat = Annotated[float, Strict(), AllowInfNan(False)]
"""A float from a float or an int, never a bool, a string, NaN or infinity."""

Seed = Annotated[int, Strict(), Field(ge=0, le=MAX_SEED)]
"""A seed: an int in [0, MAX_SEED] (``jax.random.PRNGKey`` keeps 32 bits)."""


def strict_type(hint: Any, bounds: dict[str, Any]) -> Any:
    """``hint`` made strict: ints and bools only from ints and bools, finite floats only from numbers.

    ``bounds`` (``ge``, ``gt``, ``le``, ``lt``) apply to the number, to each element of a tuple, and to
    the number of an optional (``float | None``); an int without an upper bound gets ``le=INT64``.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return Annotated[bool, Strict()]
    if hint is int:
        return Annotated[int, Strict(), Field(**({"le": INT64} | bounds if not {"le", "lt"} & set(bounds)
                                                 else bounds))]
    if hint is float:
        return Annotated[FiniteFloat, Field(**bounds)]
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple[strict_type(args[0], bounds), ...]  # type: ignore[misc]
        return tuple[tuple(strict_type(arg, bounds) for arg in args)]  # type: ignore[misc]
    if origin in (typing.Union, types.UnionType):
        return typing.Union[tuple(strict_type(arg, bounds) for arg in args)]  # noqa: UP007
    return hint  # Literal, str, nested models: exact already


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
    return _section_model(dc, frozenset(exclude))


@functools.cache
def _section_model(dc: type, exclude: frozenset[str]) -> type[Section]:
    hints = typing.get_type_hints(dc)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(dc):
        if f.name in exclude:
            continue
        bounds = {k: f.metadata[k] for k in ("ge", "gt", "le", "lt") if k in f.metadata}
        kwargs: dict[str, Any] = {k: f.metadata[k] for k in ("max_length",) if k in f.metadata}
        if f.default is not dataclasses.MISSING:
            kwargs["default"] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            kwargs["default_factory"] = f.default_factory
        # strict numbers (no "3" -> 3, true -> 1 or 3.0 -> 3; no true -> 1.0 or "3e-4" -> 3e-4), finite floats
        fields[f.name] = (strict_type(hints[f.name], bounds), Field(description=f.metadata.get("doc"), **kwargs))
    name = dc.__name__.removesuffix("Config") + "Section"
    model = create_model(name, __base__=Section, __module__=__name__, __doc__=first_line(dc), **fields)
    model.dataclass = dc
    return model


def first_line(obj: Any) -> str:
    """The first line of ``obj``'s docstring ("" without one)."""
    lines = (obj.__doc__ or "").strip().splitlines()
    return lines[0] if lines else ""


# -- experiments ----------------------------------------------------------------------------------


class RunConfig(BaseModel):
    """One experiment, what ``gcpi run FILE`` runs: its name, phase and seed, and the phase's sections.

    Each phase's model (``experiment_model``) adds its sections to these three keys.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("run", pattern=NAME_PATTERN, max_length=240,
                      description="run name (letters, digits, _ . -)")
    phase: str = Field(DEFAULT_PHASE, description="the phase to run: " + " | ".join(PHASES))
    seed: Seed = Field(0, description="seed of the run (networks, envs, replay)")

    @model_validator(mode="after")
    def _sections_agree(self) -> RunConfig:
        self.phase_config()  # checks across sections: a ConfigKeyError names its key
        return self

    @classmethod
    def sections(cls) -> list[str]:
        """The names of this model's sections."""
        return [name for name in cls.model_fields if name not in RunConfig.model_fields]

    def phase_config(self) -> Any:
        """The phase's config dataclass built from the sections (what its ``run`` receives)."""
        return PHASES[self.phase].config(**{name: getattr(self, name).to_dataclass() for name in self.sections()})


@functools.cache
def experiment_model(phase: str) -> type[RunConfig]:
    """The experiment model of ``phase``: ``name``, ``phase``, ``seed`` and one section per config field."""
    spec = PHASES[phase]
    hints = typing.get_type_hints(spec.config)
    fields: dict[str, Any] = {"phase": (Literal[phase], Field(phase, description=RunConfig.model_fields[
        "phase"].description))}
    for f in dataclasses.fields(spec.config):
        model = section_model(hints[f.name])
        fields[f.name] = (model, Field(default_factory=model, description=f.metadata.get("doc") or first_line(model)))
    name = "".join(part.title() for part in phase.split("_")) + "Experiment"
    return create_model(name, __base__=RunConfig, __module__=__name__, __doc__=spec.description or None, **fields)


def validate_experiment(data: Any, src: Source) -> RunConfig:
    """``data`` validated against the model of the phase it names (the default phase if none)."""
    if not isinstance(data, dict):
        raise src.error((), f"expected a mapping of keys, got {type(data).__name__}")
    phase = data.get("phase", DEFAULT_PHASE)
    if not isinstance(phase, str) or phase not in PHASES:
        raise src.error(("phase",), f"unknown phase {phase!r} (expected one of: {', '.join(PHASES)})")
    return validate(experiment_model(phase), data, src)


def search_key_problem(key: str, model: type[BaseModel]) -> str | None:
    """Why ``key`` is not a searchable dotted key of the experiment ``model`` (None when it is)."""
    parts = key.split(".")
    if problem := reserved_search_key(key):
        return problem
    at: Any = model
    for i, part in enumerate(parts):
        if not (isinstance(at, type) and issubclass(at, BaseModel)):
            return f"not a config key: {'.'.join(parts[:i])} has no sub-keys"
        if part not in at.model_fields:
            return f"not a config key: {part!r} is not one of: {', '.join(at.model_fields)}"
        at = at.model_fields[part].annotation
    return None


def reserved_search_key(key: str) -> str | None:
    """Why ``key`` can never be searched, whatever the phase (None when it may be)."""
    head = key.split(".")[0]
    if head == "seed":
        return "seeds go in `seeds`, not in `search`"
    if head in ("name", "phase"):
        return f"{head} cannot be searched"
    return None


# -- the sweep ------------------------------------------------------------------------------------

_RANGES = ("uniform", "loguniform", "randint")

MAX_VALUES = 10_000
"""The most values of one grid or choice."""

MAX_TRIALS = 100_000
"""The most trials of one sweep (the thesis ran 371 experiments in all)."""

Int64 = Annotated[int, Strict(), Field(ge=-INT64 - 1, le=INT64)]
"""An int numpy draws from without overflow."""


class Search(BaseModel):
    """One search dimension: exactly one of its forms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    grid: list[Any] | None = Field(None, min_length=1, max_length=MAX_VALUES,
                                   description="every value, crossed with other grids")
    choice: list[Any] | None = Field(None, min_length=1, max_length=MAX_VALUES,
                                     description="a uniform random choice")
    uniform: tuple[FiniteFloat, FiniteFloat] | None = Field(None, description="uniform in [lo, hi), finite")
    loguniform: tuple[FiniteFloat, FiniteFloat] | None = Field(
        None, description="log-uniform in [lo, hi), lo > 0, finite")
    randint: tuple[Int64, Int64] | None = Field(None, description="an integer in [lo, hi], 64-bit")

    @model_validator(mode="after")
    def _one_form(self) -> Search:
        given = [name for name in type(self).model_fields if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of: {', '.join(type(self).model_fields)}")
        if self.form in _RANGES:
            lo, hi = getattr(self, self.form)
            if not lo < hi:
                raise ConfigKeyError((self.form,), f"need lo < hi, got [{lo}, {hi}]")
            if self.form == "loguniform" and lo <= 0:
                raise ConfigKeyError((self.form,), f"need lo > 0, got {lo}")
            if self.form == "uniform" and not math.isfinite(hi - lo):
                raise ConfigKeyError((self.form,), f"hi - lo overflows a float, got [{lo}, {hi}]")
        return self

    def size(self) -> int | None:
        """The number of values of a grid (None for the random forms)."""
        return len(self.grid) if self.grid is not None else None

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


def path_or_mapping(value: Any) -> Any:
    """An ``experiment`` key's value: a path to an experiment file or an inline mapping."""
    if not isinstance(value, (str, dict)):
        # pydantic turns ValueError (not TypeError) into a validation error
        raise ValueError("expected a path to an experiment file or an inline mapping")  # noqa: TRY004
    return value


RESERVED_SWEEP_NAMES = frozenset({"datasets"})
"""Names a sweep cannot take: its Tune directory would be the storage's ``datasets/`` (published data)."""


def sweep_name(name: str) -> str:
    """A sweep's name, not one of ``RESERVED_SWEEP_NAMES``."""
    if name in RESERVED_SWEEP_NAMES:
        raise ValueError(f"{name!r} is reserved (the storage keeps published datasets under {name}/)")
    return name


def unique_seeds(seeds: list[int]) -> list[int]:
    """``seeds``, each once (a ConfigKeyError at the repeated one)."""
    seen: set[int] = set()
    for i, seed in enumerate(seeds):
        if seed in seen:
            raise ConfigKeyError((i,), f"duplicate seed {seed}")
        seen.add(seed)
    return seeds


def searchable(search: dict[str, Search]) -> dict[str, Search]:
    """``search``, none of its keys reserved (the experiment's keys are checked once it is resolved)."""
    for key in search:
        if problem := reserved_search_key(key):
            raise ConfigKeyError((key,), problem)
    return search


class Resources(BaseModel):
    """What each trial reserves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cpu: FiniteFloat = Field(1.0, gt=0, le=1024, description="CPU cores per trial")
    gpu: FiniteFloat = Field(0.0, ge=0, le=64, description="GPUs per trial; fractions share a GPU")


class SweepConfig(BaseModel):
    """A sweep file, what ``gcpi sweep FILE`` runs: an experiment, seeds and search dimensions."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN, max_length=200,
                      description="sweep name: the MLflow experiment and Tune dir")
    experiment: str | dict[str, Any] = Field(
        description="the experiment: a path relative to the sweep file, or an inline mapping")
    seeds: list[Seed] = Field(
        default_factory=lambda: [0], min_length=1, max_length=MAX_VALUES, description="seeds of every variant")
    search: dict[str, Search] = Field(default_factory=dict, description="dotted experiment key -> dimension")
    num_samples: StrictInt = Field(1, ge=1, le=MAX_VALUES, description="random draws of the non-grid dimensions")
    search_seed: Seed = Field(0, description="seeds the random draws")
    resources: Resources = Field(default_factory=Resources, description="per trial")
    max_concurrent: StrictInt = Field(0, ge=0, le=MAX_TRIALS,
                                      description="trials at once; 0 = as many as resources allow")
    max_failures: StrictInt = Field(2, ge=0, le=1000, description="retries of a failed trial")
    stop: dict[str, FiniteFloat] = Field(default_factory=dict, description="Tune stop criteria: metric -> bound")

    _experiment_config: RunConfig | None = PrivateAttr(None)
    _experiment_file: str = PrivateAttr("")
    _source: Source | None = PrivateAttr(None)

    _path_or_mapping = field_validator("experiment", mode="before")(lambda value: path_or_mapping(value))
    _name = field_validator("name")(lambda name: sweep_name(name))
    _unique = field_validator("seeds")(lambda seeds: unique_seeds(seeds))
    _searchable = field_validator("search")(lambda search: searchable(search))

    @model_validator(mode="after")
    def _bounded(self) -> SweepConfig:
        """At most MAX_TRIALS trials, counted before anything is expanded."""
        grids = [s.size() for s in self.search.values() if s.size() is not None]
        random = len(grids) < len(self.search)
        count = math.prod(grids) * (self.num_samples if random else 1) * len(self.seeds)
        if count > MAX_TRIALS:
            raise ConfigKeyError(("search",) if self.search else ("seeds",),
                                 f"the sweep expands to {count} trials, more than {MAX_TRIALS}")
        return self

    def resolved(self, experiment: RunConfig, experiment_file: str, source: Source) -> Self:
        """A copy of this validated sweep with its experiment resolved (validated from ``experiment_file``) and
        the ``source`` its errors point into: what ``load_sweep`` returns. The model itself stays as validated
        (frozen); only the fresh copy, before anyone holds it, gets the three."""
        copy = self.model_copy()
        copy._experiment_config, copy._experiment_file, copy._source = experiment, experiment_file, source
        return copy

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

    @property
    def file_source(self) -> Source:
        """The sweep file's lines, where an error at one of its keys points."""
        return self._source or Source("<sweep>", {})
