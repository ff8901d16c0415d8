"""A workdir gcpi cannot use is one line, at once (issue 25, section 3).

- A full disk is not "busy": SQLite's "database or disk is full" (made for real by ``PRAGMA max_page_count``
  at the page count the database has: SQLite's own SQLITE_FULL, through MLflow's and SQLAlchemy's wrapping)
  and an ENOSPC/EDQUOT from artifact logging stop the call at once, one ``WorkdirError`` naming the workdir
  and its free space, and nothing (MLflow included) prints a traceback.
- ``gcpi ledger`` / ``gcpi report`` on a workdir that is not there: exit 1, one line, nothing created.
- A read-only workdir: the ledger still reads it, ``gcpi run`` is one line. As root, file modes do not stop
  writes, so the commands run under ``setpriv`` without CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH: still uid 0,
  the owner of the files, and the kernel checks the modes as for any owner (skipped where setpriv cannot).
  SQLite's own refusal of a write (``PRAGMA query_only``: "attempt to write a readonly database") is tested
  in-process.

The CLI runs in a subprocess where cheap (MLflow's import: some seconds; no JAX or Ray, but ``gcpi run``
imports JAX with its runner).
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import sqlite3
import string
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy.pool
from sqlalchemy import event

from gcpi.platform.ledger import tracking
from gcpi.platform.services.workdir import Workdir, WorkdirError

ROOT = Path(__file__).resolve().parents[1]
GCPI = [sys.executable, "-m", "gcpi.platform.cli"]
NO_DAC = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search",
          "--inh-caps", "-dac_override,-dac_read_search", "--"]

# run in a child: SQLite's disk "full" at the page count each connection finds (PRAGMA max_page_count), then
# the real `gcpi` command line
FULL_CHILD = """
import sys
import sqlalchemy.pool
from sqlalchemy import event

@event.listens_for(sqlalchemy.pool.Pool, "checkout")
def _full(dbapi_conn, record, proxy):
    pages = dbapi_conn.execute("PRAGMA page_count").fetchone()[0]
    dbapi_conn.execute(f"PRAGMA max_page_count = {pages}")

from gcpi.platform.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MLFLOW_DISABLE_TELEMETRY": "true", "JAX_PLATFORMS": "cpu"}
    env.pop("PYTEST_CURRENT_TEST", None)  # MLflow's read-only-session check is for its own tests
    env.pop("GCPI_WORKDIR", None)
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


def _gcpi(*args: str, prefix: tuple[str, ...] = (), cwd: Path | None = None,
          command: list[str] | None = None) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    done = subprocess.run([*prefix, *(command or GCPI), *args], capture_output=True, text=True, timeout=120,
                          env=_env(), cwd=cwd, check=False)
    return done, time.monotonic() - started


def _one_line(done: subprocess.CompletedProcess) -> str:
    """The one line a failed command printed to stderr (and nothing else there)."""
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcpi: "), done.stderr[-3000:]
    return lines[0]


