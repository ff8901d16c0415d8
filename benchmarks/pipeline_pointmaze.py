"""The whole GC-pi pipeline on PointMaze U-maze against the simple-reward baselines (issues 15 and 25).

What runs. One chained pipeline sweep (``gcpi sweep``, local Ray, its own workdir under ``--out``), the
demo's (``sweeps/demo.yaml``) sized by the options: explore (RND, ``--explore-steps``) -> represent (the
temporal distance with random negatives) -> goal, for the ``--seeds`` seeds, each seed's chain in order.
The goal stage is searched over the reward: the encoder of the chain's represent run (GC-pi), the full
state and x, y, each trained on *dataset goals* (never the evaluation goals) with the same budget
(``--goal-steps``), the same networks, the same reward rule (``--distance``), the same step-size schedule
(``--lr-final``) and the same seeds. So the three rewards of a seed share one exploration dataset, and
GC-pi's also its encoder. A second sweep then trains GC-pi once more on each seed's dataset and encoder
with the thesis' own setting (eq. 2.11's square at a constant step size: ``--distance squared
--lr-final 1``, row ``encoder+thesis``), on the same seeds and budget, so the tuned setting always stands
beside the thesis' (left out when the options are the thesis' already). ``--extra trajectory hindsight
distance state_weight`` adds further GC-pi variants the same way (a sweep each, inputs ``{sweep: ..., select:
same-seed}``): the thesis' trajectory subgoals (5.3.3, every 50th state), hindsight goals (0.5), the
reward -||f(s') - f(g)|| (for a ``--distance squared`` run), the full state beside the encoder
(``goal.state_weight`` W of ``--state-weight``, 1 by default: the reward space ``[f(s), W s]``).
``--on NAME`` trains only the ``--extra`` variants on an earlier main sweep's datasets and encoders;
``--rewards`` narrows the main sweep's rewards and ``--no-thesis`` leaves out the thesis' row, both for
tuning runs on seeds 0-1 (``--seeds 0,1 --rewards encoder --no-thesis --extra state_weight`` chose against
``state_weight`` 1: ``docs/experiments.md``).

Which seeds chose what. The defaults -- the reward rule -||f(s') - f(g)|| (``--distance distance``) and
every step size decayed linearly to 0 over the run (``--lr-final 0``) -- were chosen on seeds 0 and 1,
on the same seven goals this benchmark reports (the settings measured below). Numbers on seeds 0 and 1
are therefore not held out: the default ``--seeds`` is ``2,3`` (held out), and a run that includes seed
0 or 1 says so in a warning above its table and under its verdict. The held-out set is seeds 2-6; one
invocation of 2 seeds fits the hour (below), so run them per invocation into one ``--out`` and assemble
the table from the ledger::

    nice -n 5 python benchmarks/pipeline_pointmaze.py --out /tmp/bench-pipeline --seeds 2,3
    nice -n 5 python benchmarks/pipeline_pointmaze.py --out /tmp/bench-pipeline --seeds 4,5
    nice -n 5 python benchmarks/pipeline_pointmaze.py --out /tmp/bench-pipeline --seeds 6
    python benchmarks/pipeline_pointmaze.py --out /tmp/bench-pipeline --assemble --seeds 2-6   # runs nothing

``--assemble [NAME ...]`` reads the goal trials of the benchmark's earlier sweeps in ``<out>/runs`` (every
``bench-pipeline-<time>`` sweep and its ``-<extra>`` sweeps, or only those NAMEs) and prints the same
table and verdicts; a row is one variant x setting x seed, the latest finished run where several are.

What is printed. Per row group (a reward or GC-pi variant at one setting: reward rule, step size, goal
steps, networks) and seed, the 7 U-maze goals (10 episodes each), the start cell (0, 0) shown but marked
``start`` and never counted (an idle policy stays there): the final evaluation's ``final_success`` (x, y
within 0.5 at the episode's last step), the mean ``final_success`` over the evaluations of the second
half of training (steps > total / 2: one evaluation swings by +-0.3 from the next at a constant step
size), the final evaluation's any-time success (within 0.5 at any step from the first action on; shown,
never counted) and the final x, y distance; the last column counts the non-start goals at >= 0.8, or
averages them. Then one verdict per row group, MET or NOT MET, each on its own (no variant's success
stands for another's): final success >= 0.8 on at least 5 of the 6 non-start goals in every seed -- issue
15's ">= 6 of the 7 goals" with the start cell, which every policy got for free, taken out -- and, for a
reward other than the state's, above the state reward of the same seed on (4, 8) and (0, 8) (a higher
final success there, or as high and a smaller final distance). Only finished runs count; a seed without
one fails the group. :func:`verdict` is the rule, a pure function of the rows. Then the wall time.
Everything goes to ``<out>/results.json`` as well.

Time. ``--seeds 2,3`` with the defaults, 300k goal steps, 2 cores, nothing else running: the main sweep
took 44.1 minutes on seeds 0, 1 (explore + represent ~2 min, then the six goal runs two at a time, ~14
min a pair), and the thesis row adds one more pair, ~14 min: about 58 minutes, against the hour (an
estimate from those timings; the one measured run, seeds 2 and 3, took 91 min, my test runs sharing the
cores for a third of it: the goal trials ran at 120 steps/s then, ~350 alone). All five held-out seeds at once would take about 2.5
hours, hence the per-invocation runs above. A quick look::

    python benchmarks/pipeline_pointmaze.py --goal-steps 20000 --explore-steps 10000

Networks: ``--hidden`` for every TQC (64 by default, 2 layers; the thesis' 256 costs ~3x per update on
this CPU), the encoder 64x64.

What was measured (2026-12-16/17, 2 cores), all on seeds 0 and 1 -- the seeds that chose the defaults --
and under the old rule (any-time success, the start cell counted among 7 goals, so "6/7" there is 5 of
the 6 non-start goals). The defaults, 300k goal steps: 44.1 minutes in all. Per goal (0,0) (4,0) (8,0)
(8,4) (8,8) (4,8) (0,8), any-time success >= 0.8: GC-pi seed 0 1 1 1 0 1 1 1 ((8, 4) missed at 0.67),
seed 1 1 1 1 1 1 1 1: 5/6 and 6/6 non-start goals, headline 0.83 / 1.00, second-half mean 0.89 / 1.00,
mean final distance 0.50 / 0.37; state reward 0.00 / 0.00 (never past (0, 0); 6.4-6.5 units off (4, 8)
and (0, 8)); x,y reward 0.83 / 0.83 (5/6 in both seeds: every goal but (0, 8), 1.35 / 6.50 off it).
GC-pi is the only reward that reached (0, 8), behind the U's block.

The settings it was chosen against, 300k goal steps, the same seeds 0 and 1 (run as goal sweeps on one
benchmark's datasets and encoders, which the defaults reproduce bit for bit), any-time headline success:
the square at a constant step size (the thesis') GC-pi 0.67 / 0.67 (4/6 non-start goals in both seeds;
6/6 and 5/6 at the 240k evaluation; second-half mean 0.64 / 0.67), state 0.00 / 0.00, x,y 0.50 / 0.83
(never reaching (0, 8): 6.6 units off, stuck at the block); ``distance`` at a constant step size 0.67 /
0.83 (4/6 and 5/6; second half 0.78 / 0.83; mean final distance 0.30 / 0.26 against 0.48 / 0.53 with
the square: the square's gradient vanishes at the goal, a likely reason, not measured); the square
decayed to 0: 0.33 / 0.33 (2/6 both; second half 0.47 / 0.53: it learns slower, and the decay stops it
first). At 150k with the square: GC-pi 0.83 / 0.50, with trajectory subgoals 0.33 / 0.17, with hindsight
goals 0.50 / 0.17. At 300k with the defaults (2026-12-24, ``--extra``), final success on the 6 non-start
goals: GC-pi 4/6 and 5/6, with hindsight goals 0.5 6/6 and 6/6 ((0, 8) held, 0.18 and 0.30 units off),
with trajectory subgoals 2/6 and 4/6, with the state beside the encoder (w = 1) 4/6 and 5/6
(``docs/experiments.md``).

Held out, the defaults, seeds 2, 3 and 4 (2026-12-23; 91 min for 2 and 3 with other work on the machine,
58.6 min for 4), final success on the 6 non-start goals: GC-pi 2/6, 3/6, 4/6 (any-time 5/6 in each, (0, 8)
included; mean final distance 0.79 / 0.70 / 0.36: it reaches the goals and does not stay), the thesis'
setting 1/6, 2/6, 3/6 (seed 4 the only run to hold (0, 8)), state 0/6 in each, x,y 5/6 in each (never
(0, 8)). Every verdict NOT MET.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import yaml

GOALS = ["0_0", "4_0", "8_0", "8_4", "8_8", "4_8", "0_8"]
START = "0_0"
"""The start cell's goal: shown, never counted (a policy that does nothing stays within 0.5 of it)."""
COUNTED = [g for g in GOALS if g != START]
THRESHOLD = 0.8
NEED = 5
"""Non-start goals at ``THRESHOLD`` final success a seed needs: issue 15's 6 of 7 less the start cell."""
ABOVE = ("4_8", "0_8")
"""The goals on which a reward must beat the state reward (behind the U's block)."""
BASELINE = "state"
REWARDS = ["encoder", "state", "xy"]
VARIANTS = ["encoder", "encoder+thesis", "encoder+trajectory", "encoder+hindsight", "encoder+distance",
            "encoder+state_weight", "state", "xy"]
