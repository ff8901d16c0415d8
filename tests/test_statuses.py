"""A status in the ledger means what it says (issue 25, section 1): the one rule, and each code path that settles
a run by it — a phase in process, a trial Tune returned, a sweep Tune stopped — without starting Ray or JAX.

The signals themselves (SIGINT, SIGTERM, SIGKILL of ``gcpi run``, of a sweep's driver and of its trial) are
sent to real processes in ``tests/test_sweep.py``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
import yaml

from gcpi.platform.execution import runner, status, sweep
from gcpi.platform.execution.runner import ResumeError, resolve_run_id, trial_identity
from gcpi.platform.ledger import tracking
from gcpi.platform.records import SweepSite, TrialPayload
from gcpi.platform.services.context import COMPLETE_METRIC
from gcpi.platform.services.workdir import Workdir


def test_a_run_is_finished_only_when_its_phase_reached_its_end():
    assert status.settled(reached_end=True, failed=False) == "FINISHED"
    assert status.settled(reached_end=False, failed=False) == "KILLED"
    assert status.settled(reached_end=False, failed=True) == "FAILED"


@pytest.mark.parametrize(("err", "stop"), [
    (KeyboardInterrupt(), True),  # SIGINT, or SIGTERM through status.check_stop
    (SystemExit(0), True),  # what Ray Tune raises in tune.report of a trial it stops
    (SystemExit(None), True),
    (SystemExit(1), False),  # a worker told to die (Ray's own SIGTERM handler)
    (RuntimeError("nan"), False),
])
def test_a_stop_is_told_apart_from_a_failure(err, stop):
    assert status.is_stop(err) is stop


class _RecordingContext:
    """What ``_run_phase`` needs of a RunContext: the config logged, the status it closes the run with."""

    def __init__(self) -> None:
        self.closed: list[str] = []

    def log_config(self, config: object) -> None:
        pass

    def finish(self, status: str = "FINISHED") -> None:
        self.closed.append(status)


@pytest.mark.parametrize(("outcome", "expected"), [
    (None, "FINISHED"),
    (KeyboardInterrupt, "KILLED"),
    (SystemExit(0), "KILLED"),
    (SystemExit(1), "FAILED"),
    (FloatingPointError("nan loss"), "FAILED"),
])
def test_a_phase_run_in_process_or_in_a_trial_closes_its_run_by_the_rule(monkeypatch, outcome, expected):
    def run(config: object, ctx: object) -> dict[str, float]:
        if outcome is not None:
            raise outcome
        return {"done": 1.0}

    monkeypatch.setattr(runner, "PHASES", {"fake": SimpleNamespace(run=run)})
    config = SimpleNamespace(phase="fake", phase_config=lambda: None)
    ctx = _RecordingContext()
    if outcome is None:
        assert runner._run_phase(config, ctx) == {"done": 1.0}
    else:
        with pytest.raises(type(outcome) if isinstance(outcome, BaseException) else outcome):
            runner._run_phase(config, ctx)
    assert ctx.closed == [expected]


def test_a_stop_requested_by_signal_lands_at_the_next_check_and_a_second_signal_at_once():
    with status.stop_on_signals():
        status.check_stop()  # nothing asked yet
        signal.raise_signal(signal.SIGTERM)  # recorded, not raised: a finaliser or an MLflow call is not cut
        assert status.requested() == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            status.check_stop()
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)  # the user insists
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    stopped = status.Stopped("run abc", "`gcpi run x.yaml --resume abc` continues it")
    assert str(stopped) == "run abc stopped by SIGTERM: `gcpi run x.yaml --resume abc` continues it"
    assert stopped.exit_code == 128 + signal.SIGTERM
    status._requested.clear()


# -- a sweep's trials as Tune returned them -----------------------------------------------------------------


@pytest.fixture
def sweep_store(tmp_path):
    """A sweep's parent run and three trial runs, RUNNING as a stopped or killed trial process leaves them."""
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "s", workdir.artifact_root)
    parent = tracking.start_run(mlflow, experiment, "s", {"gcpi.kind": "sweep", "gcpi.sweep": "s"})
    trials = [tracking.start_run(mlflow, experiment, f"t{i}", {"gcpi.kind": "trial", "gcpi.phase": "goal",
                                                               **trial_identity("s", i, parent)}, parent_id=parent)
              for i in range(3)]
    return SimpleNamespace(workdir=workdir, mlflow=mlflow, experiment=experiment, parent=parent, trials=trials)


def _result(index: int, metrics: dict[str, float], error: Exception | None = None) -> SimpleNamespace:
    """What ``_finish`` reads of a Ray Tune ``Result``: its trial's payload, metrics and error."""
    site = SweepSite(sweep="s", experiment_id="0", parent_run_id="p", workdir="w", tracking_uri="u", storage="r")
    payload = TrialPayload(site=site, index=index, seed=0, variant="default", config={})
    return SimpleNamespace(config={"trial": payload.to_wire()}, metrics=metrics, error=error)