def _tree(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def _ledger(tmp_path: Path, name: str = "w") -> tuple[Workdir, str]:
    """A workdir with one finished run in its ledger; (the workdir, the run's id)."""
    workdir = Workdir.resolve(tmp_path / name).create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    run_id = tracking.start_run(mlflow, experiment, "r", {"gcpi.kind": "run", "gcpi.phase": "explore"})
    tracking.terminate(mlflow, run_id)
    return workdir, run_id


@pytest.fixture
def full_disk() -> Iterator[list[bool]]:
    """While the list holds True, every SQLite connection MLflow checks out may not grow its database (SQLite:
    "database or disk is full"), as on a disk with no room left."""
    armed: list[bool] = []

    def full(dbapi_conn, _record, _proxy) -> None:
        if armed:
            pages = dbapi_conn.execute("PRAGMA page_count").fetchone()[0]
            dbapi_conn.execute(f"PRAGMA max_page_count = {pages}")

    event.listen(sqlalchemy.pool.Pool, "checkout", full)
    yield armed
    event.remove(sqlalchemy.pool.Pool, "checkout", full)


def _no_dac() -> tuple[str, ...] | None:
    """What makes a command meet file modes: nothing for a user that is not root; as root, ``setpriv``
    without the capabilities that override them (None where it cannot)."""
    if os.geteuid() != 0:
        return ()
    if shutil.which("setpriv") is None:
        return None
    probe = subprocess.run([*NO_DAC, "true"], capture_output=True, check=False)
    return tuple(NO_DAC) if probe.returncode == 0 else None


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[tuple[Workdir, str, tuple[str, ...]]]:
    """A workdir with a ledger, its directory 0555 and its mlflow.db 0444 (no lock file beside it); (the
    workdir, its run's id, the prefix under which commands meet those modes)."""
    prefix = _no_dac()
    if prefix is None:
        pytest.skip("running as root without setpriv: file modes do not stop this process")
    workdir, run_id = _ledger(tmp_path)
    for extra in workdir.root.glob("mlflow.db.*"):
        extra.unlink()
    for sub in workdir.root.iterdir():
        if sub.is_dir():
            sub.rmdir()  # empty: a run made nothing yet
    (workdir.root / "mlflow.db").chmod(0o444)
    workdir.root.chmod(0o555)
    yield workdir, run_id, prefix
    workdir.root.chmod(0o755)


# --- a full disk -----------------------------------------------------------------------------------------


def test_a_full_sqlite_store_stops_at_once_with_one_line(tmp_path: Path, full_disk: list[bool],
                                                         capfd: pytest.CaptureFixture,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    workdir, run_id = _ledger(tmp_path)
    mlflow = tracking.client(workdir.tracking_uri)
    capfd.readouterr()
    full_disk.append(True)
    started = time.monotonic()
    with pytest.raises(WorkdirError) as caught:  # 600 kB of params: new pages, refused
        tracking.log_params(mlflow, run_id, {f"p{i}": "x" * 6000 for i in range(100)})
    assert time.monotonic() - started < 2  # not GCPI_TRACKING_RETRY_S (120 s) of retries
    message = str(caught.value)
    assert message.startswith(f"the disk of workdir {workdir.root} is full (")
    assert message.endswith(" MB free): database or disk is full during log_batch") or " GB free): " in message
    assert "\n" not in message
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err and "database or disk is full" not in err  # MLflow logged nothing
    assert not [r for r in caplog.records if r.levelname in ("WARNING", "ERROR")]
    assert not tracking.is_transient(caught.value.__cause__)


def test_a_full_disk_stops_gcpi_run_with_one_line(tmp_path: Path) -> None:
    """The real command line, its ledger's disk full (SQLite's max_page_count in the child): exit 1, one line.

    The params table is filled and the database vacuumed first (every page packed), so that the run's config
    params need new pages: the run stops at its first write that grows the file, before its phase starts."""
    workdir, run_id = _ledger(tmp_path)
    tracking.log_params(tracking.client(workdir.tracking_uri), run_id,
                        {f"{c}{i:03d}": "v" * 20 for c in string.ascii_lowercase for i in range(60)})
    with contextlib.closing(sqlite3.connect(workdir.root / "mlflow.db")) as db:
        db.execute("VACUUM")
    config = tmp_path / "exp.yaml"
    config.write_text("phase: explore\n")
    done, seconds = _gcpi("run", str(config), "--no-progress", "--workdir", str(workdir.root),
                          command=[sys.executable, "-c", FULL_CHILD])
    assert done.returncode == 1, done.stderr[-3000:]
    line = _one_line(done)
    assert line.startswith(f"gcpi: the disk of workdir {workdir.root} is full (") and " free): " in line
    assert "database or disk is full during " in line
    assert seconds < 60  # the imports of MLflow and JAX (some seconds); never the 120 s of retries


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT])
def test_an_artifact_on_a_full_disk_stops_at_once_with_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                capfd: pytest.CaptureFixture, code: int) -> None:
    workdir, run_id = _ledger(tmp_path)
    mlflow = tracking.client(workdir.tracking_uri)
    local = tmp_path / "report.html"
    local.write_text("<p>report</p>")

    def no_room(source, target, length=0) -> None:  # what write(2) answers on a full disk (or quota)
        target.write(source.read(4))
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(shutil, "copyfileobj", no_room)
    capfd.readouterr()
    started = time.monotonic()
    with pytest.raises(WorkdirError) as caught:
        mlflow.log_artifact(run_id, str(local), "report")
    assert time.monotonic() - started < 2
    assert str(caught.value).startswith(f"the disk of workdir {workdir.root} is full (")
    assert str(caught.value).endswith(f" free): {os.strerror(code)} during log_artifact")
    assert "Traceback" not in "".join(capfd.readouterr())


