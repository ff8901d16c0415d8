"""The config dataclasses of the representation learners (the ``encoder``, ``simclr``, ``temporal_distance``,
``inverse_dynamics``, ``expectile`` and ``gmm`` sections), in a module that imports neither JAX nor
scikit-learn: validating an experiment file reads them. Each learner's module re-exports its own
(``from gcpi.algorithms.representation.simclr import SimCLRConfig`` works as before).
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

from gcpi._fields import MAX_WIDTH, option, widths
from gcpi.algorithms.configs import MatmulPrecision, check_matmul_precision


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """The encoder f(s) (the ``encoder`` section): 3x256 ReLU (thesis 4.2), linear to ``z_dim``, optional tanh."""

    hidden: tuple[int, ...] = widths((256,) * 3, "hidden widths of the encoder f")
    z_dim: int = option(32, "size of the representation z = f(s)", ge=1, le=MAX_WIDTH)
    tanh: bool = option(False, "squash z into [-1, 1] with tanh (thesis 4.2: keeps SimCLR's z from growing)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))



MAX_BATCH = 16_384
"""The largest batch of positive pairs: the thesis' 16382, rounded up (the 2N x 2N matrix is 4 GiB)."""


@dataclasses.dataclass(frozen=True)
class SimCLRConfig:
    """SimCLR (the ``simclr`` section): batch, temperature and head are the thesis' (4.2, 5.2.1)."""

    temperature: float = option(0.1, "tau of NT-Xent (thesis 4.2's best: 0.1; its final model: 1.5)", gt=0.0, le=100.0)
    similarity: Literal["cosine", "euclidean"] = option("cosine", "sim of NT-Xent: cosine (eq. 2.12) or negative Euclidean distance")
    batch_size: int = option(512, "positive pairs N per update, 2N states (thesis: 512 to 16382)", ge=2, le=MAX_BATCH)
    max_k: int = option(1, "positives (s_t, s_t+k) with k uniform in 1..max_k (thesis: 1 to 4)", ge=1, le=1000)
    projection_hidden: tuple[int, ...] = widths((256,), "hidden widths of the projection head g (thesis: 1x256)")
    projection_dim: int = option(128, "output size of the projection head g (SimCLR paper: 128)", ge=1, le=MAX_WIDTH)
    learning_rate: float = option(3e-4, "Adam step size of encoder and head", gt=0.0, le=1.0)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' and the loss's matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "projection_hidden", tuple(int(h) for h in self.projection_hidden))
        if self.similarity not in ("cosine", "euclidean"):
            raise ValueError(f"similarity must be 'cosine' or 'euclidean', got {self.similarity!r}")
        check_matmul_precision(self.matmul_precision)



MAX_STATES = 16_384
"""The most states of one batch (the L x L matrix is 1 GiB in float32 at this size)."""


@dataclasses.dataclass(frozen=True)
class TemporalDistanceConfig:
    """Temporal distance (the ``temporal_distance`` section): one episode per batch, negatives at 1000 (5.2.2)."""

    n_states: int = option(
        1000, "states per batch, all from one episode (thesis: the whole 1000-step episode)", ge=2, le=MAX_STATES)
    negative_distance: float = option(
        1000.0, "target squared distance from every episode state to every negative (thesis: 1000, its "
        "episode length; keep it above the longest episode)", gt=0.0)
    negative_weight: float = option(
        1.0, "scale of the negatives' terms (1 = the thesis: each matrix entry one term)", ge=0.0, le=1e6)
    learning_rate: float = option(3e-4, "Adam step size of the encoder", gt=0.0, le=1.0)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the encoder's and the distances' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        check_matmul_precision(self.matmul_precision)



@dataclasses.dataclass(frozen=True)
class InverseDynamicsConfig:
    """Inverse dynamics (the ``inverse_dynamics`` section): the ICM head's size, the thesis' step size."""

    head_hidden: tuple[int, ...] = widths((256,), "hidden widths of the head g([z_t, z_t+1]) -> a_t")
    learning_rate: float = option(3e-4, "Adam step size of encoder and head", gt=0.0, le=1.0)
    batch_size: int = option(512, "transitions per update (the thesis' batch everywhere)", ge=1, le=65_536)
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "head_hidden", tuple(int(h) for h in self.head_hidden))
        check_matmul_precision(self.matmul_precision)



