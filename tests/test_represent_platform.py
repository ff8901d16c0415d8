"""The represent phase through the platform: ``gcpi run`` of an explore experiment, then ``gcpi run`` of a
represent experiment on that run's dataset by reference; the ledger must hold the scores, the heatmaps,
the retention curves and an encoder that rebuilds ``f``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_sweep import client, gcpi, runs_of, write

from gcpi.algorithms.representation import encoder
from gcpi.data import Dataset
from gcpi.data.artifacts import load_encoder
from gcpi.platform.config.loading import from_dict
from gcpi.platform.execution.runner import run_tags

EXPLORE = {
    "phase": "explore", "name": "explore-small",
    "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 200},
    "tqc": {"hidden": [32, 32], "batch_size": 32},
    "rnd": {"target_hidden": [32, 32], "predictor_hidden": [32, 32], "feature_dim": 16},
    "train": {"total_steps": 2000, "learning_starts": 200, "utd": 0.25, "report_every": 500,
              "checkpoint_every": 0, "buffer_size": 2000},
    "explore": {"method": "rnd", "plot_every": 0},
}


def represent(dataset: str) -> dict:
    return {
        "phase": "represent", "name": "represent-small",
        "data": {"dataset": dataset, "eval_states": 2000},
        "represent": {"method": "temporal_distance", "negatives": "random", "epochs": 3, "report_every": 10},
        "encoder": {"hidden": [32, 32], "z_dim": 8}, "temporal_distance": {"n_states": 100},
        "retention": {"hidden": [32], "epochs": 3, "max_states": 1000},
    }


def test_gcpi_run_of_represent_on_an_explore_runs_dataset_leaves_scores_plots_and_the_encoder_in_mlflow(tmp_path):
    workdir = tmp_path / "w"
    result = gcpi("run", str(write(tmp_path / "explore.yaml", EXPLORE)), "--no-progress", workdir=workdir)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    mlflow = client(workdir)
    (explore_run,) = runs_of(mlflow, "runs")
    explore_id = explore_run.info.run_id

    path = write(tmp_path / "represent.yaml", represent(f"run:{explore_id}/dataset"))
    result = gcpi("run", str(path), "--no-progress", workdir=workdir)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    assert "representation" in result.stdout and "geodesic" in result.stdout
    (run,) = [r for r in runs_of(mlflow, "runs") if r.info.run_id != explore_id]
    assert run.info.status == "FINISHED" and run.data.tags["gcpi.phase"] == "represent"
    assert "gcpi.privileged" not in run.data.tags  # random negatives read the data only
    metrics = run.data.metrics
    for name in ("geodesic_score", "geodesic_score/0_0", "geodesic_score/0_8", "leakage", "wall_ratio",
                 "xy/geodesic_score", "retention/test_mse", "retention/test_abs_x", "temporal_negative_error"):
        assert np.isfinite(metrics[name]), name
    assert run.data.params["data.dataset"] == f"run:{explore_id}/dataset"

    def listed(prefix: str = "") -> set[str]:
        found = set()
        for item in mlflow.list_artifacts(run.info.run_id, prefix or None):
            found |= listed(item.path) if item.is_dir else {item.path}
        return found

    assert {"plots/heatmaps.png", "retention/curves.png", "retention/curves.csv", "encoder/manifest.json",
            "encoder/params.msgpack", "config.yaml"} <= listed()
    local = Path(mlflow.download_artifacts(run.info.run_id, "encoder", str(tmp_path / "download")))
    params, manifest = load_encoder(local)
    assert manifest["dataset"]["run_id"] == explore_id and manifest["dataset"]["n_transitions"] == 2000
    assert manifest["run"]["run_id"] == run.info.run_id
    ds = Dataset(workdir / "datasets" / explore_id)
    z = np.asarray(encoder.encode(params, ds.gather("obs", np.arange(10))))
    assert z.shape == (10, 8) and np.all(np.isfinite(z))


def test_a_run_with_cheated_negatives_is_tagged_privileged_and_others_are_not():
    def tags(negatives: str) -> dict[str, str]:
        config = from_dict({"phase": "represent", "data": {"dataset": "/d"}, "represent": {"negatives": negatives}})
        return run_tags(config, "run")

    assert tags("cheated")["gcpi.privileged"] == "true"
    assert all("gcpi.privileged" not in tags(n) for n in ("none", "random", "uniform", "gmm"))
    assert "gcpi.privileged" not in run_tags(from_dict({"phase": "explore"}), "run")
