"""The high-level policy ``pi(sg | s, g)`` of the thesis (section 5.3.3): the subgoal procedure, distilled.

* ``pi``: ReLU layers (3x256, thesis 5.3.3), then a linear head of the state's size (29 in AntMaze):
  from the current state ``s`` and the end goal ``g`` to the next subgoal ``sg``, a state of the same
  dimension, in the original state space (the thesis found it better than the representation space).
* Trained by regression on ``(state, goal, subgoal)`` tuples the goal phase builds from the dataset
  (``s`` and ``g`` from one trajectory, ``sg`` from the subgoal procedure; 50M train, 5M test tuples in
  the thesis), with Adam (step size 3e-4, batch 512) on eq. 5.6::

      L = || sg - pi(s, g) ||^2          (the squared L2 norm: summed over the state's dimensions,
                                          averaged over the batch)

* Normalisation. ``pi`` sees ``((s - mean) / std, (g - mean) / std)``, the dataset's state statistics
  given at :func:`init` (a goal is a state, so both use the same ones; a std below ``1e-8`` is replaced
  by 1, as in :mod:`representation.encoder`), predicts the subgoal in the same normalised units, and
  the output is de-normalised: ``pi(s, g) = mean + std * net(...)``. Why: AntMaze states mix positions
  of several units (up to ~30 in the large maze) with angles and velocities near 0, so raw inputs
  leave the first layer badly conditioned, and a raw output head would have to learn the offsets and
  scales of every dimension before it learns anything else (a fresh net predicts ``mean``, plus noise of
  the order of ``std``, from its first step). The loss is still taken in the raw state space, so it
  is eq. 5.6 as the thesis writes it and its figures (5.34) are comparable: the de-normalisation
  weights each normalised output's error by ``std**2``, i.e. the dimensions that vary most (x, y)
  count most, and a dimension constant in the dataset costs nothing.
* :class:`HighLevelState` holds the network's weights, Adam's state, ``mean``, ``std`` and the update
  count; the config rides along as static data. Layer widths are read from the weights' shapes, so
  :func:`predict` also runs from a :func:`to_state_dict` mapping (a checkpoint) alone.
* Every matrix product of :func:`update`, :func:`update_many` and :func:`evaluate` runs at
  ``matmul_precision`` (default full float32, as on a CPU; see ``tqc.MatmulPrecision``), and so does
  :func:`predict` given a state (from a mapping, full float32).

The rule: ``mean`` and ``std`` are fixed at :func:`init` and no update changes them; the tuples must be
raw states of the dataset the statistics came from, and :func:`predict` returns raw states (feed them
to the reward's encoder as any goal). :func:`loss` and :func:`predict` are pure: jit them at the caller
(or use :data:`predict_jit`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gcpi.algorithms.configs import HighLevelConfig
from gcpi.algorithms.networks import MLP, pinned_precision

MIN_STD = 1e-8
"""A dataset std below this is replaced by 1 (the dimension is constant in the dataset)."""

BATCH_KEYS = ("state", "goal", "subgoal")
"""The arrays of a training batch, each ``(B, state_dim)``."""


@struct.dataclass
class HighLevelState:
    """Weights of ``pi`` (flax ``Dense_i`` params), Adam's state, the state statistics, the update count."""

    params: dict
    opt_state: optax.OptState
    mean: jax.Array  # (state_dim,)
    std: jax.Array  # (state_dim,), every entry >= MIN_STD
    step: jax.Array  # () int32
    config: HighLevelConfig = struct.field(pytree_node=False, default=HighLevelConfig())


