"""The pipeline benchmark's verdict (benchmarks/pipeline_pointmaze.py, issue 25 section 4) on hand-made rows:
the start cell never counts, final success (not any-time) is what counts, one verdict per variant, and the
second-half mean. Pure functions only: nothing runs, nothing compiles."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "pipeline_pointmaze.py"
_SPEC = importlib.util.spec_from_file_location("pipeline_pointmaze_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)

GOALS = bench.GOALS  # (0,0) first: the start cell
SETTING = "distance, step size -> 0, 300000 steps, TQC 64x64"


def row(variant, seed, final, *, success=None, late=None, distance=None, setting=SETTING, status="FINISHED"):
    """A row as ``results`` makes it; ``final`` etc. are per-goal lists in the order of GOALS."""
    per_goal = lambda values, default: dict(zip(GOALS, values if values is not None else [default] * 7))
    return {"variant": variant, "setting": setting, "seed": seed, "status": status,
            "final_success": per_goal(final, 0.0), "success": per_goal(success if success is not None else final, 0.0),
            "late_final_success": per_goal(late if late is not None else final, 0.0),
            "final_distance": per_goal(distance, 5.0)}


def only(verdicts, group_prefix):
    [v] = [v for v in verdicts if v.group.startswith(group_prefix)]
    return v


def test_the_start_cell_alone_is_zero_of_six_and_not_met():
    idle = row("encoder", 2, [1, 0, 0, 0, 0, 0, 0])
    [v] = bench.verdict([idle], baseline=None)
    assert v.reached == {2: 0} and not v.met
    assert "NOT MET" in v.lines[0] and "0/6 non-start goals" in v.lines[1]
    assert bench.counted(idle) == 0


def test_five_of_six_non_start_goals_at_final_success_one_is_met():
    ours = row("encoder", 2, [0, 1, 1, 1, 1, 1, 0])  # (0,8) missed, the start cell too: neither matters
    [v] = bench.verdict([ours], baseline=None)
    assert v.reached == {2: 5} and v.met and ": MET" in v.lines[0]
    four = row("encoder", 2, [1, 1, 1, 1, 1, 0, 0])  # the start cell does not make up the fifth
    assert not bench.verdict([four], baseline=None)[0].met


def test_the_threshold_is_final_success_at_least_0_8():
    edge = row("encoder", 2, [0, 0.8, 0.8, 0.8, 0.8, 0.8, 0.7])
    [v] = bench.verdict([edge], baseline=None)
    assert v.reached == {2: 5} and v.met
    assert "(0,8) 0.70" in v.lines[1]  # the missed goal named with its value


def test_any_time_success_does_not_count():
    passing_by = row("encoder", 2, final=[0] * 7, success=[1] * 7)  # reached every goal, stayed at none
    [v] = bench.verdict([passing_by], baseline=None)
    assert v.reached == {2: 0} and not v.met


def test_each_variant_gets_its_own_verdict():
    rows = [row("encoder", 2, [1, 1, 1, 1, 1, 1, 1]),
            row("encoder+thesis", 2, [1, 1, 1, 0, 0, 1, 1], setting="squared, step size -> 1, 300000 steps, TQC 64x64")]
    verdicts = bench.verdict(rows, baseline=None)
    assert [v.met for v in verdicts] == [True, False]
    assert verdicts[0].lines[0].startswith("encoder (distance") and ": MET" in verdicts[0].lines[0]
    assert verdicts[1].lines[0].startswith("encoder+thesis (squared") and ": NOT MET" in verdicts[1].lines[0]


def test_every_seed_must_meet_it_and_a_missing_or_unfinished_seed_fails():
    good, bad = [0, 1, 1, 1, 1, 1, 1], [0, 1, 1, 0, 0, 1, 1]
    assert bench.verdict([row("encoder", 2, good), row("encoder", 3, good)], baseline=None)[0].met
    assert not bench.verdict([row("encoder", 2, good), row("encoder", 3, bad)], baseline=None)[0].met
    missing = bench.verdict([row("encoder", 2, good)], seeds=[2, 3], baseline=None)[0]
    assert not missing.met and "seed 3: no run" in missing.lines[-1]
    killed = bench.verdict([row("encoder", 2, good, status="KILLED")], baseline=None)[0]
    assert not killed.met and "KILLED, not counted" in killed.lines[1]


def test_above_the_state_reward_on_the_goals_behind_the_block():
    ours = [0, 1, 1, 1, 1, 1, 1]
    state = row("state", 2, [1, 0, 0, 0, 0, 0, 0])
    verdicts = bench.verdict([row("encoder", 2, ours), state])
    assert only(verdicts, "encoder").met and "above the state reward on (4,8) and (0,8): yes" in verdicts[0].lines[1]
    assert not only(verdicts, "state").met  # the state reward is judged on its own goals, not against itself
    # as high a final success on (4,8) and (0,8) and no closer: not above it
    tie = bench.verdict([row("encoder", 2, ours), row("state", 2, ours)])
    assert not only(tie, "encoder").met and only(tie, "state").met
    closer = row("encoder", 2, ours, distance=[0.2] * 7)
    assert only(bench.verdict([closer, row("state", 2, ours, distance=[0.3] * 7)]), "encoder").met
    alone = only(bench.verdict([row("encoder", 2, ours)]), "encoder")  # nothing to compare with
    assert not alone.met and "no finished state run" in alone.lines[1]


def test_second_half_mean_by_hand():
    # evaluations every 60k of 300k: only those at steps > 150k count; a step logged twice (a resume) once, its last
    history = [(0, 0.0), (60_000, 0.1), (120_000, 0.3), (150_000, 0.9), (180_000, 0.5), (240_000, 0.2),
               (240_000, 0.6), (300_000, 1.0)]
    assert bench.late_mean(history, 300_000) == pytest.approx((0.5 + 0.6 + 1.0) / 3)
    assert bench.late_mean([(0, 1.0), (100, 1.0)], 300_000) is None
    assert bench.reaches((0.6 + 0.8 + 1.0) / 3)  # 0.7999...: a float's rounding is no miss


def test_table_marks_the_start_cell_and_the_tuning_seeds():
    rows = [row("encoder", 0, [1, 1, 1, 1, 1, 0.7, 1], late=[1, 1, 0.9, 1, 0.8, 0.6, 0.9],
                success=[1] * 7, distance=[0.1, 0.2, 0.3, 0.2, 0.4, 1.5, 0.3]),
            row("state", 2, [1, 0, 0, 0, 0, 0, 0], distance=[0.1, 4, 8, 8, 9, 6.4, 6.5])]
    text = bench.table(rows)
    assert "(0,0) start" in text and "* a seed that chose the defaults" in text
    assert "5/6 at >= 0.8, mean 0.95" in text  # final success of encoder, seed 0
    assert "0/6 at >= 0.8, mean 0.00" in text  # the state reward's start cell is not counted
    assert "5/6 at >= 0.8, mean 0.87" in text  # its second-half means: 1, .9, 1, .8, .6, .9
    assert bench.tuning_warning([0, 2]).startswith("WARNING: seed 0 chose") and bench.tuning_warning([2, 3]) is None


def test_seeds_option():
    assert bench.parse_seeds("2,3") == [2, 3] and bench.parse_seeds("2-6") == [2, 3, 4, 5, 6]
    assert bench.HELD_OUT == [2, 3] and not set(bench.HELD_OUT) & set(bench.TUNING_SEEDS)


def test_a_state_weight_other_than_1_is_a_sweep_and_a_setting_of_its_own():
    import argparse

    args = argparse.Namespace(state_weight=0.3, on=None, no_thesis=False, distance="distance", lr_final=0.0,
                              extra=["state_weight"])
    assert bench.extra_name(args, "state_weight") == "state_weight-w0.3" and bench.extra_name(args, "hindsight") == "hindsight"
    assert bench.variant_of("state_weight-w0.3") == "state_weight" == bench.variant_of("state_weight")
    assert bench.setting_of({"goal.distance": "distance", "tqc.lr_final": "0.0", "train.total_steps": "300000",
                             "tqc.hidden": "[64, 64]", "goal.state_weight": "0.3"}).endswith(", state weight 0.3")
    assert "state weight" not in bench.setting_of({"goal.state_weight": "0.0"})
    assert bench.extras_of(args) == ["thesis", "state_weight"]  # the thesis' row beside a new main sweep
    on = argparse.Namespace(**{**vars(args), "on": "bench-pipeline-20261224-034419"})
    assert bench.extras_of(on) == ["state_weight"]  # its main sweep ran the thesis' row already
