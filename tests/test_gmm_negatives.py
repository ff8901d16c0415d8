"""The GMM grid (picks the true mixture by BIC, stored as arrays and rebuilt) and the thesis' four
negative samplers (shapes, supports, the GMM filter, seeded determinism)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcpi.algorithms.representation import gmm, negatives
from gcpi.data.store import Dataset, DatasetWriter
from gcpi.envs.layouts import CELL, Layout


def _three_blobs(n: int = 1500, seed: int = 0) -> np.ndarray:
    """Three well-separated isotropic Gaussians in 3-D, of different sizes and weights."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 5.0], [0.0, 12.0, -5.0]])
    scales, weights = np.array([1.0, 0.5, 1.5]), np.array([0.5, 0.3, 0.2])
    label = rng.choice(3, size=n, p=weights)
    return centres[label] + scales[label, None] * rng.normal(size=(n, 3))


# -- GMM ---------------------------------------------------------------------------------------------------


def test_grid_picks_the_true_number_of_components_by_bic() -> None:
    x = _three_blobs()
    config = gmm.GMMConfig(n_components=(1, 2, 3, 4, 6), max_samples=1200)
    fits = gmm.fit_grid(x, seed=0, config=config)
    assert len(fits) == 20 and sorted(f.bic for f in fits) == [f.bic for f in fits]
    assert fits[0].n_components == 3, [(f.n_components, f.covariance_type, round(f.bic)) for f in fits[:5]]
    assert {(f.n_components, f.covariance_type) for f in fits} == set(config.grid())
    assert fits[0].model.n_components == 3 and fits[0].model.n_features == 3


@pytest.mark.parametrize("covariance_type", gmm.COVARIANCE_TYPES)
def test_numpy_log_likelihood_and_rebuilt_sklearn_agree_with_the_fitted_model(covariance_type: str) -> None:
    x = _three_blobs(600, seed=1)
    fit = gmm.fit_one(x, 3, covariance_type, seed=0, config=gmm.GMMConfig(max_iter=50))
    from sklearn.mixture import GaussianMixture

    original = GaussianMixture(3, covariance_type=covariance_type, max_iter=50, random_state=0).fit(x)
    probe = np.random.default_rng(2).normal(scale=8.0, size=(500, 3))
    expected = original.score_samples(probe)
    np.testing.assert_allclose(fit.model.log_likelihood(probe), expected, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(fit.model.to_sklearn().score_samples(probe), expected, rtol=1e-9, atol=1e-8)
    assert np.isclose(fit.bic, original.bic(x))


def test_log_likelihood_is_chunked_without_changing_values(monkeypatch) -> None:
    model = gmm.fit_one(_three_blobs(300), 2, "full", seed=0, config=gmm.GMMConfig(max_iter=20)).model
    probe = np.random.default_rng(3).normal(size=(101, 3))
    whole = model.log_likelihood(probe)
    monkeypatch.setattr(gmm, "_CHUNK", 2 * 3 * 7)  # 7 rows per chunk
    np.testing.assert_array_equal(model.log_likelihood(probe), whole)


@pytest.mark.parametrize("covariance_type", gmm.COVARIANCE_TYPES)
def test_a_stored_gmm_round_trips_through_npz_and_json_without_pickle(tmp_path, covariance_type: str) -> None:
    model = gmm.fit_one(_three_blobs(400), 3, covariance_type, seed=0, config=gmm.GMMConfig(max_iter=30)).model
    probe = np.random.default_rng(4).normal(scale=5.0, size=(200, 3))
    expected = model.log_likelihood(probe)
    np.savez(tmp_path / "gmm.npz", **model.to_arrays())
    with np.load(tmp_path / "gmm.npz", allow_pickle=False) as archive:
        from_npz = gmm.GaussianMixtureArrays.from_arrays(archive)
    text = json.dumps({k: v.tolist() for k, v in model.to_arrays().items()})
    from_json = gmm.GaussianMixtureArrays.from_arrays(json.loads(text))
    for loaded in (from_npz, from_json):
        assert loaded.covariance_type == covariance_type
        np.testing.assert_allclose(loaded.log_likelihood(probe), expected, rtol=0, atol=1e-6)
        np.testing.assert_allclose(loaded.to_sklearn().score_samples(probe), expected, rtol=0, atol=1e-6)


def test_stored_arrays_are_checked_on_load() -> None:
    arrays = gmm.fit_one(_three_blobs(300), 2, "diag", seed=0, config=gmm.GMMConfig(max_iter=10)).model.to_arrays()
    with pytest.raises(ValueError, match="inconsistent"):
        gmm.GaussianMixtureArrays.from_arrays(arrays | {"covariances": arrays["covariances"][:1]})
    with pytest.raises(ValueError, match="sum to 1"):
        gmm.GaussianMixtureArrays.from_arrays(arrays | {"weights": arrays["weights"] * 2})
    with pytest.raises(ValueError, match="covariance type"):
        gmm.GaussianMixtureArrays.from_arrays(arrays | {"covariance_type": np.array("banana")})
    with pytest.raises(ValueError, match="unknown covariance"):
        gmm.GMMConfig(covariance_types=("full", "banana"))  # type: ignore[arg-type]


def test_subsample_is_seeded_and_without_replacement() -> None:
    x = np.arange(1000, dtype=np.float64)[:, None]
    a, b = gmm.subsample(x, 100, seed=7), gmm.subsample(x, 100, seed=7)
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a)) == 100 and not np.array_equal(a, gmm.subsample(x, 100, seed=8))
    assert len(gmm.subsample(x, 5000, seed=0)) == 1000


