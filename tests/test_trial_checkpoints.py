"""A trial's checkpoints in its Tune trial directory: every directory a snapshot may name stays, the newest loads.

The race these guard against: Tune's snapshot names checkpoint N, Tune deletes N once newer ones register,
the driver dies before its next snapshot, and the restored trial fails on the missing directory. Each
test persists checkpoints the way Tune does (the trial's files copied into ``checkpoint_<index>``, over
whatever that directory held) and restores through an older directory than the newest.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pyarrow.fs
import pytest
from ray import tune

from gcpi.platform.execution import trial_checkpoints
from gcpi.platform.execution.sweep import _run_config
from gcpi.platform.services import checkpoint
from gcpi.platform.services.workdir import Workdir

FS = pyarrow.fs.LocalFileSystem()


def persist(trial_dir: Path, index: int, step: int, tmp: Path) -> Path:
    """What one ``TuneContext.save_checkpoint`` leaves: a checkpoint of ``step`` copied by Tune into
    ``checkpoint_<index>`` (over what it held, as Tune's copy does), then the older ones hollowed."""
    source = checkpoint.save(tmp / f"src-{step}" / "checkpoint",
                             {"step": step, "state": {"step": step, "buffer": np.full(300_000, step, np.float32)}})
    trial_checkpoints.write_step(source, step)
    target = trial_dir / f"checkpoint_{index:06d}"
    shutil.copytree(source, target, dirs_exist_ok=True)
    trial_checkpoints.hollow_older(FS, str(target))
    return target


def handed(trial_dir: Path, index: int) -> tune.Checkpoint:
    return tune.Checkpoint(path=str(trial_dir / f"checkpoint_{index:06d}"), filesystem=FS)


def test_every_directory_tune_named_stays_and_any_of_them_restores_the_newest_step(tmp_path):
    trial = tmp_path / "trial"
    for index in range(5):
        persist(trial, index, 100 * (index + 1), tmp_path)
    names = sorted(p.name for p in trial.iterdir())
    assert names == [f"checkpoint_{i:06d}" for i in range(5)]  # none deleted: a stale snapshot finds its own
    for index in range(3):
        assert [p.name for p in (trial / f"checkpoint_{index:06d}").iterdir()] == [trial_checkpoints.SUPERSEDED]
    for index in (3, 4):
        assert checkpoint.exists(trial / f"checkpoint_{index:06d}")
    for index in range(5):
        loaded = trial_checkpoints.load_newest(handed(trial, index))
        assert loaded["step"] == 500 and loaded["state"]["buffer"][0] == 500


def test_a_trial_restored_from_an_older_snapshot_numbers_over_newer_steps_and_the_newest_step_still_wins(tmp_path):
    trial = tmp_path / "trial"
    for index in range(4):  # steps 100..400 in checkpoint_000000..3
        persist(trial, index, 100 * (index + 1), tmp_path)
    # the driver died with a snapshot naming checkpoint_000000: the restored trial resumed from step 400
    # (load_newest) and numbers its next checkpoint 1 again, over a hollow directory, then 2, over step 300's
    assert trial_checkpoints.load_newest(handed(trial, 0))["step"] == 400
    persist(trial, 1, 500, tmp_path)
    assert trial_checkpoints.load_newest(handed(trial, 0))["step"] == 500
    persist(trial, 2, 600, tmp_path)
    complete = sorted(p.name for p in trial.iterdir() if (p / checkpoint.MANIFEST).exists())
    assert complete == ["checkpoint_000001", "checkpoint_000002"]  # steps 500 and 600; 400 hollowed
    assert trial_checkpoints.load_newest(handed(trial, 3))["step"] == 600


def test_a_damaged_newest_checkpoint_falls_back_to_the_one_before(tmp_path, caplog):
    trial = tmp_path / "trial"
    for index in range(3):
        persist(trial, index, 100 * (index + 1), tmp_path)
    damaged = trial / "checkpoint_000002" / "arrays" / "0.npy"
    data = bytearray(damaged.read_bytes())
    data[-1] ^= 0xFF
    damaged.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="gcpi.platform.execution.trial_checkpoints"):
        assert trial_checkpoints.load_newest(handed(trial, 0))["step"] == 200
    assert "checkpoint_000002" in caplog.text and "trying the one before" in caplog.text


def test_a_hollowing_cut_short_never_reads_as_complete(tmp_path):
    trial = tmp_path / "trial"
    persist(trial, 0, 100, tmp_path)
    persist(trial, 1, 200, tmp_path)
    (trial / "checkpoint_000001" / checkpoint.MANIFEST).unlink()  # the first thing hollow_older deletes
    assert trial_checkpoints.load_newest(handed(trial, 1))["step"] == 100
    (trial / "checkpoint_000000" / checkpoint.MANIFEST).unlink()
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        trial_checkpoints.load_newest(handed(trial, 1))


def test_tune_is_told_to_delete_no_checkpoint(tmp_path):
    workdir = Workdir.resolve(str(tmp_path / "w"))
    assert _run_config("s", workdir, 0, {}).checkpoint_config.num_to_keep is None
