"""Coverage bookkeeping (bins aligned with cells, coverage, first-visit episodes, checkpoints) and the
exploration maps."""

import numpy as np
import pytest
from matplotlib._pylab_helpers import Gcf

from gcpi.analysis.coverage import Coverage
from gcpi.analysis.maps import coverage_curve, plot_density, plot_visitation
from gcpi.envs.layouts import Layout, free_cell_centres


def lattice_over_free_cells(maze: str, step: float = 0.5) -> np.ndarray:
    """Every bin centre of every free cell (offsets ±0.25, ±0.75, ... ±1.75 around each centre)."""
    offsets = np.arange(-2 + step / 2, 2, step)
    ox, oy = np.meshgrid(offsets, offsets)
    grid = np.stack([ox.ravel(), oy.ravel()], axis=1)
    return np.concatenate([c + grid for c in free_cell_centres(maze)])


def test_bins_tile_the_umaze_cells():
    cov = Coverage("umaze")
    assert cov.extent == (-6.0, 14.0, -6.0, 14.0)
    assert cov.shape == (40, 40)
    assert cov.free_bins() == 7 * 64 == 448
    assert cov.cells_total() == 7
    # each bin's free flag agrees with the layout at the bin centre
    xe, ye = cov.edges
    cx, cy = np.meshgrid((xe[:-1] + xe[1:]) / 2, (ye[:-1] + ye[1:]) / 2)
    np.testing.assert_array_equal(cov.free, Layout.get("umaze").is_free(np.stack([cx, cy], -1)))
    cov.add(np.zeros((1, 2)), np.array([0]))
    assert cov.coverage() == 1 / 448
    assert cov.cells_reached() == 1
    assert cov.reached_cells() == [(1, 1)]


def test_cells_reached_and_full_coverage():
    cov = Coverage("umaze")
    centres = free_cell_centres("umaze")
    rng = np.random.default_rng(0)
    pts = np.concatenate([centres, centres + rng.uniform(-0.3, 0.3, size=centres.shape)])
    cov.add(pts, np.arange(len(pts)))
    assert cov.cells_reached() == 7
    assert cov.coverage() < 0.05

    full = Coverage("umaze")
    full.add(lattice_over_free_cells("umaze"), 0)
    assert full.coverage() == 1.0
    assert full.cells_reached() == 7
    assert full.counts.sum() == 448 and full.counts.max() == 1


def test_walls_and_outside():
    cov = Coverage("umaze")
    wall = np.array([[4.0, 4.0], [-5.0, -5.0], [12.5, 3.0]])  # the middle block, outer-wall corners
    cov.add(wall, np.array([1, 2, 3]))
    assert cov.counts.sum() == 3 and cov.wall_visits() == 3
    assert cov.coverage() == 0.0 and cov.cells_reached() == 0
    assert (cov.first_episode >= 0).sum() == 3
    beyond = np.array([[-6.01, 0.0], [14.0, 0.0], [0.0, 20.0], [np.nan, 0.0], [np.inf, 1.0]])
    cov.add(beyond, 4)
    assert cov.outside == 5
    assert cov.counts.sum() == 3  # the grid is untouched by points beyond the layout
    # the lower edge belongs to the grid (half-open bins), the upper edge does not
    cov.add(np.array([[-6.0, -6.0]]), 5)
    assert cov.counts[0, 0] == 1 and cov.outside == 5
    s = cov.summary()
    assert s["wall_visits"] == 4 and s["outside_visits"] == 5 and s["coverage"] == 0.0


def test_first_episode_is_the_earliest_whatever_the_order():
    p = np.array([[0.1, 0.1]])
    q = np.array([[8.2, 8.3]])
    cov = Coverage("umaze")
    cov.add(np.concatenate([p, p, q]), np.array([5, 3, 9]))  # duplicates within one call
    cov.add(p, 7)
    cov.add(np.concatenate([q, p]), np.array([4, 2]))
    cov.add(q, 6)
    row, col, inside = cov.bins_of(np.concatenate([p, q]))
    assert inside.all()
    assert cov.first_episode[row[0], col[0]] == 2
    assert cov.first_episode[row[1], col[1]] == 4
    assert cov.counts[row[0], col[0]] == 4 and cov.counts[row[1], col[1]] == 3
    assert (cov.first_episode == -1).sum() == cov.counts.size - 2


