"""gcpi: Goal-Conditioned RL with Prior Intrinsic Exploration (GC-pi)."""

from gcpi._xla import apply_defaults as _apply_xla_defaults

_apply_xla_defaults()
