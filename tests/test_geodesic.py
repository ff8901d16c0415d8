"""Geodesic distances through the maze (exact, against hand-enumerated paths and the 8-connected grid),
the states at grid points, and the scores: geodesic score and its gain over raw x, y, leakage and wall ratio."""

import itertools

import numpy as np
import pytest
from scipy.stats import spearmanr

from gcpi.analysis.geodesic import (
    REFERENCES,
    Geodesic,
    MazeGrid,
    NearestStates,
    _binned_median,
    geodesic_distance,
    geodesic_gain,
    geodesic_score,
    leakage,
    representation_metrics,
    wall_ratio,
    xy_distance,
)
from gcpi.analysis.heatmaps import distance_heatmaps, heatmap_fields, normalise, plot_heatmaps
from gcpi.envs.layouts import Layout

AROUND_THE_BLOCK = 2 * np.hypot(6, 2) + 4  # (0,0) -> corner (6,2) -> corner (6,6) -> (0,8)


@pytest.fixture(scope="module")
def umaze() -> Geodesic:
    return Geodesic("umaze")


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    """A PointMaze-like dataset: positions jittered round every 0.25-bin centre, 2 velocity dims."""
    rng = np.random.default_rng(0)
    xy = MazeGrid("umaze", 0.25).points
    return np.concatenate([xy + rng.uniform(-0.1, 0.1, xy.shape), rng.normal(size=(len(xy), 2))], axis=1)


def test_umaze_distances_go_round_the_block(umaze):
    d = umaze.distances([(0, 0)], [(0, 8), (8, 0), (8, 8), (4, 0)])[0]
    assert d[0] == pytest.approx(AROUND_THE_BLOCK, rel=1e-9)
    assert d[0] == pytest.approx(16.6, rel=0.02)  # not the straight-line 8, nor 24 along the cell centres
    assert d[1] == 8.0 and d[3] == 4.0
    assert d[2] == pytest.approx(np.hypot(6, 2) + np.hypot(2, 6))  # (0,0) -> (6,2) -> (8,8)
    assert d[0] / d[1] == pytest.approx(2.08, abs=0.01)
    assert np.isnan(umaze.distances([(0, 0)], [(4, 4)])).all()  # inside the block


def test_visibility_grazes_faces_but_not_seams_or_pinches(umaze):
    a = np.array([(6, 2), (2, 0), (0, 0), (-1, 1.9), (0, 0)], dtype=float)
    b = np.array([(6, 6), (2, 8), (0, 8), (7, 1.9), (9, 3)], dtype=float)
    # along the block's right face; along the seam between its two cells; through it; under it;
    # through its corner (6,2) exactly, grazing
    np.testing.assert_array_equal(~umaze.blocked(a, b), [True, False, False, True, True])
    medium = Geodesic("medium")
    g = Layout.get("medium").grid
    corners = itertools.product(range(g.shape[0] - 1), range(g.shape[1] - 1))
    pinch = [(r, c) for r, c in corners if g[r, c] == g[r + 1, c + 1] != g[r + 1, c] == g[r, c + 1]]
    assert len(pinch) == 2, "medium has two diagonal pinches"
    for r, c in pinch:
        p = Layout.get("medium").cell_centre(r, c) + 2.0  # the touching corner
        step = np.array([1.0, 1.0]) if g[r, c] == 0 else np.array([1.0, -1.0])  # between the free cells
        assert medium.blocked([p - step], [p + step])[0]
        assert not medium.blocked([p - step], [p - step / 2])[0]


def _blocked_by_sampling(layout: Layout, a: np.ndarray, b: np.ndarray, n: int = 8000) -> np.ndarray:
    t = np.linspace(0, 1, n)[None, :, None]
    return ~layout.is_free(a[:, None] + t * (b - a)[:, None]).all(axis=1)