def _statuses(store) -> list[str]:
    return [store.mlflow.get_run(r).info.status for r in [store.parent, *store.trials]]


def test_an_interrupted_sweep_leaves_its_returned_trial_killed_and_resumable_never_finished(sweep_store):
    """The bug: Tune returned a running trial without an error after Ctrl-C, and ``_finish`` called it FINISHED."""
    s = sweep_store
    tracking.terminate(s.mlflow, s.trials[0], "FINISHED")  # its phase reached its end before the stop
    results = [_result(0, {"env_step": 3000.0, COMPLETE_METRIC: 1.0}), _result(1, {"env_step": 1000.0}),
               _result(2, {"env_step": 400.0}, RuntimeError("worker died"))]
    with pytest.raises(status.Stopped) as stopped:
        sweep._finish(results, s.mlflow, s.experiment, s.parent, "s", s.workdir, interrupted=signal.SIGINT)
    assert _statuses(s) == ["KILLED", "FINISHED", "KILLED", "FAILED"]  # stopped: KILLED; raised: FAILED
    assert stopped.value.exit_code == 130
    assert "sweep s stopped by SIGINT" in str(stopped.value) and "`gcpi sweep` of the same file" in str(stopped.value)


def test_a_trial_tune_ended_without_its_phase_end_is_killed_not_finished(sweep_store):
    """Not interrupted, no pruning scheduler: a stop criterion ended trial 1 early; trial 2 raised."""
    s = sweep_store
    tracking.terminate(s.mlflow, s.trials[0], "FINISHED")
    results = [_result(0, {"env_step": 3000.0, COMPLETE_METRIC: 1.0}), _result(1, {"env_step": 1000.0}),
               _result(2, {"env_step": 400.0}, RuntimeError("nan"))]
    rows = sweep._finish(results, s.mlflow, s.experiment, s.parent, "s", s.workdir)
    assert _statuses(s) == ["FAILED", "FINISHED", "KILLED", "FAILED"]
    assert sorted(r["status"] for r in rows) == ["FAILED", "FINISHED", "KILLED"]


# -- an Optuna study's trial stopped before its end: PRUNED only where the study has a pruner ---------------

def _study(pruner: str) -> dict:
    """An Optuna study of SimCLR's temperature with ``pruner`` (the searcher is built, never run)."""
    return {"name": "s", "seeds": [0],
            "search": {"algorithm": "optuna", "metric": "geodesic_score", "mode": "max", "num_samples": 3,
                       "pruner": {"algorithm": pruner}, "space": {"simclr.temperature": {"loguniform": [0.01, 2.0]}}},
            "experiment": {"phase": "represent", "data": {"dataset": "run:0123abcd/dataset"},
                           "represent": {"method": "simclr"}}}


@pytest.mark.parametrize(("pruner", "marked"), [("asha", True), ("none", False)])
def test_a_study_trial_stopped_before_its_end_is_marked_pruned_only_under_a_pruner(tmp_path, pruner, marked):
    """Without a pruner only a stop criterion ends a trial early: the ledger must read it KILLED (sweep._finish),
    not PRUNED; Optuna is told PRUNED either way (an incomplete trial)."""
    import optuna

    from gcpi.platform.config.loading import load_sweep
    from gcpi.platform.execution import optuna_search

    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(_study(pruner)))
    spec = load_sweep(path).search
    workdir = Workdir.resolve(tmp_path / "w").create()
    site = SweepSite(sweep="s", experiment_id="0", parent_run_id="p", workdir=str(workdir.root),
                     tracking_uri=workdir.tracking_uri, storage=workdir.storage)
    prototype = TrialPayload(site=site, index=-1, seed=0, variant="", config={})
    searcher = optuna_search.make_searcher(spec, "s", f"sqlite:///{tmp_path / 'optuna.db'}", prototype, {"seed": 0})
    pruned = []
    searcher._mark_pruned = pruned.append  # the MLflow side, recorded
    searcher.suggest("t0")
    searcher.on_trial_result("t0", {"geodesic_score": 0.5, "env_step": 10, "training_iteration": 1})
    searcher.on_trial_complete("t0", {"geodesic_score": 0.5, "env_step": 10, "training_iteration": 1})  # no gcpi_complete: stopped early
    assert pruned == ([0] if marked else [])
    study = optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.PRUNED]


# -- a SIGKILLed process: RUNNING in MLflow, LOST in the ledger ------------------------------------------


