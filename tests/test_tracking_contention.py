"""Many writers on one SQLite tracking store (issue 12, section 6).

A process holds the database locked (``BEGIN EXCLUSIVE``: no reads, no writes) for 25 s while 8 trial
processes create experiments and runs and log to them through ``gcpi.platform.ledger.tracking``: none may
fail and no metric may be lost. Unit tests: a real error is raised at once, a store that stays busy
past ``GCPI_TRACKING_RETRY_S`` gives one clear error naming the store and the call, and a retried
``create_run`` never makes a second run.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
from mlflow import MlflowClient
from mlflow.entities import Experiment, Run
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import RESOURCE_ALREADY_EXISTS, TEMPORARILY_UNAVAILABLE, ErrorCode

from gcpi.platform.ledger import tracking

ROOT = Path(__file__).resolve().parents[1]
WRITERS = 8
LOCK_S = 25
STEPS, KEYS = 5, 10  # 5 batches of 10 metrics: 50 metrics per run
EXPERIMENT = "contention"

LOCKER = """
import sqlite3, sys, time
db = sqlite3.connect(sys.argv[1], isolation_level=None)
db.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
db.execute("COMMIT")
"""

WRITER = """
import sys, time
from pathlib import Path
from gcpi.platform.ledger import tracking

uri, index, signals = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
warm = index % 2 == 1  # warm writers open the store before the lock; cold ones meet it on their first call
if warm:
    mlflow = tracking.client(uri)
    experiment = tracking.experiment_id(mlflow, "contention")  # warm writers race to create it
(signals / f"ready-{index}").touch()
while not (signals / "go").exists():
    time.sleep(0.02)
if not warm:
    mlflow = tracking.client(uri)
    experiment = tracking.experiment_id(mlflow, "contention")
run = tracking.start_run(mlflow, experiment, f"writer-{index}", {"test.writer": str(index)})
tracking.log_params(mlflow, run, {"writer": index, "lr": 0.001 * index, "name": f"w{index}"})
for step in range(5):
    tracking.log_metrics(mlflow, run, {f"m{k}": index * 1000 + step * 10 + k for k in range(10)}, step)
tracking.set_tags(mlflow, run, {"test.done": "yes"})
tracking.reopen(mlflow, run)
tracking.terminate(mlflow, run, "FINISHED")
"""


def _env(**extra: str) -> dict[str, str]:
    """The environment of a child process: this checkout importable, no MLflow telemetry (seconds at exit)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MLFLOW_DISABLE_TELEMETRY": "true", **extra}
    env.pop("PYTEST_CURRENT_TEST", None)  # MLflow's read-only-session check is for its own tests
    return env


def _tail(path: Path, chars: int = 3000) -> str:
    """The end of a child's output file."""
    return path.read_text(errors="replace")[-chars:] if path.exists() else ""


def _wait_for(paths: list[Path], procs: list[subprocess.Popen], logs: list[Path], timeout: float) -> None:
    """Wait until every path exists; fail early with a child's output if one dies first."""
    deadline = time.monotonic() + timeout
    while not all(p.exists() for p in paths):
        for proc, log in zip(procs, logs, strict=True):
            if proc.poll() is not None:
                pytest.fail(f"a writer exited {proc.returncode} before the lock:\n{_tail(log)}")
        assert time.monotonic() < deadline, "writers did not start in time"
        time.sleep(0.05)


