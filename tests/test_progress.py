"""What a sweep prints while it runs (gcpi/platform/execution/progress.py): a line per trial event, the running trials
every ``every_s`` seconds with only the metrics they have, and every column of every trial in the workdir's
log. Fake trials and a fake clock: nothing runs."""

import io
from types import SimpleNamespace

from gcpi.platform.execution.progress import SweepProgress, duration_cell, number_cell

COLUMNS = [("env_step", "steps", number_cell(".0f")), ("steps_per_s", "steps/s", number_cell(".0f")),
           ("eval/success", "success", number_cell(".2f")), ("eta_s", "eta", duration_cell)]


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


class Trial(SimpleNamespace):
    def __str__(self):
        return self.trial_id


def make(name, status="PENDING", failures=0, **result):
    return Trial(trial_id=name, status=status, num_failures=failures, last_result=result)


def reporter(tmp_path, every_s=60.0):
    clock, out = Clock(), io.StringIO()
    progress = SweepProgress(COLUMNS, tmp_path / "logs" / "demo.log", every_s=every_s, out=out, clock=clock)
    progress.setup()
    return progress, clock, out


def test_events_are_one_line_each_and_a_quiet_minute_prints_nothing(tmp_path):
    progress, clock, out = reporter(tmp_path)
    trials = [make("demo-000-explore-s0"), make("demo-001-explore-s1")]
    assert progress.should_report(trials)  # the first view
    progress.report(trials, False)
    first = out.getvalue().splitlines()
    assert first[0] == f"progress: the full trial table is in {tmp_path / 'logs' / 'demo.log'}"
    assert first[-1] == "[0:00:00] 2 trials: 2 pending"

    trials[0].status = "RUNNING"
    clock.now += 5
    assert progress.should_report(trials)  # a trial started: at once, not at the next minute
    progress.report(trials, False)
    assert out.getvalue().splitlines()[len(first):] == ["[0:00:05] started   demo-000-explore-s0"]

    clock.now += 30
    trials[0].last_result = {"env_step": 5000, "steps_per_s": 312.4}
    assert not progress.should_report(trials)  # nothing changed, the minute is not up


def test_the_running_view_shows_only_the_metrics_a_trial_has(tmp_path):
    progress, clock, out = reporter(tmp_path)
    trials = [make("demo-002-goal-s0", "RUNNING", env_step=45000, steps_per_s=312.4, eta_s=336.0),
              make("demo-000-explore-s0", "TERMINATED", env_step=20000, **{"eval/success": float("nan")})]
    progress.report(trials, False)
    lines = out.getvalue().splitlines()
    assert "[0:00:00] started   demo-002-goal-s0  steps 45000  steps/s 312  eta 0:05:36" in lines
    # a NaN is no value: the finished line leaves it out rather than print "nan"
    assert "[0:00:00] finished  demo-000-explore-s0  steps 20000" in lines
    assert "[0:00:00] running   demo-002-goal-s0  steps 45000  steps/s 312  eta 0:05:36" in lines
    assert lines[-1] == "[0:00:00] 2 trials: 1 finished, 1 running"
    clock.now += 60
    assert progress.should_report(trials)  # the minute is up: the running view again


def test_a_retried_trial_and_a_failed_one_are_said(tmp_path):
    progress, clock, out = reporter(tmp_path)
    trials = [make("a", "RUNNING"), make("b", "RUNNING")]
    progress.report(trials, False)
    before = len(out.getvalue().splitlines())
    trials[0].num_failures = 1  # Tune restarted it from its checkpoint: still RUNNING
    trials[1].status, trials[1].num_failures = "ERROR", 2
    clock.now += 1
    assert progress.should_report(trials)
    progress.report(trials, False)
    new = out.getvalue().splitlines()[before:]
    assert new == ["[0:00:01] retried (1 failure) a", "[0:00:01] failed    b"]


def test_the_log_holds_every_trial_and_column_at_every_report(tmp_path):
    progress, clock, _ = reporter(tmp_path)
    trials = [make("a", "RUNNING", env_step=10), make("b")]
    progress.report(trials, False)
    clock.now += 1
    trials[0].last_result = {"env_step": 20}
    progress.report(trials, False)
    log = (tmp_path / "logs" / "demo.log").read_text().splitlines()
    assert [line for line in log if line.startswith("a ")] == [
        "a  RUNNING  failures=0  steps=10  steps/s=-  success=-  eta=-",
        "a  RUNNING  failures=0  steps=20  steps/s=-  success=-  eta=-"]
    assert sum(line.startswith("b ") for line in log) == 2
    assert progress.should_report(trials, done=True)
