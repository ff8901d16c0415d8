"""Subgoal trajectories from the dataset (thesis 5.3.3): nearest state, cut trajectory, pruning, switching.

The thesis' procedure for a goal ``g``, with representations ``z = f(s)`` of every dataset state:

1. compute the representations of all dataset states and of the goal;
2. find the dataset state closest to the goal (Euclidean distance between representations):
   :class:`NearestNeighbours`, exact, on the device;
3. take the trajectory (episode) holding that state and cut it off at that state;
4. every ``n``-th state of the cut trajectory is a potential subgoal (``n = 50`` in the thesis):
   :func:`candidates` gives their dataset rows;
5. loop over the candidates in reverse order with triples of consecutive subgoals ``(first, second,
   third)`` and remove the second when ``d(first, third) < d(second, third)``: it does not bring the
   agent closer to the next subgoal (loops and backtracking of the exploration). :func:`prune_reference`
   is the literal list-deleting loop on the host, :func:`prune` the same result as a jittable,
   vmappable loop: going backwards, the third of a triple is always the most recently *kept* candidate
   (a removal slides the window back and keeps the third), the first is the not yet visited candidate
   ``i - 1``, so one pass with a carried "next kept" index decides every candidate.

Switching rule online (:func:`first_subgoal`, :func:`advance`): the agent starts at ``sg_1``, the second
subgoal of the list (``sg_0`` is the start of the dataset's episode, about where the agent starts); the
current subgoal ``sg_i`` is switched to ``sg_{i+1}`` when ``d(f(s_t), sg_i) < d(sg_{i-1}, sg_i)``, all
distances in representation space. The last subgoal is kept to the end of the episode.

Readings and deviations (the thesis leaves these open or they are choices of this implementation):

* Steps 1-2 compare *squared* Euclidean distances (the same order); ties go to the lowest dataset row.
  The search is exact brute force, chunked over the dataset, not an approximate index.
* Step 3 cuts *inclusively*: the closest state is the last state of the cut trajectory.
* Step 4 counts from the episode's first state (``start, start + n, ...``) and appends the closest state
  itself when it is not on that grid, so the list always ends at the state nearest the goal (the thesis
  does not say whether the closest state is a subgoal; without it the last subgoal could lie up to
  ``n - 1`` steps short of it). A cut at the episode's first state gives a single subgoal.
* Step 5 removes on a strict ``<`` (equal distances keep the subgoal); the first and the last candidate
  are always kept (no triple has them as its second).
* :func:`advance` applies the switching rule repeatedly within one step, so an agent that has passed
  several subgoals at once skips them all in that step (the thesis switches once per step as far as it
  says; repeated switching is what that single switch converges to over the following steps, without
  the agent chasing a subgoal it has already passed). At index 0 there is no previous subgoal and no
  switch: only a single-subgoal list starts there.

Everything here is pure: no I/O. :func:`candidates` and :func:`prune_reference` are host (numpy)
helpers, their output lengths depending on the values; the rest is jittable and works on padded
fixed-size lists (``valid`` masks, ``count`` lengths).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

_HIGHEST = lax.Precision.HIGHEST  # full float32 dots (GPUs otherwise use TF32 for float32 matmuls)
_ELEMENTWISE_MAX_Q = 2  # up to this many queries a fused multiply-sum beats the matrix product (CPU, measured)


# -- steps 1-2: nearest dataset state ----------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("chunk",))
def _prepare(data: jax.Array, chunk: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Centre, centred rows as ``(C, d, chunk)`` zero-padded, their squared norms ``(C, chunk)`` (+inf padded)."""
    n, d = data.shape
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    centre = data[0] + jnp.mean(data - data[0], axis=0)  # (d,): sums of offsets from a data row
    x = data - centre  # (N, d)
    sq = jnp.sum(x * x, axis=1)  # (N,)
    x = jnp.pad(x, ((0, pad), (0, 0))).reshape(n_chunks, chunk, d).transpose(0, 2, 1)  # (C, d, chunk)
    sq = jnp.pad(sq, (0, pad), constant_values=jnp.inf).reshape(n_chunks, chunk)
    return centre, x, sq


