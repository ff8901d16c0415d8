"""The information-retention probe (thesis 5.2.3): a decoder z -> s recovers s from z = s, only the mean
from a constant z, in the state's units; seeded splits, by states or by whole episodes."""

import dataclasses

import numpy as np
import pytest

from gcpi.analysis.retention import RetentionConfig, probe, split

SMALL = RetentionConfig(hidden=(64, 64), epochs=40, batch_size=128, learning_rate=3e-3, curve_every=10)


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    """3000 PointMaze-like states: x, y over the U-maze's corridor, velocities ~ N(0, 0.5)."""
    rng = np.random.default_rng(0)
    centres = np.array([(0, 0), (4, 0), (8, 0), (8, 4), (8, 8), (4, 8), (0, 8)], dtype=float)
    xy = centres[rng.integers(0, 7, 3000)] + rng.uniform(-2, 2, (3000, 2))
    return np.concatenate([xy, rng.normal(0, 0.5, (3000, 2))], axis=1).astype(np.float32)


@pytest.fixture(scope="module")
def identity(states):
    return probe(states, states, SMALL, seed=1)


def test_z_equal_to_s_retains_everything(identity, states):
    final = identity.final
    var = states.var(axis=0).mean()
    assert final["retention/test_mse"] < 0.01 * var and final["retention/train_mse"] < 0.01 * var
    assert final["retention/test_abs_x"] < 0.1 and final["retention/test_abs_y"] < 0.1  # x, y span 12 units
    curves = identity.curves
    np.testing.assert_array_equal(curves["epoch"], [10, 20, 30, 40])
    assert curves["train_mse"][-1] < curves["train_mse"][0]  # it learned
    assert set(curves) == {"epoch"} | {f"{p}_{m}" for p in ("train", "test") for m in ("mse", "abs_x", "abs_y")}


def test_a_constant_z_retains_only_the_mean(states):
    """The best decoder of a constant is the train mean: its errors are the test split's spread around it."""
    result = probe(np.zeros((len(states), 3)), states, SMALL, seed=1)
    train, test = split(len(states), SMALL.test_fraction, seed=1)
    err = states[test] - states[train].mean(axis=0)
    final = result.final
    assert final["retention/test_mse"] == pytest.approx(np.mean(err**2), rel=0.05)
    assert final["retention/test_abs_x"] == pytest.approx(np.mean(abs(err[:, 0])), rel=0.05)
    assert final["retention/test_abs_y"] == pytest.approx(np.mean(abs(err[:, 1])), rel=0.05)
    assert final["retention/test_abs_x"] > 2.0  # large: x spreads over 12 units


def test_probe_is_seeded(states, identity):
    again = probe(states, states, SMALL, seed=1)
    assert again.final == identity.final
    other = split(len(states), 0.2, seed=2)[1]
    assert not np.array_equal(other, split(len(states), 0.2, seed=1)[1])


def test_split_holds_out_whole_groups():
    groups = np.repeat(np.arange(10), 7)  # 10 episodes of 7 steps
    train, test = split(len(groups), 0.3, seed=0, groups=groups)
    assert len(np.unique(groups[test])) == 3 and not set(groups[train]) & set(groups[test])
    assert len(train) + len(test) == len(groups)
    train, test = split(100, 0.2, seed=0)
    assert len(test) == 20 and not set(train) & set(test) and len(train) == 80


def test_config_fields_declare_bounds():
    for f in dataclasses.fields(RetentionConfig):
        if isinstance(f.default, (int, tuple)) and not isinstance(f.default, bool):
            assert {"ge", "le"} <= set(f.metadata) or {"gt", "lt"} <= set(f.metadata), f.name
    with pytest.raises(ValueError, match="xy_dims"):
        RetentionConfig(xy_dims=(0,))