HELD_OUT = [2, 3]
"""The default seeds: held out (of the held-out 2-6, what fits the hour)."""
TUNING_SEEDS = (0, 1)
"""The seeds that chose the defaults (the ``distance`` rule, the step size decayed to 0)."""
NAME = re.compile(r"^(bench-pipeline-\d{8}-\d{6})(?:-(.+))?$")
"""A sweep of this benchmark: the main one, ``bench-pipeline-<time>``, or one of its ``<main>-<extra>``."""

DEMO = Path(__file__).resolve().parents[1] / "sweeps" / "demo.yaml"
THESIS = {"distance": "squared", "lr_final": 1.0}
"""The thesis' own setting: eq. 2.11's square at a constant step size."""
EXTRAS = {  # the further sweeps' GC-pi variants: the goal section's changes, the subgoals section, tqc's changes
    "thesis": ({"distance": THESIS["distance"]}, {}, {"lr_final": THESIS["lr_final"]}),
    "trajectory": ({}, {"method": "trajectory", "every": 50}, {}),
    "hindsight": ({"hindsight": 0.5}, {}, {}),
    "distance": ({"distance": "distance"}, {}, {}),
    "state_weight": ({"state_weight": 1.0}, {}, {}),  # w: --state-weight
}
OPTIONAL = sorted(set(EXTRAS) - {"thesis"})  # --extra's choices; the thesis row always runs


