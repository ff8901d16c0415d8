"""A replay buffer that lives on the device: a pytree of ring arrays, written and sampled inside jit.

Transitions are dicts of arrays with a leading batch axis: ``obs``, ``action``, ``reward``,
``next_obs`` and ``done`` (1.0 where the episode *terminated*: a time-limit truncation still
bootstraps). ``add`` takes any number of transitions at once, so N parallel envs insert in one call.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

FIELDS = ("obs", "action", "reward", "next_obs", "done")


@struct.dataclass
class ReplayBuffer:
    """Ring storage of ``capacity`` transitions; ``size`` counts the valid rows, ``ptr`` the next write."""

    data: dict[str, jax.Array]
    ptr: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return self.data["reward"].shape[0]


def init(capacity: int, obs_dim: int, act_dim: int, dtype=jnp.float32) -> ReplayBuffer:
    """An empty buffer for ``capacity`` transitions of the given dimensions."""
    if capacity <= 0:
        raise ValueError(f"capacity must be positive, got {capacity}")
    shapes = {"obs": (obs_dim,), "action": (act_dim,), "reward": (), "next_obs": (obs_dim,), "done": ()}
    data = {k: jnp.zeros((capacity, *shape), dtype) for k, shape in shapes.items()}
    return ReplayBuffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: ReplayBuffer, transitions: Mapping[str, jax.Array]) -> ReplayBuffer:
    """Write a batch of transitions (leading axis n <= capacity) at the ring pointer."""
    n = np.shape(transitions["reward"])[0]
    idx = (buffer.ptr + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    data = {k: buffer.data[k].at[idx].set(jnp.asarray(transitions[k], buffer.data[k].dtype)) for k in FIELDS}
    return ReplayBuffer(
        data=data,
        ptr=(buffer.ptr + n) % buffer.capacity,
        size=jnp.minimum(buffer.size + n, buffer.capacity),
    )


add_inplace = jax.jit(add, donate_argnums=0)
"""``add`` that writes into the given buffer's memory (donated: the argument is consumed)."""


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """A uniform batch (with replacement) of the valid rows; call it inside jit."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return {k: v[idx] for k, v in buffer.data.items()}


def valid(buffer: ReplayBuffer) -> dict[str, jax.Array]:
    """The valid rows in insertion order (host-side use: checkpoints and inspection)."""
    size, ptr, cap = int(buffer.size), int(buffer.ptr), buffer.capacity
    order = jnp.arange(size) if size < cap else (jnp.arange(cap) + ptr) % cap
    return {k: v[order] for k, v in buffer.data.items()}