# -- negatives ---------------------------------------------------------------------------------------------


def _states(n: int = 500, d: int = 6, seed: int = 0) -> np.ndarray:
    """Dataset-like float32 states: x, y in the U-maze's free cells, other dims random."""
    rng = np.random.default_rng(seed)
    layout = Layout.get("umaze")
    free = np.array([layout.cell_centre(r, c) for r, c in layout.free_cells])
    xy = free[rng.integers(0, len(free), size=n)] + rng.uniform(-1.5, 1.5, size=(n, 2))
    return np.concatenate([xy, rng.normal(size=(n, d - 2))], axis=1).astype(np.float32)


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_cheated_negatives_lie_in_blocked_cells_only(maze: str) -> None:
    layout, states = Layout.get(maze), _states()
    out = negatives.cheated_negatives(np.random.default_rng(0), 4000, states, layout)
    assert out.shape == (4000, 6) and out.dtype == np.float32
    assert not layout.is_free(out[:, :2]).any()
    row, col = layout.cell_of(out[:, :2])
    interior = {tuple(rc) for rc in negatives.blocked_cells(layout)}
    hit = set(zip(row.tolist(), col.tolist(), strict=True))
    assert hit == interior  # every interior wall cell is sampled, nothing else (no outer ring)
    rows_of = {tuple(s) for s in states[:, 2:].tolist()}
    assert all(tuple(s) in rows_of for s in out[:, 2:].tolist())  # other dims from dataset states
    border = negatives.cheated_negatives(np.random.default_rng(0), 4000, states, layout, include_border=True)
    assert not layout.is_free(border[:, :2]).any()
    assert len(set(zip(*layout.cell_of(border[:, :2]), strict=True))) > len(interior)


def test_cheated_negatives_cover_the_umaze_block_uniformly() -> None:
    out = negatives.cheated_negatives(np.random.default_rng(1), 20_000, _states(), Layout.get("umaze"))
    x, y = out[:, 0], out[:, 1]
    # the U-maze's middle block is cells (2, 1), (2, 2): x in [-2, 6), y in [2, 6)
    assert x.min() >= -2 and x.max() < 6 and y.min() >= 2 and y.max() < 6
    hist, _, _ = np.histogram2d(x, y, bins=[4, 2], range=[[-2, 6], [2, 6]])
    assert np.all(np.abs(hist / hist.mean() - 1) < 0.1)


