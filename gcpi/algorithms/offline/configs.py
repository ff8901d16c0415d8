"""The config dataclasses of the offline learners (the ``iql``, ``cql`` and ``gcivl`` sections), in a module that
imports no JAX: validating an experiment file reads them. The learners' modules re-export them."""

from __future__ import annotations

import dataclasses

from gcpi._fields import option, widths
from gcpi.algorithms.configs import MatmulPrecision, check_matmul_precision


@dataclasses.dataclass(frozen=True)
class IQLConfig:
    """IQL (the ``iql`` section): the thesis' expectile (5.3.1), otherwise the IQL authors' AntMaze settings."""

    hidden: tuple[int, ...] = widths((256, 256), "hidden widths of the actor, each Q and V")
    expectile: float = option(0.8, "tau of V's expectile regression (thesis: 0.8; paper: 0.7 locomotion, 0.9 "
                              "AntMaze)", gt=0.0, lt=1.0)
    beta: float = option(10.0, "inverse temperature of the advantage weights exp(beta * A) (thesis tried 10, 1, "
                         "0.1)", gt=0.0, le=1000.0)
    max_weight: float = option(100.0, "advantage weights are clipped at this (the authors' code: 100)", gt=0.0)
    gamma: float = option(0.99, "discount", ge=0.0, le=1.0)
    polyak: float = option(0.005, "target-Q averaging rate", gt=0.0, le=1.0)
    learning_rate: float = option(3e-4, "Adam step size (actor, Q, V)", gt=0.0, le=1.0)
    actor_decay_updates: int = option(
        0, "updates of the actor's cosine step-size decay (the authors' code: the run's length); 0 = constant",
        ge=0, le=10**12)
    batch_size: int = option(256, "dataset transitions per update (the authors' code: 256)", ge=1, le=65_536)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_matmul_precision(self.matmul_precision)


@dataclasses.dataclass(frozen=True)
class CQLConfig:
    """CQL's penalty on TQC's critics (the ``cql`` section): the CQL paper's weight, the thesis' 4 sampled actions."""

    alpha: float = option(5.0, "weight of the conservative penalty (CQL paper, Gym tasks: 5); 0 = plain "
                          "offline TQC", ge=0.0, le=1000.0)
    n_actions: int = option(4, "actions sampled per state for the logsumexp, from each of the uniform box, "
                            "pi(s) and pi(s') (CQL paper: 10; thesis: 4)", ge=1, le=1024)
    temperature: float = option(1.0, "temperature of the logsumexp over sampled actions (CQL's code: 1)",
                                gt=0.0, le=100.0)


@dataclasses.dataclass(frozen=True)
class GCIVLConfig:
    """GCIVL (the ``gcivl`` section): OGBench's goal-conditioned implicit V-learning, its defaults."""

    hidden: tuple[int, ...] = widths((512, 512, 512), "hidden widths of the actor and of each V (OGBench: 3x512)")
    layer_norm: bool = option(True, "a LayerNorm after every hidden layer of the values (OGBench: true)")
    expectile: float = option(0.9, "tau of the values' expectile regression (OGBench: 0.9)", gt=0.0, lt=1.0)
    alpha: float = option(10.0, "AWR temperature: advantage weights exp(alpha * A) (OGBench: 10)", gt=0.0, le=1000.0)
    max_weight: float = option(100.0, "advantage weights are clipped at this (OGBench: 100)", gt=0.0)
    discount: float = option(0.99, "discount; also the geometric future goals' (OGBench: 0.99)", gt=0.0, lt=1.0)
    polyak: float = option(0.005, "target-V averaging rate (OGBench's tau)", gt=0.0, le=1.0)
    learning_rate: float = option(3e-4, "Adam step size (actor and values)", gt=0.0, le=1.0)
    batch_size: int = option(1024, "dataset transitions per update (OGBench: 1024)", ge=1, le=65_536)
    p_curgoal: float = option(0.2, "value goals: the share that is the state itself (reward 0, the episode ends)",
                              ge=0.0, le=1.0)
    p_trajgoal: float = option(0.5, "value goals: the share from the same episode's future (geometric offsets)",
                               ge=0.0, le=1.0)
    p_randomgoal: float = option(0.3, "value goals: the share of random dataset states", ge=0.0, le=1.0)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if abs(self.p_curgoal + self.p_trajgoal + self.p_randomgoal - 1.0) > 1e-6:
            raise ValueError("p_curgoal + p_trajgoal + p_randomgoal must be 1")
        check_matmul_precision(self.matmul_precision)
