"""The wall, as a number (issue 13): on a PointMaze dataset recorded here by the RND explorer, the
thesis' temporal distance puts (0,8) farther from (0,0) than (8,0) is, and orders the maze from
behind the block better than raw x,y does.

The temporal distance fits ``||f(s) - f(s')||^2`` to the steps between two states of an episode
(eq. 2.15), so its distance in steps is the squared norm: ``wall_ratio_squared`` is the ratio to hold
against the geodesic's 2.08 (in path length, i.e. steps at constant speed), and the plain norm's
``wall_ratio`` lands near its square root (benchmarks/representation_quality.py: 1.28-1.42 over 9
runs of this setting, squared 1.63-2.02). Short episodes (200 steps) matter: an exploring point
lingers and comes back, and within 500-step episodes the median time from (0,0) to (0,8) was no
longer than to (8,0) (the benchmark's notes).
"""

from __future__ import annotations

import numpy as np
import pytest

from gcpi.phases import explore, represent
from gcpi.phases.context import MemoryContext
from gcpi.platform.config.loading import from_dict

EXPLORE = {"phase": "explore", "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 200},
           "tqc": {"hidden": [64, 64], "batch_size": 128},
           "rnd": {"target_hidden": [64, 64], "predictor_hidden": [64, 64], "feature_dim": 32},
           "train": {"total_steps": 12_000, "learning_starts": 1000, "utd": 0.25, "report_every": 4000,
                     "checkpoint_every": 0, "buffer_size": 12_000},
           "explore": {"method": "rnd", "plot_every": 0}}


@pytest.fixture(scope="module")
def pointmaze(tmp_path_factory):
    ctx = MemoryContext(seed=0, workdir=tmp_path_factory.mktemp("explore"), run_id="rnd")
    metrics = explore.run(from_dict(EXPLORE).phase_config(), ctx)
    assert metrics["explore/cells_reached"] == 7  # the explorer went round the block
    return explore.dataset_root(ctx)


def test_the_temporal_distance_puts_the_far_arm_behind_the_wall_and_beats_raw_xy_there(pointmaze):
    config = from_dict({
        "phase": "represent", "data": {"dataset": str(pointmaze), "eval_states": 20_000},
        "represent": {"method": "temporal_distance", "epochs": 30, "seeds": 3, "report_every": 500,
                      "checkpoint_every": 0, "probe_retention": False},
        "encoder": {"hidden": [64, 64]}, "temporal_distance": {"n_states": 200}}).phase_config()
    m = represent.run(config, MemoryContext(seed=0))
    print({k: round(v, 3) for k, v in m.items() if "wall" in k or "geodesic" in k or "leakage" in k})
    assert m["xy/wall_ratio"] == pytest.approx(1.0, abs=0.05)
    for seed in (0, 1, 2):
        assert m[f"seed_{seed}/wall_ratio_squared"] >= 1.3
        assert m[f"seed_{seed}/wall_ratio"] > 1.1  # the plain norm bends too, by about the square root
    # behind the wall: from (0,0) and (0,8) raw x,y looks through the block (0.71); leakage below x,y's
    assert m["geodesic_score/0_0"] > m["xy/geodesic_score/0_0"] + 0.1
    assert m["geodesic_score/0_8"] > m["xy/geodesic_score/0_8"] + 0.1
    assert m["leakage"] < m["xy/leakage"]
    assert np.isfinite(m["geodesic_score"]) and m["geodesic_score"] > m["xy/geodesic_score"]
