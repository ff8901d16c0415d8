"""The dataset store: round trip, crash recovery, samplers that respect episodes, memory maps."""

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gcpi.data import Dataset, DatasetWriter, dataset_location
from gcpi.data.store import DatasetCorrupt
from gcpi.ownership import OwnedError

OBS, ACT = 5, 2


def make_episode(rng, length, episode_marker):
    """An episode whose states encode (episode, t) so tests can check where a sample came from."""
    t = np.arange(length + 1, dtype=np.float32)
    states = np.zeros((length + 1, OBS), np.float32)
    states[:, 0] = episode_marker
    states[:, 1] = t
    states[:, 2:] = rng.normal(size=(length + 1, OBS - 2))
    return {
        "obs": states[:-1],
        "next_obs": states[1:],
        "action": rng.uniform(-1, 1, size=(length, ACT)).astype(np.float32),
        "reward": rng.normal(size=length).astype(np.float32),
        "terminated": np.eye(1, length, length - 1, dtype=bool)[0],
        "escaped": rng.random(length) < 0.1,
    }


def test_round_trip_and_manifest(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [make_episode(rng, L, i) for i, L in enumerate([7, 3, 12, 1, 9])]
    with DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=10, env_spec={"id": "test"}, run={"id": "r1"}) as w:
        ids = [w.add_episode(ep) for ep in episodes]
    assert ids == [0, 1, 2, 3, 4]
    ds = Dataset(tmp_path / "d")
    ds.verify()
    assert len(ds) == 32 and ds.n_episodes == 5
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert manifest["env"] == {"id": "test"} and manifest["run"] == {"id": "r1"}
    assert [s["count"] for s in manifest["shards"]] == [10, 12, 10]  # sealed at episode ends past 10 rows
    for i, ep in enumerate(episodes):
        got = ds.episode(i)
        for k in ("obs", "next_obs", "action", "reward", "terminated", "escaped"):
            np.testing.assert_array_equal(got[k], ep[k])
        np.testing.assert_array_equal(got["episode"], i)
        np.testing.assert_array_equal(got["step"], np.arange(len(ep["obs"])))
        assert not got["flipped"].any()
    everything = ds.gather("obs", np.arange(len(ds))[::-1])
    np.testing.assert_array_equal(everything[::-1], np.concatenate([e["obs"] for e in episodes]))
    np.testing.assert_array_equal(ds.xy(np.array([0, 31])), everything[[-1, 0], :2])
    with pytest.raises(IndexError):
        ds.gather("obs", np.array([32]))
    assert isinstance(ds._maps[0]["obs"], np.memmap)


def test_vector_add_keeps_each_envs_episode_contiguous(tmp_path):
    rng = np.random.default_rng(1)
    eps = [make_episode(rng, 6, 100), make_episode(rng, 4, 200)]
    w = DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=1000)
    for t in range(6):  # env 1 finishes after 4 steps and starts a new episode
        env1 = eps[1] if t < 4 else make_episode(rng, 2, 300)
        t1 = t if t < 4 else t - 4
        w.add({k: np.stack([eps[0][k][t], env1[k][t1]]) for k in ("obs", "next_obs", "action", "reward",
                                                                    "terminated", "escaped")}
              | {"truncated": np.array([t == 5, False])})
    w.close()
    ds = Dataset(tmp_path / "d")
    assert list(ds.episode_lengths) == [4, 6, 2]  # commit order: env 1's first, env 0's, env 1's unfinished
    np.testing.assert_array_equal(ds.episode(0)["obs"][:, 0], 200)
    np.testing.assert_array_equal(ds.episode(1)["obs"][:, 0], 100)
    np.testing.assert_array_equal(ds.episode(1)["obs"][:, 1], np.arange(6))


