"""Checkpoint files: exact round trips, atomic replacement, no pickle, and the platform's snapshot path."""

import dataclasses
import hashlib
import json
import logging
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi import envs
from gcpi.algorithms import tqc
from gcpi.phases import baseline, online
from gcpi.platform.services import checkpoint

SMALL = tqc.TQCConfig(hidden=(32, 32), batch_size=32)
CAPACITY = 256  # smaller than the 300 steps taken below: the snapshot at 300 holds a wrapped ring
BIG = checkpoint.NPY_MIN_BYTES // 4 + 1000  # float32/int32/uint32 elements of an array above the .npy bound


def nested_state():
    rng = np.random.default_rng(0)
    return {
        "small_f32": rng.normal(size=(3, 4)).astype(np.float32),
        "small_i32": np.array([-7, 0, 2**31 - 1], np.int32),
        "small_u32": np.array([0, 1, 2**32 - 1], np.uint32),
        "scalar_f32": np.asarray(2.5, np.float32),
        "big_f32": rng.normal(size=BIG).astype(np.float32),
        "big_i32": rng.integers(-(2**31), 2**31 - 1, size=BIG, dtype=np.int32),
        "big_u32": rng.integers(0, 2**32 - 1, size=BIG, dtype=np.uint32, endpoint=True),
        "jax_key": jax.random.PRNGKey(123),
        "jax_big": jnp.arange(BIG, dtype=jnp.float32) * 0.5,
        "int": -12, "float": 0.1, "str": "ünïcode / text", "none": None, "flag": True,
        "nested": {"level2": {"level3": {"a": np.arange(5, dtype=np.int32), "b": 7}, "empty": {}},
                   "big": np.full((BIG,), 3, np.uint32)},
    }


def assert_trees_equal(expected, actual, path=""):
    """Same keys, same types of leaves, and arrays with equal values, dtypes and shapes."""
    if isinstance(expected, dict):
        assert isinstance(actual, dict) and set(actual) == set(expected), path
        for k in expected:
            assert_trees_equal(expected[k], actual[k], f"{path}/{k}")
    elif isinstance(expected, (np.ndarray, jax.Array)):
        expected = np.asarray(expected)
        assert isinstance(actual, np.ndarray), path
        assert actual.dtype == expected.dtype and actual.shape == expected.shape, path
        np.testing.assert_array_equal(actual, expected, err_msg=path)
    else:
        assert type(actual) is type(expected) and actual == expected, path


def test_save_load_round_trip_keeps_values_and_dtypes_and_puts_large_arrays_in_npy(tmp_path):
    state = nested_state()
    path = checkpoint.save(tmp_path / "ckpt", state)
    assert path == tmp_path / "ckpt" and checkpoint.exists(path)
    assert_trees_equal(state, checkpoint.load(path))
    # exactly the five arrays above NPY_MIN_BYTES are .npy files, holding those arrays' bytes
    files = sorted((path / "arrays").glob("*.npy"))
    assert [f.name for f in files] == [f"{i}.npy" for i in range(5)]
    on_disk = [np.load(f, allow_pickle=False) for f in files]
    big = [np.asarray(state[k]) for k in ("big_f32", "big_i32", "big_u32", "jax_big")] + [state["nested"]["big"]]
    assert sorted(a.dtype.str for a in on_disk) == sorted(a.dtype.str for a in big)
    assert {a.tobytes() for a in on_disk} == {a.tobytes() for a in big}
    # the small ones stayed inside the msgpack tree: it alone is smaller than one big array
    assert (path / "state.msgpack").stat().st_size < checkpoint.NPY_MIN_BYTES


