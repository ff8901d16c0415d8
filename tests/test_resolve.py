"""``ctx.resolve``: a run reference is checked before anything is created on disk (issue 12, section 4); a
published directory resolves by its location record (relative URI, manifest sha256), from the workdir, the
cache or the storage; a moved workdir's artifacts still resolve; lineage on the consumer (issue 14)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from mlflow.exceptions import MlflowException

from gcpi._published import LocationRefused, PublishedCorrupt
from gcpi.platform.ledger import tracking
from gcpi.platform.services.context import LocalContext
from gcpi.platform.services.workdir import Workdir


@pytest.fixture
def ctx(tmp_path):
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    run_id = tracking.start_run(mlflow, experiment, "producer", {"gcpi.kind": "run"})
    (tmp_path / "manifest.json").write_text("{}")
    mlflow.log_artifact(run_id, str(tmp_path / "manifest.json"), "dataset")
    return LocalContext(workdir, run_id, 0, "consumer", show_progress=False), workdir


@pytest.mark.parametrize("reference", [
    "run:../dataset", "run:..", "run:/etc/dataset", "run:", "run:a b/dataset",  # not run ids
    "run:{id}/../../outside", "run:{id}/", "run:{id}//etc/passwd", "run:{id}/a\\..\\b",  # paths leaving the run
])
def test_a_bad_run_reference_is_refused_before_anything_is_created(ctx, reference):
    context, workdir = ctx
    with pytest.raises(ValueError, match="reference"):
        context.resolve(reference.format(id=context.run_id))
    assert not (workdir.root / "resolved").exists()


def test_an_unknown_run_is_refused_before_anything_is_created_and_a_good_one_resolves(ctx):
    context, workdir = ctx
    with pytest.raises(MlflowException):
        context.resolve("run:0123456789abcdef0123456789abcdef/dataset")
    assert not (workdir.root / "resolved").exists()
    path = context.resolve(f"run:{context.run_id}/dataset")
    assert (path / "manifest.json").read_text() == "{}"
    assert path.is_relative_to(workdir.root / "resolved" / context.run_id)


# -- published directories: a location record by relative URI, the storage, lineage (issue 14) --------------


def published(tmp_path, storage=None):
    """A producer run that published ``datasets/<id>`` (a manifest and a data file) with ``log_dataset``;
    returns (workdir, client, producer id, a function making a consumer context)."""
    workdir = Workdir.resolve(tmp_path / "w", storage=storage).create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    producer = tracking.start_run(mlflow, experiment, "producer", {"gcpi.kind": "run"})
    data = workdir.datasets / producer
    (data / "part").mkdir(parents=True)
    (data / "part" / "rows.bin").write_bytes(bytes(range(256)) * 4)
    (data / "manifest.json").write_text(json.dumps({"rows.bin": hashlib.sha256(bytes(range(256)) * 4).hexdigest()}))
    (data / ".lock").write_text("")
    LocalContext(workdir, producer, 0, "producer", show_progress=False).log_dataset(
        data, schema={"obs": ("float32", (4,)), "done": ("bool", ())}, profile={"n_transitions": 1024})

    def consumer(at: Workdir = workdir, experiment: str = tracking.RUNS_EXPERIMENT) -> LocalContext:
        client = tracking.client(at.tracking_uri)
        run = tracking.start_run(client, tracking.experiment_id(client, experiment, at.artifact_root),
                                 "consumer", {"gcpi.kind": "run"})
        return LocalContext(at, run, 0, "consumer", show_progress=False)

    return workdir, mlflow, producer, consumer


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_a_published_directory_is_a_pointer_with_a_relative_uri_and_resolves_to_the_workdirs_copy(tmp_path):
    workdir, mlflow, producer, consumer = published(tmp_path)
    pointer = Path(mlflow.download_artifacts(producer, "dataset", str(tmp_path / "pointer")))
    record = json.loads((pointer / "location.json").read_text())
    assert record["uri"] == f"datasets/{producer}" and str(tmp_path) not in json.dumps(record)  # no absolute path
    assert record["sha256"] == sha(workdir.datasets / producer / "manifest.json") == sha(pointer / "manifest.json")
    assert record["run_id"] == producer and record["profile"] == {"n_transitions": 1024}
    assert consumer().resolve(f"run:{producer}/dataset") == workdir.datasets / producer
    # a published directory lives under datasets/<its run id>: another path is refused before anything is logged
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "manifest.json").write_text("{}")
    with pytest.raises(ValueError, match="publishes a directory under"):
        LocalContext(workdir, producer, 0, "producer", show_progress=False).log_dataset(tmp_path / "elsewhere")


def test_a_workdir_whose_datasets_folder_links_to_another_disk_publishes_and_resolves(tmp_path):
    (tmp_path / "big-disk").mkdir()
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "datasets").symlink_to(tmp_path / "big-disk")
    workdir, _, producer, consumer = published(tmp_path)
    assert (tmp_path / "big-disk" / producer / "manifest.json").is_file()
    assert consumer().resolve(f"run:{producer}/dataset") == workdir.datasets / producer


def test_data_that_changed_since_it_was_published_or_is_missing_is_an_error_not_silently_used(tmp_path):
    workdir, _, producer, consumer = published(tmp_path)  # local storage: no remote to download from
    ctx = consumer()
    manifest = workdir.datasets / producer / "manifest.json"
    manifest.write_text(manifest.read_text().replace("}", ', "extra": 1}'))
    with pytest.raises(PublishedCorrupt, match="the data changed since; not used") as err:
        ctx.resolve(f"run:{producer}/dataset")
    assert err.value.path == manifest
    shutil.rmtree(workdir.datasets / producer)
    with pytest.raises(FileNotFoundError, match="is no remote to download it from"):
        ctx.resolve(f"run:{producer}/dataset")


def test_data_missing_here_is_downloaded_from_the_storage_once_into_the_cache_hash_checked(tmp_path):
    store = tmp_path / "store"
    workdir, _, producer, consumer = published(tmp_path, storage=store.as_uri())
    uploaded = store / "datasets" / producer
    assert sorted(p.relative_to(uploaded).as_posix() for p in uploaded.rglob("*") if p.is_file()) == [
        "manifest.json", "part/rows.bin"]  # the lock (a hidden file) stays behind
    local = workdir.datasets / producer
    original = {p.relative_to(local): p.read_bytes() for p in local.rglob("*") if p.is_file() and p.name != ".lock"}
    shutil.rmtree(local)  # as on another node, or a workdir without its datasets/

    ctx = consumer()
    path = ctx.resolve(f"run:{producer}/dataset")
    assert path == workdir.root / "cache" / "datasets" / producer
    assert {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()} == original
    shutil.move(store, tmp_path / "store-gone")  # the second resolve needs no storage: the cache
    assert consumer().resolve(f"run:{producer}/dataset") == path
    shutil.move(tmp_path / "store-gone", store)

    # a storage copy whose manifest is not the published one: an error naming it, nothing cached
    shutil.rmtree(path)
    manifest = uploaded / "manifest.json"
    data = bytearray(manifest.read_bytes())
    data[2] ^= 1
    manifest.write_bytes(bytes(data))
    with pytest.raises(PublishedCorrupt, match="not downloaded, not used") as err:
        consumer().resolve(f"run:{producer}/dataset")
    assert err.value.where == f"{store.as_uri()}/datasets/{producer}/manifest.json" and err.value.where in str(err.value)
    assert not path.exists() and not list((workdir.root / "cache").glob(".incoming-*"))


def test_a_cached_copy_of_other_data_is_replaced_by_a_fresh_download(tmp_path):
    store = tmp_path / "store"
    workdir, _, producer, consumer = published(tmp_path, storage=store.as_uri())
    shutil.rmtree(workdir.datasets / producer)
    cached = workdir.root / "cache" / "datasets" / producer
    cached.mkdir(parents=True)
    (cached / "manifest.json").write_text('{"other": 1}')
    assert consumer().resolve(f"run:{producer}/dataset") == cached
    assert sha(cached / "manifest.json") == sha(store / "datasets" / producer / "manifest.json")


@pytest.fixture(scope="module")
def one_publication(tmp_path_factory):
    """One producer for every refusal below (each logs a tampered pointer over it, then puts it back)."""
    tmp = tmp_path_factory.mktemp("refusals")
    workdir, mlflow, producer, consumer = published(tmp)
    pointer = Path(mlflow.download_artifacts(producer, "dataset", str(tmp / "original")))
    return workdir, mlflow, producer, consumer, pointer


@pytest.mark.parametrize("change, message", [
    (lambda r, p: r.update(uri="../../outside"), "odd component"),
    (lambda r, p: r.update(uri="/etc"), "relative POSIX path"),
    (lambda r, p: r.update(uri="datasets/{producer}/../../cache"), "odd component"),
    (lambda r, p: r.update(uri="cache/datasets/{producer}"), "is not inside datasets/"),
    (lambda r, p: r.update(uri="datasets/0123456789abcdef"), "is not inside datasets/"),
    (lambda r, p: r.update(run_id="0123456789abcdef"), "names run '0123456789abcdef', but it is an artifact of"),
    (lambda r, p: r.update(sha256="abc"), "sha256 must be the 64 hex digits"),
    (lambda r, p: r.update(sha256="0" * 64), "is not the manifest whose sha256"),
    (lambda r, p: (p / "manifest.json").write_text("{}"), "is not the manifest whose sha256"),
    (lambda r, p: r.update(format="other"), "is not a gcpi-location record"),
    (lambda r, p: r.update(version=3), "has version 3"),
])
def test_a_location_record_pointing_elsewhere_or_with_a_bad_digest_is_refused_naming_it(one_publication, tmp_path,
                                                                                        change, message):
    workdir, mlflow, producer, consumer, original = one_publication
    pointer = Path(shutil.copytree(original, tmp_path / "dataset"))
    record = json.loads((pointer / "location.json").read_text())
    change(record, pointer)
    for key in ("uri", "run_id"):
        record[key] = record[key].replace("{producer}", producer)
    (pointer / "location.json").write_text(json.dumps(record))
    mlflow.log_artifacts(producer, str(pointer), "dataset")
    try:
        with pytest.raises(LocationRefused, match=message) as err:
            consumer().resolve(f"run:{producer}/dataset")
        assert err.value.path.parent == workdir.root / "resolved" / producer / "dataset"
    finally:
        mlflow.log_artifacts(producer, str(original), "dataset")
    assert consumer().resolve(f"run:{producer}/dataset") == workdir.datasets / producer  # the genuine one opens


def test_a_moved_workdir_resolves_its_runs_artifacts_and_writes_new_ones_inside_itself(tmp_path):
    workdir, mlflow, producer, _ = published(tmp_path)
    (tmp_path / "encoder").mkdir()
    (tmp_path / "encoder" / "manifest.json").write_text('{"format": "x"}')
    mlflow.log_artifacts(producer, str(tmp_path / "encoder"), "encoder")
    shutil.move(workdir.root, tmp_path / "moved")
    moved = Workdir.resolve(tmp_path / "moved").create()
    assert "w/artifacts" in tracking.client(moved.tracking_uri).get_run(producer).info.artifact_uri  # stale

    ctx = LocalContext(moved, tracking.start_run(
        tracking.client(moved.tracking_uri), tracking.experiment_id(tracking.client(moved.tracking_uri), "runs"),
        "consumer", {"gcpi.kind": "run"}), 0, "consumer", show_progress=False)
    assert ctx.resolve(f"run:{producer}/dataset") == moved.datasets / producer
    assert (ctx.resolve(f"run:{producer}/encoder") / "manifest.json").read_text() == '{"format": "x"}'
    ctx.log_artifact(tmp_path / "encoder" / "manifest.json", "out")  # the new run's artifacts: in the moved workdir
    assert (moved.artifacts / "runs" / ctx.run_id / "artifacts" / "out" / "manifest.json").is_file()
    assert not workdir.root.exists()  # nothing recreated at the old path


def test_a_legacy_location_record_with_an_absolute_path_still_opens_and_survives_a_move(tmp_path):
    workdir, mlflow, producer, consumer = published(tmp_path)
    (tmp_path / "legacy").mkdir()
    shutil.copy(workdir.datasets / producer / "manifest.json", tmp_path / "legacy" / "manifest.json")
    (tmp_path / "legacy" / "location.json").write_text(json.dumps(
        {"path": str(workdir.datasets / producer), "run_id": producer, "n_transitions": 1024}))
    mlflow.log_artifacts(producer, str(tmp_path / "legacy"), "old")
    here = consumer().resolve(f"run:{producer}/old")
    assert (here / "location.json").is_file()  # as before: gcpi.data.store.dataset_location reads it
    shutil.move(workdir.root, tmp_path / "moved")
    moved = Workdir.resolve(tmp_path / "moved")
    assert consumer(moved).resolve(f"run:{producer}/old") == moved.datasets / producer


def test_lineage_tags_the_upstream_run_and_logs_its_dataset_as_an_input_once_per_reference(tmp_path):
    workdir, mlflow, producer, consumer = published(tmp_path)
    (tmp_path / "encoder").mkdir()
    (tmp_path / "encoder" / "manifest.json").write_text('{"format": "x"}')
    (tmp_path / "encoder" / "params.msgpack").write_bytes(b"\0" * 10)
    mlflow.log_artifacts(producer, str(tmp_path / "encoder"), "encoder")
    ctx = consumer(experiment="a-sweep")  # another experiment: MLflow keeps a dataset entity per experiment
    calls = []
    original = ctx._mlflow.log_inputs
    ctx._mlflow.log_inputs = lambda *a, **k: (calls.append(a), original(*a, **k))
    for _ in range(2):
        ctx.resolve(f"run:{producer}/dataset")
        ctx.resolve(f"run:{producer}/encoder")
    assert len(calls) == 2  # one per reference

    run = mlflow.get_run(ctx.run_id)
    assert run.data.tags["gcpi.upstream.dataset"] == run.data.tags["gcpi.upstream.encoder"] == producer
    inputs = {i.dataset.name.rsplit("/", 1)[-1]: i for i in run.inputs.dataset_inputs}  # "<run name>/<artifact>"
    (produced,) = mlflow.get_run(producer).inputs.dataset_inputs
    assert {t.key: t.value for t in produced.tags} == {"mlflow.data.context": "produced"}
    assert produced.dataset.digest == sha(workdir.datasets / producer / "manifest.json")[:36]
    assert json.loads(produced.dataset.profile)["n_transitions"] == 1024
    assert '"name": \\"obs\\"'.replace("\\", "") in produced.dataset.schema.replace("\\", "")
    for field in ("name", "digest", "source_type", "source", "schema", "profile"):
        assert getattr(inputs["dataset"].dataset, field) == getattr(produced.dataset, field), field
    encoder = inputs["encoder"]
    assert {t.key: t.value for t in encoder.tags} == {"mlflow.data.context": "training"}
    assert encoder.dataset.digest == sha(tmp_path / "encoder" / "manifest.json")[:36]
    assert json.loads(encoder.dataset.source) == {"uri": f"run:{producer}/encoder"}
