"""The platform's records: what a Tune trial receives, and what one ledger row holds (issue 29).

The tag names these records are written to and read from are ``gcpi.platform.tags``. Both records cross a
boundary as plain JSON values, and stay plain there on purpose:

- a :class:`TrialPayload` is Tune's ``config["trial"]``: Tune keeps it in its experiment state (``gcpi
  resume`` restores it after the driver died) and writes it to each trial's ``params.json``, so on the wire it
  is a flat dict of JSON values (:meth:`TrialPayload.to_wire`), and every reader turns it back into the record
  first (:meth:`TrialPayload.from_wire`), never indexing the dict itself;
- a :class:`LedgerRow` is what ``gcpi ledger --format json`` prints, key for key: a ``TypedDict``.

This module imports nothing but the standard library: the light modules (the CLI) may use it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypedDict


@dataclasses.dataclass(frozen=True)
class SweepSite:
    """Where every trial of one sweep logs: the sweep's name, its MLflow experiment and parent run, and the
    workdir's paths (the same for all its trials, the part of a payload the driver knows before any trial)."""

    sweep: str
    experiment_id: str
    parent_run_id: str
    workdir: str
    tracking_uri: str
    storage: str


@dataclasses.dataclass(frozen=True)
class TrialPayload:
    """What one trial of a sweep receives: who it is (index, seed, variant), its whole run config as JSON,
    where it logs, and what it reserves; a pipeline's stage trial also its chain, upstream trial and inputs.

    ``index`` is the trial's number in its sweep (an Optuna study's: the Optuna trial number); ``inputs`` maps
    a config key to its source, ``{"trial": index, "artifact": name}`` (an upstream trial's artifact, filled
    in by the chain searcher once that trial finished) or an external reference already resolved into
    ``config``; ``tags`` are extra tags on the trial's run (keys: tag names)."""

    site: SweepSite
    index: int
    seed: int
    variant: str
    config: dict[str, Any]
    resources: dict[str, float] | None = None
    tags: dict[str, str] = dataclasses.field(default_factory=dict)
    stage: str | None = None
    chain: str | None = None
    parent: int | None = None
    inputs: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    search_values: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_wire(self) -> dict[str, Any]:
        """The flat dict Tune carries (the site's fields beside the trial's; unset optional fields left out)."""
        kept = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "site" and getattr(self, f.name) != _default(f)}
        return {**dataclasses.asdict(self.site), **kept}

    @classmethod
    def from_wire(cls, raw: Mapping[str, Any]) -> TrialPayload:
        """The record of a dict :meth:`to_wire` made (also one an earlier gcpi wrote: the same keys)."""
        site_keys = {f.name for f in dataclasses.fields(SweepSite)}
        known = {f.name for f in dataclasses.fields(cls)} - {"site"}
        unknown = set(raw) - site_keys - known
        if unknown:
            raise ValueError(f"a trial payload with unknown keys {sorted(unknown)}")
        return cls(site=SweepSite(**{k: raw[k] for k in site_keys}), **{k: raw[k] for k in known if k in raw})

    def with_config(self, config: dict[str, Any]) -> TrialPayload:
        """The same trial with ``config`` (an upstream artifact's reference filled in)."""
        return dataclasses.replace(self, config=config)

    def upstream_trials(self) -> list[int]:
        """The indices of the trials whose artifacts this one takes (a pipeline stage's inputs)."""
        return [source["trial"] for source in self.inputs.values() if "trial" in source]


def _default(field: dataclasses.Field) -> Any:
    """A field's default value (a fresh one from its factory); a sentinel where it has none (always kept)."""
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


class LedgerRow(TypedDict):
    """One run as the ledger lists it (``gcpi ledger``, ``ledger.ledger_rows``), in the JSON output's key order.

    ``status`` is MLflow's, but ``PRUNED`` for a run its sweep's scheduler stopped early and ``LOST`` for a
    RUNNING run whose process on this host is gone; ``upstream`` maps an artifact a run took from an earlier
    run (``dataset``, ``encoder``) to that run's id; ``wall_s`` is the phase's own compute time where it logged
    it (else start to end); ``step`` its latest ``env_step``; ``metrics`` every metric's latest value."""

    run_id: str
    sweep: str | None
    stage: str | None
    phase: str | None
    status: str
    seed: int | None
    variant: str | None
    name: str | None
    upstream: dict[str, str]
    wall_s: float
    step: int
    metrics: dict[str, float]


LEDGER_FIELDS: tuple[str, ...] = tuple(LedgerRow.__annotations__)
"""The keys of one ledger row, in order (also the keys of every object in the JSON output)."""