def test_a_running_run_whose_process_is_gone_reads_lost_in_the_ledger_and_a_live_or_remote_one_running(tmp_path):
    from gcpi.platform.ledger import rows as ledger

    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "runs", workdir.artifact_root)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # reaped: its pid names no process (until reused: then it reads RUNNING, never LOST wrongly)
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])  # exits, not reaped until the end of the test
    here = socket.gethostname()
    runs = {"killed": {"gcpi.host": here, "gcpi.pid": str(gone.pid)},
            "zombie": {"gcpi.host": here, "gcpi.pid": str(zombie.pid)},
            "alive": {"gcpi.host": here, "gcpi.pid": str(os.getpid())},
            "elsewhere": {"gcpi.host": here + "-not", "gcpi.pid": str(gone.pid)},
            "no pid": {"gcpi.host": here}, "finished": {"gcpi.host": here, "gcpi.pid": str(gone.pid)}}
    ids = {name: tracking.start_run(mlflow, experiment, name, {"gcpi.kind": "run", "gcpi.phase": "goal", **tags})
           for name, tags in runs.items()}
    tracking.terminate(mlflow, ids["finished"], "FINISHED")
    deadline = time.monotonic() + 30
    while _state(zombie.pid) != "Z" and time.monotonic() < deadline:  # exited, unreaped (poll() would reap it)
        time.sleep(0.05)
    assert _state(zombie.pid) == "Z"
    rows = {r["name"]: r["status"] for r in ledger.ledger_rows(workdir.tracking_uri)}
    zombie.wait()
    assert rows == {"killed": "LOST", "zombie": "LOST", "alive": "RUNNING", "elsewhere": "RUNNING",
                    "no pid": "RUNNING", "finished": "FINISHED"}
    assert [r["name"] for r in ledger.ledger_rows(workdir.tracking_uri, status="lost")] == ["zombie", "killed"]


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[-1].split()[0]


# -- gcpi run --resume with the ledger's short id ----------------------------------------------------------


def test_resume_takes_the_unique_start_of_a_run_id_as_the_ledger_prints_it(sweep_store):
    s = sweep_store
    run_id = s.trials[1]
    assert resolve_run_id(s.mlflow, run_id) == run_id
    assert resolve_run_id(s.mlflow, run_id[:8]) == run_id
    with pytest.raises(ResumeError, match="no run id starts with 'ffffffff'"):
        resolve_run_id(s.mlflow, "ffffffff" if not any(r.startswith("ffffffff") for r in s.trials) else "fffffff0")
    with pytest.raises(ResumeError, match="is not a run id"):
        resolve_run_id(s.mlflow, "../x")


def test_a_run_id_start_shared_by_several_runs_is_refused_naming_them():
    """Two runs whose ids share their first 8 digits (1 in 4 billion for two MLflow ids: a fake store)."""
    ids = ["0123abcd" + "0" * 24, "0123abcd" + "1" * 24]
    asked: list[str] = []

    def search_runs(experiments: list[str], query: str, max_results: int) -> list[SimpleNamespace]:
        asked.append(query)
        return [SimpleNamespace(info=SimpleNamespace(run_id=i)) for i in ids if i.startswith(query.split("'")[1][:-1])]

    store = SimpleNamespace(search_experiments=lambda: [SimpleNamespace(experiment_id="1")], search_runs=search_runs)
    with pytest.raises(ResumeError, match=f"'0123abcd' starts several run ids \\({ids[0]}, {ids[1]}\\): give more"):
        resolve_run_id(store, "0123abcd")
    assert resolve_run_id(store, "0123abcd1") == ids[1]
    assert asked == ["attributes.run_id LIKE '0123abcd%'", "attributes.run_id LIKE '0123abcd1%'"]


@pytest.mark.parametrize(("saved", "what"), [
    (True, "continues it from its last checkpoint"),
    (False, "runs it again from its start (it saved no checkpoint: see the phase's checkpoint_every)")])
def test_a_crashed_gcpi_run_is_failed_and_its_traceback_ends_with_the_command_that_continues_it(tmp_path,
                                                                                                  monkeypatch,
                                                                                                  saved, what):
    import numpy as np

    from gcpi.platform.config.loading import experiment_model

    def crash(config: object, ctx: object) -> dict[str, float]:
        if saved:
            ctx.save_checkpoint({"w": np.zeros(3)}, 5)
        ctx.finish("FAILED")  # as _run_phase closes a run whose phase raised
        raise FloatingPointError("nan loss")

    monkeypatch.setattr(runner, "_run_phase", crash)
    workdir = Workdir.resolve(tmp_path / "w")
    with pytest.raises(FloatingPointError) as err:
        runner.run_local(experiment_model("baseline")(), workdir, show_progress=False,
                         resume_command=lambda run_id: f"gcpi run x.yaml --resume {run_id}")
    mlflow = tracking.client(workdir.tracking_uri)
    (run,) = mlflow.search_runs([mlflow.get_experiment_by_name(tracking.RUNS_EXPERIMENT).experiment_id])
    assert run.info.status == "FAILED"
    assert err.value.__notes__ == [(f"gcpi: run {run.info.run_id} FAILED; `gcpi run x.yaml --resume "
                                   f"{run.info.run_id}` {what}")]