# -- the sweeps ------------------------------------------------------------------------------------


def pipeline(args: argparse.Namespace, name: str) -> dict:
    """The demo's sweep (``sweeps/demo.yaml``: explore -> represent -> goal) with the goal stage searched over
    the reward and sized by ``args``; a chain per seed of ``args.seeds``."""
    sweep = yaml.safe_load(DEMO.read_text())
    stages = sweep["stages"]
    explore = stages["explore"]["experiment"]
    explore["train"] |= {"total_steps": args.explore_steps, "buffer_size": args.explore_steps}
    explore["env"]["max_episode_steps"] = args.episode_steps
    represent = stages["represent"]["experiment"]
    represent["represent"]["epochs"] = args.represent_epochs
    represent["temporal_distance"]["n_states"] = args.episode_steps
    goal = stages["goal"]["experiment"]
    goal["env"]["max_episode_steps"] = args.episode_steps
    goal["tqc"]["hidden"] = [args.hidden] * 2
    goal["train"] |= {"total_steps": args.goal_steps, "buffer_size": args.goal_steps, "utd": args.utd,
                      "checkpoint_every": 50_000}
    goal["evaluation"]["every"] = max(args.goal_steps // 5, 1)
    goal["goal"].pop("reward")
    goal["goal"]["distance"] = args.distance
    goal["tqc"]["lr_final"] = args.lr_final
    stages["goal"]["search"] = {"goal.reward": {"grid": list(args.rewards)}}
    return {**sweep, "name": name, "seeds": list(args.seeds)}


def variant(args: argparse.Namespace, name: str, upstream: str, extra: str) -> dict:
    """A further sweep: GC-pi with one of :data:`EXTRAS` (the thesis' setting, trajectory subgoals, hindsight
    goals, ...), each seed on its own dataset and encoder from the sweep ``upstream``."""
    goal = pipeline(args, upstream)["stages"]["goal"]
    source = {"sweep": upstream, "select": "same-seed"}
    changes, subgoals, tqc = EXTRAS[extra]
    if extra == "state_weight":
        changes = {"state_weight": args.state_weight}
    experiment = {**goal["experiment"],
                  "goal": {"goals": "dataset", "reward": "encoder", "distance": args.distance, **changes},
                  "tqc": {**goal["experiment"]["tqc"], **tqc},
                  "subgoals": subgoals or {"method": "none"}}
    return {"name": name, "seeds": list(args.seeds), "pipeline": ["goal"], "max_failures": 1,
            "stages": {"goal": {"resources": {"cpu": 1}, "experiment": experiment,
                                "inputs": {"goal.encoder": source, "data.dataset": source}}}}


def extras_of(args: argparse.Namespace) -> list[str]:
    """The further sweeps: the thesis' setting (unless the main sweep is it already, or ``--on`` names a main
    sweep that ran it), then ``--extra``."""
    thesis = args.distance == THESIS["distance"] and args.lr_final == THESIS["lr_final"]
    return ([] if thesis or args.on or args.no_thesis else ["thesis"]) + [x for x in args.extra if x != "thesis"]


def extra_name(args: argparse.Namespace, extra: str) -> str:
    """The ``<extra>`` of a further sweep's name: the extra, and for ``state_weight`` at a w other than 1 its
    w (``state_weight-w3``), so each w is a sweep of its own."""
    if extra == "state_weight" and args.state_weight != 1.0:
        return f"{extra}-w{args.state_weight:g}"
    return extra


def variant_of(extra: str) -> str:
    """The variant a further sweep's ``<extra>`` trained: ``state_weight-w3`` is ``state_weight`` at w 3."""
    return extra.split("-w")[0]


def parse_seeds(text: str) -> list[int]:
    """``"2,3"``, ``"2-6"``, ``"0,2-4"`` -> the seeds, in order, each once."""
    seeds: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        low, _, high = part.partition("-")
        try:
            span = range(int(low), int(high or low) + 1)
        except ValueError:
            raise argparse.ArgumentTypeError(f"seeds are integers and ranges such as 2,3 or 2-6, not {text!r}") from None
        if not span:
            raise argparse.ArgumentTypeError(f"an empty range of seeds: {part!r}")
        seeds += [s for s in span if s not in seeds]
    if not seeds:
        raise argparse.ArgumentTypeError("no seeds given")
    return seeds


def tuning_warning(seeds: Iterable[int]) -> str | None:
    """A warning where ``seeds`` include those that chose the defaults, else None."""
    tuned = sorted(set(seeds) & set(TUNING_SEEDS))
    if not tuned:
        return None
    return (f"WARNING: seed{'s' if len(tuned) > 1 else ''} {', '.join(map(str, tuned))} chose this benchmark's "
            f"defaults (the `distance` reward rule, the step size decayed to 0), on these same goals: their "
            f"numbers are not held out. Held-out seeds: 2-6.")


def run_sweeps(sweeps: Iterable[tuple[str, dict]], out: Path) -> float:
    """Write each ``(name, sweep)`` to ``<out>/<name>.yaml`` and run it with ``gcpi sweep`` into ``<out>/runs``, in
    order (a failed sweep does not stop the next: its trials read FAILED in the ledger); the wall seconds."""
    gcpi = Path(sys.executable).with_name("gcpi")
    started = time.perf_counter()
    for name, sweep in sweeps:
        path = out / f"{name}.yaml"
        path.write_text(yaml.safe_dump(sweep, sort_keys=False))
        subprocess.run([str(gcpi), "sweep", str(path), "--workdir", str(out / "runs")], check=False)
    return time.perf_counter() - started


# -- the rows, from the ledger ---------------------------------------------------------------------


def late_mean(history: Iterable[tuple[int, float]], total_steps: int) -> float | None:
    """The mean of an evaluation metric over the second half of training: the values logged at steps >
    ``total_steps / 2`` (``history``: ``(step, value)`` in logging order; a step logged twice, as after a
    resume, counts once, its last value). None where there is none."""
    by_step = dict(history)
    late = [value for step, value in by_step.items() if step > total_steps / 2]
    return sum(late) / len(late) if late else None


def setting_of(params: dict[str, str]) -> str:
    """A goal run's setting, as the row groups show it."""
    lr = params.get("tqc.lr_final", "?")
    lr = f"{float(lr):g}" if lr != "?" else lr
    hidden = params.get("tqc.hidden", "?").strip("[]").replace(", ", "x")
    weight = float(params.get("goal.state_weight", 0) or 0)
    return (f"{params.get('goal.distance', '?')}, step size -> {lr}, {params.get('train.total_steps', '?')} "
            f"steps, TQC {hidden}" + (f", state weight {weight:g}" if weight > 0 else ""))


def late_of(client, run_id: str, goal: str, total_steps: int) -> float | None:
    """:func:`late_mean` of a goal run's ``eval/goal_<goal>/final_success``, from the ledger."""
    history = sorted(client.get_metric_history(run_id, f"eval/goal_{goal}/final_success"), key=lambda h: h.timestamp)
    return late_mean(((h.step, h.value) for h in history), total_steps)


def trials_of(workdir: Path, phase: str, names: Sequence[str] | None = None,
              pattern: re.Pattern = NAME) -> tuple[object, dict[str, str], list]:
    """The MLflow client of ``workdir``'s ledger, the benchmark's sweeps (experiment id -> its ``<extra>``, ""
    for a main sweep; of the main sweeps ``names``, None: every one ``pattern`` matches) and their trials
    of ``phase``."""
    import mlflow  # here: the verdict's tests import this module without the ledger's cost

    client = mlflow.MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}")
    extra_of = {}
    for experiment in client.search_experiments(max_results=50_000):
        match = pattern.match(experiment.name)
        if match and (names is None or match[1] in names):
            extra_of[experiment.experiment_id] = match[2] or ""
    runs = client.search_runs(list(extra_of), f"tags.`gcpi.phase` = '{phase}' and tags.`gcpi.kind` = 'trial'",
                              max_results=50_000) if extra_of else []
    return client, extra_of, runs