def test_exact_distance_matches_hand_enumerated_paths(umaze):
    """Random free points: visibility by dense sampling, paths via the block's corners (6,2), (6,6)."""
    rng = np.random.default_rng(1)
    layout = Layout.get("umaze")
    pts = rng.uniform(-2, 10, (4000, 2))
    pts = pts[layout.is_free(pts)][:400]
    a, b = pts[:200], pts[200:]
    u, v = np.array([6.0, 2.0]), np.array([6.0, 6.0])
    sees = lambda p, q: ~_blocked_by_sampling(layout, p, np.broadcast_to(q, p.shape))
    norm = lambda x: np.linalg.norm(x, axis=-1)
    inf = np.inf
    direct = np.where(sees(a, b), norm(a - b), inf)
    via_u = np.where(sees(a, u) & sees(b, u), norm(a - u) + norm(b - u), inf)
    via_v = np.where(sees(a, v) & sees(b, v), norm(a - v) + norm(b - v), inf)
    via_uv = np.minimum(np.where(sees(a, u) & sees(b, v), norm(a - u) + 4 + norm(b - v), inf),
                        np.where(sees(a, v) & sees(b, u), norm(a - v) + 4 + norm(b - u), inf))
    expected = np.minimum.reduce([direct, via_u, via_v, via_uv])
    got = np.diagonal(umaze.distances(a, b))
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    np.testing.assert_array_equal(~umaze.blocked(a, b), sees(a, b))
    assert (expected > norm(a - b) + 1).mean() > 0.1  # many pairs really go round the block


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_exact_field_is_below_the_grid_and_within_its_octile_error(maze):
    geo = Geodesic(maze)
    source = [(0.3, 0.2)]
    for resolution, bound in ((0.5, 1.12), (0.25, 1.14)):
        exact, grid = geo.field(source, resolution), geo.grid_field(source, resolution)
        free = MazeGrid(maze, resolution).free
        np.testing.assert_array_equal(np.isfinite(exact[0]), free)  # every free bin reachable, walls NaN
        e, g = exact[0][free], grid[0][free]
        assert np.all(g >= e - 1e-9)  # a grid path is a path: never shorter than the shortest
        assert np.all(g[e > 4] <= bound * e[e > 4])  # the 8-direction error, bounded (module doc)


def test_grid_error_measured_on_the_umaze(umaze):
    """The figures of the module doc: 8-connected grid vs exact from (0,0) to the bin nearest (0,8)."""
    for resolution, grid_d, exact_d in ((0.5, 18.72, 16.81), (0.25, 18.19, 16.73), (0.1, 17.87, 16.68)):
        cells = MazeGrid("umaze", resolution)
        iy, ix = np.argmin(abs(cells.y - 8)), np.argmin(abs(cells.x))
        assert umaze.grid_field([(0, 0)], resolution)[0, iy, ix] == pytest.approx(grid_d, abs=0.01)
        assert umaze.field([(0, 0)], resolution)[0, iy, ix] == pytest.approx(exact_d, abs=0.01)


def test_maze_grid_tiles_the_inner_area():
    grid = MazeGrid("umaze", 0.5)
    assert grid.extent == (-2.0, 10.0, -2.0, 10.0)
    assert grid.xy.shape == (24, 24, 2) and grid.free.sum() == 7 * 64
    with pytest.raises(ValueError, match="whole bins"):
        MazeGrid("umaze", 0.3)


def test_nearest_states_takes_the_other_dims_from_the_nearest_in_xy(states):
    near = NearestStates(states)
    rng = np.random.default_rng(2)
    xy = rng.uniform(-2, 10, (50, 2))
    got = near.at(xy)
    nearest = np.argmin(np.linalg.norm(states[None, :, :2] - xy[:, None], axis=-1), axis=1)
    np.testing.assert_array_equal(got[:, :2], xy)
    np.testing.assert_array_equal(got[:, 2:], states[nearest, 2:])


def test_binned_median_matches_numpy():
    rng = np.random.default_rng(3)
    k, v = rng.integers(0, 6, 500), rng.normal(size=500)
    k[k == 4] = 3  # an empty bin
    median, count = _binned_median(k, v, 7)
    for b in range(7):
        assert count[b] == np.sum(k == b)
        if count[b]:
            assert median[b] == np.median(v[k == b])
        else:
            assert np.isnan(median[b])


def test_the_geodesic_itself_scores_perfectly(states, umaze):
    m = representation_metrics(geodesic_distance("umaze", umaze), states)
    assert m["geodesic_score"] == pytest.approx(1.0)
    assert all(m[f"geodesic_score/{r}"] == pytest.approx(1.0) for r in ("0_0", "8_0", "8_4", "0_8"))
    assert m["leakage"] == 0.0 and m["leakage_pairs"] > 1000
    assert m["wall_ratio"] == pytest.approx(AROUND_THE_BLOCK / 8)
    assert m["wall_ratio_squared"] == pytest.approx((AROUND_THE_BLOCK / 8) ** 2)  # the reward's: 4.33


def test_raw_xy_leaks_behind_the_wall(states):
    m = representation_metrics(xy_distance, states)
    assert m["wall_ratio"] == 1.0
    assert m["geodesic_score/0_0"] < m["geodesic_score/8_0"] - 0.2  # (0,0) and (0,8) look through the block
    assert m["geodesic_score/0_8"] < m["geodesic_score/8_0"] - 0.2
    assert 0.6 < m["geodesic_score/0_0"] < 0.8 and m["geodesic_score/8_0"] > 0.95  # the 0.71 / 0.85
    assert m["leakage"] > 0.2