def test_pairs_stay_in_their_episode_and_respect_k(tmp_path):
    rng = np.random.default_rng(2)
    with DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=50) as w:
        for i in range(40):
            w.add_episode(make_episode(rng, int(rng.integers(1, 30)), i))
    ds = Dataset(tmp_path / "d")
    pairs = ds.sample_pairs(np.random.default_rng(3), 20_000, max_k=5)
    anchor, positive = pairs["anchor"], pairs["positive"]
    np.testing.assert_array_equal(anchor[:, 0], positive[:, 0])  # same episode
    offset = positive[:, 1] - anchor[:, 1]
    np.testing.assert_array_equal(offset, pairs["k"])
    assert offset.min() == 1 and offset.max() == 5
    assert set(np.unique(offset)) == {1, 2, 3, 4, 5}
    # the last state of an episode (next_obs of its last row) is reachable as a positive
    lengths = ds.episode_lengths[pairs["episode"]]
    assert np.any(positive[:, 1] == lengths)
    batch = ds.sample_transitions(np.random.default_rng(4), 1000)
    np.testing.assert_array_equal(batch["next_obs"][:, 1], batch["obs"][:, 1] + 1)
    assert ds.sample_states(np.random.default_rng(5), 7).shape == (7, OBS)
    assert sum(1 for _ in ds.sample_episodes(np.random.default_rng(6), 3)) == 3


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from gcpi.data import DatasetWriter
    root, pipe = sys.argv[1], sys.argv[2]
    w = DatasetWriter(root, 5, 2, shard_size=100)
    rng = np.random.default_rng(0)
    for i in range(10_000):
        L = 10
        w.add_episode({"obs": np.full((L, 5), i, np.float32), "next_obs": np.full((L, 5), i, np.float32),
                       "action": np.zeros((L, 2), np.float32)})
        if i == 25:  # two shards sealed, the third half written: tell the parent, keep writing slowly
            open(pipe, "w").write("ready")
            import time; time.sleep(60)