def results(workdir: Path, names: Sequence[str] | None = None, pattern: re.Pattern = NAME) -> tuple[list[dict], int]:
    """The goal trials of the benchmark's sweeps in ``workdir``'s ledger: of the main sweeps ``names`` (None:
    every sweep ``pattern`` matches, by default ``bench-pipeline-<time>``) and their ``<main>-<extra>`` sweeps.
    One row per variant x setting x seed (the latest run, a finished one before any other), and how many runs
    that left out."""
    client, extra_of, runs = trials_of(workdir, "goal", names, pattern)
    best: dict[tuple, tuple] = {}
    for run in runs:
        m, params = run.data.metrics, run.data.params
        extra = variant_of(extra_of[run.info.experiment_id])
        total = int(params.get("train.total_steps", 0))
        row = {"variant": params.get("goal.reward", "?") + (f"+{extra}" if extra else ""),
               "setting": setting_of(params), "seed": int(run.data.tags.get("gcpi.seed", -1)),
               "status": run.info.status, "run_id": run.info.run_id,
               "final_success": {g: m.get(f"eval/goal_{g}/final_success") for g in GOALS},
               "late_final_success": {g: late_of(client, run.info.run_id, g, total) for g in GOALS},
               "success": {g: m.get(f"eval/goal_{g}/success") for g in GOALS},
               "final_distance": {g: m.get(f"eval/goal_{g}/final_distance") for g in GOALS}}
        key = (row["variant"], row["setting"], row["seed"])
        rank = (row["status"] == "FINISHED", run.info.start_time or 0)
        if key not in best or rank > best[key][0]:
            best[key] = (rank, row)
    rows = [row for _, row in best.values()]
    return sort_rows(rows), len(runs) - len(rows)


