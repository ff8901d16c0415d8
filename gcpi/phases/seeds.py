"""Metrics of learners trained as several seeds in one ``vmap`` (the represent and offline phases)."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np


def per_seed(values: list[dict[str, float]], seeds: list[int]) -> dict[str, float]:
    """Each metric's mean over seeds, and with several seeds ``seed_<s>/<metric>`` per seed."""
    out = {k: float(np.mean([v[k] for v in values])) for k in values[0]}
    if len(seeds) > 1:
        out.update({f"seed_{s}/{k}": x for s, v in zip(seeds, values, strict=True) for k, x in v.items()})
    return out


def drain(pending: list[tuple[int, dict[str, Any]]], seeds: list[int], hint: str) -> dict[str, float]:
    """The metrics of the dispatches since the last report (``(updates, {name: (S,) array})`` each, emptied):
    per seed the mean over updates, in one transfer; a metric that is not finite raises, with ``hint``."""
    counts = np.array([k for k, _ in pending], np.float64)
    fetched = jax.device_get([m for _, m in pending])
    pending.clear()
    names = fetched[0].keys()
    values = [{n: float(np.sum(counts * np.array([f[n][i] for f in fetched])) / counts.sum()) for n in names}
              for i in range(len(seeds))]
    for seed, metrics in zip(seeds, values, strict=True):
        if bad := sorted(n for n, v in metrics.items() if not np.isfinite(v)):
            raise FloatingPointError(f"the learner diverged (seed {seed}): {', '.join(bad)} not finite; {hint}")
    return per_seed(values, seeds)
