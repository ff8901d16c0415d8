"""Config dataclass fields that carry their documentation and bounds, and the error of a located check.

Every config section is a frozen dataclass next to the code it configures (``TQCConfig`` beside TQC,
``OnlineConfig`` beside the loop, ...): defaults, bounds and documentation live there, once. The
platform's config models (``gcpi/platform/config/loading.py``) read this metadata to validate YAML and to
print the documented defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any

BOUNDS = ("ge", "gt", "le", "lt", "max_length")
"""The bound keywords of :func:`option`."""

MAX_SEED = 2**31 - 1
"""The largest seed: ``jax.random.PRNGKey`` keeps 32 bits (2**32 is the key of 0), and phases derive
keys from ``seed + small offsets``."""

MAX_STEPS = 10**10
"""The most env steps any count may name: 100x the thesis' longest run (100M steps, section 5.1)."""

MAX_WIDTH = 8192
"""The widest network layer (the thesis uses 256)."""

MAX_LAYERS = 16
"""The most hidden layers of a network (the thesis' deepest, RND's predictor, has 6)."""


def option(default: Any, doc: str, **bounds: float) -> Any:
    """A dataclass field with a default, a one-line doc and optional bounds.

    ``ge``, ``gt``, ``le``, ``lt`` bound a number, or every element of a tuple field; ``max_length``
    bounds a tuple's length. The platform's models also make every number strict (no bool or string
    coercion) and every float finite.
    """
    unknown = set(bounds) - set(BOUNDS)
    if unknown:
        raise TypeError(f"unknown bound(s) {sorted(unknown)}")
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in frozen configs; use a tuple")
    return dataclasses.field(default=default, metadata={"doc": doc, **bounds})


def widths(default: tuple[int, ...], doc: str) -> Any:
    """An ``option`` for a network's hidden layer widths: each in [1, MAX_WIDTH], at most MAX_LAYERS."""
    return option(default, doc, ge=1, le=MAX_WIDTH, max_length=MAX_LAYERS)


def section(config: type, doc: str | None = None) -> Any:
    """A field of a phase's config dataclass: one YAML section, the frozen dataclass ``config`` with its
    defaults; its doc is the dataclass' first docstring line unless given."""
    lines = (config.__doc__ or "").strip().splitlines()
    return dataclasses.field(default_factory=config, metadata={"doc": doc or (lines[0] if lines else "")})


class ConfigKeyError(ValueError):
    """A config error about one key, e.g. a check across sections in a phase's ``__post_init__``.

    ``key`` is the path below the config that was checked (``("baseline", "goal")``): the platform
    turns it into ``file:line: baseline.goal: message``.
    """

    def __init__(self, key: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.key = tuple(key)
