"""What a run is called in the MLflow UI: its phase, the variant that matters, its seed.

``run_name(config)`` names a single run (``gcpi run``, one stage of a pipeline), ``run_name(config,
variant)`` a sweep's trial. The name reads ``<phase>-<label values>-s<seed>``, the label values being
those of the keys in the phase record's ``label`` (``Phase.label``), e.g. ``explore-rnd-s1``,
``represent-temporal_distance-gmm-s0``, ``baseline-xy-eval_goal-s0``; a trial's searched values that
the label does not already show follow in parentheses: ``represent-simclr-s0 (simclr.temperature=0.5)``.

An experiment that sets ``name`` (anything but the default ``run``, which stands for "not given") keeps
it as its run name. A trial's config name is the sweep's own (``<sweep>-<index>``, what its RunContext
titles show), so a trial is always named as above.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Mapping
from typing import Any

from gcpi.phases import PHASES
from gcpi.platform.config.loading import RunConfig

DEFAULT_NAME: str = RunConfig.model_fields["name"].default
"""``name`` of an experiment that gives none (``run``): its run is named by :func:`run_name`."""
MAX_LENGTH = 250
"""The longest run name made (MLflow keeps run names up to 250 characters in its runs table)."""

_SKIPPED = ("none", "")  # label values that say nothing (represent.negatives: none)
_ITEM = re.compile(r"(?:^|, )([A-Za-z_][\w]*(?:\.[\w]+)*)=")  # a key of a variant label, `a.b=1, c=x`


def run_name(config: RunConfig, variant: Mapping[str, Any] | str | None = None) -> str:
    """The MLflow run name of a run of ``config``.

    ``variant`` is given for a sweep's trial only: its searched values, as a mapping of dotted keys
    (``TrialSpec.variant``) or as the sweep's label of them (``variant_label``: ``a.b=1, c=x``;
    ``default`` or empty where nothing is searched). Without it, an experiment's own ``name`` wins.
    """
    if variant is None and config.name != DEFAULT_NAME:
        return config.name
    phase = PHASES[config.phase]
    values = [_value(_lookup(config, key)) for key in phase.label]
    name = "-".join([config.phase, *(v for v in values if v.lower() not in _SKIPPED), f"s{config.seed}"])
    searched = _flat(_parse(variant) if isinstance(variant, str) else dict(variant or {}))
    shown = ", ".join(f"{k}={_value(v)}" for k, v in searched.items() if k not in phase.label)
    name = f"{name} ({shown})" if shown else name
    return name if len(name) <= MAX_LENGTH else name[: MAX_LENGTH - 3] + "..."


def _lookup(config: RunConfig, key: str) -> Any:
    """The value at dotted ``key`` (``section.field``) of ``config``."""
    value: Any = config
    for part in key.split("."):
        value = getattr(value, part)
    return value


def _value(value: Any) -> str:
    """A config value as it reads in a run name: ``0.0003``, ``xy``, ``[100,300]``, ``true``."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_value(v) for v in value) + "]"
    return str(value)


def _flat(variant: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Searched values with a searched section (``simclr: {temperature: 0.5}``) as dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in variant.items():
        if isinstance(value, Mapping):
            flat |= _flat(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _parse(label: str) -> dict[str, Any]:
    """A variant label (``baseline.reward=xy, simclr={'temperature': 0.5}``) back into its values;
    a value that is no Python literal stays the text it was."""
    if label in ("", "default"):
        return {}
    keys = list(_ITEM.finditer(label))
    parsed: dict[str, Any] = {}
    for this, after in zip(keys, [*keys[1:], None], strict=True):
        text = label[this.end(): after.start() if after is not None else len(label)]
        try:
            parsed[this.group(1)] = ast.literal_eval(text)
        except (ValueError, SyntaxError, MemoryError, RecursionError):
            parsed[this.group(1)] = text
    return parsed
