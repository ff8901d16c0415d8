"""What the platform knows of a phase: the record that ties its config to its ``run`` and its tables.

A phase module declares a frozen dataclass whose fields are its YAML sections (each a frozen config
dataclass, declared with :func:`gcpi._fields.section`), a ``run(config, ctx)`` that receives an
instance of it, and one :class:`Phase` record; ``gcpi/phases/__init__.py`` lists the records. The
platform builds the phase's config model from the dataclass, shows the record's columns in Tune's
progress table, the results table and the ledger, and never names the phase itself.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from gcpi.phases.context import RunContext


@dataclasses.dataclass(frozen=True)
class Column:
    """One metric column: ``metric`` is a name, or a ``*`` pattern giving a column per matching metric."""

    metric: str
    title: str | Callable[[str], str]  # a callable titles each metric a pattern matches
    format: str = ".2f"

    def expand(self, metrics: Iterable[str]) -> list[tuple[str, str]]:
        """(metric, title) of every column this one stands for among ``metrics`` (in first-seen order)."""
        if "*" not in self.metric:
            return [(self.metric, self.title if isinstance(self.title, str) else self.title(self.metric))]
        matched = [m for m in dict.fromkeys(metrics) if fnmatch.fnmatchcase(m, self.metric)]
        return [(m, self.title(m) if callable(self.title) else self.title) for m in matched]

    def cell(self, value: float | None) -> str:
        return "-" if value is None else format(value, self.format)


@dataclasses.dataclass(frozen=True)
class Phase:
    """A phase: its config dataclass, its ``run``, and the metrics its tables show."""

    config: type  # a frozen dataclass; each field is one YAML section (a frozen dataclass with defaults)
    run: Callable[[Any, RunContext], Mapping[str, float]]
    title: str  # the results table's title
    columns: tuple[Column, ...]  # the results table's metric columns, in order
    headline: tuple[Column, ...]  # exact metric names: Tune's progress table, the ledger's table and CSV
    description: str = ""
    # dotted keys (``section.field``) whose values name a run in the MLflow UI, after the phase and before
    # the seed: ``("represent.method", "represent.negatives")`` -> ``represent-temporal_distance-gmm-s0``;
    # a value ``none`` or empty is left out (gcpi.platform.services.naming.run_name)
    label: tuple[str, ...] = ()
    # tags the platform puts on a run of this config (``gcpi.<name>``), e.g. privileged inputs
    tags: Callable[[Any], Mapping[str, str]] | None = None
    # (section, key) an experiment must set: their defaults (empty) only stand for "not given"; or a
    # function of the config (its sections as attributes) giving those keys, for keys some settings need
    required: tuple[tuple[str, str], ...] | Callable[[Any], tuple[tuple[str, str], ...]] = ()
    # dotted key -> the artifact it references (``run:<id>/<artifact>``): what a pipeline wires from upstream
    inputs: Mapping[str, str] = dataclasses.field(default_factory=dict)
    # the artifacts a run leaves that a later phase may take as input (``dataset``, ``encoder``, ``gmm``)
    outputs: tuple[str, ...] = ()
    # what a configuration of the phase does not read: dotted keys or whole sections -> why (a sweep that
    # searches one of them would launch trials that differ in nothing but their names)
    ignores: Callable[[Any], Mapping[str, str]] | None = None

    def __post_init__(self) -> None:
        if not dataclasses.is_dataclass(self.config):
            raise TypeError(f"{self.config!r} is not a dataclass")
        if any("*" in c.metric for c in self.headline):
            raise ValueError("headline columns name exact metrics (Tune needs their names up front)")
        for key in self.label:
            section, _, name = key.partition(".")
            sections = typing.get_type_hints(self.config)
            if section not in sections or name not in {f.name for f in dataclasses.fields(sections[section])}:
                raise ValueError(f"label key {key!r} is not a section.field of {self.config.__name__}")