""")


def test_killed_writer_holds_the_dataset_until_sigkill_then_loses_only_the_torn_shard(tmp_path):
    root, flag = tmp_path / "d", tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(root), str(flag)])
    try:
        for _ in range(600):
            if flag.exists():
                break
            proc.poll()
            assert proc.returncode is None, "writer died early"
            import time
            time.sleep(0.05)
        # while it lives, a second writer is refused, naming it, and its open shard and sealed ones stay
        before = digests(root)
        assert "shard_000002.partial/obs.bin" in before and "shard_000001/obs.bin" in before
        with pytest.raises(OwnedError, match=rf"is in use by pid {proc.pid} on "):
            DatasetWriter.open(root)
        assert digests(root) == before
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert (root / "shard_000002.partial").exists()
    w = DatasetWriter.open(root)
    assert w.recovery.dropped_shard == "shard_000002"
    assert w.recovery.lost_transitions == 60  # episodes 20..25 were in the torn shard
    assert "60 transitions lost" in str(w.recovery)
    assert not (root / "shard_000002.partial").exists()
    new_id = w.add_episode({"obs": np.ones((3, 5), np.float32), "next_obs": np.ones((3, 5), np.float32),
                            "action": np.zeros((3, 2), np.float32)})
    w.close()
    assert new_id == 20
    ds = Dataset(root)
    ds.verify()
    assert len(ds) == 203 and ds.n_episodes == 21
    np.testing.assert_array_equal(ds.episode(19)["obs"][:, 0], 19)


@pytest.mark.parametrize("record", [b"", b"\x07\x00\x00", None])  # empty, shorter than 16 bytes, missing
def test_a_torn_shard_whose_progress_record_was_never_written_counts_nothing_lost(tmp_path, record):
    """A kill between creating a shard and its first progress record: every retry of open must work."""
    rng = np.random.default_rng(5)
    with DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=10) as w:
        for i in range(3):
            w.add_episode(make_episode(rng, 6, i))
    torn = tmp_path / "d" / "shard_000099.partial"
    torn.mkdir()
    (torn / "obs.bin").write_bytes(b"\x00" * 12)
    if record is not None:
        (torn / "progress").write_bytes(record)
    w = DatasetWriter.open(tmp_path / "d")
    assert (w.recovery.dropped_shard, w.recovery.lost_transitions) == ("shard_000099", 0)
    assert not torn.exists()
    w.close()
    ds = Dataset(tmp_path / "d")
    ds.verify()
    assert len(ds) == 18 and ds.n_episodes == 3


def abandon(writer):
    """What a killed writer leaves behind: its files as they are; its lock, released by the kernel."""
    writer._owner.release()


def test_shard_sealed_but_not_in_manifest_is_adopted(tmp_path):
    rng = np.random.default_rng(7)
    w = DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=5)
    w.add_episode(make_episode(rng, 6, 0))
    manifest = (tmp_path / "d" / "manifest.json").read_text()
    w.add_episode(make_episode(rng, 6, 1))
    abandon(w)
    (tmp_path / "d" / "manifest.json").write_text(manifest)  # as if we died before the manifest update
    w2 = DatasetWriter.open(tmp_path / "d")
    assert w2.recovery.adopted_shards == ["shard_000001"] and w2.recovery.lost_transitions == 0
    assert len(Dataset(tmp_path / "d")) == 12


def test_reopening_at_a_checkpointed_position_rolls_back_later_shards(tmp_path):
    rng = np.random.default_rng(8)
    w = DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=10)
    for i in range(3):
        w.add_episode(make_episode(rng, 6, i))  # shards 0 (12 rows) and the current one (6)
    w.flush()
    position = w.position()
    assert position == {"shards": 2, "transitions": 18, "episodes": 3}
    for i in range(3, 7):  # after the "checkpoint": two more sealed shards and a torn one
        w.add_episode(make_episode(rng, 6, i))
    abandon(w)
    w2 = DatasetWriter.open(tmp_path / "d", keep_shards=position["shards"])
    assert w2.position() == position
    assert w2.recovery.rolled_back_shards == ["shard_000002", "shard_000003"]
    assert w2.recovery.rolled_back_transitions == 24 and "24 transitions" in str(w2.recovery)
    assert sorted(p.name for p in (tmp_path / "d").iterdir() if p.name.startswith("shard")) == [
        "shard_000000", "shard_000001"]
    assert w2.add_episode(make_episode(rng, 2, 9)) == 3  # episode ids continue from the position
    w2.close()
    ds = Dataset(tmp_path / "d")
    ds.verify()
    assert len(ds) == 20 and list(ds.episode_lengths) == [6, 6, 6, 2]
    np.testing.assert_array_equal(ds.episode(3)["obs"][:, 0], 9)
    with pytest.raises(ValueError, match="fewer than"):
        DatasetWriter.open(tmp_path / "d", keep_shards=5)


def test_running_episodes_are_exported_and_closed_as_truncated(tmp_path):
    rng = np.random.default_rng(9)
    w = DatasetWriter(tmp_path / "d", OBS, ACT)
    ep = make_episode(rng, 4, 1)
    ep["terminated"][:] = False
    for t in range(3):  # one env, three steps of an episode that has not ended
        w.add({k: v[t : t + 1] for k, v in ep.items()} | {"truncated": np.array([False])})
    running = w.running_episodes()
    assert list(running) == [0] and w.n_running == 3 and w.n_transitions == 0
    np.testing.assert_array_equal(running[0]["obs"], ep["obs"][:3])
    w.close()
    ds = Dataset(tmp_path / "d")
    assert len(ds) == 3 and list(ds.episode(0)["truncated"]) == [False, False, True]


def test_existing_dataset_is_not_overwritten(tmp_path):
    DatasetWriter(tmp_path / "d", OBS, ACT).close()
    with pytest.raises(FileExistsError):
        DatasetWriter(tmp_path / "d", OBS, ACT)


def test_corruption_is_detected(tmp_path):
    rng = np.random.default_rng(8)
    with DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=5) as w:
        w.add_episode(make_episode(rng, 6, 0))
    path = tmp_path / "d" / "shard_000000" / "action.bin"
    data = bytearray(path.read_bytes())
    data[0] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum mismatch"):
        Dataset(tmp_path / "d").verify()


def test_minari_export_round_trip(tmp_path):
    minari = pytest.importorskip("minari")
    from gcpi.data import export_minari

    rng = np.random.default_rng(9)
    episodes = [make_episode(rng, L, i) for i, L in enumerate([4, 6])]
    with DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=100) as w:
        for ep in episodes:
            w.add_episode(ep)
    export_minari(tmp_path / "d", "gcpi/test/synthetic-v0", minari_root=tmp_path / "minari")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "minari")
    try:
        loaded = minari.load_dataset("gcpi/test/synthetic-v0")
        assert loaded.total_episodes == 2 and loaded.total_steps == 10
        for ep, got in zip(episodes, loaded.iterate_episodes()):
            np.testing.assert_array_equal(got.observations[:-1], ep["obs"])
            np.testing.assert_array_equal(got.observations[-1], ep["next_obs"][-1])
            np.testing.assert_array_equal(got.actions, ep["action"])
            np.testing.assert_allclose(got.rewards, ep["reward"], rtol=1e-6)
            np.testing.assert_array_equal(got.terminations, ep["terminated"])
    finally:
        os.environ.pop("MINARI_DATASETS_PATH", None)


# -- integrity on read (issue 12, section 4) ----------------------------------------------------------


def small_dataset(root, episodes=4, shard_size=10):
    rng = np.random.default_rng(11)
    with DatasetWriter(root, OBS, ACT, shard_size=shard_size, run={"run_id": "r1"}) as w:
        for i in range(episodes):
            w.add_episode(make_episode(rng, 6, i))
    return root


def flip(path, offset=3):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def edit_manifest(root, edit):
    manifest = json.loads((root / "manifest.json").read_text())
    edit(manifest)
    (root / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize("name", ["../outside", "/tmp/outside", "shard_1", "shard_000000/../../outside", "", 7])
def test_a_manifest_naming_a_shard_outside_the_pattern_is_refused_naming_the_manifest_and_entry(tmp_path, name):
    root = small_dataset(tmp_path / "d")
    shutil.copytree(root / "shard_000000", tmp_path / "outside")  # a readable shard there: it must not be read
    edit_manifest(root, lambda m: m["shards"][0].update(name=name))
    for open_ in (Dataset, DatasetWriter.open):
        with pytest.raises(DatasetCorrupt, match=rf"manifest.json: shard entry 0 names {re.escape(repr(name))}") as err:
            open_(root)
        assert err.value.path == root / "manifest.json"


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["shards"][0].update(count=m["shards"][0]["count"] + 1), "counts 24 transitions"),
    (lambda m: m.update(n_transitions=1), "counts 1 transitions"),
    (lambda m: m["shards"][1].update(first_episode=0), "starts at episode 0"),
    (lambda m: m["shards"][0]["sha256"].pop("obs"), "sha256 must give the digest"),
    (lambda m: m["shards"][0].update(count=True), "must be whole numbers"),
    (lambda m: m["schema"].update(obs=["object", [5]]), "schema is not"),
    (lambda m: m.update(version=2), "has version 2"),
    (lambda m: m.update(shards={"a": 1}), "shards must be a list"),
])
def test_an_inconsistent_manifest_is_one_clear_error_naming_it(tmp_path, edit, message):
    root = small_dataset(tmp_path / "d")
    edit_manifest(root, edit)
    for open_ in (Dataset, DatasetWriter.open):
        with pytest.raises(DatasetCorrupt, match=message) as err:
            open_(root)
        assert err.value.path == root / "manifest.json"


@pytest.mark.parametrize("content", [b"", b'{"format": "gcpi-dataset", "shar', b"\xff\xfe", b"[1, 2]"])
def test_a_truncated_or_invalid_manifest_is_a_dataset_error_not_a_json_error(tmp_path, content):
    root = small_dataset(tmp_path / "d")
    before = digests(root)
    (root / "manifest.json").write_bytes(content)
    for open_ in (Dataset, DatasetWriter.open):
        with pytest.raises(DatasetCorrupt, match=r"manifest.json: (is not valid JSON|does not hold a JSON object)"):
            open_(root)
    assert {k: v for k, v in digests(root).items() if k != "manifest.json"} == {
        k: v for k, v in before.items() if k != "manifest.json"}  # nothing deleted


def test_a_torn_meta_json_of_an_unlisted_sealed_shard_is_an_error_naming_it(tmp_path):
    root = small_dataset(tmp_path / "d")
    edit_manifest(root, lambda m: m.update(shards=m["shards"][:1], n_transitions=12, n_episodes=2))
    meta = root / "shard_000001" / "meta.json"
    meta.write_bytes(meta.read_bytes()[:30])
    with pytest.raises(DatasetCorrupt, match="meta.json: is not valid JSON") as err:
        DatasetWriter.open(root)
    assert err.value.path == meta and (root / "shard_000001").exists()


def test_an_unlisted_sealed_shard_with_a_flipped_byte_is_not_adopted(tmp_path):
    root = small_dataset(tmp_path / "d")
    edit_manifest(root, lambda m: m.update(shards=m["shards"][:1], n_transitions=12, n_episodes=2))
    flip(root / "shard_000001" / "obs.bin")
    with pytest.raises(DatasetCorrupt, match="obs.bin: checksum mismatch"):
        DatasetWriter.open(root)


def test_a_bit_flip_in_a_shard_is_detected_when_opening_by_default_and_lazily_on_first_touch(tmp_path):
    root = small_dataset(tmp_path / "d")
    flip(root / "shard_000001" / "next_obs.bin")
    with pytest.raises(DatasetCorrupt, match=r"shard_000001/next_obs.bin: checksum mismatch") as err:
        Dataset(root)
    assert err.value.path == root / "shard_000001" / "next_obs.bin"
    lazy = Dataset(root, verify="lazy")
    lazy.gather("obs", np.arange(12))  # shard 0 is whole
    lazy.episode(0)
    with pytest.raises(DatasetCorrupt, match="checksum mismatch"):
        lazy.gather("obs", np.array([13]))
    with pytest.raises(DatasetCorrupt, match="checksum mismatch"):
        lazy.episode(2)
    assert len(Dataset(root, verify=False)) == 24  # trusted: a writer reading back its own data
    with pytest.raises(DatasetCorrupt):
        Dataset(root, verify=False).verify()
    with pytest.raises(ValueError, match="verify must be"):
        Dataset(root, verify="yes")


@pytest.mark.parametrize("verify", [True, False, "lazy"])
def test_a_shard_file_shorter_than_its_count_is_a_clear_error_in_every_mode(tmp_path, verify):
    root = small_dataset(tmp_path / "d")
    path = root / "shard_000001" / "action.bin"
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(DatasetCorrupt, match=r"action.bin: holds 88 bytes; the 12 rows its shard counts need 96"):
        Dataset(root, verify=verify)
    with pytest.raises(DatasetCorrupt, match="action.bin: holds 88 bytes"):
        DatasetWriter.open(root)
    (root / "shard_000000" / "episodes.npy").write_bytes(b"")
    path.write_bytes(b"\0" * 96)
    with pytest.raises(DatasetCorrupt, match=r"episodes.npy: is not a plain .npy array"):
        Dataset(root, verify=False)
    with open(root / "shard_000000" / "episodes.npy", "wb") as f:
        np.savez(f, np.array([6, 6]))  # an archive, not an array
    with pytest.raises(DatasetCorrupt, match=r"episodes.npy: is not a plain .npy array"):
        Dataset(root, verify=False)


def write_location(artifact, record):
    artifact.mkdir(exist_ok=True)
    (artifact / "location.json").write_text(record if isinstance(record, str) else json.dumps(record))
    return artifact


def test_location_json_opens_the_dataset_it_names_and_verifies_it(tmp_path):
    root = small_dataset(tmp_path / "d")
    artifact = write_location(tmp_path / "artifact", {"path": str(root.resolve()), "run_id": "r1"})
    assert dataset_location(artifact) == root.resolve() and len(Dataset(artifact)) == 24
    flip(root / "shard_000000" / "reward.bin")
    with pytest.raises(DatasetCorrupt, match="reward.bin: checksum mismatch"):
        Dataset(artifact)  # opening by reference verifies


@pytest.mark.parametrize("record, message", [
    ('{"path": "/x"', "is not valid JSON"),
    ('["/x"]', "does not hold a JSON object"),
    ({"run_id": "r1"}, "must hold"),
    ({"path": 3}, "must hold"),
    ({"path": ""}, "must hold"),
    ({"path": "d"}, "must hold"),  # relative: against which directory?
    ({"path": "/no/such/dir"}, "holds no manifest.json here"),
    ({"path": "/etc"}, "holds no manifest.json here"),
    ({"path": "NOTGCPI"}, "is not a gcpi-dataset manifest"),
    ({"path": "ROOT", "run_id": "r2"}, "names run 'r2', but .* holds the dataset of run 'r1'"),
    ("x" * 70_000, "is larger than 65536 bytes"),
])
def test_a_bad_location_json_is_one_clear_error_naming_it(tmp_path, record, message):
    root = small_dataset(tmp_path / "d")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text('{"format": "something"}')
    if isinstance(record, dict) and record.get("path") in ("ROOT", "NOTGCPI"):
        record = {**record, "path": str((root if record["path"] == "ROOT" else tmp_path / "other").resolve())}
    artifact = write_location(tmp_path / "artifact", record)
    for open_ in (dataset_location, Dataset):
        with pytest.raises(DatasetCorrupt, match=message) as err:
            open_(artifact)
        assert err.value.path == artifact / "location.json"


# -- one writer at a time (issue 12, section 3) --------------------------------------------------------


def digests(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_second_writer_is_refused_naming_the_holder_and_touches_nothing(tmp_path):
    rng = np.random.default_rng(12)
    root = tmp_path / "d"
    first = DatasetWriter(root, OBS, ACT, shard_size=10)
    for i in range(3):  # a sealed shard and an open one (shard_000001.partial)
        first.add_episode(make_episode(rng, 6, i))
    first._current.files["obs"].flush()
    assert (root / "shard_000001.partial").is_dir()
    before = digests(root)
    for second in (lambda: DatasetWriter.open(root), lambda: DatasetWriter.open(root, keep_shards=0),
                   lambda: DatasetWriter(root, OBS, ACT)):
        with pytest.raises(OwnedError, match=rf"dataset {re.escape(str(root))} is in use by pid {os.getpid()} "):
            second()
    assert digests(root) == before
    first.add_episode(make_episode(rng, 6, 3))  # the first writer goes on undisturbed
    first.close()
    with pytest.raises(RuntimeError, match="closed"):
        first.add_episode(make_episode(rng, 6, 4))
    again = DatasetWriter.open(root)
    assert again.recovery.dropped_shard is None and again.n_transitions == 24
    again.close()
    ds = Dataset(root)  # the lock file is no shard
    assert (root / ".lock").is_file() and len(ds) == 24 and ".lock" not in json.dumps(ds.manifest)
    ds.verify()


def test_an_abandoned_writer_frees_the_dataset_at_once_and_its_torn_shard_is_dropped(tmp_path):
    """What a failed phase does (``abandon``): no seal of what is buffered, the lock released now."""
    rng = np.random.default_rng(14)
    w = DatasetWriter(tmp_path / "d", OBS, ACT, shard_size=10)
    w.add_episode(make_episode(rng, 12, 0))  # sealed
    w.add_episode(make_episode(rng, 4, 1))  # in the open shard
    w.abandon()
    with pytest.raises(RuntimeError, match="is closed"):
        w.add_episode(make_episode(rng, 4, 2))
    w2 = DatasetWriter.open(tmp_path / "d")  # no OwnedError, no garbage collection needed
    assert w2.recovery.dropped_shard == "shard_000001" and w2.recovery.lost_transitions == 4
    w2.close()
    assert len(Dataset(tmp_path / "d")) == 12


def test_a_relative_location_record_is_not_read_here_but_named_for_ctx_resolve(tmp_path):
    """A current (version 2) record names its data relative to a workdir the store does not know."""
    artifact = write_location(tmp_path / "artifact", {"format": "gcpi-location", "version": 2,
                                                      "uri": "datasets/r1", "run_id": "r1"})
    with pytest.raises(DatasetCorrupt, match=r"relative to its workdir \('datasets/r1'\): open it with ctx.resolve"):
        Dataset(artifact)
