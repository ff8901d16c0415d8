"""The MLflow ledger, write side: experiments, parent and child runs, params, metrics, tags.

Layout (docs/architecture.md): one experiment per sweep (single ``gcpi run`` runs go to ``runs``); a parent run
per sweep (tag ``gcpi.kind=sweep``); a child run per trial (``gcpi.kind=trial``, MLflow's
``mlflow.parentRunId``), tagged with phase, seed, sweep, trial id, variant, git commit and host;
params are the flattened config; metrics use the env step as step. Only ``MlflowClient`` is used
(no global mlflow state), so any tracking URI works. The read side is ``gcpi.platform.ledger.rows``.

Many writers share one store (Ray Tune trials on one SQLite file, or one tracking server), so
``client()`` returns a ``RetryingClient``: every call it makes is retried on a transient store error
(a locked or busy database, a lost connection) until ``GCPI_TRACKING_RETRY_S`` seconds have passed,
and then fails with one ``TrackingUnavailable`` naming the store and the call.

A full disk is not busy: SQLite's "database or disk is full" (or its "disk I/O error" while the disk is nearly
full) and an OSError ENOSPC/EDQUOT from artifact logging stop the call at once with one ``WorkdirError`` naming
the directory and its free space; so does a write refused by a read-only workdir or ledger. MLflow's own
traceback of such an error is not logged (see ``_ReportedByGcpi``).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import inspect
import json
import logging
import os
import random
import re
import shutil
import socket
import sqlite3
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import requests
import sqlalchemy.exc
from mlflow import MlflowClient
from mlflow.entities import Experiment, Metric, Param, Run, RunTag, ViewType
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import (
    INTERNAL_ERROR,
    REQUEST_LIMIT_EXCEEDED,
    TEMPORARILY_UNAVAILABLE,
    ErrorCode,
)

import gcpi
from gcpi.platform import tags as tagname
from gcpi.platform.services.workdir import (
    DISK_FULL_ERRNOS,
    NOT_WRITABLE_ERRNOS,
    WorkdirError,
    disk_full,
    os_error,
    redacted,
    redacted_text,
    sqlite_path,
)

RUNS_EXPERIMENT = "runs"
RETRY_ENV = "GCPI_TRACKING_RETRY_S"
DEFAULT_RETRY_S = 120.0
T = TypeVar("T")

_log = logging.getLogger(__name__)
_TRANSIENT_CODES = {ErrorCode.Name(TEMPORARILY_UNAVAILABLE), ErrorCode.Name(REQUEST_LIMIT_EXCEEDED)}
_TRANSIENT_TEXT = re.compile(
    r"database is locked|database is busy|database table is locked|deadlock|temporarily unavailable"
    r"|connection (refused|reset|aborted)|max retries exceeded|timed out|remote end closed|too many \d+ error",
    re.IGNORECASE,
)
_PERMANENT_TEXT = re.compile(r"no such (table|column)|syntax error|readonly database|database or disk is full",
                             re.IGNORECASE)
_DISK_FULL_TEXT = re.compile(r"database or disk is full", re.IGNORECASE)
_DISK_IO_TEXT = re.compile(r"disk I/O error", re.IGNORECASE)
_READ_ONLY_TEXT = re.compile(r"attempt to write a readonly database", re.IGNORECASE)
LOW_SPACE_BYTES = 64 * 2**20
"""Below this much free space, SQLite's "disk I/O error" is read as the disk being full (SQLite reports an
ENOSPC while writing its journal or a quota exceeded so, and the space may be back by the time it is looked at)."""
_SQLITE_DIRS: set[Path] = set()  # the directories of the SQLite stores this process opened
_IN_CALL = threading.local()  # set while a retried call runs: calls it makes itself are not retried again


class TrackingUnavailable(MlflowException):
    """The tracking store stayed locked, busy or unreachable for the whole retry deadline."""

    def __init__(self, message: str) -> None:
        super().__init__(message, error_code=TEMPORARILY_UNAVAILABLE)


def retry_seconds() -> float:
    """How long a tracking call keeps retrying: ``GCPI_TRACKING_RETRY_S`` (seconds), else 120."""
    raw = os.environ.get(RETRY_ENV, "").strip()
    try:
        seconds = float(raw) if raw else DEFAULT_RETRY_S
    except ValueError:
        seconds = float("nan")
    if not 0 <= seconds < float("inf"):
        raise ValueError(f"{RETRY_ENV}={raw!r} is not a finite, non-negative number of seconds")
    return seconds


def is_transient(err: BaseException) -> bool:
    """Whether ``err`` is the store being busy or out of reach (retry) rather than a real error."""
    if isinstance(err, TrackingUnavailable):  # a deadline already spent further down
        return False
    text = str(err)
    if _PERMANENT_TEXT.search(text):
        return False
    if isinstance(err, MlflowException):
        # MLflow's SQLAlchemy store wraps every OperationalError (SQLite's "database is locked",
        # a dropped Postgres/MySQL connection) as TEMPORARILY_UNAVAILABLE; the REST client raises
        # INTERNAL_ERROR with the text of a refused or timed-out request. Any other code is a real
        # answer (RESOURCE_DOES_NOT_EXIST, INVALID_PARAMETER_VALUE, ...).
        if err.error_code in _TRANSIENT_CODES:
            return True
        return err.error_code == ErrorCode.Name(INTERNAL_ERROR) and bool(_TRANSIENT_TEXT.search(text))
    if isinstance(err, (requests.exceptions.ConnectionError, requests.exceptions.Timeout,
                        ConnectionError, TimeoutError)):
        return True
    if isinstance(err, (sqlalchemy.exc.OperationalError, sqlite3.OperationalError)):
        return bool(_TRANSIENT_TEXT.search(text))  # raw, while MLflow opens the store
    return False


def _causes(err: BaseException) -> Iterator[BaseException]:
    """``err`` and what it was raised from or while handling (MLflow wraps SQLAlchemy, which wraps sqlite3)."""
    seen: set[int] = set()
    link: BaseException | None = err
    while link is not None and id(link) not in seen:
        seen.add(id(link))
        yield link
        link = link.__cause__ or link.__context__


def _low_space(directory: Path) -> bool:
    try:
        return shutil.disk_usage(directory).free < LOW_SPACE_BYTES
    except OSError:
        return False


def _fault(err: BaseException, db_dir: Path | None) -> tuple[str, str, str | None] | None:
    """``("full", reason, filename)`` when ``err`` is the disk of the store (``db_dir``: a SQLite store's
    directory) or of an artifact being full, ``("read-only", reason, filename)`` when it is a write the
    workdir or ledger refused, else None."""
    if isinstance(err, (WorkdirError, TrackingUnavailable)):
        return None
    dirs = [db_dir] if db_dir is not None else sorted(_SQLITE_DIRS)
    for link in _causes(err):
        if isinstance(link, OSError) and not isinstance(link, ConnectionError):
            if link.errno in DISK_FULL_ERRNOS:
                return "full", link.strerror or str(link), link.filename
            # a path in the workdir this process may not write (not, say, an unreadable file to log)
            if link.errno in NOT_WRITABLE_ERRNOS and link.filename is not None and (
                    link.errno == errno.EROFS or any(Path(link.filename).is_relative_to(d) for d in dirs)):
                return "read-only", link.strerror or str(link), link.filename
    text = str(err)
    if _DISK_FULL_TEXT.search(text):
        return "full", "database or disk is full", None
    if _READ_ONLY_TEXT.search(text):
        return "read-only", "attempt to write a readonly database", None
    if _DISK_IO_TEXT.search(text) and any(_low_space(d) for d in dirs):
        return "full", "disk I/O error", None
    return None


def workdir_error(err: BaseException, store: str, call: str) -> WorkdirError | None:
    """The one-line ``WorkdirError`` for ``err``, met in ``call`` on tracking store ``store``, if it is a full disk
    or a read-only workdir (nothing to retry: see ``_fault``); else None. It names the SQLite store's directory
    (``workdir`` when the file is its ``mlflow.db``), or the artifact's, and the free space."""
    db = sqlite_path(store)
    db = db.absolute() if db is not None else None
    found = _fault(err, db.parent if db is not None else None)
    if found is None:
        return None
    kind, reason, filename = found
    doing = call.removesuffix("()")
    if db is not None and (filename is None or Path(filename).is_relative_to(db.parent)):
        where, is_workdir = db.parent, db.name == "mlflow.db"
    elif filename is not None:
        where, is_workdir = Path(filename).parent, False
    else:  # a store that is no SQLite file (a server) reported it
        return WorkdirError(f"tracking store {redacted(store)} is {'full' if kind == 'full' else 'read-only'}: "
                            f"{reason} during {doing}")
    if kind == "full":
        return disk_full(where, doing, reason, workdir=is_workdir)
    label = f"workdir {where}" if is_workdir else str(where)
    named = f" ({filename})" if filename is not None else ""
    return WorkdirError(f"{label} is read-only for this user: {reason}{named} during {doing}; give a --workdir "
                        "you can write to")


