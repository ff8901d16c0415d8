"""Intrinsic rewards of the exploration phase (thesis 2.4 and 5.1): pure JAX, no I/O.

* ``rnd``: Random Network Distillation. Novelty = squared error of a trained predictor (6x256) against
  a fixed random target (4x256) on normalised, clipped observations; reward = novelty(s') divided by
  the running average of the novelty (thesis 2.4; see ``normalizer`` for why not the RND paper's
  return std).
* ``noveld``: NovelD without a visitation count, ``max[r_RND(s') - alpha r_RND(s), beta]``
  (alpha = 0.5, beta = 0).
* ``e3b``: the elliptical episodic bonus ``phi(s')^T C^{-1} phi(s')``, ``C = sum phi phi^T + lambda I``
  over the episode's earlier states (its reset state included), kept per env by Sherman-Morrison
  updates; ``phi`` learned by inverse dynamics; the reward is the bonus over the running std of the
  bonuses (as the E3B authors' code normalises it).
* NovelD + E3B: ``combined_reward(noveld, e3b) = noveld * e3b`` (thesis 5.1), with the normalised E3B bonus.
* ``normalizer``: running mean/std, exact over any run length (observations, E3B bonuses) and the
  running average that scales the RND reward.
* ``motivation``: one method behind the explore phase's two hooks (per env step, per sampled batch).

The off-policy rule. The replay learner (TQC) trains on old transitions, so:

* a bonus that depends on the current predictor (RND, NovelD) is **recomputed when the batch is
  sampled**: the phase calls ``rnd.reward(state, batch["next_obs"])`` (NovelD:
  ``noveld.reward(state, batch["obs"], batch["next_obs"])``) on every sampled batch; storing it would
  keep rewarding states the predictor has since learned;
* an episodic bonus (E3B) is **computed when the step is taken and stored** with the transition: it
  depends on the episode's earlier states, which a sampled transition does not carry; its scale (the
  running std of the bonuses) is applied at sampling time.
* NovelD + E3B multiplies the fresh NovelD term by the stored, scaled E3B bonus at sampling time.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["combined_reward", "e3b", "normalizer", "noveld", "rnd"]


def __getattr__(name: str) -> Any:
    """The learners on first use (they import JAX; their configs, in ``configs``, do not)."""
    if name == "combined_reward":
        return importlib.import_module(f"{__name__}.noveld").combined_reward
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
