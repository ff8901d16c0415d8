"""The config dataclasses of the intrinsic rewards (the ``rnd``, ``noveld`` and ``e3b`` sections), in a module
that imports no JAX: validating an experiment file reads them. :mod:`~gcpi.algorithms.intrinsic.rnd`,
:mod:`~gcpi.algorithms.intrinsic.noveld` and :mod:`~gcpi.algorithms.intrinsic.e3b` re-export them.
"""

from __future__ import annotations

import dataclasses

from gcpi._fields import MAX_STEPS, MAX_WIDTH, option, widths
from gcpi.algorithms.configs import MatmulPrecision, check_matmul_precision


@dataclasses.dataclass(frozen=True)
class RNDConfig:
    """RND (the ``rnd`` section): network sizes and warm-up are the thesis' (5.1), the rest the RND paper's."""

    target_hidden: tuple[int, ...] = widths((256,) * 4, "hidden widths of the fixed random target network")
    predictor_hidden: tuple[int, ...] = widths((256,) * 6, "hidden widths of the trained predictor network")
    feature_dim: int = option(512, "output size of target and predictor", ge=1, le=MAX_WIDTH)
    learning_rate: float = option(1e-4, "Adam step size of the predictor", gt=0.0, le=1.0)
    obs_clip: float = option(5.0, "normalised observations are clipped to [-obs_clip, obs_clip]", gt=0.0)
    scale_decay: float = option(
        0.99, "per-update decay of the running average of the novelty that scales the reward", ge=0.0, lt=1.0)
    warmup_steps: int = option(
        100, "random env steps the phase takes first, to warm up the observation statistics", ge=0,
        le=MAX_STEPS)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "target_hidden", tuple(int(h) for h in self.target_hidden))
        object.__setattr__(self, "predictor_hidden", tuple(int(h) for h in self.predictor_hidden))
        check_matmul_precision(self.matmul_precision)



@dataclasses.dataclass(frozen=True)
class NovelDConfig:
    """NovelD (the ``noveld`` section): the NovelD paper's constants, as the thesis uses them."""

    alpha: float = option(0.5, "weight of the current state's novelty subtracted from the next's", ge=0.0)
    beta: float = option(0.0, "lower clamp of the novelty difference")



@dataclasses.dataclass(frozen=True)
class E3BConfig:
    """E3B (the ``e3b`` section): encoder size and ridge are the thesis' (5.1)."""

    hidden: tuple[int, ...] = widths((256, 256), "hidden widths of the encoder phi")
    # each env holds a d x d float32 matrix: 64 MiB at d = 4096
    feature_dim: int = option(256, "size d of phi(s), and of the per-env d x d inverse matrix", ge=1, le=4096)
    inverse_hidden: tuple[int, ...] = widths((256,), "hidden widths of the inverse-dynamics head")
    ridge: float = option(0.1, "lambda: C starts at lambda I", gt=0.0)
    learning_rate: float = option(3e-4, "Adam step size of encoder and inverse-dynamics head", gt=0.0, le=1.0)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the matrix products of embed, update and episodic_bonus; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "inverse_hidden", tuple(int(h) for h in self.inverse_hidden))
        check_matmul_precision(self.matmul_precision)

