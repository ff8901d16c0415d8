"""Config dataclass fields that carry their documentation and bounds.

Every config section is a frozen dataclass next to the code it configures (``TQCConfig`` beside TQC,
``OnlineConfig`` beside the loop, ...): defaults, bounds and documentation live there, once. The
platform's config models (``gcpi/platform/config.py``) read this metadata to validate YAML and to
print the documented defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def option(default: Any, doc: str, **bounds: float) -> Any:
    """A dataclass field with a default, a one-line doc and optional bounds (``ge``, ``gt``, ``le``, ``lt``)."""
    unknown = set(bounds) - {"ge", "gt", "le", "lt"}
    if unknown:
        raise TypeError(f"unknown bound(s) {sorted(unknown)}")
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in frozen configs; use a tuple")
    return dataclasses.field(default=default, metadata={"doc": doc, **bounds})
