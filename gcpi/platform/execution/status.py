"""What a run's status means, written once, and how a stop by signal is told apart from a failure.

The rule: a run is FINISHED only when its phase reached its own end (the steps, epochs or final evaluation
it was asked for: ``phase.run`` returned, or a trial's last result carries ``gcpi_complete``). A run that
raised is FAILED; one that was stopped before its end (SIGINT, SIGTERM, the driver interrupted, a stop
criterion) is KILLED. FAILED and KILLED runs keep their checkpoints and stay resumable; a run whose process
was SIGKILLed stays RUNNING in MLflow (nothing could settle it) and is resumable the same way. The ledger
reads such a run as LOST (:func:`lost`): RUNNING in MLflow, but the process its tags name is gone.

SIGTERM acts as SIGINT (``stop_on_signals``, ``graceful_fit``): a supervisor's, Kubernetes' or ``docker
stop``'s SIGTERM takes the path of Ctrl-C, so a ``gcpi run`` closes its run KILLED at its loop's next report
(``ctx.progress``: every ``report_every`` steps or updates) and a sweep's Ray Tune loop stops gracefully
(Tune saves its state one last time), instead of the process dying with its runs RUNNING.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
from collections.abc import Iterator, Mapping
from typing import Any

from gcpi.platform import tags as tagname

FINISHED, KILLED, FAILED = "FINISHED", "KILLED", "FAILED"


def settled(reached_end: bool, failed: bool) -> str:
    """The MLflow status of a run that stopped: FINISHED only if its phase reached its own end."""
    if reached_end:
        return FINISHED
    return FAILED if failed else KILLED


LOST = "LOST"
"""The ledger's status of a run MLflow has RUNNING whose process is gone (SIGKILL, out of memory)."""


def process_tags() -> dict[str, str]:
    """The tags :func:`lost` reads: the process a run runs in now, and its host (set again on every resume)."""
    return {tagname.PID: str(os.getpid()), tagname.HOST: socket.gethostname()}


def lost(mlflow_status: str, tags: Mapping[str, str], host: str) -> bool:
    """Whether a run MLflow has RUNNING has no process left: its ``gcpi.host`` is ``host`` (only this machine's
    processes can be looked at) and the ``gcpi.pid`` it last ran in is gone or a zombie. A pid reused since by
    another process reads as alive: the answer errs towards RUNNING, never calls a live run lost."""
    if mlflow_status != "RUNNING" or tags.get(tagname.HOST) != host:
        return False
    try:
        pid = int(tags.get(tagname.PID, ""))
    except ValueError:
        return False
    return pid > 0 and not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    try:  # a killed child its parent has not reaped yet is a zombie: gone, though its pid answers
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def is_stop(err: BaseException) -> bool:
    """Whether ``err`` stopped a run on purpose rather than failing it: a KeyboardInterrupt (SIGINT, SIGTERM
    through ``check_stop``), or ``SystemExit(0)``, which Ray Tune raises in a trial's ``tune.report`` when it
    stops the trial (the sweep interrupted, a stop criterion met, a scheduler pruning it)."""
    if isinstance(err, SystemExit):
        return err.code in (0, None)
    return isinstance(err, KeyboardInterrupt)


class Stopped(KeyboardInterrupt):
    """This process was asked to stop (SIGINT or SIGTERM) and stopped what it ran; ``hint`` names the one
    command that continues it. A KeyboardInterrupt, so every ``except KeyboardInterrupt`` treats it alike."""

    def __init__(self, what: str, hint: str | None, signum: int | None = None) -> None:
        super().__init__(what)
        self.what, self.hint = what, hint
        self.signum = signum or last_signal()

    def __str__(self) -> str:
        name = signal.Signals(self.signum).name if self.signum else "SIGINT"
        return f"{self.what} stopped by {name}" + (f": {self.hint}" if self.hint else "")

    @property
    def exit_code(self) -> int:
        """128 + the signal, as a shell reports a process that a signal stopped."""
        return 128 + (self.signum or signal.SIGINT)


def graceful_fit(tuner: Any) -> tuple[Any, int | None]:
    """``tuner.fit()``, stopped gracefully by the first SIGINT or SIGTERM; (results, that signal or None).

    The first signal asks Ray Tune to stop as its own Ctrl-C handler would (SIGUSR1, which Tune registers
    for that in ``tune.run``; ours replaces its SIGINT handler, ``TUNE_DISABLE_SIGINT_HANDLER``): Tune stops
    its trials and saves its state one last time, and ``fit`` returns. Knowing the signal here, rather than
    guessing it from trial statuses, is what keeps a trial Tune returned without an error from reading as
    finished. A signal that came before (``stop_on_signals``), a second one, or one before Tune has
    registered SIGUSR1 (whose default would kill this process) stops at once: ``Stopped``."""
    check_stop()

    def stop(signum: int, _frame: object) -> None:
        _requested.append(signum)
        if len(_requested) > 1 or not callable(signal.getsignal(signal.SIGUSR1)):
            raise KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGUSR1)

    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, signal.SIG_DFL)  # not an earlier fit's handler
    try:
        results = tuner.fit()
    except KeyboardInterrupt:
        raise Stopped("Ray Tune", None, requested()) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return results, requested()


_requested: list[int] = []  # the SIGINTs and SIGTERMs received under stop_on_signals or graceful_fit


def requested() -> int | None:
    """The first SIGINT or SIGTERM this process was sent (under ``stop_on_signals``), if any."""
    return _requested[0] if _requested else None


def last_signal() -> int:
    """The signal that asks this process to stop: the first one received, else SIGINT (a KeyboardInterrupt)."""
    return requested() or int(signal.SIGINT)


def check_stop() -> None:
    """Raise KeyboardInterrupt if this process was asked to stop. Called between two steps of a phase's loop
    (``ctx.progress``), so a stop lands there: never inside a finaliser (which would swallow it), a
    checkpoint write or an MLflow call."""
    if _requested:
        raise KeyboardInterrupt


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, the first SIGINT or SIGTERM is recorded and acted on at the next ``check_stop``; a
    second one raises KeyboardInterrupt at once (the user insists)."""

    def record(signum: int, _frame: object) -> None:
        _requested.append(signum)
        if len(_requested) > 1:
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, record) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