def test_a_disk_io_error_is_a_full_disk_only_when_the_disk_is_nearly_full(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    err = sqlite3.OperationalError("disk I/O error")
    assert tracking.workdir_error(err, store, "log_batch()") is None  # plenty of room: not the disk being full
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda _path: usage._replace(free=12_000_000))
    assert str(tracking.workdir_error(err, store, "log_batch()")) == (
        f"the disk of workdir {tmp_path} is full (12.0 MB free): disk I/O error during log_batch")
    assert not tracking.is_transient(sqlite3.OperationalError("database or disk is full"))


# --- a missing workdir ------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", [["ledger"], ["report", "demo"]])
def test_a_missing_workdir_is_one_line_and_is_not_created(tmp_path: Path, command: list[str]) -> None:
    typo = tmp_path / "typo"
    done, _ = _gcpi(*command, "--workdir", str(typo), cwd=tmp_path)
    assert done.returncode == 1 and done.stdout == ""
    assert _one_line(done) == (f"gcpi: no workdir {typo} (no ledger at {typo / 'mlflow.db'}; give the --workdir of "
                               "earlier runs, or set $GCPI_WORKDIR)")
    assert not typo.exists() and _tree(tmp_path) == []


def test_a_workdir_without_a_ledger_or_under_a_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from gcpi.platform.cli import main

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["ledger", "--workdir", str(empty)]) == 1
    assert capsys.readouterr().err == (f"gcpi: no ledger in workdir {empty} (no mlflow.db there: nothing has run "
                                       "with this --workdir yet)\n")
    assert _tree(empty) == []
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["ledger", "--workdir", str(afile / "w")]) == 1
    assert capsys.readouterr().err.startswith(f"gcpi: no workdir {afile / 'w'} (")
    with pytest.raises(WorkdirError, match=f"^workdir {afile / 'w'} cannot be made: {afile} is a file, not a "
                                           "directory$"):
        Workdir.resolve(afile / "w").create()  # what `gcpi run --workdir afile/w` meets first
    assert _tree(tmp_path) == ["afile", "empty"]


# --- a read-only workdir ----------------------------------------------------------------------------------


def test_the_ledger_of_a_read_only_workdir_is_read(read_only: tuple[Workdir, str, tuple[str, ...]]) -> None:
    workdir, run_id, prefix = read_only
    before = _tree(workdir.root)
    done, _ = _gcpi("ledger", "--format", "csv", "--workdir", str(workdir.root), prefix=prefix)
    assert done.returncode == 0, done.stderr[-3000:]
    assert run_id in done.stdout and "FINISHED" in done.stdout
    assert "Traceback" not in done.stderr
    assert _tree(workdir.root) == before  # not even the lock file beside the database


def test_gcpi_run_on_a_read_only_workdir_is_one_line(tmp_path: Path,
                                                    read_only: tuple[Workdir, str, tuple[str, ...]]) -> None:
    workdir, _, prefix = read_only
    config = tmp_path / "exp.yaml"
    config.write_text("phase: explore\n")
    done, _ = _gcpi("run", str(config), "--no-progress", "--workdir", str(workdir.root), prefix=prefix)
    assert done.returncode == 1
    assert _one_line(done) == (f"gcpi: workdir {workdir.root} is read-only for this user ({workdir.root} is mode "
                               "dr-xr-xr-x): a run writes there; give a --workdir you can write to")


def test_a_write_the_ledger_refuses_is_one_line(tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    """SQLite's own refusal ("attempt to write a readonly database", here by PRAGMA query_only): no retry, one
    line naming the workdir, no traceback logged by MLflow."""
    workdir, run_id = _ledger(tmp_path)
    mlflow = tracking.client(workdir.tracking_uri)

    def query_only(dbapi_conn, _record, _proxy) -> None:
        dbapi_conn.execute("PRAGMA query_only = ON")

    capfd.readouterr()
    event.listen(sqlalchemy.pool.Pool, "checkout", query_only)
    try:
        assert mlflow.get_run(run_id).info.status == "FINISHED"  # reads still work
        with pytest.raises(WorkdirError) as caught:
            tracking.set_tags(mlflow, run_id, {"x": "y"})
    finally:
        event.remove(sqlalchemy.pool.Pool, "checkout", query_only)
    assert str(caught.value) == (f"workdir {workdir.root} is read-only for this user: attempt to write a readonly "
                                 "database during log_batch; give a --workdir you can write to")
    assert "Traceback" not in "".join(capfd.readouterr())