@jax.jit
def _search(centre: jax.Array, x: jax.Array, sq: jax.Array, query: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Nearest padded row per query and its squared distance, recomputed directly: ``(Q,)``, ``(Q,)``."""
    chunk = x.shape[2]
    q = query - centre  # (Q, d)
    rows = jnp.arange(chunk, dtype=jnp.int32)[:, None]  # (chunk, 1)

    def step(carry: tuple, block: tuple) -> tuple[tuple, None]:
        best, arg, offset = carry
        xc, sqc = block  # (d, chunk), (chunk,)
        if q.shape[0] <= _ELEMENTWISE_MAX_Q:  # memory-bound: one fused pass over the chunk
            dots = jnp.sum(xc[:, :, None] * q.T[:, None, :], axis=0)  # (chunk, Q)
        else:
            dots = lax.dot_general(xc, q, (((0,), (1,)), ((), ())), precision=_HIGHEST)  # (chunk, Q)
        # (chunk, Q): |x|^2 - 2 q.x, one buffer for both reductions (never recomputed differently)
        score = lax.optimization_barrier(sqc[:, None] - 2.0 * dots)
        s = jnp.min(score, axis=0)  # (Q,)
        # the lowest row at the minimum; a plain min-reduce: XLA's variadic argmin is ~8x slower on CPU
        i = jnp.min(jnp.where(score == s[None, :], rows, chunk), axis=0)  # (Q,)
        better = s < best  # strict: an earlier chunk keeps a tie
        return (jnp.where(better, s, best), jnp.where(better, offset + i, arg), offset + chunk), None

    init = (jnp.full(q.shape[0], jnp.inf, q.dtype), jnp.zeros(q.shape[0], jnp.int32), jnp.int32(0))
    (_, arg, _), _ = lax.scan(step, init, (x, sq))
    nearest = x[arg // chunk, :, arg % chunk]  # (Q, d)
    return arg, jnp.sum(jnp.square(q - nearest), axis=1)


class NearestNeighbours:
    """Exact nearest dataset row in squared Euclidean distance, batched on the device.

    The rows are copied to the device once, centred by their mean, padded to a multiple of ``chunk``
    (``min(chunk, N)``) and stored chunk by chunk as ``(d, chunk)`` (the layout a one-query pass reads
    fastest); a query batch is one jitted ``lax.scan`` over the chunks keeping a running
    ``(min, argmin)`` of ``|x|^2 - 2 q.x``, memory ``O(Q * chunk)``; ties go to the lowest row and
    padding never wins (its norm is +inf). Queries are padded to a power of two (few compiles).

    Float32 cancellation: the expansion ``|q|^2 + |x|^2 - 2 q.x`` loses about ``eps * (|q|^2 + |x|^2)``,
    which decides the argmin wrongly when the data sit far from the origin (at an offset of 1000 in 8-d,
    errors of order 1 against neighbour gaps of order 0.1). So everything is centred by the data mean
    first (the mean itself summed as offsets from the first row; the subtraction is exact for data near
    a large common offset), which leaves errors relative to the data's spread, not its position; and the
    returned distance is recomputed directly as ``|q - x|^2`` for the chosen row, so it carries no
    cancellation at all. Rows whose expanded scores differ by less than ``eps * spread^2`` remain ties
    for the argmin, as they would be for any float32 search.
    """

    def __init__(self, data_z: np.ndarray | jax.Array, chunk: int = 65536) -> None:
        n, d = data_z.shape
        if n < 1 or chunk < 1:
            raise ValueError(f"need at least one row and chunk >= 1, got {n} rows, chunk {chunk}")
        if n > np.iinfo(np.int32).max:
            raise ValueError(f"at most 2**31 - 1 rows (int32 indices on the device), got {n}")
        self.size, self.dim, self.chunk = n, d, min(chunk, n)
        self._centre, self._x, self._sq = _prepare(jnp.asarray(data_z, jnp.float32), self.chunk)

    def __call__(self, query_z: np.ndarray | jax.Array) -> tuple[np.ndarray, np.ndarray]:
        """Nearest rows of ``(Q, d)`` queries: indices ``(Q,)`` int64 and squared distances ``(Q,)`` float32."""
        q = np.asarray(query_z, np.float32)
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"queries must be (Q, {self.dim}), got {q.shape}")
        count = q.shape[0]
        if count == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        bucket = 1 << (count - 1).bit_length()
        q = np.pad(q, ((0, bucket - count), (0, 0)))  # (bucket, d)
        arg, dist = _search(self._centre, self._x, self._sq, q)
        return np.asarray(arg)[:count].astype(np.int64), np.asarray(dist)[:count]


# -- steps 3-5: candidates and pruning -------------------------------------------------------------


def candidates(start: int, cut: int, every: int) -> np.ndarray:
    """Row indices ``start, start + every, ...`` up to ``cut``, and ``cut`` itself (appended when not on the grid)."""
    if every < 1 or start > cut:
        raise ValueError(f"need every >= 1 and start <= cut, got start {start}, cut {cut}, every {every}")
    grid = np.arange(start, cut + 1, every, dtype=np.int64)
    return grid if grid[-1] == cut else np.append(grid, np.int64(cut))


def prune_reference(z: np.ndarray) -> np.ndarray:
    """Step 5 as written, on the host in float64: kept positions (sorted int64) of ``(K, d)`` candidates."""
    z = np.asarray(z, np.float64)
    kept = list(range(z.shape[0]))
    j = len(kept) - 3  # position in ``kept`` of the triple's first
    while j >= 0:
        first, second, third = kept[j], kept[j + 1], kept[j + 2]
        if np.linalg.norm(z[first] - z[third]) < np.linalg.norm(z[second] - z[third]):
            del kept[j + 1]
        j -= 1
    return np.asarray(kept, np.int64)


def prune(z: jax.Array, valid: jax.Array) -> jax.Array:
    """Step 5 on ``(K, d)`` padded candidates with ``valid`` ``(K,)`` first: keep ``(K,)`` (False on padding)."""
    k = z.shape[0]
    pos = jnp.arange(k)
    last = jnp.sum(valid.astype(jnp.int32)) - 1  # -1 for an empty list
    keep = ((pos == 0) & (last >= 0)) | (pos == last)  # (K,): the first and last are always kept

    def body(t: jax.Array, carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        keep, third = carry
        i = k - 2 - t  # the second of the triple, from K - 2 down to 1
        to_third = z[third]
        closer = jnp.sum(jnp.square(z[i - 1] - to_third)) < jnp.sum(jnp.square(z[i] - to_third))
        kept = (i < last) & ~closer
        return keep.at[i].set(keep[i] | kept), jnp.where(kept, i, third)

    keep, _ = lax.fori_loop(0, max(k - 2, 0), body, (keep, jnp.maximum(last, 0)))
    return keep


# -- switching rule online -------------------------------------------------------------------------


def first_subgoal(count: np.ndarray | jax.Array) -> jax.Array:
    """The starting subgoal for lists of ``count`` subgoals: 1 (``sg_1``), or 0 for a single subgoal; int32."""
    return jnp.where(jnp.asarray(count) > 1, 1, 0).astype(jnp.int32)


def advance(z_state: jax.Array, z_subgoals: jax.Array, index: jax.Array, count: jax.Array) -> jax.Array:
    """Switching rule for B agents: ``z_state`` (B, d), ``z_subgoals`` (B, K, d) padded, ``index``, ``count`` (B,).

    Advances while ``index < count - 1`` and ``d(z_state, sg_index) < d(sg_{index-1}, sg_index)``; new index (B,).
    """
    k = z_subgoals.shape[1]
    pos = jnp.arange(k)[None, :]  # (1, K)
    to_state = jnp.sum(jnp.square(z_subgoals - z_state[:, None, :]), axis=-1)  # (B, K)
    gap = jnp.sum(jnp.square(z_subgoals[:, 1:] - z_subgoals[:, :-1]), axis=-1)  # (B, K-1): d(sg_k-1, sg_k)^2
    gap = jnp.concatenate([jnp.full_like(to_state[:, :1], -jnp.inf), gap], axis=1)  # (B, K): none before sg_0
    passed = (to_state < gap) & (pos < count[:, None] - 1)  # (B, K): would switch away from sg_k
    stop = ~passed & (pos >= index[:, None])  # (B, K)
    return jnp.where(jnp.any(stop, axis=1), jnp.argmax(stop, axis=1), index).astype(jnp.int32)
