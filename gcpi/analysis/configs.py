"""The config dataclass of the information-retention probe (:mod:`gcpi.analysis.retention`, the ``retention``
section), in a module that imports no JAX: validating an experiment file reads it. ``retention``
re-exports it.
"""

from __future__ import annotations

import dataclasses

from gcpi._fields import MAX_STEPS, option, widths
from gcpi.algorithms.configs import MatmulPrecision, check_matmul_precision


@dataclasses.dataclass(frozen=True)
class RetentionConfig:
    """Information-retention probe (the ``retention`` section): decoder z -> s, thesis 5.2.3."""

    hidden: tuple[int, ...] = widths((256,) * 3, "hidden widths of the decoder (thesis 5.2.3: 3x256)")
    epochs: int = option(200, "passes over the train split (thesis: 200)", ge=1, le=100_000)
    batch_size: int = option(256, "states per Adam step", ge=1, le=1 << 20)
    learning_rate: float = option(1e-3, "Adam step size", gt=0.0, le=1.0)
    test_fraction: float = option(0.2, "share of states (or of groups) held out for the test split",
                                  gt=0.0, lt=1.0)
    max_states: int = option(1_000_000, "at most this many states, a seeded subsample", ge=2, le=MAX_STEPS)
    curve_every: int = option(1, "epochs between the points of the curves (both splits evaluated)", ge=1, le=100_000)
    xy_dims: tuple[int, ...] = option((0, 1), "the state's x and y dimensions", ge=0, le=4096,
                                      max_length=2)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the decoder's matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "xy_dims", tuple(int(d) for d in self.xy_dims))
        if len(self.xy_dims) != 2:
            raise ValueError(f"xy_dims must name two dimensions, got {self.xy_dims}")
        check_matmul_precision(self.matmul_precision)

