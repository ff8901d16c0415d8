"""The networks and the precision pin every learner shares: a ReLU MLP and ``pinned_precision``.

Every matrix product of a learner's update runs at its config's ``matmul_precision`` (default full
float32), pinned when it is traced: on recent NVIDIA GPUs JAX's default lets float32 dots run as TF32 (a
10-bit mantissa), so a GPU worker would otherwise not compute what the CPU tests check.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import wraps
from typing import Any, TypeVar

import flax.linen as nn
import jax

_F = TypeVar("_F", bound=Callable[..., Any])


def pinned_precision(fn: _F) -> _F:
    """``fn(state, ...)`` traced under ``jax.default_matmul_precision(state.config.matmul_precision)``.

    Every dot traced inside, backward passes included, then carries that precision explicitly, whatever
    JAX's global default or the caller's context; the config is static, so it is fixed per compilation.
    """

    @wraps(fn)
    def pinned(state: Any, *args: Any, **kwargs: Any) -> Any:
        with jax.default_matmul_precision(state.config.matmul_precision):
            return fn(state, *args, **kwargs)

    return pinned  # type: ignore[return-value]


class MLP(nn.Module):
    """ReLU layers of the given widths, each followed by a LayerNorm when ``layer_norm``, then a linear head."""

    hidden: Sequence[int]
    out: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
            if self.layer_norm:
                x = nn.LayerNorm()(x)
        return nn.Dense(self.out)(x)