class _ReportedByGcpi(logging.Filter):
    """Drops MLflow's own traceback of a store error that gcpi turns into one line (a full disk, a read-only
    ledger): MLflow logs one per failed session ("SQLAlchemy database error"), before gcpi raises."""

    def filter(self, record: logging.LogRecord) -> bool:
        err = record.exc_info[1] if record.exc_info else None
        return err is None or _fault(err, None) is None


logging.getLogger("mlflow.store.db.utils").addFilter(_ReportedByGcpi())


def _retry(fn: Callable[[], T], store: str, call: str, recover: Callable[[], T | None] | None = None) -> T:
    """``fn()``, retried with exponential backoff and jitter while it fails transiently, for up to
    ``retry_seconds()``. Before each retry ``recover()``, if given, may return the result instead
    (the first attempt took effect though it failed). Raises ``TrackingUnavailable`` at the deadline."""
    limit = retry_seconds()
    started = time.monotonic()
    delay, attempts = 0.1, 0
    while True:
        try:
            if attempts and recover is not None and (found := recover()) is not None:
                return found
            return fn()
        except Exception as err:
            if (stop := workdir_error(err, store, call)) is not None:  # a full disk, a read-only workdir: no retry
                raise stop from err
            if not is_transient(err):
                raise
            attempts += 1
            left = started + limit - time.monotonic()
            text = redacted_text(str(err).strip())
            reason = text.splitlines()[0][:300] if text else type(err).__name__
            if left <= 0:
                raise TrackingUnavailable(
                    f"tracking store {redacted(store)} still busy or unreachable: {call} failed {attempts} "
                    f"times over {time.monotonic() - started:.1f} s ({RETRY_ENV}={limit:g}); last error: {reason}"
                ) from err
            if attempts == 1:
                _log.warning("tracking store %s busy (%s: %s); retrying for up to %g s",
                             redacted(store), call, reason, limit)
            time.sleep(min(left, delay * random.uniform(0.5, 1.5)))
            delay = min(2 * delay, 2.0)  # SQLite itself waits up to 20 s per try


