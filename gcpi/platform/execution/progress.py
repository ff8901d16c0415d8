"""What a sweep prints while it runs: one line per trial event and a short view of the running trials.

Tune's own table (every 20 s, a column per metric any trial reports, most of them empty) made the demo's
log ~2,600 lines. :class:`SweepProgress` prints instead one line when a trial starts, finishes, fails or
is retried, and every ``every_s`` seconds one line per running trial (its steps, speed, time left and the
headline metrics it has) and a count of the trials by state. The full view, every trial's every column
at every report, goes to ``<workdir>/logs/<sweep>.log``; its path is the first line printed.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from ray.tune import ProgressReporter

Cell = Callable[[float | None], str]
"""A metric's value as its table cell (``"-"`` for None)."""

EVENTS = {"RUNNING": "started", "TERMINATED": "finished", "ERROR": "failed", "PAUSED": "paused"}
"""A trial's new Tune status, as the line that announces it says."""


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


def number_cell(spec: str) -> Cell:
    """A cell formatting a value with ``spec`` (``".0f"``), ``"-"`` for None."""
    return lambda value: "-" if value is None else format(value, spec)


def duration_cell(value: float | None) -> str:
    """Seconds as ``h:mm:ss``, ``"-"`` for None."""
    return "-" if value is None else _clock(value)


def _number(value: Any) -> float | None:
    """A reported value as a finite float, else None (a string, a NaN, a missing key)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


class SweepProgress(ProgressReporter):
    """Trial events as lines, the running trials every ``every_s`` seconds, the full view into ``log_path``.

    ``columns``: ``(metric, title, cell)`` of the metrics worth showing, in order; a trial's line holds
    those it has reported. ``clock`` is injectable for tests.
    """

    def __init__(self, columns: Sequence[tuple[str, str, Cell]], log_path: Path, every_s: float = 60.0,
                 out: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.columns = list(columns)
        self.log_path = log_path
        self.every_s = every_s
        self.out = out
        self.clock = clock
        self.start = clock()
        self.last_view = -math.inf
        self.seen: dict[str, tuple[str, int]] = {}  # trial id -> (status, failures) last announced
        self.announced_log = False

    def setup(self, start_time: float | None = None, total_samples: int | None = None, metric: str | None = None,
              mode: str | None = None, **kwargs: Any) -> None:
        self.start = self.clock()

    def should_report(self, trials: list[Any], done: bool = False) -> bool:
        return done or self._changed(trials) or self.clock() - self.last_view >= self.every_s

    def report(self, trials: list[Any], done: bool, *sys_info: str) -> None:
        now = self.clock()
        lines = [] if self.announced_log else [f"progress: the full trial table is in {self.log_path}"]
        self.announced_log = True
        lines += self._events(trials, now)
        if done or now - self.last_view >= self.every_s:
            lines += [self._trial_line(t, now, "running") for t in trials if t.status == "RUNNING"]
            lines.append(f"[{_clock(now - self.start)}] {self._counts(trials)}")
            self.last_view = now
        self._write_log(trials, now)
        if lines:
            print("\n".join(lines), file=self.out or sys.stdout, flush=True)

    # -- what changed ------------------------------------------------------------------------------

    def _changed(self, trials: list[Any]) -> bool:
        return any(self.seen.get(t.trial_id, ("PENDING", 0)) != (t.status, t.num_failures) for t in trials)

    def _events(self, trials: list[Any], now: float) -> list[str]:
        lines = []
        for trial in trials:
            before_status, before_failures = self.seen.get(trial.trial_id, ("PENDING", 0))
            if trial.num_failures > before_failures and trial.status != "ERROR":
                lines.append(self._trial_line(trial, now, f"retried ({trial.num_failures} failure"
                                              f"{'s' if trial.num_failures > 1 else ''})"))
            if trial.status != before_status and trial.status in EVENTS:
                lines.append(self._trial_line(trial, now, EVENTS[trial.status]))
            self.seen[trial.trial_id] = (trial.status, trial.num_failures)
        return lines

    # -- the lines ---------------------------------------------------------------------------------

    def _trial_line(self, trial: Any, now: float, event: str) -> str:
        result = trial.last_result or {}
        values = [f"{title} {cell(value)}" for metric, title, cell in self.columns
                  if (value := _number(result.get(metric))) is not None]
        return f"[{_clock(now - self.start)}] {event:<9} {trial}" + (f"  {'  '.join(values)}" if values else "")

    @staticmethod
    def _counts(trials: list[Any]) -> str:
        counts: dict[str, int] = {}
        for trial in trials:
            counts[trial.status] = counts.get(trial.status, 0) + 1
        named = {"TERMINATED": "finished", "RUNNING": "running", "PENDING": "pending", "ERROR": "failed",
                 "PAUSED": "paused"}
        parts = [f"{counts[s]} {named[s]}" for s in named if counts.get(s)]
        return f"{len(trials)} trials: " + ", ".join(parts) if trials else "no trials yet"

    def _write_log(self, trials: list[Any], now: float) -> None:
        """Every trial, every column, at every report: the view the terminal only samples."""
        lines = [f"== {time.strftime('%Y-%m-%d %H:%M:%S')} ({_clock(now - self.start)} in) {self._counts(trials)}"]
        for trial in trials:
            result = trial.last_result or {}
            cells = [f"{title}={cell(_number(result.get(metric)))}" for metric, title, cell in self.columns]
            lines.append(f"{trial}  {trial.status}  failures={trial.num_failures}  " + "  ".join(cells))
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "a", encoding="utf-8") as log:
            log.write("\n".join(lines) + "\n")
