"""SimCLR (Chen et al., 2020) on state pairs, as the thesis uses it (sections 2.6, 4.2 and 5.2.1).

* Positive pairs ``(s_t, s_{t+k})`` of one episode, ``k`` uniform in ``1..max_k`` ("consecutive states",
  thesis 5.2.1), come in the batch as ``anchor`` and ``positive`` (``Dataset.sample_pairs`` draws them);
  every other state of the batch is a negative.
* ``h = f(s)`` (:mod:`encoder`: 3x256 ReLU, optional tanh) and ``u = g(h)``, a projection head with one
  hidden layer of 256 (thesis 4.2's "1x256") to ``projection_dim``; the loss sees ``u`` only, the later
  phases use ``h``.
* NT-Xent (eqs. 2.12-2.14) over the ``2N`` projected states, where ``p(i)`` is the partner of ``i``::

      l_i = -log exp(sim(u_i, u_p(i)) / tau) / sum_{k != i} exp(sim(u_i, u_k) / tau)
      L   = (1 / 2N) sum_i l_i

  ``sim`` is the cosine similarity (eq. 2.12; ``u`` scaled to unit norm with the norm floored at
  ``1e-12``, as ``tf.math.l2_normalize``) or, with ``similarity="euclidean"`` (the thesis' variant,
  5.2.1), the negative Euclidean distance ``-||u_i - u_k||`` (its gradient is taken as 0 where two
  states coincide, so repeated states in a batch stay finite). Nothing bounds ``u`` under the
  Euclidean similarity: on a toy line (states in [-1, 1], Adam 1e-3) the negatives' distances grew
  from about 4 to 5e6 within 200 updates, the thesis' ever-growing representations (figure 4.6);
  ``tanh`` on the encoder bounds ``h`` but not the head's output.
* Adam (step size 3e-4, the thesis' everywhere) on encoder and head together.
* Metrics: ``loss``; ``positive_similarity`` (mean ``sim(u_i, u_p(i))``) and ``negative_similarity``
  (mean ``sim`` over every pair that is neither ``(i, i)`` nor ``(i, p(i))``), in ``sim``'s units before
  the division by ``tau``; from :func:`metrics` only (it costs a pass over the matrix), ``accuracy``,
  the share of the ``2N`` states whose most similar other state is their partner.

Cost. The ``2N x 2N`` similarity matrix is ``16 N^2`` bytes in float32: 16 MiB at N = 1024, 1 GiB at
8192, 4 GiB at 16384 (the thesis' largest batch, 16382), and the backward pass needs more of its size.
XLA's buffer assignment for ``update`` (measured on this CPU, 29-d states; ``test_representation.py``
checks it) holds about 2 such matrices with the cosine similarity (8.3 GiB of temporaries at N = 16384,
2.1 GiB at 8192) and about 4 with the Euclidean one (16.3 GiB at 16384: the square root and its masks).
Each similarity matrix product costs ``2 (2N)^2 d`` FLOPs, ``d = projection_dim``.

Deviations from the authors' code (google-research/simclr, ``objective.py``), and why:
* their loss is ``loss_a + loss_b``, each a mean over ``N`` rows: twice eq. 2.14; here eq. 2.14 itself,
  the mean over ``2N`` rows (Adam is invariant to the factor but for its epsilon).
* their head has batch norm and they train with LARS at batch sizes of thousands of images; the thesis
  trains with Adam and a plain ReLU head, as here.
* ``projection_dim = 128`` is the SimCLR paper's output size; the thesis does not give one.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gcpi.algorithms.networks import MLP, pinned_precision
from gcpi.algorithms.representation import encoder
from gcpi.algorithms.representation.configs import MAX_BATCH, SimCLRConfig  # noqa: F401 (re-exported)
from gcpi.algorithms.representation.encoder import EncoderConfig, EncoderParams

Similarity = Literal["cosine", "euclidean"]

_CONSTANT_SHIFT_MIN_TAU = 0.025  # exp(-2 / tau) stays a normal float32 (> 1.2e-38) from here up


@struct.dataclass
class SimCLRState:
    """Encoder and projection head parameters, their Adam state and an update counter."""

    encoder: EncoderParams
    head_params: dict
    opt_state: optax.OptState
    step: jax.Array
    config: SimCLRConfig = struct.field(pytree_node=False)


def _head(config: SimCLRConfig) -> MLP:
    return MLP(config.projection_hidden, config.projection_dim)


def _optimiser(config: SimCLRConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init(
    key: jax.Array, mean: jax.Array, std: jax.Array, config: SimCLRConfig | None = None,
    encoder_config: EncoderConfig | None = None,
) -> SimCLRState:
    """Fresh encoder (inputs normalised by the dataset's ``mean``, ``std``) and projection head."""
    config = config or SimCLRConfig()
    encoder_config = encoder_config or EncoderConfig()
    k_enc, k_head = jax.random.split(key)
    enc = encoder.init(k_enc, mean, std, encoder_config)
    head_params = _head(config).init(k_head, jnp.zeros((1, encoder_config.z_dim)))["params"]
    return SimCLRState(
        encoder=enc, head_params=head_params, opt_state=_optimiser(config).init((enc.net, head_params)),
        step=jnp.zeros((), jnp.int32), config=config,
    )


def _safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(x)`` for ``x >= 0`` with gradient 0 (not inf) where ``x == 0``."""
    positive = x > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def similarities(u: jax.Array, similarity: Similarity) -> jax.Array:
    """``sim(u_i, u_k)`` of every pair of rows of ``u`` ``(M, d)``: ``(M, M)`` (eq. 2.12 or ``-||u_i - u_k||``)."""
    if similarity == "cosine":
        n = u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), 1e-12)  # (M, d), unit rows
        return n @ n.T  # (M, M)
    return -_safe_sqrt(encoder.squared_distances(u, u))  # (M, M)


def _row_logsumexp(logits: jax.Array, temperature: float, similarity: Similarity) -> jax.Array:
    """``log sum_k exp(logits_ik)`` of each row ``(M, M) -> (M,)``.

    A cosine logit is at most ``1 / tau``, so that constant can replace the row maximum as the shift:
    one fused pass over the matrix instead of two (measured at N = 8192 on this CPU: a row max of the
    16384 x 16384 matrix takes about as long as the exp-and-sum itself). The smallest term is then
    ``exp(-2 / tau)``, a normal float32 down to tau = 0.025; below it (and for the unbounded Euclidean
    similarity) the row maximum is the shift, as in ``jax.nn.logsumexp``."""
    if similarity == "cosine" and temperature >= _CONSTANT_SHIFT_MIN_TAU:
        top = 1.0 / temperature
        return top + jnp.log(jnp.sum(jnp.exp(logits - top), axis=1))
    return jax.nn.logsumexp(logits, axis=1)


def nt_xent(
    u_anchor: jax.Array, u_positive: jax.Array, temperature: float, similarity: Similarity = "cosine",
    with_accuracy: bool = True,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """NT-Xent (eq. 2.14) of ``N`` positive pairs of projections ``(N, d)`` each, and its metrics
    (``accuracy`` only ``with_accuracy``: its row argmax is one more pass over the ``2N x 2N`` matrix)."""
    n = u_anchor.shape[0]
    m = 2 * n
    sim = similarities(jnp.concatenate([u_anchor, u_positive]), similarity)  # (2N, 2N)
    rows = jnp.arange(m)
    partner = (rows + n) % m  # (2N,): p(i)
    self_mask = rows[:, None] == rows[None, :]  # (2N, 2N): k == i
    logits = jnp.where(self_mask, -jnp.inf, sim / temperature)  # (2N, 2N), 1[k != i] of eq. 2.13
    positive = sim[rows, partner]  # (2N,): sim(u_i, u_p(i))
    losses = _row_logsumexp(logits, temperature, similarity) - positive / temperature  # (2N,): l_i of eq. 2.13
    if similarity == "cosine":  # the whole minus the diagonal and the partners: no masked pass
        negative_sum = jnp.sum(sim) - jnp.trace(sim) - jnp.sum(positive)
    else:  # (here the masked sum keeps one 2N x 2N temporary fewer alive: 4 instead of 5, measured)
        negative_mask = ~self_mask & (rows[None, :] != partner[:, None])  # (2N, 2N)
        negative_sum = jnp.sum(jnp.where(negative_mask, sim, 0.0))
    out = {
        "loss": jnp.mean(losses),  # eq. 2.14
        "positive_similarity": jnp.mean(positive),
        "negative_similarity": jax.lax.stop_gradient(negative_sum) / (m * (m - 2)),
    }
    if with_accuracy:
        out["accuracy"] = jnp.mean(jnp.argmax(logits, axis=1) == partner)
    return out["loss"], out


def _loss(
    params: tuple[dict, dict], state: SimCLRState, anchor: jax.Array, positive: jax.Array,
    with_accuracy: bool = False,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    enc = state.encoder.replace(net=params[0])
    head = _head(state.config)
    u_anchor = head.apply({"params": params[1]}, encoder.encode(enc, anchor))  # (N, projection_dim)
    u_positive = head.apply({"params": params[1]}, encoder.encode(enc, positive))  # (N, projection_dim)
    return nt_xent(u_anchor, u_positive, state.config.temperature, state.config.similarity, with_accuracy)


@jax.jit
@pinned_precision
def update(state: SimCLRState, batch: dict[str, jax.Array]) -> tuple[SimCLRState, dict[str, jax.Array]]:
    """One Adam step on NT-Xent of ``batch["anchor"]``, ``batch["positive"]`` (each ``(N, obs_dim)``)."""
    params = (state.encoder.net, state.head_params)
    grads, m = jax.grad(_loss, has_aux=True)(params, state, batch["anchor"], batch["positive"])
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, params)
    net, head_params = optax.apply_updates(params, updates)
    new_state = state.replace(
        encoder=state.encoder.replace(net=net), head_params=head_params, opt_state=opt_state, step=state.step + 1
    )
    return new_state, {f"simclr_{k}": v for k, v in m.items()}


@jax.jit
@pinned_precision
def metrics(state: SimCLRState, batch: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The metrics of ``update`` and the ``accuracy`` on a batch, without a step (e.g. on held-out pairs)."""
    _, m = _loss((state.encoder.net, state.head_params), state, batch["anchor"], batch["positive"], True)
    return {f"simclr_{k}": v for k, v in m.items()}