class RetryingClient(MlflowClient):
    """An ``MlflowClient`` whose every public method (and its construction, which opens the store)
    is retried on a transient store error; real errors are raised at once. See ``is_transient``.

    Retrying is safe because a failed attempt left nothing behind, or repeating it changes nothing:

    - SQLite: MLflow's session commits once, at its end. "database is locked" is SQLITE_BUSY, raised
      when a lock cannot be had within the busy timeout (MLflow sets 20 s); a transaction is only
      durable once COMMIT holds the EXCLUSIVE lock and finalises the journal, and a COMMIT refused
      with SQLITE_BUSY leaves it uncommitted, after which MLflow rolls it back. So a locked error
      means nothing of that transaction was written: ``create_run``, ``create_experiment`` and the
      rest may simply run again.
    - A remote server may commit and then lose its answer (a read timeout, a reset). ``create_run``
      tags each run with a fresh ``gcpi.create_token`` and, before a retry, looks for a run with it;
      ``create_experiment`` repeated meets RESOURCE_ALREADY_EXISTS (see ``experiment_id``).
    - ``log_batch`` writes params, metrics and tags in separate transactions, so part of a batch
      may be in: a param logged again with the same value is accepted, a metric identical in
      (key, value, timestamp, step) is skipped (it is the metrics table's primary key, and MLflow
      filters such duplicates on insert), tags are upserted.
    - ``update_run``, ``set_terminated``, ``set_tag`` set values; ``log_artifact(s)`` overwrites the
      same path; reads change nothing.
    """

    def __init__(self, tracking_uri: str) -> None:
        self._store_uri = tracking_uri
        if (db := sqlite_path(tracking_uri)) is not None:
            _SQLITE_DIRS.add(db.absolute().parent)
        with _creation_lock(tracking_uri):
            self._retried("MlflowClient", lambda: MlflowClient.__init__(self, tracking_uri))

    def _retried(self, call: str, fn: Callable[[], T], recover: Callable[[], T | None] | None = None) -> T:
        """``fn()`` under ``_retry``, unless already inside a retried call (no retries of retries)."""
        if getattr(_IN_CALL, "active", False):
            return fn()
        _IN_CALL.active = True
        try:
            return _retry(fn, self._store_uri, f"{call}()", recover)
        finally:
            _IN_CALL.active = False

    def create_run(self, experiment_id: str, start_time: int | None = None, tags: dict[str, Any] | None = None,
                   run_name: str | None = None) -> Run:
        """``MlflowClient.create_run``, retried; a retry first looks for the run the last try may have made."""
        token = uuid.uuid4().hex
        tagged = {**(tags or {}), tagname.CREATE_TOKEN: token}

        def made() -> Run | None:
            found = MlflowClient.search_runs(self, [experiment_id], f"tags.`{tagname.CREATE_TOKEN}` = '{token}'",
                                             run_view_type=ViewType.ALL, max_results=1)
            return found[0] if found else None

        return self._retried("create_run", lambda: MlflowClient.create_run(
            self, experiment_id, start_time=start_time, tags=tagged, run_name=run_name), recover=made)


