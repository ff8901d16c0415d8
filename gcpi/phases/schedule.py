"""Periodic work on fixed grids of steps (reports, evaluations, checkpoints, plots), shared by every loop.

An event with period ``every`` is due at the multiples of ``every``: ``due(name, step)`` is True once
when ``step`` reaches or passes the next multiple. The grid is a function of the step alone, so a run
resumed at step ``s`` (``Schedule(start=s, ...)``) keeps the grid of the run it continues, and a
schedule needs no checkpoint of its own. A loop whose step grows by more than one (N envs, K updates
per dispatch) passes several grid points at once: the event is due once, and the next is the first
multiple after the step.
"""

from __future__ import annotations


def next_multiple(step: int, every: int) -> int:
    """The first multiple of ``every`` after ``step``."""
    return (step // every + 1) * every


class Schedule:
    """Named periodic events: ``Schedule(start=0, report=1000, checkpoint=0)``; a period of 0 is never."""

    def __init__(self, start: int = 0, **every: int) -> None:
        for name, period in every.items():
            if period < 0:
                raise ValueError(f"the period of {name!r} must be >= 0, got {period}")
        self.every = dict(every)
        self._next = {name: next_multiple(start, period) if period else None for name, period in every.items()}

    def due(self, name: str, step: int) -> bool:
        """Whether ``name`` is due at ``step``; if so, it moves on to the first grid point after ``step``."""
        upcoming = self._next[name]
        if upcoming is None or step < upcoming:
            return False
        self._next[name] = next_multiple(step, self.every[name])
        return True

    def upcoming(self, name: str) -> int | None:
        """The next step at which ``name`` is due (None: never)."""
        return self._next[name]