def test_saving_over_a_checkpoint_replaces_it_and_leaves_no_tmp_or_old_sibling(tmp_path):
    first = {"a": np.zeros(BIG, np.float32), "b": np.ones(BIG, np.int32), "tag": "first"}
    second = {"a": np.arange(BIG, dtype=np.float32), "tag": "second", "extra": {"x": 1}}
    checkpoint.save(tmp_path / "ckpt", first)
    (tmp_path / "ckpt.tmp").mkdir()  # debris of a save that crashed before its rename
    (tmp_path / "ckpt.tmp" / "junk").write_text("x")
    checkpoint.save(tmp_path / "ckpt", second)
    assert_trees_equal(second, checkpoint.load(tmp_path / "ckpt"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    # the first checkpoint's second array does not linger in the replacement
    assert sorted(p.name for p in (tmp_path / "ckpt" / "arrays").iterdir()) == ["0.npy"]


def _leave_marker(path):
    """What the crafted pickle below runs when it is unpickled."""
    Path(path).write_text("unpickled")
    return "boom"


class _Bomb:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return _leave_marker, (str(self.marker),)


def _rehash(path, name):
    """Rewrite the manifest entry of ``name`` to match the file (what an attacker who swaps a file does too)."""
    manifest = json.loads((path / "manifest.json").read_text())
    data = (path / name).read_bytes()
    manifest["files"][name] = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_load_never_unpickles_an_object_npy(tmp_path):
    path = checkpoint.save(tmp_path / "ckpt", {"weights": np.zeros(BIG, np.float32)})
    marker = tmp_path / "executed"
    bomb = np.empty(1, dtype=object)
    bomb[0] = _Bomb(marker)
    np.save(path / "arrays" / "0.npy", bomb, allow_pickle=True)  # an attacker swaps the array file
    with pytest.raises(checkpoint.CheckpointCorrupt, match=r"arrays/0\.npy: holds \d+ bytes"):
        checkpoint.load(path)
    _rehash(path, "arrays/0.npy")  # ... and the manifest
    with pytest.raises(checkpoint.CheckpointCorrupt, match="allow_pickle"):
        checkpoint.load(path)
    assert not marker.exists()
    # the crafted file really is a pickle bomb: a loader that allowed pickles would have run it
    np.load(path / "arrays" / "0.npy", allow_pickle=True)
    assert marker.read_text() == "unpickled"


@pytest.mark.parametrize("leaf, name", [({1, 2}, "set"), (object(), "object"), ([1, 2], "list"),
                                        (b"raw", "bytes")])
def test_save_rejects_unsupported_leaves_naming_the_type_and_keeps_the_old_checkpoint(tmp_path, leaf, name):
    checkpoint.save(tmp_path / "ckpt", {"ok": 1})
    with pytest.raises(TypeError, match=rf"cannot checkpoint a {name}\b"):
        checkpoint.save(tmp_path / "ckpt", {"ok": 2, "deep": {"bad": leaf}})
    assert checkpoint.load(tmp_path / "ckpt") == {"ok": 1}


# -- the platform's path: snapshot -> state -> files -> state -> snapshot -----------------------------


def point_envs():
    goals = envs.evaluation_goals("point", "umaze")
    return online.make_vector_env([
        lambda: envs.GoalConditioned(envs.make("point", "umaze", max_episode_steps=60), envs.uniform_goals(goals))
    ])


# utd 0.5 from step 99: 101 and 201 loop iterations have accrued an unspent half update by 200 and 300.
CONFIG = online.OnlineConfig(total_steps=300, learning_starts=99, utd=0.5, buffer_size=CAPACITY,
                             report_every=1000, checkpoint_every=100)


@pytest.fixture(scope="module")
def snapshots():
    agent = tqc.init(jax.random.PRNGKey(0), 8, 2, SMALL)
    snaps = []
    online.run_online(point_envs(), agent, CONFIG, online.Hooks(on_checkpoint=snaps.append), seed=4)
    assert [s.step for s in snaps] == [100, 200, 300]
    return {s.step: s for s in snaps}


def leaves_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("step, wrapped", [(200, False), (300, True)])
def test_snapshot_through_checkpoint_files_restores_everything_and_continues_identically(
        snapshots, tmp_path, monkeypatch, step, wrapped):
    monkeypatch.setattr(checkpoint, "NPY_MIN_BYTES", 4096)  # the buffer's columns go to .npy files too
    snap = snapshots[step]
    state = online.snapshot_state(snap)
    loaded = checkpoint.load(checkpoint.save(tmp_path / "ckpt", state))
    assert len(list((tmp_path / "ckpt" / "arrays").glob("*.npy"))) >= 2
    fresh = tqc.init(jax.random.PRNGKey(99), 8, 2, SMALL)  # a template with other values
    restored = online.restore_snapshot(loaded, fresh)

    # agent: parameters, target critics, log alpha, all three Adam states, its key and update count
    leaves_equal(snap.agent, restored.agent)
    assert restored.agent.config == SMALL and restored.agent.act_dim == 2
    assert int(restored.agent.step) == int(snap.agent.step) == (step - 99) // 2
    for opt in ("actor_opt", "critic_opt", "alpha_opt"):
        leaves_equal(getattr(snap.agent, opt), getattr(restored.agent, opt))
    # buffer: every row (the unwritten ones stay zero), pointer and size
    for k in snap.buffer.data:
        np.testing.assert_array_equal(np.asarray(restored.buffer.data[k]), np.asarray(snap.buffer.data[k]))
    assert int(restored.buffer.size) == int(snap.buffer.size) == min(step, CAPACITY)
    assert int(restored.buffer.ptr) == int(snap.buffer.ptr) == step % CAPACITY
    assert int(restored.buffer.ptr) != 0 and (int(restored.buffer.size) == CAPACITY) == wrapped
    # counters and generators
    np.testing.assert_array_equal(np.asarray(restored.key), np.asarray(snap.key))
    assert restored.key.dtype == jnp.uint32
    assert restored.rng_state == snap.rng_state
    assert (restored.step, restored.episodes, restored.update_credit) == (snap.step, snap.episodes, 0.5)
    assert snap.episodes == step // 60

    # continuing from the files or from memory is the same run, bit for bit
    more = dataclasses.replace(CONFIG, total_steps=step + 40, checkpoint_every=0)
    from_files = online.run_online(point_envs(), fresh, more, resume=restored)
    from_memory = online.run_online(point_envs(), snap.agent, more, resume=snap)
    assert from_files.step == from_memory.step == step + 40
    assert int(from_files.agent.step) == (step + 40 - 99) // 2
    leaves_equal(from_memory.agent, from_files.agent)
    leaves_equal(from_memory.buffer, from_files.buffer)
    assert from_files.snapshot.rng_state == from_memory.snapshot.rng_state
    # ... and it did move on from the snapshot
    assert not np.array_equal(np.asarray(from_files.agent.actor_params["MLP_0"]["Dense_0"]["kernel"]),
                              np.asarray(restored.agent.actor_params["MLP_0"]["Dense_0"]["kernel"]))


@pytest.mark.parametrize("added", [5, 30])  # partly filled, and past capacity
def test_visited_states_state_dict_round_trip_through_a_checkpoint_restores_states_count_and_rng(tmp_path, added):
    data = np.random.default_rng(3).normal(size=(added + 20, 2)).astype(np.float32)
    original = baseline.VisitedStates(8, 2, np.random.default_rng(4))
    original.add(data[:added])
    saved = checkpoint.load(checkpoint.save(tmp_path / "v", {"visited": original.state_dict()}))["visited"]
    copy = baseline.VisitedStates(8, 2, np.random.default_rng(999))
    copy.load(saved)
    kept = min(added, 8)
    assert copy.seen == original.seen == added
    np.testing.assert_array_equal(copy.states[:kept], original.states[:kept])
    assert copy.rng.bit_generator.state == original.rng.bit_generator.state
    # the same next additions make the same replacements, and the same draw picks the same goal
    original.add(data[added:])
    copy.add(data[added:])
    np.testing.assert_array_equal(copy.states, original.states)
    np.testing.assert_array_equal(copy.sample(np.random.default_rng(5)), original.sample(np.random.default_rng(5)))


# -- completeness and integrity by content (issue 12, section 4) ---------------------------------------


def test_the_manifest_lists_every_file_with_its_size_and_sha256(tmp_path):
    path = checkpoint.save(tmp_path / "ckpt", {"a": np.ones(BIG, np.float32), "b": np.zeros(BIG, np.int32), "n": 1})
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["format"] == "gcpi-checkpoint" and manifest["version"] == 1
    on_disk = {p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()} - {"manifest.json"}
    assert set(manifest["files"]) == on_disk == {"state.msgpack", "arrays/0.npy", "arrays/1.npy"}
    for name, entry in manifest["files"].items():
        data = (path / name).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _flip_bit(path, offset=-5):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x40
    path.write_bytes(bytes(data))


def test_a_bit_flip_in_an_array_is_an_error_naming_the_file(tmp_path):
    """It used to load as inf (0x3f800000 -> 0x7f800000)."""
    path = checkpoint.save(tmp_path / "ckpt", {"w": np.ones(BIG, np.float32)})
    _flip_bit(path / "arrays" / "0.npy", -1)
    with pytest.raises(checkpoint.CheckpointCorrupt, match=r"ckpt/arrays/0\.npy: checksum mismatch") as err:
        checkpoint.load(path)
    assert err.value.path == path / "arrays" / "0.npy" and isinstance(err.value, ValueError)
    with pytest.raises(checkpoint.CheckpointCorrupt):  # never "no checkpoint": that would start the run afresh
        checkpoint.exists(path)


def _with_previous(tmp_path, previous, current):
    """``ckpt`` holding ``current`` and ``ckpt.old`` holding ``previous`` (a save that died between renames
    leaves ``.old`` beside the new one; so does a power loss after the first rename)."""
    checkpoint.save(tmp_path / "prev", previous)
    path = checkpoint.save(tmp_path / "ckpt", current)
    shutil.move(tmp_path / "prev", tmp_path / "ckpt.old")
    return path


@pytest.mark.parametrize("damage", ["flip_array", "empty_state", "no_manifest", "truncated_manifest"])
def test_a_damaged_checkpoint_falls_back_to_a_complete_old_twin_with_a_warning(tmp_path, caplog, damage):
    previous = {"w": np.full(BIG, 2.0, np.float32), "step": 100}
    path = _with_previous(tmp_path, previous, {"w": np.ones(BIG, np.float32), "step": 200})
    bad = {"flip_array": path / "arrays" / "0.npy", "empty_state": path / "state.msgpack",
           "no_manifest": path / "manifest.json", "truncated_manifest": path / "manifest.json"}[damage]
    if damage == "flip_array":
        _flip_bit(bad)
    elif damage == "no_manifest":
        bad.unlink()
    else:  # a power loss's zero-length file, a torn manifest
        bad.write_bytes(bad.read_bytes()[: 0 if damage == "empty_state" else 20])
    with caplog.at_level(logging.WARNING, logger="gcpi.platform.services.checkpoint"):
        assert checkpoint.exists(path)
        assert_trees_equal(previous, checkpoint.load(path))
    assert str(bad) in caplog.text and "previous checkpoint" in caplog.text


def test_a_missing_primary_uses_the_old_twin_and_no_checkpoint_is_file_not_found(tmp_path):
    assert not checkpoint.exists(tmp_path / "ckpt")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        checkpoint.load(tmp_path / "ckpt")
    checkpoint.save(tmp_path / "ckpt", {"step": 1})
    (tmp_path / "ckpt").rename(tmp_path / "ckpt.old")  # a crash between the two renames of a save
    assert checkpoint.exists(tmp_path / "ckpt") and checkpoint.load(tmp_path / "ckpt") == {"step": 1}


def test_when_both_are_damaged_the_error_names_both_files(tmp_path):
    path = _with_previous(tmp_path, {"w": np.ones(BIG, np.float32)}, {"w": np.ones(BIG, np.float32)})
    _flip_bit(path / "arrays" / "0.npy")
    (tmp_path / "ckpt.old" / "state.msgpack").write_bytes(b"")
    with pytest.raises(checkpoint.CheckpointCorrupt) as err:
        checkpoint.load(path)
    assert err.value.path == path / "arrays" / "0.npy"
    assert str(tmp_path / "ckpt.old" / "state.msgpack") in str(err.value) and "damaged too" in str(err.value)


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["files"].update({"../outside": m["files"]["state.msgpack"]}), "lists '../outside'"),
    (lambda m: m["files"].update({"/etc/passwd": m["files"]["state.msgpack"]}), "lists '/etc/passwd'"),
    (lambda m: m["files"].pop("state.msgpack"), "lists no state.msgpack"),
    (lambda m: m.update(format="something-else"), "is not a gcpi-checkpoint version 1 manifest"),
    (lambda m: m["files"]["state.msgpack"].update(size="12"), "has no size and sha256"),
])
def test_a_manifest_that_names_other_files_or_is_malformed_is_refused_naming_it(tmp_path, edit, message):
    path = checkpoint.save(tmp_path / "ckpt", {"step": 1})
    manifest = json.loads((path / "manifest.json").read_text())
    edit(manifest)
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(checkpoint.CheckpointCorrupt, match=message) as err:
        checkpoint.load(path)
    assert err.value.path == path / "manifest.json"


def test_a_stub_that_names_an_array_the_manifest_does_not_list_is_refused(tmp_path):
    import flax.serialization

    path = checkpoint.save(tmp_path / "ckpt", {"w": np.ones(BIG, np.float32)})
    (path / "state.msgpack").write_bytes(flax.serialization.msgpack_serialize({"w": {"__npy__": "../../x"}}))
    _rehash(path, "state.msgpack")
    with pytest.raises(checkpoint.CheckpointCorrupt, match="refers to array '../../x'"):
        checkpoint.load(path)


def test_a_checkpoint_of_the_previous_format_is_refused_with_a_clear_message(tmp_path):
    path = checkpoint.save(tmp_path / "ckpt", {"step": 1})
    (path / "manifest.json").unlink()  # what the code before manifests wrote
    with pytest.raises(checkpoint.CheckpointCorrupt, match="written by an older gcpi .* start the run again"):
        checkpoint.load(path)