def test_dataset_negatives_are_dataset_states_also_from_a_store(tmp_path) -> None:
    states = _states(200)
    out = negatives.dataset_negatives(np.random.default_rng(0), 50, states)
    assert out.shape == (50, 6)
    rows = {tuple(s) for s in states.tolist()}
    assert all(tuple(s) in rows for s in out.tolist())
    with DatasetWriter(tmp_path / "d", 6, 1, shard_size=64) as w:
        for i in range(0, 200, 40):
            w.add_episode({"obs": states[i:i + 40], "next_obs": states[i:i + 40], "action": np.zeros((40, 1), np.float32)})
    ds = Dataset(tmp_path / "d")
    np.testing.assert_array_equal(negatives.dataset_negatives(np.random.default_rng(0), 50, ds), out)
    cheated = negatives.cheated_negatives(np.random.default_rng(0), 50, ds, Layout.get("umaze"))
    np.testing.assert_array_equal(cheated, negatives.cheated_negatives(np.random.default_rng(0), 50, states,
                                                                       Layout.get("umaze")))


def test_uniform_negatives_fill_the_widened_box() -> None:
    states = _states(1000)
    box = negatives.widened_box(states, 0.1)
    lo, hi = states.min(0), states.max(0)
    np.testing.assert_allclose(box.low, lo - 0.1 * (hi - lo), rtol=1e-6)
    np.testing.assert_allclose(box.high, hi + 0.1 * (hi - lo), rtol=1e-6)
    out = negatives.uniform_negatives(np.random.default_rng(0), 20_000, box)
    assert out.shape == (20_000, 6) and out.dtype == np.float32
    assert np.all(out >= box.low) and np.all(out <= box.high)
    below, above = (out < lo).mean(0), (out > hi).mean(0)  # 10 / 120 of the box on each side
    np.testing.assert_allclose(below, 1 / 12, atol=0.01)
    np.testing.assert_allclose(above, 1 / 12, atol=0.01)


def test_gmm_negatives_keep_exactly_the_least_likely_fifth_of_their_pool() -> None:
    states = _states(1000)
    box = negatives.widened_box(states)
    model = gmm.fit_one(states, 8, "full", seed=0, config=gmm.GMMConfig(max_iter=50)).model
    out = negatives.gmm_negatives(np.random.default_rng(3), 50, box, model.log_likelihood, keep=0.2)
    pool = negatives.uniform_negatives(np.random.default_rng(3), 250, box)  # the same draws
    ll = model.log_likelihood(pool)
    assert negatives.pool_size(50, 0.2) == 250 and out.shape == (50, 6)
    chosen = {tuple(s) for s in out.tolist()}
    kept = np.array([tuple(s) in chosen for s in pool.tolist()])
    assert kept.sum() == 50 and ll[kept].max() < ll[~kept].min()
    np.testing.assert_array_equal(out, pool[kept])  # in their pool order


def test_gmm_negatives_avoid_the_data_better_than_uniform_ones() -> None:
    xy = _states(3000, d=2)
    box = negatives.widened_box(xy)
    model = gmm.fit_one(xy, 12, "full", seed=0, config=gmm.GMMConfig(max_iter=100)).model
    layout = Layout.get("umaze")
    uniform = negatives.uniform_negatives(np.random.default_rng(0), 2000, box)
    scored = negatives.gmm_negatives(np.random.default_rng(0), 2000, box, model.log_likelihood)
    # free cells hold the data: few of the least-likely fifth fall there (the thesis' figure 5.19)
    assert layout.is_free(scored).mean() < 0.5 * layout.is_free(uniform).mean()


def test_samplers_are_seeded() -> None:
    states, layout = _states(), Layout.get("umaze")
    box = negatives.widened_box(states)
    ll = gmm.fit_one(states, 2, "diag", seed=0, config=gmm.GMMConfig(max_iter=10)).model.log_likelihood
    draws = {
        "cheated": lambda seed: negatives.cheated_negatives(np.random.default_rng(seed), 30, states, layout),
        "random": lambda seed: negatives.dataset_negatives(np.random.default_rng(seed), 30, states),
        "uniform": lambda seed: negatives.uniform_negatives(np.random.default_rng(seed), 30, box),
        "gmm": lambda seed: negatives.gmm_negatives(np.random.default_rng(seed), 30, box, ll),
    }
    for name, draw in draws.items():
        np.testing.assert_array_equal(draw(5), draw(5), err_msg=name)
        assert not np.array_equal(draw(5), draw(6)), name
    assert negatives.PRIVILEGED == ("cheated",)
    with pytest.raises(ValueError, match="keep"):
        negatives.pool_size(10, 0.0)
    assert CELL == 4.0
