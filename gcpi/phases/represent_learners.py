"""The represent phase's learners behind one interface, and how their batches are drawn from a dataset.

Each learner (SimCLR, temporal distance, inverse dynamics, the expectile distance) becomes a
:class:`Learner`: ``init(key)`` for one seed, its pure ``update``, the encoder ``f`` of a state, and a
``plan`` saying which dataset rows one update's batch takes. An epoch passes every *unit* once (a
transition; for the temporal distance, whose batch is one episode, an episode) in an order fixed by
``(seed, epoch)``; a batch's other draws (SimCLR's k, HILP's goals, the episode's subset, negatives)
come from a generator seeded by ``(seed, update)``. So a batch depends only on its seed and its update
number: a resumed run, a run with another K, and one seed of a vmapped run see the same batches as a
fresh single-seed run.

:func:`chunk_batches` turns K updates of S seeds into one gather per batch field (the dataset is
memory-mapped; rows are copied once) and stacks them as ``(S, K, ...)``; :func:`train_chunk` runs them
as one dispatch: ``vmap`` over seeds of a ``lax.scan`` over updates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gcpi.algorithms.representation import encoder, expectile, inverse_dynamics, negatives, simclr
from gcpi.algorithms.representation import temporal_distance as td
from gcpi.algorithms.representation.encoder import EncoderParams
from gcpi.algorithms.representation.gmm import GaussianMixtureArrays
from gcpi.data.store import Dataset
from gcpi.envs.layouts import Layout

_STATS_CHUNK = 1 << 20  # rows per pass of the dataset statistics
_encode = jax.jit(encoder.encode)


@dataclasses.dataclass(frozen=True)
class Plan:
    """One update's batch before the gather: ``gathers`` maps a batch key to (dataset field, rows);
    ``extras`` are arrays drawn on the host (times, masks, uniform negatives)."""

    gathers: dict[str, tuple[str, np.ndarray]]
    extras: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Learner:
    """A representation learner as the phase's loop drives it."""

    init: Callable[[jax.Array], Any]  # PRNG key -> one seed's state
    update: Callable[[Any, dict], tuple[Any, dict]]  # pure, jitted: (state, batch) -> (state, metrics)
    encoder: Callable[[Any], EncoderParams]  # one seed's state -> f
    units: int  # what an epoch passes once: transitions, or episodes
    batch_units: int  # units per update
    plan: Callable[[np.random.Generator, np.ndarray], Plan]  # (rng, this update's units) -> the rows
    samples: int  # states one update of one seed encodes (its throughput unit)
    assemble: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]] = lambda batch: batch

    @property
    def updates_per_epoch(self) -> int:
        """Whole batches per epoch (the remainder short of a batch waits for the next shuffle)."""
        return max(1, self.units // self.batch_units)


# -- dataset statistics -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Stats:
    """Per-dimension mean, std (population), min and max of the dataset's states (float64)."""

    mean: np.ndarray
    std: np.ndarray
    low: np.ndarray
    high: np.ndarray


def dataset_stats(ds: Dataset) -> Stats:
    """Statistics of every ``obs`` of ``ds`` in one chunked pass, merged exactly (Chan et al.'s pairwise
    update of mean and squared deviations, float64), so 10^8 states lose nothing to rounding."""
    count, mean, m2 = 0, np.zeros(ds.obs_dim), np.zeros(ds.obs_dim)
    low, high = np.full(ds.obs_dim, np.inf), np.full(ds.obs_dim, -np.inf)
    for start in range(0, len(ds), _STATS_CHUNK):
        x = ds.gather("obs", np.arange(start, min(start + _STATS_CHUNK, len(ds)))).astype(np.float64)
        n, m = len(x), x.mean(axis=0)
        delta = m - mean
        m2 += ((x - m) ** 2).sum(axis=0) + delta**2 * count * n / (count + n)
        mean += delta * n / (count + n)
        count += n
        low, high = np.minimum(low, x.min(axis=0)), np.maximum(high, x.max(axis=0))
    if count == 0:
        raise ValueError(f"dataset {ds.root} holds no transitions")
    bad = np.flatnonzero(~np.isfinite(mean) | ~np.isfinite(m2))
    if len(bad):  # one NaN or inf state would make every normalised input, and so every update, NaN
        raise ValueError(f"dataset {ds.root} holds non-finite states (obs dimensions {bad.tolist()})")
    return Stats(mean, np.sqrt(m2 / count), low, high)


# -- epochs and batches -----------------------------------------------------------------------------


def update_rng(seed: int, update: int) -> np.random.Generator:
    """The generator of update ``update``'s draws for ``seed``: a function of both alone."""
    return np.random.default_rng([seed, 1, update])


class EpochOrder:
    """Which units each update takes: epoch ``e`` of ``seed`` is a permutation seeded by ``(seed, e)``."""

    def __init__(self, units: int, batch_units: int) -> None:
        self.units, self.batch_units = units, batch_units
        self.per_epoch = max(1, units // batch_units)
        self._cached: dict[int, tuple[int, np.ndarray]] = {}  # seed -> (epoch, permutation)

    def _permutation(self, seed: int, epoch: int) -> np.ndarray:
        cached = self._cached.get(seed)
        if cached is None or cached[0] != epoch:
            dtype = np.int32 if self.units < 2**31 else np.int64  # 400 MB, not 800, for 10^8 transitions
            cached = (epoch, np.random.default_rng([seed, 0, epoch]).permutation(np.arange(self.units, dtype=dtype)))
            self._cached[seed] = cached
        return cached[1]

    def units_of(self, seed: int, update: int) -> np.ndarray:
        """The units of update ``update`` (0-based): ``(batch_units,)`` int64, wrapping round a small epoch."""
        epoch, position = divmod(update, self.per_epoch)
        where = (position * self.batch_units + np.arange(self.batch_units)) % self.units
        return self._permutation(seed, epoch)[where].astype(np.int64)


def chunk_batches(learner: Learner, ds: Dataset, order: EpochOrder, seeds: Sequence[int], start: int,
                  count: int) -> dict[str, np.ndarray]:
    """The batches of updates ``start .. start + count - 1`` for every seed, stacked ``(S, K, ...)``:
    one gather per batch key over all of them."""
    plans = [[learner.plan(update_rng(seed, u), order.units_of(seed, u)) for u in range(start, start + count)]
             for seed in seeds]
    first = plans[0][0]
    batch: dict[str, np.ndarray] = {}
    for key, (field, rows) in first.gathers.items():
        every = np.concatenate([p.gathers[key][1].reshape(-1) for row in plans for p in row])
        values = ds.gather(field, every)
        batch[key] = values.reshape(len(seeds), count, *rows.shape, *values.shape[1:])
    for key in first.extras:
        batch[key] = np.stack([np.stack([p.extras[key] for p in row]) for row in plans])
    return learner.assemble(batch)


@partial(jax.jit, static_argnums=0)
def train_chunk(update: Callable, states: Any, batches: dict[str, jax.Array]) -> tuple[Any, dict[str, jax.Array]]:
    """K updates of S seeds in one dispatch: ``vmap`` over seeds of a ``lax.scan`` over updates; the
    metrics are each seed's means over the K updates, ``(S,)`` each."""

    def one_seed(state: Any, seed_batches: dict[str, jax.Array]) -> tuple[Any, dict[str, jax.Array]]:
        state, metrics = jax.lax.scan(update, state, seed_batches)
        return state, jax.tree_util.tree_map(jnp.mean, metrics)

    return jax.vmap(one_seed)(states, batches)


def seed_slice(states: Any, i: int) -> Any:
    """Seed ``i``'s state out of a vmapped one."""
    return jax.tree_util.tree_map(lambda x: x[i], states)


# -- negatives (temporal distance) ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class NegativeSource:
    """How each temporal-distance batch gets its ``n`` negatives (thesis 5.2.2, :mod:`negatives`)."""

    kind: str  # cheated | random | uniform | gmm
    n: int
    n_transitions: int
    layout: Layout
    box: negatives.Box
    keep: float = 0.2
    gmm: GaussianMixtureArrays | None = None

    def plan(self, rng: np.random.Generator) -> tuple[dict[str, tuple[str, np.ndarray]], dict[str, np.ndarray]]:
        """Rows to gather and host arrays for one batch's negatives."""
        if self.kind in ("random", "cheated"):
            rows = rng.integers(0, self.n_transitions, size=self.n)
            extras = {"negatives_xy": negatives.blocked_xy(rng, self.n, self.layout)} if self.kind == "cheated" else {}
            return {"negatives": ("obs", rows)}, extras
        if self.kind == "uniform":
            return {}, {"negatives": negatives.uniform_negatives(rng, self.n, self.box)}
        assert self.gmm is not None, "gmm negatives need a fitted GMM"
        return {}, {"negatives": negatives.gmm_negatives(rng, self.n, self.box, self.gmm.log_likelihood, self.keep)}


def _with_cheated_xy(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Cheated negatives: dataset states moved to x, y in the blocked cells (drawn beside them)."""
    xy = batch.pop("negatives_xy", None)
    if xy is not None:
        batch["negatives"] = batch["negatives"].copy()
        batch["negatives"][..., :2] = xy
    return batch


# -- the learners -----------------------------------------------------------------------------------


def simclr_learner(ds: Dataset, stats: Stats, config: simclr.SimCLRConfig,
                   encoder_config: encoder.EncoderConfig) -> Learner:
    """SimCLR: anchors are an epoch's transitions, positives ``s_{t+k}`` of the same episode."""

    def plan(rng: np.random.Generator, index: np.ndarray) -> Plan:
        positive, _, _ = ds.pair_rows(rng, index, config.max_k)
        return Plan({"anchor": ("obs", index), "positive": ("next_obs", positive)}, {})

    return Learner(init=lambda key: simclr.init(key, stats.mean, stats.std, config, encoder_config),
                   update=simclr.update, encoder=lambda state: state.encoder, units=len(ds),
                   batch_units=config.batch_size, plan=plan, samples=2 * config.batch_size)


def inverse_dynamics_learner(ds: Dataset, stats: Stats, config: inverse_dynamics.InverseDynamicsConfig,
                             encoder_config: encoder.EncoderConfig) -> Learner:
    """Inverse dynamics: an epoch's transitions (s, a, s')."""

    def plan(rng: np.random.Generator, index: np.ndarray) -> Plan:
        return Plan({"obs": ("obs", index), "action": ("action", index), "next_obs": ("next_obs", index)}, {})

    return Learner(init=lambda key: inverse_dynamics.init(key, stats.mean, stats.std, ds.act_dim, config,
                                                          encoder_config),
                   update=inverse_dynamics.update, encoder=lambda state: state.encoder, units=len(ds),
                   batch_units=config.batch_size, plan=plan, samples=2 * config.batch_size)


def expectile_learner(ds: Dataset, stats: Stats, config: expectile.ExpectileConfig) -> Learner:
    """HILP's expectile distance: an epoch's transitions with hindsight goals; ``f`` is ``phi_1``."""

    def plan(rng: np.random.Generator, index: np.ndarray) -> Plan:
        rows = expectile.goal_rows(ds, rng, index, config)
        return Plan({"obs": ("obs", rows["index"]), "next_obs": ("next_obs", rows["index"]),
                     "goal_next_obs": ("next_obs", rows["future"]), "goal_obs": ("obs", rows["from_obs"])},
                    {"episode_goal": rows["episode_goal"], "reached": rows["reached"]})

    def assemble(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return expectile.assemble_goals(batch, batch["episode_goal"], batch["reached"])

    return Learner(init=lambda key: expectile.init(key, ds.obs_dim, config, stats.mean, stats.std),
                   update=expectile.update,
                   encoder=lambda state: encoder.from_state_dict(expectile.encoder_state_dict(state)),
                   units=len(ds), batch_units=config.batch_size, plan=plan, assemble=assemble,
                   samples=3 * config.batch_size)


def temporal_distance_learner(ds: Dataset, stats: Stats, config: td.TemporalDistanceConfig,
                              encoder_config: encoder.EncoderConfig,
                              negative_source: NegativeSource | None) -> Learner:
    """Temporal distance: one episode per update (an epoch passes every episode once), plus negatives."""

    def plan(rng: np.random.Generator, index: np.ndarray) -> Plan:
        position = int(index[0])
        start, length = int(ds.episode_starts[position]), int(ds.episode_lengths[position])
        time, valid = td.episode_indices(rng, length, config.n_states)
        gathers, extras = {"obs": ("obs", start + time)}, {"time": time.astype(np.int32), "valid": valid}
        if negative_source is not None:
            more_gathers, more_extras = negative_source.plan(rng)
            gathers.update(more_gathers)
            extras.update(more_extras)
        return Plan(gathers, extras)

    return Learner(init=lambda key: td.init(key, stats.mean, stats.std, config, encoder_config),
                   update=td.update, encoder=lambda state: state.encoder, units=ds.n_episodes, batch_units=1,
                   plan=plan, assemble=_with_cheated_xy,
                   samples=config.n_states + (negative_source.n if negative_source else 0))


def encode_fn(params: EncoderParams) -> Callable[[np.ndarray], np.ndarray]:
    """``f`` as a host function over states ``(N, D)`` -> ``(N, z_dim)`` float64, in chunks of 65536."""
    def encode(states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, np.float32)
        parts = [np.asarray(_encode(params, states[i:i + 65536])) for i in range(0, len(states), 65536)]
        return np.concatenate(parts).astype(np.float64) if parts else np.zeros((0, 1))

    return encode