def test_scores_are_rank_invariant_and_spearman(states, umaze):
    squared = lambda a, b: xy_distance(a, b) ** 2
    plain, sq = geodesic_score(xy_distance, states), geodesic_score(squared, states)
    assert plain == pytest.approx(sq)
    assert leakage(xy_distance, states) == leakage(squared, states)
    assert wall_ratio(squared, states) == 1.0
    # the per-reference score is scipy's Spearman of the two distance rows over the free bin centres
    near, pts = NearestStates(states), MazeGrid("umaze", 0.5).points
    rep = xy_distance(near.at([(0, 8)]), near.at(pts))[0]
    geo = umaze.distances([(0, 8)], pts)[0]
    assert plain["geodesic_score/0_8"] == pytest.approx(spearmanr(rep, geo).statistic)


def test_leakage_counts_shortcuts_through_walls(states, umaze):
    """The geodesic with every wall-crossing pair halved leaks almost always; unchanged it never does."""
    geo = geodesic_distance("umaze", umaze)

    def shortcut(a, b):
        d = geo(a, b)
        return np.where(umaze.visible(a[:, :2], b[:, :2]), d, d / 2)

    assert leakage(shortcut, states)["leakage"] > 0.9
    assert leakage(geo, states)["leakage"] == 0.0


def test_a_constant_representation_scores_zero(states):
    flat = lambda a, b: np.ones((len(a), len(b)))
    assert geodesic_score(flat, states)["geodesic_score"] == 0.0
    with pytest.raises(ValueError, match="shape"):
        geodesic_score(lambda a, b: np.ones(len(b)), states)


# -- the geodesic gain ------------------------------------------------------------------------------


def test_the_gain_is_zero_for_raw_xy_and_one_for_the_geodesic(states, umaze):
    xy = representation_metrics(xy_distance, states)  # what the represent phase reports
    assert xy["geodesic_score"] == pytest.approx(0.854, abs=1e-3)  # the high floor the gain removes
    assert xy["geodesic_gain"] <= 0.05 and xy["geodesic_gain"] == 0.0
    ideal = representation_metrics(geodesic_distance("umaze", umaze), states)
    assert abs(ideal["geodesic_gain"] - 1.0) < 1e-9


def test_random_tanh_networks_gain_nothing_over_xy(states):
    """A fixed random tanh layer of the standardised 4-d states, five seeds: no better than x, y."""
    scores, gains = [], []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        w, b = rng.normal(size=(4, 64)), rng.normal(size=64)
        f = lambda s, w=w, b=b: np.tanh((s - states.mean(0)) / states.std(0) @ w + b)
        assert np.ptp(f(states)) > 0.5  # features that vary
        m = representation_metrics(lambda a, c, f=f: np.linalg.norm(f(a)[:, None] - f(c)[None], axis=-1), states)
        scores.append(m["geodesic_score"])
        gains.append(m["geodesic_gain"])
    assert max(gains) <= 0.05
    assert 0.76 < min(scores) and max(scores) < 0.84  # the score: close below x, y's 0.854 (module doc)
    assert -0.6 < min(gains) and max(gains) < -0.1  # the gain: plainly below 0


# The seven cell centres of the U-maze, in order along the U; a representation that knows the U but
# swaps (8,8) and (4,8): its distance is |u(a) - u(b)| for these u.
U_CELLS = [(0, 0), (4, 0), (8, 0), (8, 4), (8, 8), (4, 8), (0, 8)]
U_SWAPPED = dict(zip(U_CELLS, [0, 1, 2, 3, 5, 4, 6], strict=True))


