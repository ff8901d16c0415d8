"""``gcpi run --resume`` refuses what it must not continue, before touching anything (issue 12, section 2)."""

from __future__ import annotations

import pytest

from gcpi.platform.config.loading import experiment_model, flatten
from gcpi.platform.execution.runner import ResumeError, check_resumable
from gcpi.platform.ledger import tracking
from gcpi.platform.services.workdir import Workdir


@pytest.fixture
def store(tmp_path):
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    return mlflow, tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)


def _run(store, config, **tags):
    mlflow, experiment = store
    run_id = tracking.start_run(mlflow, experiment, config.name, {"gcpi.phase": config.phase, **tags})
    tracking.log_params(mlflow, run_id, flatten(config))
    return run_id


def test_only_an_unfinished_run_of_the_same_phase_and_config_is_resumable(store):
    mlflow, _ = store
    config = experiment_model("baseline")()
    killed = _run(store, config, **{"gcpi.kind": "run"})
    check_resumable(mlflow, killed, config)  # RUNNING (a SIGKILL), same config: fine
    with pytest.raises(ResumeError, match=r"another config: tqc.gamma \(0.99 -> 0.9\)"):
        check_resumable(mlflow, killed, config.model_copy(update={"tqc": config.tqc.model_copy(update={"gamma": 0.9})}))
    with pytest.raises(ResumeError, match="is of phase 'baseline', the config of 'explore'"):
        check_resumable(mlflow, killed, experiment_model("explore")())
    trial = _run(store, config, **{"gcpi.kind": "trial", "gcpi.sweep": "s1"})
    with pytest.raises(ResumeError, match=r"is a trial, not a `gcpi run`; `gcpi resume s1` resumes its sweep"):
        check_resumable(mlflow, trial, config)
    foreign = _run(store, config)
    with pytest.raises(ResumeError, match="is not a gcpi run$"):
        check_resumable(mlflow, foreign, config)
    tracking.terminate(mlflow, killed, "FINISHED")
    with pytest.raises(ResumeError, match="finished: there is nothing to resume"):
        check_resumable(mlflow, killed, config)
