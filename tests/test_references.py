"""A phase's input references are checked before anything is created (issue 25, section 3): a bad one is an
exit-2 line at its key for `gcpi run`, a plain sweep and an Optuna study alike, never a traceback in a FAILED run.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcpi.platform.config.loading import ConfigError, load_run, load_sweep
from gcpi.platform.config.references import LedgerCheck, reference_problem
from gcpi.platform.ledger import tracking
from gcpi.platform.services.workdir import Workdir

GCPI = [sys.executable, "-m", "gcpi.platform.cli"]


def goal_experiment(**data: str) -> dict:
    return {"phase": "goal", "env": {"agent": "point", "maze": "umaze"},
            "data": {"dataset": data.get("dataset", "run:0123abcd/dataset")},
            "goal": {"encoder": data.get("encoder", "run:0123abcd/encoder")}}


def line_of(path: Path, text: str) -> int:
    """The 1-based number of the first line of ``path`` holding ``text``."""
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if text in line)


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize(("reference", "message"), [
    ("run:../../x", "'..' is not a run id"),
    ("run:0123abcd/../x", "expected run:<run id>/<artifact path inside the run>"),
    ("run:0123abcd//etc/passwd", "expected run:<run id>/<artifact path inside the run>"),
    ("run:0123abcd/", "expected run:<run id>/<artifact path inside the run>"),
    ("/etc", "'/etc' is not a dataset (no manifest.json or location.json in it)"),
    ("/etc/hostname", "is a file, not a dataset directory"),
    ("nowhere/at/all", "is neither run:<run id>/<artifact> nor an existing path"),
])
def test_a_malformed_or_foreign_reference_is_named(reference, message):
    assert message in reference_problem(reference, "dataset")


def test_a_dataset_directory_is_a_dataset(tmp_path):
    (tmp_path / "manifest.json").write_text("{}")
    assert reference_problem(str(tmp_path), "dataset") is None
    assert reference_problem("run:0123abcd/dataset", "dataset") is None


def test_gcpi_run_with_a_bad_reference_stops_with_exit_2_at_its_line_and_creates_nothing(tmp_path):
    path = write(tmp_path / "goal.yaml", goal_experiment(encoder="run:0123abcd/../x"))
    workdir = tmp_path / "w"
    result = subprocess.run([*GCPI, "run", str(path), "--workdir", str(workdir)], capture_output=True, text=True,
                            timeout=120, check=False)
    assert result.returncode == 2
    where = f"{path}:{line_of(path, 'encoder:')}: goal.encoder"
    assert result.stderr.splitlines() == [
        f"gcpi: {where}: reference 'run:0123abcd/../x': expected run:<run id>/<artifact path inside the run>"]
    assert not workdir.exists()


# -- against the ledger ---------------------------------------------------------------------------------


@pytest.fixture
def ledger(tmp_path):
    """A ledger holding a finished explore run (its dataset) and a represent run still running (no encoder yet)."""
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    explore = tracking.start_run(mlflow, experiment, "explore", {"gcpi.kind": "run", "gcpi.phase": "explore"})
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "manifest.json").write_text("{}")
    mlflow.log_artifacts(explore, str(tmp_path / "dataset"), "dataset")
    tracking.terminate(mlflow, explore)
    represent = tracking.start_run(mlflow, experiment, "represent", {"gcpi.kind": "run", "gcpi.phase": "represent"})
    return workdir, explore, represent


def test_a_reference_must_name_a_run_of_the_ledger_that_left_that_kind_of_artifact(ledger):
    workdir, explore, represent = ledger
    check = LedgerCheck(workdir)
    assert check.problem(f"run:{explore}/dataset", "dataset") is None
    assert check.problem(f"run:{explore}/dataset", "encoder") == (
        f"run {explore} is an explore run, which leaves dataset: expected run:<id>/encoder of a represent run")
    assert check.problem(f"run:{explore}/encoder", "encoder").startswith(f"run {explore} is an explore run")
    assert check.problem(f"run:{represent}/encoder", "encoder") == (
        f"run {represent} (RUNNING) has no artifact 'encoder' yet: it has not finished")
    assert check.problem("run:0123456789abcdef0123456789abcdef/dataset", "dataset") == (
        "no run 0123456789abcdef0123456789abcdef in the ledger")


def test_load_run_and_load_sweep_name_the_key_of_a_reference_the_ledger_refutes(ledger, tmp_path):
    workdir, explore, represent = ledger
    data = goal_experiment(dataset=f"run:{explore}/dataset", encoder=f"run:{explore}/dataset")
    path = write(tmp_path / "goal.yaml", data)
    where = f"goal.yaml:{line_of(path, 'encoder:')}: goal.encoder: run {explore} is an explore run"
    with pytest.raises(ConfigError, match=where):
        load_run(path, check=LedgerCheck(workdir))
    sweep = write(tmp_path / "sweep.yaml", {"name": "s", "seeds": [0, 1], "experiment": "goal.yaml"})
    with pytest.raises(ConfigError, match=where):
        load_sweep(sweep, check=LedgerCheck(workdir))
    study = write(tmp_path / "study.yaml", {
        "name": "st", "seeds": [0], "experiment": "goal.yaml",
        "search": {"algorithm": "optuna", "metric": "eval/success", "mode": "max", "num_samples": 2,
                   "space": {"tqc.gamma": {"uniform": [0.9, 0.99]}}}})
    with pytest.raises(ConfigError, match=where):
        load_sweep(study, check=LedgerCheck(workdir))
    good = write(tmp_path / "good.yaml", goal_experiment(dataset=f"run:{explore}/dataset",
                                                         encoder=f"run:{explore}/dataset"))
    with pytest.raises(ConfigError, match="--set: goal.encoder="):  # an override is named as the user wrote it
        load_run(good, [f"goal.encoder=run:{represent}/encoder"], check=LedgerCheck(workdir))


def test_a_workdir_without_a_ledger_refutes_every_run_reference_and_is_not_created(tmp_path):
    workdir = Workdir.resolve(tmp_path / "none")
    assert LedgerCheck(workdir).problem("run:0123abcd/dataset", "dataset") == (
        f"no run 0123abcd: there is no ledger in {tmp_path / 'none'} yet")
    assert not (tmp_path / "none").exists()