def _swapped_u(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u = lambda s: np.array([U_SWAPPED.get((round(x), round(y)), np.nan) for x, y in s[:, :2]])
    return np.abs(u(a)[:, None] - u(b)[None, :])


def test_the_gain_by_hand_on_the_cell_centres(umaze):
    """Grid = the 7 cell centres (resolution 4). Ranks along the U of each distance, by hand:

    from (0,0): geodesic 0, 4, 8, sqrt40+sqrt8, 2 sqrt40, sqrt40+4+sqrt8, 2 sqrt40+4 (ranks 1..7); x, y
    0, 4, 8, sqrt80, sqrt128, sqrt80, 8; the swapped U 0, 1, 2, 3, 5, 4, 6.
    from (8,4): geodesic sqrt40+sqrt8, sqrt32, 4, 0, 4, sqrt32, sqrt40+sqrt8; x, y the same ranks (it sees
    every cell's centre or ranks it as if: a reference x, y ranks perfectly); the swapped U 3, 2, 1, 0, 2, 1, 3.
    """
    cells = np.array(U_CELLS, dtype=float)
    geo_00, geo_84 = np.arange(1.0, 8.0), np.array([6.5, 4.5, 2.5, 1, 2.5, 4.5, 6.5])
    xy_00 = np.array([1, 2, 3.5, 5.5, 7, 5.5, 3.5])
    rep_00, rep_84 = np.array([1.0, 2, 3, 4, 6, 5, 7]), np.array([6.5, 4.5, 2.5, 1, 4.5, 2.5, 6.5])
    rho = lambda x, y: np.corrcoef(x, y)[0, 1]  # Spearman = Pearson of the (mid-)ranks
    s_00, s_84, x_00 = rho(rep_00, geo_00), rho(rep_84, geo_84), rho(xy_00, geo_00)
    assert (s_00, s_84, x_00) == pytest.approx((27 / 28, 45 / 53, 3 / np.sqrt(21)), rel=1e-12)
    # pooled: (s_00 - x_00 + s_84 - 1) / (1 - x_00 + 1 - 1); (8,4) adds no headroom but charges its loss
    expected = (27 / 28 - 3 / np.sqrt(21) + 45 / 53 - 1) / (1 - 3 / np.sqrt(21))
    assert expected == pytest.approx(0.45951, abs=1e-5)

    gain = lambda refs: geodesic_gain(_swapped_u, cells, references=refs, resolution=4.0, geodesic=umaze)
    assert gain([(0, 0), (8, 4)])["geodesic_gain"] == pytest.approx(expected, rel=1e-9)
    assert gain([(0, 0), (8, 4), (4, 4)])["geodesic_gain"] == pytest.approx(expected, rel=1e-9)  # (4,4): a wall
    # x, y ranks every reference perfectly: no headroom, the gain is the plain difference s_84 - 1
    assert gain([(8, 4)])["geodesic_gain"] == pytest.approx(45 / 53 - 1, rel=1e-9)
    assert geodesic_gain(xy_distance, cells, references=[(0, 0), (8, 4)], resolution=4.0,
                         geodesic=umaze)["geodesic_gain"] == 0.0


# -- heatmaps ---------------------------------------------------------------------------------------


def test_normalise_scales_the_free_maximum_to_exactly_ten():
    rng = np.random.default_rng(4)
    free = MazeGrid("umaze", 0.5).free
    d = rng.uniform(0, 3, (2, *free.shape))
    d[0][~free] = 1e3  # a huge value inside a wall sets no scale
    out = normalise(d, free)
    assert out.shape == d.shape
    assert np.isnan(out[:, ~free]).all() and np.isfinite(out[:, free]).all()
    for k in range(2):
        assert np.max(out[k][free]) == 10.0  # exactly, each map on its own
        np.testing.assert_allclose(out[k][free], d[k][free] * 10 / d[k][free].max(), rtol=1e-12)
    zeros = normalise(np.zeros(free.shape), free)
    assert (zeros[free] == 0).all() and np.isnan(zeros[~free]).all()


def test_heatmap_fields_vary_xy_only_and_match_the_geodesic(umaze):
    goal = np.array([0.0, 0.0, 0.7, -0.3])
    seen = []

    def geo(a, b):
        seen.append((a, b))
        return umaze.distances(a[:, :2], b[:, :2])

    fields, grid = heatmap_fields(geo, goal)
    (ref_states, states), = seen
    assert (states[:, 2:] == goal[2:]).all() and (ref_states[:, 2:] == goal[2:]).all()
    np.testing.assert_array_equal(ref_states[:, :2], np.array(REFERENCES))
    assert fields.shape == (4, 24, 24)
    expected = umaze.field(REFERENCES, 0.5)
    expected = expected / np.nanmax(expected, axis=(1, 2), keepdims=True) * 10
    np.testing.assert_allclose(fields, expected, rtol=1e-12)  # NaN where the other is NaN
    far = np.unravel_index(np.nanargmax(fields[0]), fields[0].shape)
    assert grid.xy[far][0] < 0 and grid.xy[far][1] > 6  # from (0,0) the farthest bin is at the U's far end


def test_distance_heatmaps_draw_one_figure(tmp_path):
    from matplotlib._pylab_helpers import Gcf

    path, fields = distance_heatmaps(xy_distance, np.zeros(4), tmp_path / "maps" / "heat.png", title="x, y")
    assert path.stat().st_size > 10_000 and path.read_bytes()[:4] == b"\x89PNG"
    assert fields.shape == (4, 24, 24) and np.nanmax(fields) == 10.0
    grid = MazeGrid("umaze", 0.5)
    annotated = plot_heatmaps(fields[:3], grid, tmp_path / "a.png", REFERENCES[:3], annotate=True)
    assert annotated.stat().st_size > path.stat().st_size
    assert not Gcf.get_all_fig_managers()  # no pyplot state left behind