def sort_rows(rows: Iterable[dict]) -> list[dict]:
    order = lambda r: (VARIANTS.index(r["variant"]) if r["variant"] in VARIANTS else len(VARIANTS),
                       r["variant"], r.get("setting", ""), r["seed"])
    return sorted(rows, key=order)


# -- the verdict (pure: plain per-goal numbers in, lines out) ----------------------------------------


def group_of(row: dict) -> str:
    """A row's group: its variant at its setting."""
    return f"{row['variant']} ({row['setting']})" if row.get("setting") else row["variant"]


def reaches(value: float | None, threshold: float = THRESHOLD) -> bool:
    """``value`` >= ``threshold``, up to float rounding (a mean of 0.6, 0.8, 1.0 is 0.7999...); None: no."""
    return value is not None and value >= threshold - 1e-9


def counted(row: dict, threshold: float = THRESHOLD, of: str = "final_success") -> int:
    """How many non-start goals reach ``threshold`` in ``row[of]`` (a missing value counts as 0)."""
    return sum(reaches(row[of].get(g), threshold) for g in COUNTED)


def above(row: dict, base: dict, goals: Sequence[str] = ABOVE) -> bool:
    """``row`` beats ``base`` on every goal of ``goals``: a higher final success, or as high and a smaller
    final distance."""
    def score(r: dict, g: str) -> tuple[float, float]:
        distance = r.get("final_distance", {}).get(g)
        return r["final_success"].get(g) or 0.0, -(float("inf") if distance is None else distance)
    return all(score(row, g) > score(base, g) for g in goals)


