"""Power loss: a checkpoint save and a shard seal, cut before every fsync and rename, leave the new or the
old complete state, never a torn one (issue 12, section 4). The fault model is tests/powerloss.py."""

import contextlib
import os

import numpy as np
import pytest
from powerloss import PowerLoss, crash_points

from gcpi.data import Dataset, DatasetWriter
from gcpi.platform.services import checkpoint

OBS, ACT = 4, 2


def states():
    """Three checkpoint states: the one on disk, the one being saved, one saved after the power came back."""
    rng = np.random.default_rng(0)
    return [{"w": rng.normal(size=300).astype(np.float32), "b": np.arange(300, dtype=np.int64) * k,
             "small": np.asarray(k, np.float32), "step": 100 * k, "name": f"state {k}"} for k in (1, 2, 3)]


def same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and set(a) == set(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


@pytest.fixture
def small_npy(monkeypatch):
    monkeypatch.setattr(checkpoint, "NPY_MIN_BYTES", 1024)  # "w" and "b" go to arrays/*.npy


def _save_over(root):
    old, new, _ = states()
    checkpoint.save(root / "ckpt", old)
    return lambda: checkpoint.save(root / "ckpt", new)


def _checkpoint_outcomes(tmp_path, honour_fsync=True):
    """(crash point, keep_metadata, what load gave: "old" | "new" | an error) for every cut of a save."""
    old, new, third = states()
    total = crash_points(_save_over, lambda save: save(), tmp_path / "count")
    outcomes = []
    for n in range(total + 1):
        for keep in (True, False):
            root = tmp_path / f"{n}-{keep}"
            save = _save_over(root)
            with PowerLoss(root, crash_at=n, honour_fsync=honour_fsync) as power:
                save()
            power.cut(keep_metadata=keep)
            try:
                loaded = checkpoint.load(root / "ckpt")
                got = "new" if same(new, loaded) else "old" if same(old, loaded) else f"garbage {loaded}"
            except Exception as err:  # noqa: BLE001 - any failure is an outcome to report
                got = f"{type(err).__name__}: {err}"
            else:
                checkpoint.save(root / "ckpt", third)  # and saving goes on from there
                assert same(third, checkpoint.load(root / "ckpt"))
            outcomes.append((n, keep, got))
    return total, outcomes


def test_a_checkpoint_save_cut_by_a_power_loss_at_any_point_leaves_the_old_or_the_new_state(tmp_path, small_npy):
    total, outcomes = _checkpoint_outcomes(tmp_path)
    bad = [o for o in outcomes if o[2] not in ("old", "new")]
    assert not bad, bad
    assert total >= 8  # 2 arrays, state, manifest, 2 directories, 2 renames, the parent
    # once save() has returned, the new state survives the power loss, however the metadata fared
    assert [o[2] for o in outcomes if o[0] == total] == ["new", "new"]
    assert {o[2] for o in outcomes} == {"old", "new"}


def test_the_harness_catches_a_save_that_does_not_fsync(tmp_path, small_npy):
    """The same cuts with fsync a no-op (the code before the fix): some leave no loadable checkpoint."""
    _, outcomes = _checkpoint_outcomes(tmp_path, honour_fsync=False)
    assert any(o[2] not in ("old", "new") for o in outcomes)


def test_a_checkpoint_save_fsyncs_every_file_and_directory_before_the_rename_and_the_parent_after(
        tmp_path, small_npy):
    save = _save_over(tmp_path)
    with PowerLoss(tmp_path) as power:
        save()
    calls = [(what, os.path.relpath(path, tmp_path) if what == "fsync" else path) for what, path in power.calls]
    fsyncs = [p for what, p in calls if what == "fsync"]
    renames = [i for i, (what, p) in enumerate(calls) if what == "rename" and p.endswith("ckpt.tmp -> " + str(tmp_path / "ckpt"))]
    assert len(renames) == 1
    before = {p for what, p in calls[: renames[0]] if what == "fsync"}
    written = {f"ckpt.tmp/{p.relative_to(tmp_path / 'ckpt').as_posix()}" for p in (tmp_path / "ckpt").rglob("*")
               if p.is_file()}
    assert written == {"ckpt.tmp/arrays/0.npy", "ckpt.tmp/arrays/1.npy", "ckpt.tmp/state.msgpack",
                       "ckpt.tmp/manifest.json"}
    assert written | {"ckpt.tmp/arrays", "ckpt.tmp"} <= before, calls
    assert "." in fsyncs[fsyncs.index("ckpt.tmp") + 1 :], calls  # the parent, after both renames
    assert calls[-1] == ("fsync", "."), calls


# -- a dataset shard seal ---------------------------------------------------------------------------------


def episode(i, length=5):
    t = np.arange(length + 1, dtype=np.float32)
    states_ = np.stack([np.full_like(t, i), t, t * 0.5, -t], axis=1)
    return {"obs": states_[:-1], "next_obs": states_[1:], "action": np.full((length, ACT), i, np.float32),
            "reward": np.full(length, i, np.float32)}


def _writer_with_an_open_shard(root):
    """A dataset with one sealed shard (episodes 0, 1) and episodes 2, 3 in the shard being written."""
    w = DatasetWriter(root / "d", OBS, ACT, shard_size=1000)
    for i in range(2):
        w.add_episode(episode(i))
    w.flush()
    for i in range(2, 4):
        w.add_episode(episode(i))
    return w


def _abandon(writer):
    """What the power loss leaves of a writer's process: nothing open, no lock."""
    if writer._current is not None:
        for f in writer._current.files.values():
            with contextlib.suppress(OSError, ValueError):
                f.close()
        with contextlib.suppress(OSError):
            os.close(writer._current._progress)
    if hasattr(writer, "_owner"):
        writer._owner.release()


def _check_dataset(root, complete):
    """The dataset opens (writer and reader), verifies, and holds episodes 0..n-1 for n = 2 or 4 (4 if the
    seal had returned); it takes more data after."""
    w = DatasetWriter.open(root / "d")
    ds = Dataset(root / "d")  # verifies every hash on open
    ds.verify()
    n = ds.n_episodes
    assert n in ((4,) if complete else (2, 4)), (n, w.recovery)
    for i in range(n):
        for k in ("obs", "action", "next_obs", "reward"):
            np.testing.assert_array_equal(ds.episode(i)[k], episode(i)[k])
    assert w.add_episode(episode(n)) == n
    w.close()
    assert Dataset(root / "d").n_episodes == n + 1
    return n


def _seal_outcomes(tmp_path, honour_fsync=True):
    total = crash_points(_writer_with_an_open_shard, lambda w: (w.flush(), w.close()), tmp_path / "count")
    outcomes = []
    for n in range(total + 1):
        for keep in (True, False):
            root = tmp_path / f"{n}-{keep}"
            writer = _writer_with_an_open_shard(root)
            with PowerLoss(root, crash_at=n, honour_fsync=honour_fsync) as power:
                writer.flush()
            _abandon(writer)
            power.cut(keep_metadata=keep)
            try:
                outcomes.append((n, keep, _check_dataset(root, complete=n == total)))
            except Exception as err:  # noqa: BLE001 - any failure is an outcome to report
                outcomes.append((n, keep, f"{type(err).__name__}: {err}"))
    return total, outcomes


def test_a_shard_seal_cut_by_a_power_loss_at_any_point_never_leaves_a_torn_sealed_shard(tmp_path):
    total, outcomes = _seal_outcomes(tmp_path)
    bad = [o for o in outcomes if not isinstance(o[2], int)]
    assert not bad, bad
    assert total >= 12  # 10 field files, episodes.npy, meta.json, renames, directories, the manifest
    assert {o[2] for o in outcomes} == {2, 4}


def test_the_harness_catches_a_seal_that_does_not_fsync(tmp_path):
    _, outcomes = _seal_outcomes(tmp_path, honour_fsync=False)
    assert any(not isinstance(o[2], int) for o in outcomes)


def test_a_shard_seal_fsyncs_its_files_before_meta_json_and_its_directory_before_the_rename(tmp_path):
    writer = _writer_with_an_open_shard(tmp_path)
    with PowerLoss(tmp_path) as power:
        writer.flush()
    writer.close()
    calls = [(what, os.path.relpath(path, tmp_path / "d") if what == "fsync" else path)
             for what, path in power.calls]
    shard = "shard_000001.partial"
    meta = next(i for i, c in enumerate(calls) if c[0] == "replace" and c[1].endswith(f"{shard}/meta.json"))
    rename = next(i for i, c in enumerate(calls) if c[0] == "replace" and c[1].endswith(f"{shard} -> "
                                                                                          f"{tmp_path}/d/shard_000001"))
    synced_before_meta = {p for what, p in calls[:meta] if what == "fsync"}
    files = {f"{shard}/{p.name}" for p in (tmp_path / "d" / "shard_000001").iterdir() if p.name != "meta.json"}
    assert f"{shard}/episodes.npy" in files and len(files) == 11
    assert files <= synced_before_meta, calls
    assert ("fsync", shard) in calls[meta:rename], calls  # the shard directory, before its rename
    assert ("fsync", ".") in calls[rename:], calls  # the dataset directory, after it
