"""Experiment and sweep files: YAML (safe_load) into typed pydantic models, ``--set`` overrides, errors
that name the file, the line and the key (docs/architecture.md, errors).

``load_run`` reads an experiment file into its phase's model (a ``RunConfig``); ``load_sweep`` reads a
sweep file into a ``SweepConfig`` and ``expand_trials`` lists its trials. The pieces live by concern:
``models`` (sections and models), ``yaml_source`` (YAML line maps and messages), ``expansion``
(seeds x search space).
"""

from __future__ import annotations

import copy
import os
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from gcpi.phases import DEFAULT_PHASE, PHASES
from gcpi.platform.config.expansion import (
    TrialSpec,
    check_required,
    check_searched_keys_read,
    expand_trials,
    variant_label,
)
from gcpi.platform.config.models import (
    RunConfig,
    Search,
    SweepConfig,
    experiment_model,
    search_key_problem,
    section_model,
    validate_experiment,
)
from gcpi.platform.config.pipeline import PipelineConfig, load_pipeline
from gcpi.platform.config.references import check_references
from gcpi.platform.config.search import OptunaSweepConfig, edge_variants, is_optuna
from gcpi.platform.config.yaml_source import (
    ConfigError,
    Source,
    apply_overrides,
    dump,
    error_loc,
    error_message,
    model_at,
    parse_override,
    read,
    read_mapping,
    set_path,
    validate,
)

__all__ = [
    "ConfigError", "RunConfig", "Search", "SweepConfig", "TrialSpec", "check_required", "defaults_yaml", "expand_trials",
    "experiment_model", "flatten", "from_dict", "load_run", "load_sweep", "section_model", "to_yaml",
    "variant_label",
]


Check = Callable[..., None]
"""A further check of a validated experiment, ``check(config, src, searched=())``, raising a ConfigError at
its key: ``references.LedgerCheck`` (its ``run:`` references exist in the ledger)."""


def load_run(path: str | os.PathLike[str], overrides: Sequence[str] = (), check: Check | None = None) -> RunConfig:
    """The experiment file at ``path`` with ``--set`` overrides applied, validated (then ``check``-ed)."""
    data, lines, file = read_mapping(path)
    src = Source(file, lines, overrides=apply_overrides(data, [(t, *parse_override(t)) for t in overrides]))
    config = validate_experiment(data, src)
    check_required(config, src)
    check_references(config, src)
    if check is not None:
        check(config, src)
    return config


def load_sweep(path: str | os.PathLike[str], overrides: Sequence[str] = (),
               check: Check | None = None) -> SweepConfig | OptunaSweepConfig | PipelineConfig:
    """The sweep file at ``path``, its experiment resolved and every trial validated; a file with a
    ``pipeline`` key is a chained pipeline (``gcpi.platform.config.pipeline``).

    Overrides address the sweep (``seeds=[0]``, ``search.tqc.gamma={uniform: [0.9, 0.99]}``); those under
    ``experiment.`` address the experiment (``experiment.train.total_steps=500``).
    """
    data, lines, file = read_mapping(path)
    parsed = [(t, *parse_override(t)) for t in overrides]
    if "pipeline" in data:
        return load_pipeline(data, lines, file, parsed)
    optuna = is_optuna(data)
    inner = [(t, p[1:], v) for t, p, v in parsed if p[0] == "experiment" and len(p) > 1]
    outer = [(t, _search_path(p, optuna), v) for t, p, v in parsed if not (p[0] == "experiment" and len(p) > 1)]
    src = Source(file, lines, overrides=apply_overrides(data, outer))
    sweep = validate(OptunaSweepConfig if optuna else SweepConfig, data, src)
    space = sweep.search.space if optuna else sweep.search
    where = ("search", "space") if optuna else ("search",)

    if isinstance(sweep.experiment, dict):
        exp_data, exp_src = copy.deepcopy(sweep.experiment), Source(file, lines, prefix=("experiment",))
    else:
        target = Path(file).parent / sweep.experiment
        if not target.is_file():
            raise src.error(("experiment",), f"missing reference: no such file {os.path.normpath(target)}")
        exp_data, exp_lines, exp_file = read(target, os.path.normpath(target))
        if not isinstance(exp_data, dict):
            raise src.error(("experiment",), f"missing reference: {exp_file} is not a mapping of keys")
        exp_src = Source(exp_file, exp_lines)
    exp_src.overrides = apply_overrides(exp_data, inner)
    experiment = validate_experiment(exp_data, exp_src)
    if optuna:  # its trials are drawn as it runs; a grid's are checked one by one below
        check_required(experiment, exp_src, searched=list(space))
        check_references(experiment, exp_src, searched=list(space))
        if check is not None:
            check(experiment, exp_src, searched=list(space))
    for key in space:  # a key outside the phase's sections would launch identical trials
        if problem := search_key_problem(key, type(experiment)):
            raise src.error((*where, key), problem)
    sweep = sweep.resolved(experiment, exp_src.file, src)
    if optuna:  # every value Optuna may draw makes a valid config
        check_searched_keys_read([experiment, *_validate_edges(sweep, experiment, src)], list(space), src, where)
    else:  # nothing runs on a bad config: every trial must validate, and have the keys its values require
        searched = (list(space), (src, where))  # a searched reference is wrong at its search entry
        trials = expand_trials(sweep)
        check_searched_keys_read([t.config for t in trials], list(space), src, where)
        for trial in trials:
            check_required(trial.config, exp_src)
            check_references(trial.config, exp_src, *searched)
            if check is not None:
                check(trial.config, exp_src, *searched)
    return sweep


