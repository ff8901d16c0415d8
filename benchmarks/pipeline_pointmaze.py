"""The whole GC-pi pipeline on PointMaze U-maze against the simple-reward baselines (issue 15, section 6).

What runs. One chained pipeline sweep (``gcpi sweep``, local Ray, its own workdir under ``--out``), the
demo's (``sweeps/demo.yaml``) sized by the options: explore (RND, ``--explore-steps``) -> represent (the
temporal distance with random negatives) -> goal, for ``--seeds`` seeds, each seed's chain in order. The
goal stage is searched over the reward: the encoder of the chain's represent run (GC-pi), the full state
and x, y, each trained on *dataset goals* (never the evaluation goals) with the same budget
(``--goal-steps``), the same networks, the same reward rule (``--distance``), the same step-size schedule
(``--lr-final``) and the same seeds. So the three rewards of a seed share one exploration dataset, and
GC-pi's also its encoder. ``--extra trajectory hindsight distance`` then trains GC-pi once more per
variant on each seed's dataset and encoder (a sweep each, inputs ``{sweep: ..., select: same-seed}``):
with the thesis' trajectory subgoals (5.3.3, every 50th state), with hindsight goals (0.5), with the
reward -||f(s') - f(g)|| (beside ``--distance squared``).

Defaults: the reward rule -||f(s') - f(g)|| (``--distance distance``) and every step size decayed
linearly to 0 over the run (``--lr-final 0``), the only setting measured to meet the target; the thesis'
own (eq. 2.11's square at a constant step size) is ``--distance squared --lr-final 1``.

What is printed. Per run (reward x seed), the final evaluation of the 7 U-maze goals (10 episodes
each): success (x, y within 0.5 at any step from the first action on) and final x, y distance, the
headline success (the start cell left out), and the mean headline success over the evaluations of the
second half of training (one evaluation swings by +-0.3 from the next at a constant step size). Then the
target of the issue: GC-pi's success >= 0.8 on at least 6 of the 7 goals in every seed, above the state
reward on (4, 8) and (0, 8); and the wall time. Everything goes to ``<out>/results.json`` as well.

Run (2 cores)::

    nice -n 5 python benchmarks/pipeline_pointmaze.py --out /tmp/bench-pipeline
    python benchmarks/pipeline_pointmaze.py --goal-steps 20000 --explore-steps 10000   # a quick look

Networks: ``--hidden`` for every TQC (64 by default, 2 layers; the thesis' 256 costs ~3x per update on
this CPU), the encoder 64x64.

What to expect (measured 2026-12-16/17, 2 cores). The defaults, 300k goal steps, nothing else running:
44.1 minutes in all (explore + represent ~2 min, then the six goal runs two at a time, ~14 min a pair).
Per goal (0,0) (4,0) (8,0) (8,4) (8,8) (4,8) (0,8): GC-pi seed 0 1 1 1 0 1 1 1 ((8, 4) missed at 0.67),
seed 1 1 1 1 1 1 1 1: 6/7 and 7/7 goals, headline 0.83 / 1.00, second-half mean 0.89 / 1.00, mean final
distance 0.50 / 0.37 -- the target MET; state reward 0.00 / 0.00 (never past (0, 0); 6.4-6.5 units off
(4, 8) and (0, 8)); x,y reward 0.83 / 0.83 (6/7 in both seeds: every goal but (0, 8), 1.35 / 6.50 off
it). GC-pi is the only reward that reaches (0, 8), behind the U's block.

Earlier settings, 300k goal steps (run as goal sweeps on one benchmark's datasets and encoders, which the
defaults reproduce bit for bit): the square at a constant step size GC-pi 0.67 / 0.67 (5/7 goals in both
seeds; 7/7 and 6/7 at the 240k evaluation; second-half mean 0.64 / 0.67), state 0.00 / 0.00, x,y 0.50 /
0.83 (never reaching (0, 8): 6.6 units off, stuck at the block); ``distance`` at a constant step size
0.67 / 0.83 (5/7 and 6/7; second half 0.78 / 0.83; mean final distance 0.30 / 0.26 against 0.48 / 0.53
with the square: the square's gradient vanishes at the goal, a likely reason, not measured); the square
decayed to 0: 0.33 / 0.33 (3/7 both; second half 0.47 / 0.53: it learns slower, and the decay stops it
first). At 150k with the square: GC-pi 0.83 / 0.50, with trajectory subgoals 0.33 / 0.17, with hindsight
goals 0.50 / 0.17.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import numpy as np
import yaml

GOALS = ["0_0", "4_0", "8_0", "8_4", "8_8", "4_8", "0_8"]
REWARDS = ["encoder", "state", "xy"]
VARIANTS = ["encoder", "encoder+trajectory", "encoder+hindsight", "encoder+distance", "state", "xy"]


DEMO = Path(__file__).resolve().parents[1] / "sweeps" / "demo.yaml"
EXTRAS = {  # the second sweep's GC-pi variants: the goal section's changes and the subgoals section
    "trajectory": ({}, {"method": "trajectory", "every": 50}),
    "hindsight": ({"hindsight": 0.5}, {}),
    "distance": ({"distance": "distance"}, {}),
}


def pipeline(args: argparse.Namespace, name: str) -> dict:
    """The demo's sweep (``sweeps/demo.yaml``: explore -> represent -> goal) with the goal stage searched over
    the reward and sized by ``args``; ``args.seeds`` chains."""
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
    stages["goal"]["search"] = {"goal.reward": {"grid": REWARDS}}
    return {**sweep, "name": name, "seeds": list(range(args.seeds))}


def variant(args: argparse.Namespace, name: str, upstream: str, extra: str) -> dict:
    """A further sweep: GC-pi with one of :data:`EXTRAS` (trajectory subgoals, hindsight goals), each seed on its
    own dataset and encoder from the sweep ``upstream``."""
    goal = pipeline(args, upstream)["stages"]["goal"]
    source = {"sweep": upstream, "select": "same-seed"}
    changes, subgoals = EXTRAS[extra]
    experiment = {**goal["experiment"],
                  "goal": {"goals": "dataset", "reward": "encoder", "distance": args.distance, **changes},
                  "subgoals": subgoals or {"method": "none"}}
    return {"name": name, "seeds": list(range(args.seeds)), "pipeline": ["goal"], "max_failures": 1,
            "stages": {"goal": {"resources": {"cpu": 1}, "experiment": experiment,
                                "inputs": {"goal.encoder": source, "data.dataset": source}}}}


def results(workdir: Path, names: list[str]) -> list[dict]:
    """Per goal run of the sweeps (``names[0]`` the main one, the others ``<main>-<extra>``): variant, seed,
    per-goal success and final distance, headline success."""
    client = mlflow.MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}")
    rows = []
    extra_of = {e.experiment_id: e.name[len(names[0]) + 1:]
                for e in map(client.get_experiment_by_name, names) if e is not None}
    for run in client.search_runs(list(extra_of), "tags.`gcpi.phase` = 'goal' and tags.`gcpi.kind` = 'trial'"):
        m, params = run.data.metrics, run.data.params
        extra = extra_of[run.info.experiment_id]
        variant = params.get("goal.reward", "?") + (f"+{extra}" if extra else "")
        history = client.get_metric_history(run.info.run_id, "eval/success")
        late = [h.value for h in history if h.step >= int(params.get("train.total_steps", 0)) // 2]
        rows.append({"reward": variant, "seed": int(run.data.tags.get("gcpi.seed", -1)),
                     "status": run.info.status, "success": m.get("eval/success"),
                     "late_success": float(np.mean(late)) if late else None,
                     "final_distance": m.get("eval/final_distance"),
                     **{f"success {g}": m.get(f"eval/goal_{g}/success") for g in GOALS},
                     **{f"final {g}": m.get(f"eval/goal_{g}/final_distance") for g in GOALS}})
    return sorted(rows, key=lambda r: (VARIANTS.index(r["reward"]) if r["reward"] in VARIANTS else 9, r["seed"]))


def table(rows: list[dict]) -> str:
    fmt = lambda v: "   -  " if v is None else f"{v:6.2f}"
    head = ("variant            seed | " + " ".join(f"{g.replace('_', ','):>6}" for g in GOALS)
            + " | success | 2nd half")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['reward']:<18} {r['seed']:>4} | " + " ".join(fmt(r[f"success {g}"]) for g in GOALS)
                     + f" | {fmt(r['success'])}  | {fmt(r['late_success'])}")
        lines.append(f"{'  final distance':<23} | " + " ".join(fmt(r[f"final {g}"]) for g in GOALS)
                     + f" | {fmt(r['final_distance'])}")
    return "\n".join(lines)


def verdict(rows: list[dict], seeds: int, variant: str) -> tuple[bool, list[str]]:
    """The issue's target for GC-pi's ``variant``, line by line."""
    lines, ok = [], True
    ours = [r for r in rows if r["reward"] == variant]
    state = {r["seed"]: r for r in rows if r["reward"] == "state"}
    for r in ours:
        reached = sum((r[f"success {g}"] or 0) >= 0.8 for g in GOALS)
        base = state.get(r["seed"], {})  # above: more successes, or as many and a smaller final distance
        above = all((r[f"success {g}"] or 0) > (base.get(f"success {g}") or 0) or (
            (r[f"success {g}"] or 0) == (base.get(f"success {g}") or 0)
            and (r[f"final {g}"] or np.inf) < (base.get(f"final {g}") or np.inf)) for g in ("4_8", "0_8"))
        ok &= reached >= 6 and above
        lines.append(f"{variant}, seed {r['seed']}: success >= 0.8 on {reached}/7 goals (target 6); above the state reward on "
                     f"(4,8) and (0,8): {'yes' if above else 'no'}")
    ok &= len(ours) == seeds
    return ok, lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-pipeline"))
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--explore-steps", type=int, default=20_000)
    parser.add_argument("--represent-epochs", type=int, default=5)
    parser.add_argument("--goal-steps", type=int, default=300_000)
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--utd", type=float, default=1.0)
    parser.add_argument("--distance", choices=["squared", "distance", "tldr"], default="distance",
                        help="the goal stage's reward rule, for every reward (squared: eq. 2.11, the thesis)")
    parser.add_argument("--lr-final", type=float, default=0.0,
                        help="every goal run's step size at its end, a share of its start (linear decay; 1 = "
                             "constant, the thesis)")
    parser.add_argument("--extra", nargs="*", choices=sorted(EXTRAS), default=[],
                        help="GC-pi variants to train after the main sweep, on its datasets and encoders")
    args = parser.parse_args()
    name = f"bench-pipeline-{time.strftime('%Y%m%d-%H%M%S')}"
    args.out.mkdir(parents=True, exist_ok=True)
    sweeps = {name: pipeline(args, name)} | {f"{name}-{x}": variant(args, f"{name}-{x}", name, x) for x in args.extra}
    gcpi = Path(sys.executable).with_name("gcpi")
    started = time.perf_counter()
    for sweep_name, sweep in sweeps.items():
        path = args.out / f"{sweep_name}.yaml"
        path.write_text(yaml.safe_dump(sweep, sort_keys=False))
        subprocess.run([str(gcpi), "sweep", str(path), "--workdir", str(args.out / "runs")], check=False)
    wall = time.perf_counter() - started
    rows = results(args.out / "runs", list(sweeps))
    verdicts = [verdict(rows, args.seeds, v) for v in ("encoder", *(f"encoder+{x}" for x in args.extra))]
    ok = any(met for met, _ in verdicts)
    print(f"\nGC-pi on PointMaze U-maze, dataset goals, {args.goal_steps} goal steps, TQC 2x{args.hidden}, "
          f"reward rule {args.distance}, step size decayed to {args.lr_final:g} of its start")
    print(table(rows))
    print("\n".join(line for _, lines in verdicts for line in lines))
    print(f"target {'MET' if ok else 'NOT met'}; wall {wall / 60:.1f} min (target 60)")
    (args.out / "results.json").write_text(json.dumps({"args": vars(args) | {"out": str(args.out)}, "rows": rows,
                                                       "target_met": ok, "wall_s": wall}, indent=1))


if __name__ == "__main__":
    main()
