"""One owner at a time (issue 12, section 3).

The lock itself (``gcpi.ownership``), then what holds it: a run (``gcpi run --resume`` of a live run is
refused before the ledger is touched). A sweep's driver lock is exercised end to end in test_sweep.py
(a second ``gcpi sweep`` and a ``gcpi resume`` during a live sweep), a dataset's in test_integrity.py.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from gcpi.ownership import OwnedError, Ownership
from gcpi.platform import cli
from gcpi.platform.execution import runner
from gcpi.platform.ledger import tracking
from gcpi.platform.services.context import LocalContext
from gcpi.platform.services.workdir import Workdir

HOLD = textwrap.dedent("""
    import sys, time
    from gcpi.ownership import Ownership
    lock = Ownership(sys.argv[1], "the thing")
    print("held", flush=True)
    time.sleep(600)
""")


def hold_in_another_process(path) -> subprocess.Popen:
    """A process that takes the lock at ``path`` and sleeps; returns once it holds it."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_owner_is_refused_naming_the_holder_until_the_first_releases(tmp_path):
    first = Ownership(tmp_path / "x.lock", "dataset /x")
    with pytest.raises(OwnedError) as refused:
        Ownership(tmp_path / "x.lock", "dataset /x")  # in the same process too
    message = str(refused.value)
    assert message.startswith(f"dataset /x is in use by pid {os.getpid()} on {socket.gethostname()} since 20")
    assert refused.value.holder["pid"] == os.getpid()
    first.release()
    with Ownership(tmp_path / "x.lock", "dataset /x") as second:
        assert second.held
    assert not second.held


def test_the_kernel_releases_the_lock_of_a_killed_owner(tmp_path):
    proc = hold_in_another_process(tmp_path / "x.lock")
    try:
        with pytest.raises(OwnedError, match=f"the thing is in use by pid {proc.pid} on "):
            Ownership(tmp_path / "x.lock", "the thing")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    with Ownership(tmp_path / "x.lock", "the thing"):  # no stale lock to break after a crash
        pass


def test_resuming_a_live_run_is_refused_and_touches_nothing(tmp_path, capsys):
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    config = {"phase": "baseline", "env": {"agent": "point", "max_episode_steps": 20},
              "tqc": {"hidden": [8, 8], "batch_size": 8},
              "train": {"total_steps": 200, "learning_starts": 50, "buffer_size": 500},
              "evaluation": {"every": 1000, "episodes": 1, "max_episode_steps": 5}}
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(config))
    run_id = tracking.start_run(mlflow, experiment, "run", {"gcpi.kind": "run", "gcpi.phase": "baseline"})
    holder = hold_in_another_process(workdir.root / "locks" / f"run-{run_id}.lock")  # the run's live process
    try:
        code = cli.main(["run", str(path), "--no-progress", "--resume", run_id, "--workdir", str(workdir.root)])
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    said = [line for line in capsys.readouterr().err.splitlines() if "mlflow.store.db.utils" not in line]
    assert code == 1 and len(said) == 1 and said[0].startswith(f"gcpi: run {run_id} is in use by pid {holder.pid} on ")
    run = mlflow.get_run(run_id)
    assert run.data.params == {} and "gcpi.restarts" not in run.data.tags  # the ledger was not touched


@pytest.mark.parametrize("name", ["../elsewhere", "a/b", ".hidden", ""])
def test_gcpi_resume_checks_the_name_before_it_touches_anything(tmp_path, capsys, name):
    workdir = tmp_path / "w"
    workdir.mkdir(mode=0o700)
    code = cli.main(["resume", name, "--workdir", str(workdir)])
    err = capsys.readouterr().err
    assert code == 2 and err == f"gcpi: gcpi resume: NAME: {name!r} is not a sweep name (letters, digits, _ . -, " \
                                "starting with a letter or digit)\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w"] and list(workdir.iterdir()) == []


def test_a_finished_run_keeps_its_lock_until_its_process_lets_go(tmp_path):
    """A finished run deletes ``runs/<id>/``; the lock must not go with it (a resume would lock a new file
    beside the live owner, find no checkpoint and empty the run's dataset)."""
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    run_id = tracking.start_run(mlflow, experiment, "run", {"gcpi.kind": "run"})
    with runner.run_ownership(workdir, run_id):
        ctx = LocalContext(workdir, run_id, 0, "run", show_progress=False)
        ctx.save_checkpoint({"x": np.zeros(3)}, 10)
        ctx.finish("FINISHED")
        assert not (workdir.runs / run_id).exists()
        with pytest.raises(OwnedError, match=f"run {run_id} is in use by pid {os.getpid()}"):
            runner.run_ownership(workdir, run_id)
