"""The Schedule: events on fixed grids of steps, due once per grid point passed, the same after a resume."""

import pytest

from gcpi.phases.schedule import Schedule, next_multiple


def due_steps(schedule, name, steps):
    return [s for s in steps if schedule.due(name, s)]


def test_events_fire_on_their_grid_and_never_at_period_zero():
    schedule = Schedule(report=100, checkpoint=250, plot=0)
    steps = range(1, 601)
    fired = {name: [] for name in schedule.every}
    for step in steps:
        for name, steps_fired in fired.items():
            if schedule.due(name, step):
                steps_fired.append(step)
    assert fired == {"report": [100, 200, 300, 400, 500, 600], "checkpoint": [250, 500], "plot": []}
    assert schedule.upcoming("report") == 700 and schedule.upcoming("plot") is None


def test_a_step_that_passes_several_grid_points_fires_once_and_moves_past_them():
    schedule = Schedule(report=10)
    assert due_steps(schedule, "report", [3, 9, 27, 28, 30, 31, 44]) == [27, 30, 44]
    assert schedule.upcoming("report") == 50


@pytest.mark.parametrize("stride", [1, 3, 4])  # envs per iteration
def test_a_resumed_schedule_keeps_the_grid_of_the_first_run(stride):
    steps = list(range(stride, 1201, stride))
    whole = due_steps(Schedule(report=100, checkpoint=400), "report", steps)
    cut = 400 - 400 % stride
    first = due_steps(Schedule(report=100), "report", [s for s in steps if s <= cut])
    resumed = due_steps(Schedule(start=cut, report=100), "report", [s for s in steps if s > cut])
    assert first + resumed == whole


def test_bad_periods_and_next_multiple():
    with pytest.raises(ValueError, match="'report' must be >= 0"):
        Schedule(report=-1)
    assert [next_multiple(s, 100) for s in (0, 99, 100, 101)] == [100, 100, 200, 200]