def test_counts_match_histogram2d():
    cov = Coverage("umaze")
    rng = np.random.default_rng(1)
    xy = rng.uniform(-6, 14, size=(20_000, 2))
    episodes = rng.integers(0, 50, size=len(xy))
    for chunk in np.array_split(np.arange(len(xy)), 7):
        cov.add(xy[chunk], episodes[chunk])
    xe, ye = cov.edges
    ref, _, _ = np.histogram2d(xy[:, 1], xy[:, 0], bins=[ye, xe])  # rows = y, cols = x
    np.testing.assert_array_equal(cov.counts, ref.astype(np.int64))
    # the first-visit reference, one point at a time
    first = np.full(cov.shape, -1)
    row, col, _ = cov.bins_of(xy)
    for r, c, e in zip(row, col, episodes, strict=True):
        if first[r, c] < 0 or e < first[r, c]:
            first[r, c] = e
    np.testing.assert_array_equal(cov.first_episode, first)
    free_hit = (ref > 0) & cov.free
    assert cov.coverage() == free_hit.sum() / cov.free.sum()


def test_state_dict_round_trip():
    cov = Coverage("medium")
    rng = np.random.default_rng(2)
    cov.add(rng.uniform(-6, 26, size=(3000, 2)), rng.integers(0, 20, size=3000))
    cov.add(np.array([[100.0, 0.0]]), 21)
    state = cov.state_dict()
    back = Coverage.from_state("medium", state)
    np.testing.assert_array_equal(back.counts, cov.counts)
    np.testing.assert_array_equal(back.first_episode, cov.first_episode)
    assert back.outside == cov.outside == 1
    assert back.coverage() == cov.coverage() and back.cells_reached() == cov.cells_reached()
    # keeps accumulating identically after the restore
    more = rng.uniform(-6, 26, size=(500, 2))
    cov.add(more, 30)
    back.add(more, 30)
    np.testing.assert_array_equal(back.state_dict()["first_episode"], cov.state_dict()["first_episode"])
    with pytest.raises(ValueError, match="does not fit"):
        Coverage.from_state("umaze", state)


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_mazes_build(maze):
    layout = Layout.get(maze)
    cov = Coverage(maze)
    n_free = int((layout.grid == 0).sum())
    assert cov.free_bins() == 64 * n_free
    assert cov.shape == tuple(8 * n for n in layout.grid.shape)
    cov.add(lattice_over_free_cells(maze), 0)
    assert cov.coverage() == 1.0 and cov.cells_reached() == cov.cells_total() == n_free


def test_resolution_must_tile_cells():
    assert Coverage("umaze", 1.0).free_bins() == 7 * 16
    with pytest.raises(ValueError, match="whole bins"):
        Coverage("umaze", 0.3)


def test_plots_write_pngs_without_pyplot_state(tmp_path):
    before = len(Gcf.get_all_fig_managers())
    cov = Coverage("umaze")
    empty = [plot_visitation(cov, tmp_path / "v0.png"), plot_density(cov, tmp_path / "d0.png")]
    rng = np.random.default_rng(3)
    xy = np.concatenate([lattice_over_free_cells("umaze"), rng.normal(0, 2, size=(2000, 2))])
    cov.add(xy, np.arange(len(xy)) // 100)
    cov.add(np.array([[30.0, 30.0]]), 99)
    paths = empty + [
        plot_visitation(cov, tmp_path / "maps" / "visitation.png", title="RND"),
        plot_density(cov, tmp_path / "maps" / "density.png", title="RND"),
        coverage_curve([0, 1000, 2000], [0.0, 0.4, 1.0], [1, 4, 7], tmp_path / "curve.png", cells_total=7),
    ]
    for path in paths:
        assert path.exists() and path.stat().st_size > 1000
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(Gcf.get_all_fig_managers()) == before
