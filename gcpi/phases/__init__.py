"""The phases of GC-pi: the one dict the platform reads (a phase is one module plus one line here).

Each entry is a :class:`~gcpi.phases.phase.Phase` record: the phase's config dataclass (its YAML
sections), its ``run(config, ctx)`` and the metrics its tables show. The platform builds configs,
runs and tables from these records and never names a phase.
"""

from gcpi.phases import baseline, explore, goal, offline, represent
from gcpi.phases.phase import Column, Phase

PHASES: dict[str, Phase] = {
    "baseline": baseline.PHASE,
    "explore": explore.PHASE,
    "goal": goal.PHASE,
    "offline": offline.PHASE,
    "represent": represent.PHASE,
}
"""Every phase by the name an experiment's ``phase`` key gives."""

DEFAULT_PHASE = "baseline"
"""The phase of an experiment file that names none."""

__all__ = ["DEFAULT_PHASE", "PHASES", "Column", "Phase"]
