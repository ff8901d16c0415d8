"""NovelD (Zhang et al., 2021) on top of RND, as in thesis section 5.1, and its product with E3B.

* ``r_NovelD = max[r_RND(s') - alpha * r_RND(s), beta]`` with alpha = 0.5, beta = 0 (the NovelD
  paper's values). ``r_RND`` is the normalised RND reward (``rnd.reward``); both terms share one scale.
* The paper's episodic-count factor ``1[N_e(s') = 1]`` is left out, as in the thesis: counting
  visits in a continuous state space is meaningless, so every state is eligible.
* NovelD + E3B (thesis 5.1): the count factor replaced by the elliptical episodic bonus,
  ``r = max[r_RND(s') - alpha * r_RND(s), beta] * r_E3B`` (``combined_reward``), with ``r_E3B`` the
  normalised bonus ``e3b.scaled_bonus`` (raw bonus / running std of the raw bonuses): both factors
  are then of order 1 (the raw bonus ran to thousands).

Off-policy rule: the NovelD term depends on the current RND predictor, so it is recomputed on every
sampled batch (``reward(rnd_state, batch["obs"], batch["next_obs"])``); the E3B factor is episodic,
computed when the step was taken and read from the stored transition. The product is formed at
sampling time from the fresh NovelD term and the stored E3B bonus scaled by the current std.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gcpi.algorithms.intrinsic import rnd
from gcpi.algorithms.intrinsic.configs import NovelDConfig  # noqa: F401 (re-exported)


@jax.jit
def noveld_reward(
    novelty_next: jax.Array, novelty_now: jax.Array, alpha: float = 0.5, beta: float = 0.0
) -> jax.Array:
    """``max(novelty_next - alpha * novelty_now, beta)``, elementwise."""
    return jnp.maximum(novelty_next - alpha * novelty_now, beta)


@jax.jit
def reward(
    rnd_state: rnd.RNDState, obs: jax.Array, next_obs: jax.Array, alpha: float = 0.5, beta: float = 0.0
) -> jax.Array:
    """NovelD of transitions ``(obs, next_obs)`` from the current RND normalised rewards: ``(B,)``."""
    return noveld_reward(rnd.reward(rnd_state, next_obs), rnd.reward(rnd_state, obs), alpha, beta)


@jax.jit
def combined_reward(noveld: jax.Array, e3b: jax.Array) -> jax.Array:
    """NovelD + E3B: the NovelD term (fresh) times the normalised E3B bonus (``e3b.scaled_bonus``)."""
    return noveld * e3b