def test_writers_survive_a_locked_store(tmp_path: Path) -> None:
    """8 writers under a 25 s exclusive lock: all exit 0, every run and every metric is there."""
    db = tmp_path / "mlflow.db"
    uri = f"sqlite:///{db}"
    MlflowClient(uri).search_experiments()  # create the schema before anyone contends for it
    signals = tmp_path / "signals"
    signals.mkdir()
    (tmp_path / "writer.py").write_text(textwrap.dedent(WRITER))
    (tmp_path / "locker.py").write_text(textwrap.dedent(LOCKER))
    env = _env(GCPI_TRACKING_RETRY_S="120")
    # output to files, not pipes: MLflow logs a traceback per failed try, which would fill a pipe and block
    logs = [tmp_path / f"writer-{i}.log" for i in range(WRITERS)]
    outputs = [log.open("w") for log in logs]
    writers = [
        subprocess.Popen([sys.executable, str(tmp_path / "writer.py"), uri, str(i), str(signals)],
                         env=env, stdout=out, stderr=subprocess.STDOUT)
        for i, out in enumerate(outputs)
    ]
    locker = None
    try:
        _wait_for([signals / f"ready-{i}" for i in range(WRITERS)], writers, logs, timeout=180)
        locker = subprocess.Popen([sys.executable, str(tmp_path / "locker.py"), str(db), str(LOCK_S)],
                                  env=env, stdout=subprocess.PIPE, text=True)
        assert locker.stdout is not None and locker.stdout.readline().strip() == "locked"
        locked_at = time.monotonic()
        (signals / "go").touch()
        deadline = locked_at + LOCK_S + 180
        codes = []
        for writer, log in zip(writers, logs, strict=True):
            try:
                codes.append(writer.wait(timeout=max(1.0, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                pytest.fail(f"a writer still runs {time.monotonic() - locked_at:.0f} s after the lock:\n{_tail(log)}")
        assert locker.wait(timeout=5) == 0
        assert time.monotonic() - locked_at >= LOCK_S - 1, "the writers finished before the lock was released"
    finally:
        for proc in [*writers, *([locker] if locker else [])]:
            if proc.poll() is None:
                proc.kill()
        for out in [*outputs, *([locker.stdout] if locker and locker.stdout else [])]:
            out.close()
    failed = [(i, rc) for i, rc in enumerate(codes) if rc != 0]
    assert not failed, "\n\n".join(f"writer {i} exited {rc}:\n{_tail(logs[i])}" for i, rc in failed)

    fresh = MlflowClient(uri)
    experiment = fresh.get_experiment_by_name(EXPERIMENT)
    assert experiment is not None
    runs = fresh.search_runs([experiment.experiment_id], max_results=100)
    assert sorted(int(r.data.tags["test.writer"]) for r in runs) == list(range(WRITERS))  # one run each
    for run in runs:
        index = int(run.data.tags["test.writer"])
        assert run.info.status == "FINISHED"
        assert run.data.tags["test.done"] == "yes"
        assert run.data.params == {"writer": str(index), "lr": str(0.001 * index), "name": f"w{index}"}
        for k in range(KEYS):
            history = fresh.get_metric_history(run.info.run_id, f"m{k}")
            assert sorted((m.step, m.value) for m in history) == [
                (step, float(index * 1000 + step * 10 + k)) for step in range(STEPS)
            ]


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A SQLite tracking URI with its schema created, shared by the unit tests (each its own experiment)."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('store') / 'mlflow.db'}"
    MlflowClient(uri).search_experiments()
    return uri


def _locked(message: str = "(sqlite3.OperationalError) database is locked") -> MlflowException:
    """The error MLflow's SQLAlchemy store raises when SQLite's busy timeout runs out."""
    return MlflowException(message, error_code=TEMPORARILY_UNAVAILABLE)


def test_a_real_error_is_raised_at_once(store: str) -> None:
    """An unknown run is RESOURCE_DOES_NOT_EXIST: no retry, no delay."""
    mlflow = tracking.client(store)
    started = time.monotonic()
    with pytest.raises(MlflowException) as raised:
        mlflow.get_run("0" * 32)
    assert time.monotonic() - started < 1.0
    assert raised.value.error_code == "RESOURCE_DOES_NOT_EXIST"
    assert not isinstance(raised.value, tracking.TrackingUnavailable)


def test_transient_errors_are_told_apart() -> None:
    """Locks, busy databases and lost connections are transient; real errors are not."""
    assert tracking.is_transient(_locked())
    assert tracking.is_transient(MlflowException("database is busy"))
    assert tracking.is_transient(sqlite3.OperationalError("database is locked"))
    assert tracking.is_transient(MlflowException(
        "API request to http://host:5000/api/2.0/mlflow/runs/create failed with exception "
        "HTTPConnectionPool(host='host', port=5000): Max retries exceeded with url: /api (Caused by "
        "NewConnectionError('Failed to establish a new connection: [Errno 111] Connection refused'))"))
    assert tracking.is_transient(ConnectionError("reset by peer"))
    assert not tracking.is_transient(MlflowException("Run 'x' not found", error_code=ErrorCode.Value(
        "RESOURCE_DOES_NOT_EXIST")))
    assert not tracking.is_transient(MlflowException.invalid_parameter_value("database is locked? no"))
    assert not tracking.is_transient(ValueError("database is locked"))
    assert not tracking.is_transient(tracking.TrackingUnavailable("x"))


def test_the_deadline_names_the_store_and_the_call(store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A store locked past GCPI_TRACKING_RETRY_S: one clear error naming the URI and the call."""
    mlflow = tracking.client(store)
    calls = []

    def busy(self: MlflowClient, run_id: str) -> None:
        calls.append(run_id)
        raise _locked()

    monkeypatch.setenv("GCPI_TRACKING_RETRY_S", "0.5")
    monkeypatch.setattr(MlflowClient, "get_run", busy)
    started = time.monotonic()
    with pytest.raises(tracking.TrackingUnavailable) as raised:
        mlflow.get_run("abc")
    assert 0.4 < time.monotonic() - started < 3.0
    assert len(calls) > 1  # it did retry
    message = str(raised.value)
    assert store in message and "get_run" in message and "database is locked" in message
    assert "GCPI_TRACKING_RETRY_S" in message


def test_a_retried_create_run_makes_one_run(store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A create_run that committed but lost its answer (a remote store) is found, not made twice."""
    mlflow = tracking.client(store)
    experiment = tracking.experiment_id(mlflow, "once")
    real = MlflowClient.create_run
    attempts = []

    def commit_then_fail(self: MlflowClient, *args: Any, **kwargs: Any) -> Run:
        run = real(self, *args, **kwargs)
        attempts.append(run.info.run_id)
        if len(attempts) == 1:
            raise MlflowException("API request to http://host/api failed with exception Read timed out")
        return run

    monkeypatch.setattr(MlflowClient, "create_run", commit_then_fail)
    run_id = tracking.start_run(mlflow, experiment, "once", {"k": "v"})
    monkeypatch.undo()
    assert attempts == [run_id]
    assert [r.info.run_id for r in MlflowClient(store).search_runs([experiment])] == [run_id]


def test_experiment_created_concurrently_is_found(store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """create_experiment losing a race to another process: the winner's experiment is returned."""
    mlflow = tracking.client(store)
    winner = MlflowClient(store).create_experiment("raced")
    real_lookup = MlflowClient.get_experiment_by_name
    looked = []

    def lookup(self: MlflowClient, name: str) -> Experiment | None:
        looked.append(name)
        return None if len(looked) == 1 else real_lookup(self, name)  # the first look misses it

    monkeypatch.setattr(MlflowClient, "get_experiment_by_name", lookup)
    assert tracking.experiment_id(mlflow, "raced") == winner


def test_experiment_that_cannot_be_made_is_a_clear_error(store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """create_experiment failing with no experiment behind it: a clear error, not AttributeError."""
    mlflow = tracking.client(store)

    def refuse(self: MlflowClient, name: str, *args: Any, **kwargs: Any) -> str:
        raise MlflowException(f"Experiment(name={name}) already exists.", error_code=RESOURCE_ALREADY_EXISTS)

    monkeypatch.setenv("GCPI_TRACKING_RETRY_S", "0.5")
    monkeypatch.setattr(MlflowClient, "create_experiment", refuse)
    with pytest.raises(MlflowException, match="ghost"):
        tracking.experiment_id(mlflow, "ghost")


def test_an_unreachable_store_is_one_line_from_the_cli_naming_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A tracking server nobody listens for (loopback port 9, discard): exit 1 and one `gcpi:` line."""
    from gcpi.platform import cli

    monkeypatch.setenv(tracking.RETRY_ENV, "0.5")
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # MLflow's own HTTP retries take minutes
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "2")
    code = cli.main(["ledger", "--tracking-uri", "http://127.0.0.1:9", "--workdir", str(tmp_path / "w")])
    said = [line for line in capsys.readouterr().err.splitlines() if line.startswith("gcpi:")]
    assert code == 1 and len(said) == 1, said
    assert said[0].startswith("gcpi: tracking store http://127.0.0.1:9 still busy or unreachable: ")


def test_the_retry_deadline_must_be_a_finite_number_of_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    for raw in ("nan", "inf", "-1", "soon"):
        monkeypatch.setenv(tracking.RETRY_ENV, raw)
        with pytest.raises(ValueError, match="is not a finite, non-negative number of seconds"):
            tracking.retry_seconds()
    monkeypatch.setenv(tracking.RETRY_ENV, "0")
    assert tracking.retry_seconds() == 0.0


OPENER = """
import sys, time
from gcpi.platform.ledger import tracking
while time.time() < float(sys.argv[2]):  # start together
    time.sleep(0.005)
client = tracking.client(sys.argv[1])
print(len(client.search_experiments()), flush=True)
"""


def test_processes_opening_a_new_sqlite_store_at_once_all_open_it(tmp_path: Path) -> None:
    """Opening a store creates its schema: without the lock around it, two processes that do so at once
    on a new file fail ("table ... already exists")."""
    store = f"sqlite:///{tmp_path / 'new' / 'mlflow.db'}"
    start = time.time() + 6.0  # after every interpreter has imported MLflow
    openers = [subprocess.Popen([sys.executable, "-c", OPENER, store, str(start)], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(4)]
    outcomes = [p.communicate(timeout=120) for p in openers]
    assert [p.returncode for p in openers] == [0] * 4, [err[-600:] for _, err in outcomes]
    assert [out.strip() for out, _ in outcomes] == ["1"] * 4  # each sees the Default experiment
