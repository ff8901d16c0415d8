"""The config dataclasses of :mod:`gcpi.algorithms.tqc` and :mod:`gcpi.algorithms.high_level` (the ``tqc`` and
``high_level`` sections), in a module that imports no JAX: validating an experiment file reads them, and
``gcpi run bad.yaml`` answers before JAX loads. The learners' modules re-export them
(``from gcpi.algorithms.tqc import TQCConfig`` works as before).
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

from gcpi._fields import MAX_STEPS, option, widths

MatmulPrecision = Literal["float32", "tensorfloat32", "bfloat16"]
"""Precision of float32 matrix products, in ``jax.default_matmul_precision``'s names: ``float32`` is full
float32 (XLA's ``HIGHEST``: several bf16 passes on a TPU, no TF32 on a GPU); ``tensorfloat32`` lets a GPU
use TF32 tensor cores (``HIGH``); ``bfloat16`` is the fastest the hardware offers (``DEFAULT``: TF32 on
Ampere+ GPUs, one bf16 pass on a TPU). A CPU computes float32 products in full float32 at all three."""


def check_matmul_precision(name: str) -> None:
    """Raise ``ValueError`` unless ``name`` is a :data:`MatmulPrecision` (configs check at construction)."""
    if name not in get_args(MatmulPrecision):
        raise ValueError(f"matmul_precision must be one of {get_args(MatmulPrecision)}, got {name!r}")


@dataclasses.dataclass(frozen=True)
class TQCConfig:
    """Hyper-parameters; the defaults are the thesis' (chapter 4) and the TQC paper's."""

    hidden: tuple[int, ...] = widths((256, 256), "hidden layer widths of the actor and of each critic")
    n_critics: int = option(2, "critics in the ensemble", ge=1, le=64)
    n_quantiles: int = option(25, "quantiles per critic", ge=1, le=1024)
    drop_per_critic: int = option(
        2, "target atoms dropped per critic from the pooled sorted atoms", ge=0, le=1023)
    gamma: float = option(0.99, "discount", ge=0.0, le=1.0)
    polyak: float = option(0.005, "target-critic averaging rate", gt=0.0, le=1.0)
    learning_rate: float = option(3e-4, "Adam step size (actor, critics, alpha)", gt=0.0, le=1.0)
    lr_final: float = option(
        1.0, "step size at the end of a linear decay, a share of learning_rate; 1 = constant (the thesis)",
        ge=0.0, le=1.0)
    decay_updates: int = option(
        0, "updates of the linear decay (then it holds); 0 = the run's own (filled by the phase)",
        ge=0, le=10**12)
    batch_size: int = option(512, "replay batch per update", ge=1, le=65_536)
    init_alpha: float = option(1.0, "initial entropy temperature", gt=0.0)
    target_entropy: float | None = option(None, "entropy target; null = -|A|")
    # exp(2 * 10) and exp(2 * -40) stay inside float32's normal range
    log_std_min: float = option(-20.0, "policy log-std lower clip", ge=-40.0, le=10.0)
    log_std_max: float = option(2.0, "policy log-std upper clip", ge=-40.0, le=10.0)
    huber_kappa: float = option(1.0, "quantile Huber threshold", gt=0.0)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' and the loss's matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        if not 0 <= self.drop_per_critic < self.n_quantiles:
            raise ValueError("drop_per_critic must lie in [0, n_quantiles)")
        if self.n_critics < 1 or self.batch_size < 1 or not 0 < self.polyak <= 1:
            raise ValueError("need n_critics >= 1, batch_size >= 1 and polyak in (0, 1]")
        if not self.log_std_min < self.log_std_max:
            raise ValueError("need log_std_min < log_std_max")
        check_matmul_precision(self.matmul_precision)
        if not 0 <= self.lr_final <= 1 or self.decay_updates < 0:
            raise ValueError("need lr_final in [0, 1] and decay_updates >= 0")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))



@dataclasses.dataclass(frozen=True)
class HighLevelConfig:
    """The high-level policy pi(sg | s, g) (the ``high_level`` section): 3x256 ReLU, Adam 3e-4, batch 512 (5.3.3)."""

    hidden: tuple[int, ...] = widths((256,) * 3, "hidden widths of the high-level policy network")
    learning_rate: float = option(3e-4, "Adam step size", gt=0.0, le=1.0)
    batch_size: int = option(512, "(state, goal, subgoal) tuples per update", ge=1, le=65_536)
    train_tuples: int = option(
        50_000_000, "size of the training set of (state, goal, subgoal) tuples (thesis: 50M)", ge=1, le=MAX_STEPS)
    test_tuples: int = option(
        5_000_000, "size of the held-out test set of tuples (thesis: 5M); 0 = no test loss", ge=0, le=MAX_STEPS)
    epochs: int = option(1, "passes over the training set (thesis: 1)", ge=1, le=10_000)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the network's matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_matmul_precision(self.matmul_precision)