def _optimiser(config: HighLevelConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def _widths(params: Mapping[str, Any]) -> tuple[tuple[int, ...], int]:
    """Hidden widths and output size of an ``MLP``'s params, read from the kernels' shapes."""
    kernels = [params[f"Dense_{i}"]["kernel"] for i in range(len(params))]
    return tuple(int(k.shape[1]) for k in kernels[:-1]), int(kernels[-1].shape[1])


def init(key: jax.Array, state_dim: int, mean: Any, std: Any, config: HighLevelConfig | None = None) -> HighLevelState:
    """A fresh policy for ``state_dim``-d states with dataset statistics ``mean``, ``std`` (``(state_dim,)``)."""
    config = config or HighLevelConfig()
    mean = jnp.asarray(mean, jnp.float32)
    std = jnp.asarray(std, jnp.float32)
    if mean.shape != (state_dim,) or std.shape != (state_dim,):
        raise ValueError(f"mean and std must have shape ({state_dim},), got {mean.shape} and {std.shape}")
    params = MLP(config.hidden, state_dim).init(key, jnp.zeros((1, 2 * state_dim)))["params"]
    return HighLevelState(
        params=params,
        opt_state=_optimiser(config).init(params),
        mean=mean,
        std=jnp.where(std < MIN_STD, 1.0, std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def _forward(params: Mapping[str, Any], mean: jax.Array, std: jax.Array, states: jax.Array,
             goals: jax.Array) -> jax.Array:
    """``mean + std * net((s - mean) / std, (g - mean) / std)``: raw subgoals ``(..., state_dim)``."""
    x = jnp.concatenate([(states - mean) / std, (goals - mean) / std], axis=-1)  # (..., 2 state_dim)
    hidden, out = _widths(params)
    return mean + std * MLP(hidden, out).apply({"params": params}, x)  # (..., state_dim)


def predict(state_or_params: HighLevelState | Mapping[str, Any], states: jax.Array, goals: jax.Array) -> jax.Array:
    """Subgoals ``pi(s, g)`` of raw states and goals ``(B, D)``: raw states ``(B, D)``. Pure.

    ``state_or_params`` is a :class:`HighLevelState` (its ``matmul_precision`` is used) or any mapping
    with ``params``, ``mean``, ``std`` (a :func:`to_state_dict`; full float32)."""
    if isinstance(state_or_params, HighLevelState):
        s = state_or_params
        with jax.default_matmul_precision(s.config.matmul_precision):
            return _forward(s.params, s.mean, s.std, states, goals)
    p = state_or_params
    with jax.default_matmul_precision("float32"):
        return _forward(p["params"], jnp.asarray(p["mean"]), jnp.asarray(p["std"]), states, goals)


predict_jit = jax.jit(predict)
""":func:`predict`, jitted."""


def loss(params: Mapping[str, Any], mean: jax.Array, std: jax.Array, states: jax.Array, goals: jax.Array,
         subgoals: jax.Array) -> jax.Array:
    """Eq. 5.6 on a batch: the mean over the batch of ``||sg - pi(s, g)||^2``, in the raw state space. Pure."""
    error = subgoals - _forward(params, mean, std, states, goals)  # (B, D)
    return jnp.mean(jnp.sum(jnp.square(error), axis=-1))


def _step(state: HighLevelState, batch: Mapping[str, jax.Array]) -> tuple[HighLevelState, jax.Array]:
    value, grads = jax.value_and_grad(loss)(state.params, state.mean, state.std, batch["state"], batch["goal"],
                                            batch["subgoal"])
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, state.params)
    new_state = state.replace(params=optax.apply_updates(state.params, updates), opt_state=opt_state,
                              step=state.step + 1)
    return new_state, value


@jax.jit
@pinned_precision
def update(state: HighLevelState, batch: Mapping[str, jax.Array]) -> tuple[HighLevelState, dict[str, jax.Array]]:
    """One Adam step on eq. 5.6 over ``batch`` (``state``, ``goal``, ``subgoal``: each ``(B, D)``).

    Metrics: ``loss``, the batch's loss before the step."""
    new_state, value = _step(state, batch)
    return new_state, {"loss": value}


@jax.jit
@pinned_precision
def update_many(state: HighLevelState, batches: Mapping[str, jax.Array]) -> tuple[HighLevelState, dict[str, jax.Array]]:
    """``K`` Adam steps in one dispatch (a ``lax.scan``) over stacked batches (each ``(K, B, D)``).

    The same steps as ``K`` calls of :func:`update`, in order. Metrics: ``loss``, the mean of the ``K``
    pre-step batch losses."""
    new_state, values = jax.lax.scan(_step, state, dict(batches))
    return new_state, {"loss": jnp.mean(values)}


@jax.jit
@pinned_precision
def evaluate(state: HighLevelState, batch: Mapping[str, jax.Array]) -> jax.Array:
    """Eq. 5.6 on a (test) batch, no update: a scalar."""
    return loss(state.params, state.mean, state.std, batch["state"], batch["goal"], batch["subgoal"])


def to_state_dict(state: HighLevelState) -> dict[str, Any]:
    """``state`` as nested numpy arrays (``params``, ``opt_state``, ``mean``, ``std``, ``step``), for msgpack."""
    return jax.tree.map(np.asarray, flax.serialization.to_state_dict(state))


def from_state_dict(saved: Mapping[str, Any], config: HighLevelConfig | None = None) -> HighLevelState:
    """The :class:`HighLevelState` of a :func:`to_state_dict` (e.g. read back from msgpack).

    ``config`` rides along as the static config (the default one, with the saved widths, where
    ``None``); its ``hidden`` must match the saved weights."""
    params = dict(saved["params"])
    hidden, state_dim = _widths(params)
    config = config or HighLevelConfig(hidden=hidden)
    if config.hidden != hidden:
        raise ValueError(f"config.hidden {config.hidden} does not match the saved weights' widths {hidden}")
    mean = np.asarray(saved["mean"], np.float32)
    if mean.shape != (state_dim,):
        raise ValueError(f"saved mean has shape {mean.shape}, the weights predict {state_dim}-d states")
    template = init(jax.random.PRNGKey(0), state_dim, np.zeros(state_dim), np.ones(state_dim), config)
    restored = flax.serialization.from_state_dict(template, dict(saved))
    return jax.tree.map(jnp.asarray, restored)