def _search_path(path: tuple[str, ...], optuna: bool) -> tuple[str, ...]:
    """An override's path into ``search``: a dotted experiment key is one key there (in ``space`` for Optuna)."""
    if path[0] != "search" or len(path) < 3:
        return path
    if optuna:
        return ("search", "space", ".".join(path[2:])) if path[1] == "space" else path
    return ("search", ".".join(path[1:]))


def _validate_edges(sweep: OptunaSweepConfig, experiment: RunConfig, src: Source) -> list[RunConfig]:
    """Each choice and each end of each range of an Optuna space, applied alone, makes a valid config;
    returns those configs."""
    base, edges = experiment.model_dump(mode="json"), []
    for variant in edge_variants(sweep.search):
        (key, value), = variant.items()
        data = copy.deepcopy(base)
        set_path(data, key.split("."), copy.deepcopy(value))
        try:
            edges.append(type(experiment).model_validate(data))
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = error_loc(err)
            raise src.error(("search", "space", key),
                            f"{value!r}: {'.'.join(map(str, loc))}: {error_message(err, type(experiment), loc)}") from None
    return edges


def from_dict(data: dict[str, Any], file: str = "<dict>") -> RunConfig:
    """A RunConfig from a plain dict (e.g. ``cfg.model_dump(mode="json")`` in a Ray worker)."""
    return validate_experiment(data, Source(file, {}))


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


def to_yaml(cfg: RunConfig) -> str:
    """The resolved config as YAML; ``load_run`` reads it back to an equal config."""
    return dump(cfg.model_dump(mode="json"))


_BOUND_SIGNS = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}


def _bounds(metadata: Sequence[Any], prefix: str = "") -> list[str]:
    """``>= 1``, ``<= 8192``, ... of pydantic metadata (annotated_types bounds, nested FieldInfos)."""
    notes = []
    for m in metadata:
        if isinstance(m, FieldInfo):
            notes += _bounds(m.metadata, prefix)
        notes += [f"{prefix}{sign} {getattr(m, bound)}" for bound, sign in _BOUND_SIGNS.items() if hasattr(m, bound)]
    return notes


def _comment(field: FieldInfo) -> str:
    notes = _bounds(field.metadata)
    args = typing.get_args(field.annotation)
    if typing.get_origin(field.annotation) is tuple and len(args) == 2 and args[1] is Ellipsis:
        notes += _bounds(typing.get_args(args[0])[1:], "each ")  # the elements' Annotated metadata
    notes += [f"at most {m.max_length} items" for m in field.metadata if getattr(m, "max_length", None)]
    if typing.get_origin(field.annotation) is Literal:
        notes.append("one of: " + ", ".join(map(str, typing.get_args(field.annotation))))
    return f"  # {field.description}" + (f" ({'; '.join(notes)})" if notes else "")


def _line(key: str, field: FieldInfo) -> str:
    return dump({key: field.get_default(call_default_factory=True)}).rstrip("\n") + _comment(field)


def defaults_yaml(phase: str | None = None) -> str:
    """Every key of ``phase``'s experiment file with its default, commented with its doc (valid YAML).

    Without a phase: one YAML document per phase, the default phase first.
    """
    if phase is None:
        names = [DEFAULT_PHASE, *(name for name in PHASES if name != DEFAULT_PHASE)]
        return "---\n".join(defaults_yaml(name) for name in names)
    model = experiment_model(phase)
    out = [f"# gcpi experiment, phase {phase}: every key with its default; a file may give any subset."]
    for name, field in model.model_fields.items():
        section = model_at(model, (name,))
        if section is None:
            out.append(_line(name, field) if name != "phase" else f"phase: {phase}  # {field.description}")
            continue
        out.append(f"{name}:  # {field.description}")
        for key, sub in section.model_fields.items():
            out.append("  " + _line(key, sub))
    return "\n".join(out) + "\n"
