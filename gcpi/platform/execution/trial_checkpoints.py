"""A trial's checkpoints in its Ray Tune trial directory: every one Tune ever named stays, the newest loads.

Why not Tune's ``CheckpointConfig(num_to_keep=2)``: Tune names a trial's latest checkpoint in its
experiment snapshot, which it uploads asynchronously (every ~10 s, or after ``num_to_keep`` new
checkpoints), and deletes a checkpoint directory as soon as ``num_to_keep`` newer ones registered. A
driver killed between that deletion and the next upload leaves a snapshot naming a directory that is gone,
and the restored trial fails before its code runs ("Could not recover from checkpoint as it does not
exist on storage anymore": seen once in ``tests/test_pipeline.py``'s killed pipeline, under load).

So Tune keeps every directory (``num_to_keep=None``) and the trial empties old ones itself
(:func:`hollow_older`): past the newest ``KEEP`` complete checkpoints, a directory keeps only a
``SUPERSEDED`` marker (a directory of an object store exists only while it holds a file), its manifest
deleted first, so a crash part-way leaves a checkpoint that no longer reads as complete. Whichever
directory Tune hands a restored trial, :func:`load_newest` reads the newest complete checkpoint beside it
by the step it holds (``STEP_FILE``), not by Tune's directory index: a trial restored from an older snapshot
numbers its next checkpoints from that snapshot's index again, overwriting directories with newer steps.
The cost: one marker file per checkpoint ever made, on top of ``KEEP`` complete ones.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gcpi.platform.services import checkpoint

log = logging.getLogger(__name__)

KEEP = 2  # complete checkpoints kept per trial: the newest, and the one before should it prove damaged
STEP_FILE = "gcpi-step.json"
SUPERSEDED = "superseded"
CHECKPOINT_DIR = re.compile(r"checkpoint_\d{6,}")  # Tune's names: checkpoint_000000, checkpoint_000001, ...


def write_step(directory: Path, step: int) -> None:
    """Record ``step`` beside a checkpoint about to be handed to Tune (``directory``, a local path)."""
    (directory / STEP_FILE).write_text(json.dumps({"step": int(step)}))


def _join(parent: str, name: str) -> str:
    return f"{parent.rstrip('/')}/{name}"


def _parent(path: str) -> str:
    return path.rstrip("/").rsplit("/", 1)[0]


def _complete(fs: Any, trial_dir: str) -> list[tuple[int, str]]:
    """The (step, path) of every checkpoint directory of ``trial_dir`` that has a manifest, newest step first.

    A directory without ``STEP_FILE`` (an older gcpi's) counts as step -1, ordered by its index after every
    checkpoint that has one; the manifest's hashes are checked when one is loaded, not here."""
    import pyarrow.fs

    found = []
    for info in fs.get_file_info(pyarrow.fs.FileSelector(trial_dir, allow_not_found=True)):
        if info.type != pyarrow.fs.FileType.Directory or not CHECKPOINT_DIR.fullmatch(info.base_name):
            continue
        if fs.get_file_info(_join(info.path, checkpoint.MANIFEST)).type != pyarrow.fs.FileType.File:
            continue  # hollow, or a copy Tune had not finished
        found.append((_step(fs, info.path), info.path))
    return sorted(found, key=lambda entry: (entry[0], entry[1]), reverse=True)


def _step(fs: Any, path: str) -> int:
    try:
        with fs.open_input_stream(_join(path, STEP_FILE)) as f:
            step = json.loads(f.read(4096)).get("step")
    except (OSError, ValueError, AttributeError):
        return -1
    return step if type(step) is int else -1


def hollow_older(fs: Any, saved_path: str, keep: int = KEEP) -> list[str]:
    """Empty every checkpoint directory beside ``saved_path`` (the one just persisted) but the newest ``keep``
    complete ones, leaving each a ``SUPERSEDED`` marker; returns the paths emptied."""
    import pyarrow.fs

    emptied = []
    for _, path in _complete(fs, _parent(saved_path))[keep:]:
        if path.rstrip("/") == saved_path.rstrip("/"):
            continue  # never the one just written, whatever the steps say
        with fs.open_output_stream(_join(path, SUPERSEDED)) as f:
            f.write(f"superseded by {saved_path.rstrip('/').rsplit('/', 1)[-1]}\n".encode())
        fs.delete_file(_join(path, checkpoint.MANIFEST))  # first: from here on it never reads as complete
        for info in fs.get_file_info(pyarrow.fs.FileSelector(path)):
            if info.base_name == SUPERSEDED:
                continue
            if info.type == pyarrow.fs.FileType.Directory:
                fs.delete_dir(info.path)
            else:
                fs.delete_file(info.path)
        emptied.append(path)
    return emptied


def load_newest(handed: Any) -> Mapping[str, Any]:
    """The newest complete checkpoint in the trial directory of ``handed`` (the ``tune.Checkpoint`` Tune
    restored the trial from), as :func:`gcpi.platform.services.checkpoint.load` reads it; a damaged one is skipped with
    a warning. Raises the first damage found, or FileNotFoundError, when none is complete."""
    from ray import tune

    fs = handed.filesystem
    errors: list[checkpoint.CheckpointCorrupt] = []
    for _, path in _complete(fs, _parent(handed.path)):
        try:
            with tune.Checkpoint(path=path, filesystem=fs).as_directory() as directory:
                loaded = checkpoint.load(directory)
        except checkpoint.CheckpointCorrupt as err:
            log.warning("trial checkpoint %s: %s; trying the one before", path, err)
            errors.append(err)
            continue
        if path.rstrip("/") != handed.path.rstrip("/"):
            log.info("trial restored from %s; loading the newest complete checkpoint, %s", handed.path, path)
        return loaded
    if errors:
        raise errors[0]
    raise FileNotFoundError(f"no complete checkpoint beside {handed.path}")
