"""Subgoal trajectories (thesis 5.3.3): candidates, pruning against hand-worked cases and the host
reference, the switching rule, and the exact nearest-neighbour search against numpy brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi.algorithms import subgoals

# 2-D paths, identity representation; the expected lists are worked by hand in the comments.

# Right along y = 0, up and around a loop above the line (4,0) -> (4,2) -> (2,2) -> (3.5,0.5), then right.
# Backwards from the goal (8,0): (6,0) and (3.5,0.5) are each closer to the next kept than their first;
# (2,2): its first (4,2) is 1.58 from (3.5,0.5), it 2.12 -> removed; (4,2): its first (4,0) is 0.71 from
# (3.5,0.5), it 1.58 -> removed; (4,0): its first (2,0) is 1.58 away, it 0.71 -> kept; (2,0) kept.
LOOP = np.array([[0, 0], [2, 0], [4, 0], [4, 2], [2, 2], [3.5, 0.5], [6, 0], [8, 0]], np.float32)
LOOP_KEPT = [0, 1, 2, 5, 6, 7]

# On a line: right to 4, back left to 1, right to the goal at 7 (x = 0, 2, 4, 2.5, 1, 3, 5, 7).
# Backwards: 5 and 3 kept (each first is farther from the next kept); 1: its first 2.5 is 0.5 from 3,
# it 2 -> removed; 2.5: first 4 is 1 from 3, it 0.5 -> kept; 4: first 2 is 0.5 from 2.5, it 1.5 ->
# removed; 2: first 0 is 2.5 from 2.5, it 0.5 -> kept. What is left goes monotonically right.
BACKTRACK = np.array([[x, 0] for x in (0, 2, 4, 2.5, 1, 3, 5, 7)], np.float32)
BACKTRACK_KEPT = [0, 1, 3, 5, 6, 7]


def _padded(lists, k, d, rng):
    """Stack lists into (B, K, d) with garbage padding, and their (B, K) valid masks."""
    z = rng.normal(size=(len(lists), k, d)).astype(np.float32) * 100.0  # padding must not matter
    valid = np.zeros((len(lists), k), bool)
    for b, item in enumerate(lists):
        z[b, : len(item)] = item
        valid[b, : len(item)] = True
    return z, valid


_prune_batch = jax.jit(jax.vmap(subgoals.prune))


def _kept(keep_row):
    return np.flatnonzero(np.asarray(keep_row)).tolist()


# -- pruning ---------------------------------------------------------------------------------------


def test_prune_reference_on_the_hand_worked_loop_and_backtrack():
    assert subgoals.prune_reference(LOOP).tolist() == LOOP_KEPT
    assert subgoals.prune_reference(BACKTRACK).tolist() == BACKTRACK_KEPT
    assert subgoals.prune_reference(LOOP).dtype == np.int64


def test_prune_jitted_and_vmapped_over_lists_of_different_lengths():
    lists = [LOOP, BACKTRACK, BACKTRACK[:5], LOOP[:1], LOOP[:2], BACKTRACK[:3], np.zeros((0, 2))]
    z, valid = _padded(lists, 11, 2, np.random.default_rng(0))
    keep = np.asarray(_prune_batch(jnp.asarray(z), jnp.asarray(valid)))
    assert _kept(keep[0]) == LOOP_KEPT
    assert _kept(keep[1]) == BACKTRACK_KEPT
    # x = 0, 2, 4, 2.5, 1: 2.5 is closer to 1 than 4 is -> 4 removed; 2 kept (0 is farther from 2.5)
    assert _kept(keep[2]) == [0, 1, 3, 4] == subgoals.prune_reference(BACKTRACK[:5]).tolist()
    assert _kept(keep[3]) == [0]
    assert _kept(keep[4]) == [0, 1]
    # x = 0, 2, 4: 0 is farther from 4 than 2 is -> all kept
    assert _kept(keep[5]) == [0, 1, 2]
    assert _kept(keep[6]) == []
    assert not keep[~valid].any()  # never on padding


def test_prune_keeps_ties_and_always_the_first_and_last():
    # first == second: d(first, third) == d(second, third) -> strict < keeps it
    z = np.array([[0, 0], [0, 0], [1, 0]], np.float32)
    assert subgoals.prune_reference(z).tolist() == [0, 1, 2]
    # an excursion straight out and a jump back: each candidate's first is closer to (1,0) than it,
    # so everything between goes; the first and the last always stay
    z = np.array([[0, 0], [3, 3], [6, 6], [9, 9], [1, 0]], np.float32)
    assert subgoals.prune_reference(z).tolist() == [0, 4]
    keep = subgoals.prune(jnp.asarray(z), jnp.ones(5, bool))
    assert _kept(keep) == [0, 4]


def test_prune_equals_the_reference_on_random_lists():
    rng = np.random.default_rng(1)
    k, d = 24, 3
    lists = []
    for _ in range(400):
        n = int(rng.integers(0, k + 1))
        steps = rng.normal(size=(n, d)) * rng.choice([0.2, 1.0, 3.0], size=(n, 1))  # mixed scales
        lists.append(np.cumsum(steps + 0.3, axis=0).astype(np.float32))  # a drifting random walk
    z, valid = _padded(lists, k, d, rng)
    keep = np.asarray(_prune_batch(jnp.asarray(z), jnp.asarray(valid)))
    removed = 0
    for b, item in enumerate(lists):
        expected = subgoals.prune_reference(item).tolist()
        assert _kept(keep[b]) == expected, b
        removed += len(item) - len(expected)
    assert removed > 200  # the property is not vacuous: many removals happened


# -- candidates ------------------------------------------------------------------------------------


def test_candidates_grid_cut_on_and_off_the_grid():
    assert subgoals.candidates(100, 250, 50).tolist() == [100, 150, 200, 250]  # cut on the grid
    assert subgoals.candidates(100, 273, 50).tolist() == [100, 150, 200, 250, 273]  # appended
    assert subgoals.candidates(100, 101, 50).tolist() == [100, 101]
    assert subgoals.candidates(7, 7, 50).tolist() == [7]  # cut at the episode's first state
    assert subgoals.candidates(0, 5, 1).tolist() == [0, 1, 2, 3, 4, 5]
    assert subgoals.candidates(0, 273, 50).dtype == np.int64
    with pytest.raises(ValueError):
        subgoals.candidates(10, 9, 50)
    with pytest.raises(ValueError):
        subgoals.candidates(0, 9, 0)


# -- switching rule --------------------------------------------------------------------------------


def test_first_subgoal():
    assert np.asarray(subgoals.first_subgoal(np.array([1, 2, 5]))).tolist() == [0, 1, 1]
    assert int(jax.jit(subgoals.first_subgoal)(jnp.int32(1))) == 0


def test_advance_switching_rule_on_hand_made_cases():
    line5 = np.array([[0, 0], [2, 0], [4, 0], [6, 0], [8, 0]], np.float32)  # consecutive gaps 2
    cases = [  # (subgoal list, state, index, expected new index)
        (line5, (-1.0, 0.0), 1, 1),  # 3 from sg_1 >= the gap 2: stays
        (line5, (0.0, 0.0), 1, 1),  # exactly the gap (2 == 2): strict <, stays
        (line5, (1.5, 0.5), 1, 2),  # 0.71 < 2 -> sg_2; 2.55 from sg_2, not < 2: stops there
        (line5, (3.5, 0.0), 1, 3),  # 1.5 < 2 and then 0.5 < 2: skips two at once; 2.5 from sg_3 stops
        (line5, (7.9, 0.0), 3, 4),  # 1.9 < 2 -> sg_4, the last
        (line5, (8.0, 0.0), 4, 4),  # at the last: kept, however close
        (line5, (20.0, 0.0), 4, 4),
        (line5[:1], (0.0, 0.0), 0, 0),  # a single subgoal: index 0 and stays
        (line5[:3], (3.9, 0.0), 1, 2),  # passes sg_1 and sg_2 is the last of this shorter list
    ]
    z, valid = _padded([c[0] for c in cases], 7, 2, np.random.default_rng(2))
    state = jnp.asarray(np.array([c[1] for c in cases], np.float32))
    index = jnp.asarray(np.array([c[2] for c in cases], np.int32))
    count = jnp.asarray(valid.sum(axis=1).astype(np.int32))
    new = jax.jit(subgoals.advance)(state, jnp.asarray(z), index, count)
    assert new.dtype == jnp.int32
    assert np.asarray(new).tolist() == [c[3] for c in cases]
    assert np.asarray(subgoals.first_subgoal(count))[7] == 0


def test_advance_uses_the_previous_subgoals_gap():
    # uneven gaps: sg_1 is 1 from sg_0, sg_2 is 5 from sg_1, sg_3 is 1 from sg_2
    sg = jnp.array([[[0, 0], [1, 0], [6, 0], [7, 0]]], jnp.float32)

    def at(x: float, i: int) -> int:
        return int(subgoals.advance(jnp.array([[x, 0.0]]), sg, jnp.array([i]), jnp.array([4]))[0])

    assert at(2.5, 1) == 1  # 1.5 from sg_1, not < its gap 1: stays
    assert at(0.2, 1) == 2  # 0.8 < 1: switches (short of sg_1, but within its gap); 5.8 from sg_2 stops
    assert at(2.5, 2) == 3  # 3.5 from sg_2 < its gap 5: switches to the last


# -- nearest neighbours ----------------------------------------------------------------------------


def _brute(data, query):
    """Float64 brute force on the float32 values: nearest rows (lowest on ties) and squared distances."""
    diff = query.astype(np.float64)[:, None, :] - data.astype(np.float64)[None, :, :]
    dist = np.einsum("qnd,qnd->qn", diff, diff)
    return dist.argmin(axis=1), dist.min(axis=1)


@pytest.mark.parametrize("offset", [0.0, 1000.0])
def test_nearest_neighbours_match_brute_force(offset):
    rng = np.random.default_rng(3)
    n, d, q = 5003, 8, 37  # N not a multiple of the chunk, Q not a power of two
    data = (rng.normal(size=(n, d)) + offset).astype(np.float32)
    query = (rng.normal(size=(q, d)) + offset).astype(np.float32)
    nn = subgoals.NearestNeighbours(data, chunk=512)
    idx, dist = nn(query)
    want_idx, want_dist = _brute(data, query)
    assert idx.dtype == np.int64 and dist.dtype == np.float32 and idx.shape == dist.shape == (q,)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_allclose(dist, want_dist, rtol=1e-5, atol=1e-5)
    for few in (1, 2, 3):  # the one- and two-query pass (elementwise) and a small matrix product
        assert nn(query[:few])[0].tolist() == want_idx[:few].tolist()
    if offset:  # the test has teeth: the uncentred float32 expansion gets many of these wrong
        naive = (np.sum(data * data, 1)[None] - 2.0 * query @ data.T).argmin(axis=1)
        assert (naive != want_idx).sum() > q // 4


def test_nearest_neighbours_single_query_ties_and_small_data():
    rng = np.random.default_rng(4)
    data = rng.normal(size=(1500, 4)).astype(np.float32)
    data[1200] = data[700] = data[10]  # duplicates in other chunks and in the same chunk
    nn = subgoals.NearestNeighbours(data, chunk=256)
    idx, dist = nn(data[10:11] + 1e-4)
    assert idx.tolist() == [10] and dist[0] == pytest.approx(4e-8, rel=1e-2)
    idx, dist = nn(jnp.asarray(data[1200:1201]))  # a device array, Q = 1
    assert idx.tolist() == [10] and dist.tolist() == [0.0]
    # fewer rows than the default chunk: one chunk of N rows
    small = subgoals.NearestNeighbours(data[:100])
    idx, _ = small(data[[5, 99]])
    assert idx.tolist() == [5, 99]
    assert small(np.zeros((0, 4), np.float32))[0].shape == (0,)
    with pytest.raises(ValueError):
        small(np.zeros((2, 3), np.float32))