class Verdict(NamedTuple):
    """One row group's verdict: ``met``, the non-start goals each finished seed reached, the lines printed."""
    group: str
    met: bool
    reached: dict[int, int]
    lines: tuple[str, ...]


def verdict(rows: Sequence[dict], threshold: float = THRESHOLD, need: int = NEED,
            seeds: Iterable[int] | None = None, baseline: str | None = BASELINE,
            above_goals: Sequence[str] = ABOVE) -> list[Verdict]:
    """The target, per row group (variant x setting), each on its own: in every seed of ``seeds`` (None:
    every seed of ``rows``), a finished run whose final success is >= ``threshold`` on at least ``need`` of
    the 6 non-start goals (the start cell never counts, nor any-time success), and, for a group other than
    ``baseline``'s, above the ``baseline`` reward's run of the same seed on ``above_goals`` (:func:`above`;
    its row of the same setting where there is one). ``rows``: dicts with ``variant``, ``seed``, per-goal
    dicts ``final_success`` and ``final_distance`` (goal keys as :data:`GOALS`), optional ``setting`` and
    ``status`` (anything but ``FINISHED`` does not count)."""
    rows = sort_rows(rows)
    seeds = sorted(set(seeds) if seeds is not None else {r["seed"] for r in rows})
    finished = [r for r in rows if r.get("status", "FINISHED") == "FINISHED"]
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(group_of(row), []).append(row)
    named = [f"({g.replace('_', ',')})" for g in above_goals]
    where = " and ".join([", ".join(named[:-1]), named[-1]] if len(named) > 1 else named)
    verdicts = []
    for group, members in groups.items():
        compare = baseline is not None and members[0]["variant"] != baseline
        reached, details, met = {}, [], True
        for seed in seeds:
            mine = [r for r in members if r["seed"] == seed]
            done = [r for r in mine if r.get("status", "FINISHED") == "FINISHED"]
            tag = " (chose the defaults)" if seed in TUNING_SEEDS else ""
            if not done:
                met = False
                details.append(f"  seed {seed}{tag}: " + (f"run {mine[0].get('status')}, not counted" if mine
                                                          else "no run"))
                continue
            row = done[0]
            reached[seed] = counted(row, threshold)
            missed = [f"({g.replace('_', ',')}) {row['final_success'].get(g) or 0.0:.2f}" for g in COUNTED
                      if not reaches(row["final_success"].get(g), threshold)]
            line = (f"  seed {seed}{tag}: final success >= {threshold:g} on {reached[seed]}/{len(COUNTED)} "
                    f"non-start goals" + (f" (missed: {', '.join(missed)})" if 0 < len(missed) <= 3 else ""))
            ok = reached[seed] >= need
            if compare:
                bases = [b for b in finished if b["variant"] == baseline and b["seed"] == seed]
                bases = [b for b in bases if b.get("setting") == row.get("setting")] or bases
                beats = bool(bases) and above(row, bases[0], above_goals)
                line += (f"; above the {baseline} reward on {where}: {'yes' if beats else 'no'}" if bases
                         else f"; no finished {baseline} run to compare on {where}")
                ok &= beats
            met &= ok
            details.append(line)
        rule = (f"final success >= {threshold:g} on >= {need} of the {len(COUNTED)} non-start goals in "
                + (f"each of seeds {', '.join(map(str, seeds))}" if len(seeds) > 1 else f"seed {seeds[0]}" if seeds
                   else "every seed (none given)") + (f", above the {baseline} reward on {where}" if compare else ""))
        head = f"{group}: {'MET' if met else 'NOT MET'} -- {rule}"
        verdicts.append(Verdict(group, met, reached, (head, *details)))
    return verdicts