def _retrying_method(name: str) -> Callable[..., Any]:
    """A method that calls ``MlflowClient.<name>`` (looked up at call time) under ``_retried``."""
    @functools.wraps(getattr(MlflowClient, name))
    def method(self: RetryingClient, *args: Any, **kwargs: Any) -> Any:
        return self._retried(name, lambda: getattr(MlflowClient, name)(self, *args, **kwargs))
    return method


for _name, _member in vars(MlflowClient).items():
    if not _name.startswith("_") and inspect.isfunction(_member) and _name not in vars(RetryingClient):
        setattr(RetryingClient, _name, _retrying_method(_name))


@contextlib.contextmanager
def _creation_lock(tracking_uri: str) -> Iterator[None]:
    """For a SQLite store, an exclusive OS lock beside the database while a client opens it: opening
    creates and migrates the schema, and two processes doing that at once on a new file fail ("table
    ... already exists", an alembic version mismatch). Other stores guard themselves."""
    path = sqlite_path(tracking_uri)
    if path is None:
        yield
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = open(path.with_name(path.name + ".open-lock"), "a")  # noqa: SIM115 (closed below)
    except OSError as err:
        if not (err.errno in NOT_WRITABLE_ERRNOS and path.is_file()):
            raise os_error(err, path.parent, "opening the ledger") from err
        lock = None  # a ledger in a read-only workdir: it can be read, and no one can create its schema there
    if lock is None:
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or the process dies
        yield


def client(tracking_uri: str) -> RetryingClient:
    """An MLflow client for ``tracking_uri`` that retries transient store errors (a SQLite store is
    created on first use)."""
    return RetryingClient(tracking_uri)


def experiment_id(mlflow: MlflowClient, name: str, artifact_root: Path | None = None, description: str = "") -> str:
    """The id of experiment ``name``, created (artifacts under ``artifact_root/name``) or restored if needed,
    marked as model training for the MLflow UI and given ``description`` (when one is given).

    Many trials may create it at once: one that loses the race looks it up again."""
    experiment = _experiment_id(mlflow, name, artifact_root)
    wanted = {tagname.EXPERIMENT_KIND: tagname.MODEL_TRAINING, **({tagname.NOTE: description} if description else {})}
    tags = mlflow.get_experiment(experiment).tags
    for key, value in wanted.items():
        if tags.get(key) != value:
            mlflow.set_experiment_tag(experiment, key, value)
    return experiment


def set_run_view(mlflow: MlflowClient, experiment: str, metrics: Sequence[str]) -> None:
    """The MLflow UI's view of the experiment's runs that :func:`view_url` opens: ``metrics`` as the table's
    columns. Kept as an experiment tag (``tagname.SHARED_VIEW``) in the UI's own "share view" format, so there
    is nothing to set in each browser; checked in headless Chromium against MLflow 3.18's UI."""
    state = {"selectedColumns": [f"metrics.`{m}`" for m in dict.fromkeys(metrics)]}
    mlflow.set_experiment_tag(experiment, tagname.SHARED_VIEW, json.dumps(state))


def view_url(base: str, experiment: str) -> str:
    """The URL of the experiment's runs in the UI's model-training view, with gcpi's columns (set_run_view)."""
    return f"{base}/#/experiments/{experiment}/runs?workflowType=machine_learning&viewStateShareKey={tagname.VIEW_KEY}"


