"""Lineage in MLflow and artifacts without a shared filesystem (issue 14), through real phase runs.

One small PointMaze explore run (random actions, 1,000 steps) with a ``file://`` storage, in-process; then
its workdir is moved (``shutil.move``) and a represent run in the moved workdir trains on
``run:<explore id>/dataset``; its encoder resolves and loads. The dataset, deleted from a copy of the
workdir, comes back from the storage, hash-checked. The MLflow ledger holds the dataset as the explore run's ``produced`` input and
the represent run's ``training`` input, with the ``gcpi.upstream.dataset`` tag.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from gcpi._published import PublishedCorrupt
from gcpi.algorithms.representation import encoder
from gcpi.data import Dataset, DatasetCorrupt
from gcpi.data.artifacts import load_encoder
from gcpi.platform.config.loading import from_dict
from gcpi.platform.execution.runner import run_local
from gcpi.platform.ledger import tracking
from gcpi.platform.services.context import LocalContext
from gcpi.platform.services.workdir import Workdir, enable_compilation_cache

TOTAL = 1000
EXPLORE = {
    "phase": "explore", "name": "explore-tiny",
    "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 100},
    "train": {"total_steps": TOTAL, "report_every": 500, "checkpoint_every": 0, "buffer_size": 1000},
    "explore": {"method": "random", "plot_every": 0, "shard_size": 400},
}


def represent(dataset: str) -> dict:
    return {
        "phase": "represent", "name": "represent-tiny",
        "data": {"dataset": dataset, "eval_states": 500},
        "represent": {"method": "simclr", "epochs": 1, "report_every": 10},
        "simclr": {"batch_size": 128},
        "encoder": {"hidden": [16], "z_dim": 4},
        "retention": {"hidden": [8], "epochs": 1, "max_states": 300},
    }


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def moved(tmp_path_factory):
    """One explore run with a file:// storage; its workdir then moved to another path and a represent run
    there (default local storage) on ``run:<explore id>/dataset``.
    Returns (moved workdir, the path it was moved from, the storage directory, explore id, represent id)."""
    tmp = tmp_path_factory.mktemp("lineage")
    # JAX keeps the first compile cache directory of a process: one outside the workdir that moves
    enable_compilation_cache(tmp / "jax-cache")
    jax.jit(lambda x: x + 1)(1)
    store = tmp / "store"
    explore_id, _ = run_local(from_dict(EXPLORE), Workdir.resolve(tmp / "w", storage=store.as_uri()),
                              show_progress=False)
    after = Path(shutil.move(tmp / "w", tmp / "elsewhere" / "after"))
    here = Workdir.resolve(after)  # the default local storage: the data must be found in the workdir
    represent_id, metrics = run_local(from_dict(represent(f"run:{explore_id}/dataset")), here, show_progress=False)
    assert np.isfinite(metrics["geodesic_score"])
    return here, tmp / "w", store, explore_id, represent_id


def consumer(workdir: Workdir) -> LocalContext:
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    return LocalContext(workdir, tracking.start_run(mlflow, experiment, "consumer", {"gcpi.kind": "run"}), 0,
                        "consumer", show_progress=False)


def test_after_a_move_a_downstream_run_resolves_its_dataset_and_its_encoder_resolves_and_loads(moved):
    here, before, _, explore_id, represent_id = moved
    assert not before.exists()  # nothing was written at the old path (MLflow's recorded artifact URIs)
    mlflow = tracking.client(here.tracking_uri)
    assert mlflow.get_run(explore_id).info.artifact_uri.startswith(before.as_uri())  # what the store recorded
    assert mlflow.get_run(represent_id).info.status == "FINISHED"
    ctx = consumer(here)
    params, manifest = load_encoder(ctx.resolve(f"run:{represent_id}/encoder"))
    assert manifest["dataset"]["run_id"] == explore_id and manifest["dataset"]["n_transitions"] == TOTAL
    assert manifest["dataset"]["path"] == str(here.datasets / explore_id)  # the moved workdir's copy
    ds = Dataset(ctx.resolve(f"run:{explore_id}/dataset"))
    assert ds.root == here.datasets / explore_id and len(ds) == TOTAL
    z = np.asarray(encoder.encode(params, ds.gather("obs", np.arange(5))))
    assert z.shape == (5, 4) and np.all(np.isfinite(z))


def test_the_storage_gives_back_a_deleted_dataset_hash_checked_once_and_refuses_a_changed_one(moved, tmp_path):
    workdir, _, store, explore_id, _ = moved
    uploaded = store / "datasets" / explore_id
    assert (uploaded / "manifest.json").read_bytes() == (workdir.datasets / explore_id / "manifest.json").read_bytes()
    copy = Path(shutil.copytree(workdir.root, tmp_path / "w"))
    storage = Path(shutil.copytree(store, tmp_path / "store"))
    here = Workdir.resolve(copy, storage=storage.as_uri())
    shutil.rmtree(here.datasets / explore_id)  # as a trial on another node sees it

    path = consumer(here).resolve(f"run:{explore_id}/dataset")
    assert path == here.root / "cache" / "datasets" / explore_id
    assert len(Dataset(path)) == TOTAL  # every shard's sha256 checked on open
    shutil.rmtree(storage / "datasets")  # a second resolve downloads nothing: it reads the cache
    assert consumer(here).resolve(f"run:{explore_id}/dataset") == path

    # a shard damaged in the storage: the download matches the manifest, the store's own hashes catch it
    shutil.rmtree(path)
    shutil.copytree(store, storage, dirs_exist_ok=True)
    shard = next(p for p in sorted((storage / "datasets" / explore_id).glob("shard_*/obs.bin")))
    data = bytearray(shard.read_bytes())
    data[0] ^= 1
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetCorrupt, match="obs.bin: checksum mismatch"):
        Dataset(consumer(here).resolve(f"run:{explore_id}/dataset"))

    # its manifest changed in the storage: refused before anything else is fetched, naming the file
    shutil.rmtree(path)
    manifest = storage / "datasets" / explore_id / "manifest.json"
    manifest.write_text(manifest.read_text().replace('"n_transitions": 1000', '"n_transitions": 1001'))
    with pytest.raises(PublishedCorrupt, match="manifest.json: has sha256 .* not downloaded, not used"):
        consumer(here).resolve(f"run:{explore_id}/dataset")
    assert not path.exists()


def test_mlflow_holds_the_dataset_as_the_explore_runs_output_and_the_represent_runs_input(moved):
    workdir, _, store, explore_id, represent_id = moved
    mlflow = tracking.client(workdir.tracking_uri)
    (produced,) = mlflow.get_run(explore_id).inputs.dataset_inputs
    dataset = produced.dataset
    assert {t.key: t.value for t in produced.tags} == {"mlflow.data.context": "produced"}
    manifest = workdir.datasets / explore_id / "manifest.json"
    # named after the run that made it, so the UI's Dataset column says whose data a consumer read
    assert dataset.name == f"{mlflow.get_run(explore_id).info.run_name}/dataset" == "explore-tiny/dataset"
    assert dataset.digest == sha(manifest)[:36]
    assert json.loads(dataset.source) == {"uri": f"{store.as_uri()}/datasets/{explore_id}"}
    profile = json.loads(dataset.profile)
    assert profile["sha256"] == sha(manifest)
    assert (profile["n_transitions"], profile["n_episodes"], profile["n_shards"]) == (TOTAL, 10, 3)
    features = json.loads(json.loads(dataset.schema)["mlflow_tensorspec"]["features"])
    assert {f["name"]: f["tensor-spec"] for f in features}["obs"] == {"dtype": "float32", "shape": [-1, 4]}

    run = mlflow.get_run(represent_id)
    assert run.data.tags["gcpi.upstream.dataset"] == explore_id
    (used,) = run.inputs.dataset_inputs
    assert {t.key: t.value for t in used.tags} == {"mlflow.data.context": "training"}
    for field in ("name", "digest", "source_type", "source", "schema", "profile"):
        assert getattr(used.dataset, field) == getattr(dataset, field), field


def test_a_run_consuming_a_privileged_runs_artifact_is_tagged_privileged_too(moved, tmp_path):
    """A represent run with cheated negatives is privileged; so is every policy trained on its encoder."""
    workdir, _, _, explore_id, represent_id = moved
    here = Workdir.resolve(Path(shutil.copytree(workdir.root, tmp_path / "w")))
    mlflow = tracking.client(here.tracking_uri)
    tracking.set_tags(mlflow, represent_id, {"gcpi.privileged": "true"})
    honest, cheated = consumer(here), consumer(here)
    honest.resolve(f"run:{explore_id}/dataset")
    cheated.resolve(f"run:{explore_id}/dataset")
    cheated.resolve(f"run:{represent_id}/encoder")
    assert "gcpi.privileged" not in mlflow.get_run(honest.run_id).data.tags
    tags = mlflow.get_run(cheated.run_id).data.tags
    assert tags["gcpi.privileged"] == "true" and tags["gcpi.privileged_via"] == represent_id