# -- the table ---------------------------------------------------------------------------------------


def table(rows: Sequence[dict], threshold: float = THRESHOLD) -> str:
    """Per row group and seed: final success, its second-half mean, any-time success and final distance per
    goal, the start cell marked; the last column counts (successes) or averages (distances) the 6 others."""
    fmt = lambda v, w=7: " " * (w - 2) + "-" if v is None else f"{v:{w}.2f}"
    first, label_w = 12, 26
    titles = [f"({g.replace('_', ',')}) start" if g == START else f"({g.replace('_', ',')})" for g in GOALS]
    head = (f"{'seed':>4}  {'per goal':<{label_w - 6}}" + f"{titles[0]:>{first}}"
            + "".join(f"{t:>7}" for t in titles[1:]) + f" | {len(COUNTED)} non-start goals")
    lines = [head, "-" * len(head)]
    kinds = [("final success", "final_success", True), ("2nd-half mean", "late_final_success", True),
             ("any-time success", "success", True), ("final distance", "final_distance", False)]
    group = None
    for r in sort_rows(rows):
        if group_of(r) != group:
            group = group_of(r)
            lines.append(group)
        seed = f"{r['seed']}{'*' if r['seed'] in TUNING_SEEDS else ''}"
        status = r.get("status", "FINISHED")
        for i, (title, key, is_success) in enumerate(kinds):
            values = r.get(key) or {}
            known = [values[g] for g in COUNTED if values.get(g) is not None]
            summary = f"mean {sum(known) / len(known):.2f}" if known else "-"
            if is_success and known:
                summary = f"{counted(r, threshold, key)}/{len(COUNTED)} at >= {threshold:g}, {summary}"
            prefix = f"{seed:>4}  " if i == 0 else " " * 6
            suffix = f"   ({status})" if i == 0 and status != "FINISHED" else ""
            lines.append(f"{prefix}{title:<{label_w - 6}}" + fmt(values.get(GOALS[0]), first)
                         + "".join(fmt(values.get(g)) for g in GOALS[1:]) + f" | {summary}{suffix}")
    if any(r["seed"] in TUNING_SEEDS for r in rows):
        lines.append("* a seed that chose the defaults: not held out")
    return "\n".join(lines)


