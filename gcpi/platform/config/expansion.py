"""Sweep expansion: seeds x search space -> the explicit list of trials, each config validated.

Grid dimensions are crossed in file order; the random ones are drawn ``num_samples`` times per grid
point from one generator seeded by ``search_seed``, so a sweep expands to the same trials every time,
and every seed of a variant gets the same draws.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import ValidationError

from gcpi.phases import PHASES
from gcpi.platform.config.models import RunConfig, SweepConfig
from gcpi.platform.config.yaml_source import Source, error_loc, error_message, overlap, set_path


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
                set_path(data, tuple(key.split(".")), copy.deepcopy(value))
            data.update(seed=seed, name=f"{sweep.name}-{index:03d}")
            trials.append(TrialSpec(index, seed, dict(variant), _trial_config(sweep, data, variant)))
    return trials


def _trial_config(sweep: SweepConfig, data: dict[str, Any], variant: dict[str, Any]) -> RunConfig:
    """The trial's config, or a ConfigError at the search key that made it invalid."""
    model = type(sweep.experiment_config)  # searches cannot change the phase
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = error_loc(err)
        src = sweep.file_source
        message = error_message(err, model, loc)
        paths = {key: tuple(key.split(".")) for key in variant}
        # the searched value holding the error, else one below the failing section
        inside = [k for k, p in paths.items() if loc[: len(p)] == p]
        inside = inside or [k for k, p in paths.items() if overlap(p, loc)]
        if inside:
            raise src.error(("search", max(inside, key=lambda k: len(paths[k]))), message) from None
        where, label = ".".join(map(str, loc)), variant_label(variant)  # a cross-field error of the variant
        message = f"{where}: {message} (variant {label})" if where else f"{message} (variant {label})"
        raise dataclasses.replace(src, overrides={}).error(("search",), message) from None


def check_required(config: RunConfig, src: Source, searched: Sequence[str] = ()) -> None:
    """The keys the phase requires are set (not their empty defaults), unless a sweep searches them."""
    required = PHASES[config.phase].required
    for section, key in (required(config) if callable(required) else required):
        if f"{section}.{key}" in searched or getattr(getattr(config, section), key):
            continue
        field = type(getattr(config, section)).model_fields[key]
        raise src.error((section, key), f"required key missing: {field.description or key}")


def check_searched_keys_read(configs: Sequence[RunConfig], searched: Sequence[str], src: Source,
                             where: tuple[str, ...] = ("search",)) -> None:
    """A searched key that the phase reads in none of ``configs`` (its trials, or a study's base and edge
    configs: ``Phase.ignores``) is an error at its search entry: its trials would differ in nothing else."""
    for key in searched:
        reasons = [_ignored_because(config, key) for config in configs]
        if configs and all(reasons):
            raise src.error((*where, key), f"the phase does not read it in this sweep: {reasons[0]}")


def _ignored_because(config: RunConfig, key: str) -> str | None:
    """Why ``config``'s phase does not read the dotted ``key`` (itself or its section ignored), if it does not."""
    ignores = PHASES[config.phase].ignores
    found = ignores(config.phase_config()) if ignores is not None else {}
    return next((why for name, why in found.items() if key == name or key.startswith(name + ".")), None)