def _experiment_id(mlflow: MlflowClient, name: str, artifact_root: Path | None) -> str:
    found = mlflow.get_experiment_by_name(name)
    if found is None:
        location = (artifact_root / name).as_uri() if artifact_root is not None else None
        try:
            return mlflow.create_experiment(name, artifact_location=location)
        except MlflowException as err:  # created concurrently by another process?
            found = _created_meanwhile(mlflow, name)
            if found is None:
                raise MlflowException(
                    f"experiment {name!r} could not be created in tracking store "
                    f"{redacted(mlflow.tracking_uri)} and is not there either: {redacted_text(err.message)}",
                    error_code=err.error_code) from err
    if found.lifecycle_stage == "deleted":
        try:
            mlflow.restore_experiment(found.experiment_id)
        except MlflowException:  # restored concurrently by another process?
            if mlflow.get_experiment(found.experiment_id).lifecycle_stage == "deleted":
                raise
    return found.experiment_id


def _created_meanwhile(mlflow: MlflowClient, name: str, tries: int = 3) -> Experiment | None:
    """Experiment ``name`` if it shows up within a few looks (another process just created it)."""
    for attempt in range(tries):
        if (found := mlflow.get_experiment_by_name(name)) is not None:
            return found
        if attempt < tries - 1:
            time.sleep(0.2)
    return None


def find_run(mlflow: MlflowClient, experiment: str, tags: Mapping[str, str]) -> str | None:
    """The id of the newest run in ``experiment`` carrying all ``tags``, if any."""
    query = " and ".join(f"tags.`{k}` = '{v}'" for k, v in tags.items())
    runs = mlflow.search_runs([experiment], filter_string=query, run_view_type=ViewType.ACTIVE_ONLY,
                              max_results=1, order_by=["attributes.start_time DESC"])
    return runs[0].info.run_id if runs else None


def start_run(mlflow: MlflowClient, experiment: str, name: str, tags: Mapping[str, str],
              parent_id: str | None = None) -> str:
    """Create a run with ``tags`` (a child of ``parent_id`` if given); returns its id."""
    all_tags = {**base_tags(), **tags}
    if parent_id is not None:
        all_tags[tagname.PARENT_RUN] = parent_id
    run = mlflow.create_run(experiment, run_name=name, tags=all_tags)
    return run.info.run_id


def reopen(mlflow: MlflowClient, run_id: str) -> None:
    """Mark a run as running again (a resumed trial continues its own run)."""
    mlflow.update_run(run_id, status="RUNNING")


def log_params(mlflow: MlflowClient, run_id: str, params: Mapping[str, str]) -> None:
    """Log params in batches, skipping those already logged (resumed runs log the same config again)."""
    logged = mlflow.get_run(run_id).data.params
    items = [Param(k, str(v)[:6000]) for k, v in params.items() if k not in logged]
    for i in range(0, len(items), 100):
        mlflow.log_batch(run_id, params=items[i:i + 100])


def log_metrics(mlflow: MlflowClient, run_id: str, metrics: Mapping[str, float], step: int) -> None:
    """Log ``metrics`` at env step ``step`` in one batch."""
    now = int(time.time() * 1000)
    items = [Metric(k, float(v), now, int(step)) for k, v in metrics.items()]
    for i in range(0, len(items), 500):
        mlflow.log_batch(run_id, metrics=items[i:i + 500])


def set_tags(mlflow: MlflowClient, run_id: str, tags: Mapping[str, str]) -> None:
    """Set string tags on a run."""
    mlflow.log_batch(run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])


def last_steps(mlflow: MlflowClient, run_id: str) -> dict[str, int]:
    """The last step logged for every metric of a run (what a resumed run must not log again)."""
    names = mlflow.get_run(run_id).data.metrics
    return {name: max(m.step for m in mlflow.get_metric_history(run_id, name)) for name in names}


def terminate(mlflow: MlflowClient, run_id: str, status: str = "FINISHED") -> None:
    """End a run with an MLflow status (FINISHED, FAILED, KILLED)."""
    mlflow.set_terminated(run_id, status=status)


@functools.cache
def git_commit() -> str:
    """The commit of the gcpi checkout (with ``-dirty`` for local changes), or ``unknown``."""
    root = Path(gcpi.__file__).resolve().parents[1]  # the checkout holding the gcpi package
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=False).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def base_tags() -> dict[str, str]:
    """Tags every gcpi run carries: git commit and host."""
    return {tagname.GIT_COMMIT: git_commit(), tagname.HOST: socket.gethostname()}