@dataclasses.dataclass(frozen=True)
class ExpectileConfig:
    """HILP's expectile temporal distance (the ``expectile`` section): defaults are the HILP code's."""

    hidden: tuple[int, ...] = widths((512, 512, 512), "hidden widths of each phi network")
    latent_dim: int = option(32, "size of the representation z = phi(s)", ge=1, le=MAX_WIDTH)
    expectile: float = option(0.95, "expectile tau of the TD loss; near 1 = shortest paths in the data",
                              gt=0.0, lt=1.0)
    discount: float = option(
        0.99, "discount gamma: -V saturates past ~1/(1-gamma) steps, so pick 1/(1-gamma) above the "
        "longest path (in env steps) the distance must order; also the geometric goal offsets' gamma",
        gt=0.0, lt=1.0)
    polyak: float = option(
        0.005, "target-network averaging rate; a k-step distance needs roughly k / polyak updates",
        gt=0.0, le=1.0)
    learning_rate: float = option(3e-4, "Adam step size", gt=0.0, le=1.0)
    batch_size: int = option(1024, "transitions per update", ge=1, le=65_536)
    p_trajgoal: float = option(0.625, "share of goals from the same episode's future", ge=0.0, le=1.0)
    p_randomgoal: float = option(0.375, "share of goals drawn uniformly from the dataset", ge=0.0, le=1.0)
    p_currgoal: float = option(0.0, "share of goals equal to the state itself (reached)", ge=0.0, le=1.0)
    geometric_goals: bool = option(
        True, "episode goals k ~ Geometric(1 - discount) steps ahead (HILP); false = uniform over the rest")
    matmul_precision: MatmulPrecision = option(
        "float32", "precision of the networks' matrix products; float32 = as on a CPU")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if abs(self.p_trajgoal + self.p_randomgoal + self.p_currgoal - 1.0) > 1e-6:
            raise ValueError("p_trajgoal + p_randomgoal + p_currgoal must be 1")
        check_matmul_precision(self.matmul_precision)



CovarianceType = Literal["full", "spherical", "diag", "tied"]
COVARIANCE_TYPES: tuple[str, ...] = get_args(CovarianceType)


@dataclasses.dataclass(frozen=True)
class GMMConfig:
    """The GMM grid of the thesis (section 5.2): components x covariance types, ranked by BIC."""

    n_components: tuple[int, ...] = option(
        (100, 300, 500), "mixture sizes of the grid", ge=1, le=100_000, max_length=64)
    covariance_types: tuple[CovarianceType, ...] = option(
        ("full", "spherical", "diag", "tied"), "covariance types of the grid", max_length=4)
    max_iter: int = option(200, "EM iterations per fit at most", ge=1, le=100_000)
    max_samples: int = option(1_000_000, "dataset states the mixture is fitted to, at most", ge=1,
                              le=10**9)
    tol: float = option(1e-3, "EM stops when the lower bound gains less than this", gt=0.0)
    reg_covar: float = option(1e-6, "added to the covariances' diagonal", ge=0.0)
    n_init: int = option(1, "EM restarts per grid point (the best is kept)", ge=1, le=100)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_components", tuple(int(k) for k in self.n_components))
        object.__setattr__(self, "covariance_types", tuple(self.covariance_types))
        if not self.n_components or not self.covariance_types:
            raise ValueError("the grid needs at least one n_components and one covariance type")
        unknown = set(self.covariance_types) - set(COVARIANCE_TYPES)
        if unknown:
            raise ValueError(f"unknown covariance type(s) {sorted(unknown)}; expected {COVARIANCE_TYPES}")

    def grid(self) -> list[tuple[int, str]]:
        """Every ``(n_components, covariance_type)`` pair, in the order given."""
        return [(k, c) for k in self.n_components for c in self.covariance_types]

