"""The encoder ``z = f(s)`` of the representation learners (thesis 4.2 and 5.2).

* ``f``: ReLU layers (3x256, thesis 4.2), then a linear layer to ``z_dim``; with ``tanh`` the output is
  squashed into [-1, 1] per dimension (thesis 4.2: it keeps SimCLR's ever-growing representations in
  check).
* Input normalisation by the dataset's statistics: ``f`` sees ``(s - mean) / std`` with ``mean``, ``std``
  given at ``init`` (the represent phase computes them over the dataset) and kept in the parameters.
  A dimension whose std is below ``1e-8`` (constant in the dataset) is divided by 1 instead
  (scikit-learn's ``StandardScaler`` rule), so states off the dataset stay finite.
* :class:`EncoderParams` is everything ``f`` needs: the network's weights, ``mean``, ``std`` and the tanh
  flag (an array, so a checkpoint of the parameters alone carries it); layer widths are read from the
  weights' shapes. The goal phase therefore rebuilds ``f`` as ``encode(params, obs)`` with no config.

The thesis does not give ``z_dim``; 32 is this project's default (a compression of the 29-d AntMaze
state, as HILP's 32-d ``phi``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gcpi.algorithms.networks import MLP
from gcpi.algorithms.representation.configs import EncoderConfig

MIN_STD = 1e-8
"""A dataset std below this is replaced by 1 (the dimension is constant in the dataset)."""


@struct.dataclass
class EncoderParams:
    """Weights of ``f`` (flax ``Dense_i`` params), the input statistics and the tanh flag: all of ``f``."""

    net: dict
    mean: jax.Array  # (obs_dim,)
    std: jax.Array  # (obs_dim,), every entry >= MIN_STD
    tanh: jax.Array  # () bool


def init(key: jax.Array, mean: Any, std: Any, config: EncoderConfig | None = None) -> EncoderParams:
    """Fresh weights for observations with dataset statistics ``mean``, ``std`` (each ``(obs_dim,)``)."""
    config = config or EncoderConfig()
    mean = jnp.asarray(mean, jnp.float32)
    std = jnp.asarray(std, jnp.float32)
    if mean.ndim != 1 or mean.shape != std.shape:
        raise ValueError(f"mean and std must be vectors of one shape, got {mean.shape} and {std.shape}")
    net = MLP(config.hidden, config.z_dim).init(key, jnp.zeros((1, mean.shape[0])))["params"]
    std = jnp.where(std < MIN_STD, 1.0, std)
    return EncoderParams(net=net, mean=mean, std=std, tanh=jnp.asarray(config.tanh))


def _widths(net: dict) -> tuple[tuple[int, ...], int]:
    """Hidden widths and output size of an ``MLP``'s params, read from the kernels' shapes."""
    kernels = [net[f"Dense_{i}"]["kernel"] for i in range(len(net))]
    return tuple(int(k.shape[1]) for k in kernels[:-1]), int(kernels[-1].shape[1])


def apply_net(net: dict, x: jax.Array) -> jax.Array:
    """The ReLU network of ``net`` (an ``MLP``'s params) on ``x``: ``(..., out)``; widths from the shapes."""
    hidden, out = _widths(net)
    return MLP(hidden, out).apply({"params": net}, x)


def encode(params: EncoderParams, obs: jax.Array) -> jax.Array:
    """``z = f(s)`` of raw observations ``(..., obs_dim)``: ``(..., z_dim)``. Pure; jit it at the caller."""
    x = (obs - params.mean) / params.std  # (..., obs_dim)
    y = apply_net(params.net, x)  # (..., z_dim)
    return jnp.where(params.tanh, jnp.tanh(y), y)


def architecture(params: EncoderParams) -> dict[str, Any]:
    """What a manifest records of ``f``: ``obs_dim``, ``hidden``, ``z_dim``, ``tanh``."""
    hidden, out = _widths(params.net)
    return {"obs_dim": int(params.mean.shape[-1]), "hidden": list(hidden), "z_dim": out,
            "tanh": bool(np.asarray(params.tanh))}


def to_state_dict(params: EncoderParams) -> dict[str, Any]:
    """``params`` as nested numpy arrays (``net``, ``mean``, ``std``, ``tanh``), e.g. for msgpack."""
    return {"net": jax.tree.map(np.asarray, params.net), "mean": np.asarray(params.mean),
            "std": np.asarray(params.std), "tanh": np.asarray(params.tanh)}


def from_state_dict(state: dict[str, Any]) -> EncoderParams:
    """The :class:`EncoderParams` of a :func:`to_state_dict` (e.g. read back from msgpack)."""
    return EncoderParams(
        net=jax.tree.map(jnp.asarray, dict(state["net"])), mean=jnp.asarray(state["mean"], jnp.float32),
        std=jnp.asarray(state["std"], jnp.float32), tanh=jnp.asarray(state["tanh"], bool))


def squared_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """Pairwise ``||a_i - b_j||^2`` of ``(n, d)`` and ``(m, d)``: ``(n, m)``, via one matmul, clipped at 0.

    Both sets are first shifted by their common mean (distances do not change), which keeps the
    expansion ``|a|^2 + |b|^2 - 2 a.b`` from cancelling when the points sit far from the origin."""
    centre = jax.lax.stop_gradient((jnp.sum(a, axis=0) + jnp.sum(b, axis=0)) / (a.shape[0] + b.shape[0]))  # (d,)
    a, b = a - centre, b - centre
    sq = jnp.sum(a * a, axis=-1)[:, None] + jnp.sum(b * b, axis=-1)[None, :]  # (n, m)
    return jnp.maximum(sq - 2.0 * a @ b.T, 0.0)  # (n, m)
