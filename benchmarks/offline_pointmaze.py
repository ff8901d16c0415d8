"""The offline phase on PointMaze U-maze (issue 27): every offline learner on its own RND dataset, per-goal final
success on held-out seeds.

What runs. Into one workdir under ``--out``, two sweeps per invocation (local Ray, 2 trials side by side):

* ``bench-offline-<time>``: per seed of ``--seeds``, the demo's explore (RND, 20k steps of 300-step episodes)
  -> represent (the temporal distance with random dataset negatives: GC-pi's own encoder, nothing privileged)
  -> offline, searched over the thesis' three learners (``iql``, ``cql``, ``tqc``) x the reward (``xy``,
  ``encoder``: eq. 2.11's square, the thesis' rule) x the goals (``eval_goal``: the thesis' (8, 0) alone,
  PRIVILEGED; ``dataset``: the episode's future and random followable states at rest, never an evaluation
  goal).
* ``bench-offline-<time>-gcivl``: GCIVL, the learner beyond the thesis, on each seed's same dataset (its own
  goals and goal-reaching reward).

Every learner gets the same budget: ``--epochs`` passes over the 20k transitions at batch 256, networks
2x``--hidden`` (the thesis: 2x256), evaluated at the end on the seven U-maze goals, 10 episodes each. IQL
runs at the thesis' beta 10, CQL at the paper's alpha 5 with the thesis' 4 sampled actions, GCIVL at
OGBench's settings but for its width and batch.

What is printed, per learner x reward x goals and seed: the final success per goal (the start cell (0, 0)
shown as ``start`` and never counted), the count of non-start goals at >= 0.8, the mean final distance,
Q's overestimation (Q at the policy's actions minus at the data's) and the trial's minutes. Then the verdict
of the moonshot: final success >= 0.8 on >= 5 of the 6 non-start goals from dataset goals, in every seed.
``--assemble`` reads the ledger of ``<out>/runs`` and prints the same (for runs over several invocations).

Held-out seeds: nothing here was tuned on any seed; the defaults are the papers' and the thesis'. The seeds
default to 2, 3, 4 (0 and 1 chose the pipeline benchmark's settings)::

    nice -n 5 python benchmarks/offline_pointmaze.py --out /tmp/bench-offline
    python benchmarks/offline_pointmaze.py --out /tmp/bench-offline --assemble

What was measured (2026-12-24, the defaults, seeds 2, 3, 4; 50.5 min, its first half beside another
benchmark's two goal runs): non-start goals at final success >= 0.8, seed 2 / 3 / 4 --

    iql   any reward, any goals          0/6 0/6 0/6   (final distance 2.6-3.8 on dataset goals, 5.2-7.1 on (8, 0))
    cql   any reward, any goals          0/6 0/6 0/6   (5.9-10.1 units off: it hardly moves)
    tqc   x,y, dataset goals             2/6 0/6 4/6
    tqc   encoder, dataset goals         0/6 0/6 1/6
    tqc   x,y or encoder, (8, 0) alone   0/6 0/6 0-1/6
    gcivl its own goals and reward       0/6 0/6 0/6

Q's overestimation (Q at the policy's actions minus at the data's): IQL 40-95, offline TQC 51-140, CQL under 1
(its penalty holds the policy's actions at the data's value, and the policy near where it starts). Trials took
0.6-1.8 min (IQL, TQC, GCIVL) and 2.8-7.7 min (CQL). The thesis' ordering (5.3.1) is reproduced: plain TQC
learns most, x,y above the encoder; here dataset goals beat the one goal (8, 0). GCIVL at 2x64 and 15.6k updates
(OGBench trains 3x512 for 1M) reaches nothing; at 2x256 on a 20k-step RND dataset of a tuning seed it reached goals at some
step (any-time success 0.5) but held none.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import time
from collections.abc import Sequence
from pathlib import Path

import yaml

_HERE = Path(__file__).resolve().parent
_SPEC = importlib.util.spec_from_file_location("pipeline_pointmaze_benchmark", _HERE / "pipeline_pointmaze.py")
pm = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pm)

NAME = re.compile(r"^(bench-offline-\d{8}-\d{6})(?:-(.+))?$")
"""A sweep of this benchmark: the main one, ``bench-offline-<time>``, or its ``-gcivl``."""
LEARNERS = ["iql", "cql", "tqc"]
REWARDS = ["xy", "encoder"]
GOAL_SETS = ["eval_goal", "dataset"]
HELD_OUT = [2, 3, 4]
DEMO = _HERE.parent / "sweeps" / "demo.yaml"


# -- the sweeps ------------------------------------------------------------------------------------


def offline_experiment(args: argparse.Namespace) -> dict:
    """The offline stage's experiment, every learner's section sized alike."""
    nets = {"hidden": [args.hidden] * 2, "batch_size": 256}
    return {"env": {"agent": "point", "maze": "umaze", "max_episode_steps": 300},
            "offline": {"epochs": args.epochs, "updates_per_dispatch": 100, "report_every": 1000,
                        "evaluate_every": 0, "checkpoint_every": 5000},
            "goal": {"distance": "squared", "goal": [8.0, 0.0]},
            "evaluation": {"episodes": 10},
            "iql": dict(nets), "tqc": dict(nets), "cql": {"alpha": 5.0, "n_actions": 4}, "gcivl": dict(nets)}


def main_sweep(args: argparse.Namespace, name: str) -> dict:
    """explore -> represent (the demo's) -> offline searched over learner x reward x goals, a chain per seed."""
    sweep = yaml.safe_load(DEMO.read_text())
    stages = sweep["stages"]
    stages.pop("goal")
    stages["offline"] = {"resources": {"cpu": 1}, "experiment": offline_experiment(args),
                         "search": {"offline.learner": {"grid": LEARNERS}, "goal.reward": {"grid": REWARDS},
                                    "goal.goals": {"grid": GOAL_SETS}}}
    return {**sweep, "name": name, "seeds": list(args.seeds), "pipeline": ["explore", "represent", "offline"]}


def gcivl_sweep(args: argparse.Namespace, name: str, upstream: str) -> dict:
    """GCIVL on each seed's dataset of the sweep ``upstream``."""
    experiment = offline_experiment(args)
    experiment["offline"]["learner"] = "gcivl"
    experiment["goal"] = {"goals": "dataset"}
    return {"name": name, "seeds": list(args.seeds), "pipeline": ["offline"], "max_failures": 1,
            "stages": {"offline": {"resources": {"cpu": 1}, "experiment": experiment,
                                   "inputs": {"data.dataset": {"sweep": upstream, "select": "same-seed"}}}}}


# -- the rows --------------------------------------------------------------------------------------


def results(workdir: Path, names: Sequence[str] | None = None) -> list[dict]:
    """One row per learner x reward x goals x seed (the latest finished run first), from the ledger."""
    _, _, runs = pm.trials_of(workdir, "offline", names, NAME)
    best: dict[tuple, tuple] = {}
    for run in runs:
        m, p = run.data.metrics, run.data.params
        learner = p.get("offline.learner", "?")
        row = {"learner": learner, "reward": "goal-reaching" if learner == "gcivl" else p.get("goal.reward", "?"),
               "goals": p.get("goal.goals", "?"), "seed": int(run.data.tags.get("gcpi.seed", -1)),
               "status": run.info.status,
               "minutes": ((run.info.end_time or run.info.start_time) - run.info.start_time) / 60_000,
               "final_success": {g: m.get(f"eval/goal_{g}/final_success") for g in pm.GOALS},
               "final_distance": {g: m.get(f"eval/goal_{g}/final_distance") for g in pm.GOALS},
               "q_overestimation": m.get("q_overestimation")}
        key = (row["learner"], row["reward"], row["goals"], row["seed"])
        rank = (row["status"] == "FINISHED", run.info.start_time or 0)
        if key not in best or rank > best[key][0]:
            best[key] = (rank, row)
    order = lambda r: ((LEARNERS + ["gcivl"]).index(r["learner"]) if r["learner"] in LEARNERS + ["gcivl"] else 9,
                       r["reward"], r["goals"], r["seed"])
    return sorted((row for _, row in best.values()), key=order)


def counted(row: dict) -> int:
    """Non-start goals at final success >= 0.8."""
    return sum(pm.reaches(row["final_success"][g]) for g in pm.COUNTED)


def table(rows: Sequence[dict]) -> str:
    """Per row: learner, reward, goals, seed, final success per goal, the count, mean final distance, Q gap, minutes."""
    heads = [("(0,0) start" if g == pm.START else f"({g.replace('_', ',')})") for g in pm.GOALS]
    lines = [f"{'learner':7} {'reward':13} {'goals':9} {'seed':>4} " + " ".join(f"{h:>11}" for h in heads)
             + f" {'>=0.8':>5} {'dist':>5} {'Q gap':>8} {'min':>5}"]
    for r in rows:
        cells = " ".join(f"{'-' if v is None else format(v, '.2f'):>11}" for v in (r["final_success"][g] for g in pm.GOALS))
        distances = [d for d in r["final_distance"].values() if d is not None]
        dist = sum(distances) / len(distances) if distances else float("nan")
        gap = "-" if r["q_overestimation"] is None else f"{r['q_overestimation']:.1f}"
        flag = "" if r["status"] == "FINISHED" else f" {r['status']}"
        lines.append(f"{r['learner']:7} {r['reward']:13} {r['goals']:9} {r['seed']:>4} {cells} "
                     f"{counted(r):>3}/6 {dist:>5.2f} {gap:>8} {r['minutes']:>5.1f}{flag}")
    return "\n".join(lines)


def moonshot(rows: Sequence[dict], seeds: Sequence[int]) -> list[str]:
    """Per learner x reward on dataset goals: final success >= 0.8 on >= 5 of the 6 non-start goals in every seed."""
    lines = []
    groups = sorted({(r["learner"], r["reward"]) for r in rows if r["goals"] == "dataset"})
    for learner, reward in groups:
        mine = {r["seed"]: r for r in rows if (r["learner"], r["reward"], r["goals"]) == (learner, reward, "dataset")
                and r["status"] == "FINISHED"}
        counts = [counted(mine[s]) if s in mine else None for s in seeds]
        met = all(c is not None and c >= pm.NEED for c in counts)
        shown = ", ".join(f"seed {s}: {'-' if c is None else f'{c}/6'}" for s, c in zip(seeds, counts))
        lines.append(f"{learner} + {reward}, dataset goals: {'MET' if met else 'NOT MET'} ({shown})")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-offline"))
    parser.add_argument("--seeds", type=pm.parse_seeds, default=None, help="default 2,3,4 (held out)")
    parser.add_argument("--epochs", type=int, default=200, help="passes over the 20k transitions (default 200)")
    parser.add_argument("--hidden", type=int, default=64, help="every learner's widths, 2 layers (default 64)")
    parser.add_argument("--assemble", nargs="*", metavar="NAME", default=None,
                        help="run nothing: the table of the earlier sweeps in <out>/runs (all, or the NAMEs)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    wall = 0.0
    if args.assemble is None:
        args.seeds = args.seeds or HELD_OUT
        name = f"bench-offline-{time.strftime('%Y%m%d-%H%M%S')}"
        sweeps = {name: main_sweep(args, name), f"{name}-gcivl": gcivl_sweep(args, f"{name}-gcivl", name)}
        wall = pm.run_sweeps(sweeps.items(), args.out)
        rows = results(args.out / "runs", [name])
    else:
        rows = results(args.out / "runs", args.assemble or None)
        if args.seeds is not None:
            rows = [r for r in rows if r["seed"] in args.seeds]
    seeds = args.seeds if args.seeds is not None else sorted({r["seed"] for r in rows})
    print(f"\nOffline learners on PointMaze U-maze, {args.epochs} epochs over each seed's 20k RND transitions, "
          f"2x{args.hidden} networks; final success per goal (x,y within 0.5 at the last step), seeds "
          f"{', '.join(map(str, seeds))}")
    print(table(rows))
    print("\nThe moonshot: final success >= 0.8 on >= 5 of the 6 non-start goals from dataset goals, every seed")
    print("\n".join(moonshot(rows, seeds)))
    if args.assemble is None:
        print(f"wall {wall / 60:.1f} min (target 60)")
    (args.out / "results.json").write_text(json.dumps({"seeds": seeds, "rows": rows, "wall_s": wall,
                                                        "epochs": args.epochs, "hidden": args.hidden}, indent=1))


if __name__ == "__main__":
    main()