# -- main --------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-pipeline"))
    parser.add_argument("--seeds", type=parse_seeds, default=None,
                        help="seeds, e.g. 2,3 or 2-6; default 2,3 (held out: 0 and 1 chose the defaults); with "
                             "--assemble, every seed in the ledger")
    parser.add_argument("--explore-steps", type=int, default=20_000)
    parser.add_argument("--represent-epochs", type=int, default=5)
    parser.add_argument("--goal-steps", type=int, default=300_000)
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--utd", type=float, default=1.0)
    parser.add_argument("--distance", choices=["squared", "distance", "tldr"], default="distance",
                        help="the goal stage's reward rule, for every reward (squared: eq. 2.11, the thesis; "
                             "distance was chosen on seeds 0-1)")
    parser.add_argument("--lr-final", type=float, default=0.0,
                        help="every goal run's step size at its end, a share of its start (linear decay; 1 = "
                             "constant, the thesis; 0 was chosen on seeds 0-1)")
    parser.add_argument("--rewards", type=lambda t: [r.strip() for r in t.split(",") if r.strip()],
                        default=REWARDS, help=f"the main sweep's goal rewards, default {','.join(REWARDS)}")
    parser.add_argument("--extra", nargs="*", choices=OPTIONAL, default=[],
                        help="GC-pi variants to train after the main sweep, on its datasets and encoders (the "
                             "thesis' setting, --distance squared --lr-final 1, always runs)")
    parser.add_argument("--state-weight", type=float, default=1.0,
                        help="w of --extra state_weight: the reward space [f(s), w s] (default 1)")
    parser.add_argument("--no-thesis", action="store_true",
                        help="leave out the thesis' row (for tuning on seeds 0-1 only: a held-out table has it)")
    parser.add_argument("--on", metavar="NAME", default=None,
                        help="run only the --extra sweeps, on the datasets and encoders of the earlier main "
                             "sweep NAME (bench-pipeline-<time>, in <out>/runs) for --seeds")
    parser.add_argument("--assemble", nargs="*", metavar="NAME", default=None,
                        help="run nothing: the table and verdicts of the benchmark's earlier sweeps in <out>/runs "
                             "(all of them, or the main sweeps NAME, bench-pipeline-<time>)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    wall = 0.0
    if args.assemble is None:
        args.seeds = args.seeds or HELD_OUT
        if warning := tuning_warning(args.seeds):
            print(warning, flush=True)
        if bad := sorted(set(args.rewards) - set(REWARDS)):
            parser.error(f"--rewards: {', '.join(bad)} not among {', '.join(REWARDS)}")
        if args.no_thesis and not set(args.seeds) <= set(TUNING_SEEDS):
            parser.error("--no-thesis is for the tuning seeds 0-1 only: a held-out table has the thesis' row")
        if args.on is not None and not NAME.match(args.on):
            parser.error(f"--on: {args.on!r} is not a main sweep's name (bench-pipeline-<date>-<time>)")
        name = args.on or f"bench-pipeline-{time.strftime('%Y%m%d-%H%M%S')}"
        main_sweep = {} if args.on else {name: pipeline(args, name)}
        sweeps = main_sweep | {f"{name}-{extra_name(args, x)}": variant(args, f"{name}-{extra_name(args, x)}", name, x)
                               for x in extras_of(args)}
        wall = run_sweeps(sweeps.items(), args.out)
        rows, dropped = results(args.out / "runs", [name])
        print(f"\nGC-pi on PointMaze U-maze, dataset goals, {args.goal_steps} goal steps, TQC 2x{args.hidden}, "
              f"reward rule {args.distance}, step size decayed to {args.lr_final:g} of its start; seeds "
              f"{', '.join(map(str, args.seeds))}")
    else:
        rows, dropped = results(args.out / "runs", args.assemble or None)
        if args.seeds is not None:
            rows = [r for r in rows if r["seed"] in args.seeds]
        print(f"\nGC-pi on PointMaze U-maze, dataset goals: assembled from the ledger {args.out / 'runs'} "
              f"({', '.join(args.assemble) if args.assemble else 'every bench-pipeline sweep'}; {len(rows)} rows, "
              f"{dropped} older or unfinished runs of the same rows left out)")
    seeds = args.seeds if args.seeds is not None else sorted({r["seed"] for r in rows})
    verdicts = verdict(rows, seeds=seeds)
    print(table(rows))
    print(f"\nThe target, per row group: final success >= {THRESHOLD:g} on >= {NEED} of the {len(COUNTED)} "
          f"non-start goals in every seed (the start cell never counts; nor does any-time success)")
    print("\n".join(line for v in verdicts for line in v.lines))
    if warning := tuning_warning(seeds):
        print(warning)
    if args.assemble is None:
        print(f"wall {wall / 60:.1f} min (target 60)")
    (args.out / "results.json").write_text(json.dumps(
        {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "seeds": seeds,
         "rows": rows, "verdicts": [v._asdict() for v in verdicts], "wall_s": wall}, indent=1))


if __name__ == "__main__":
    main()
