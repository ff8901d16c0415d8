"""The whole GC-pi pipeline on AntMaze U-maze at CPU scale: explore -> represent -> goal (issue 26 section 2).

What runs. Two sweeps (``gcpi sweep``, local Ray, one workdir under ``--out``), for the ``--seeds`` seeds:

1. ``bench-antmaze-<time>-random``: the explore phase with uniform random actions (``explore.method:
   random``, no learner) for ``--explore-steps`` steps: the coverage an explorer must beat.
2. ``bench-antmaze-<time>``: the chained pipeline, each seed's chain in order --
   explore (RND-driven TQC, the thesis' RND networks, ``--explore-steps`` steps) -> represent (the
   temporal distance without negatives over whole 1000-step episodes, the thesis' 3x256 encoder, scored
   by the geodesic score and the wall ratio, its heatmaps on ant states: the torso's x, y over the grid,
   every other dimension from the settled standing pose) -> goal (goal-conditioned TQC on full 29-d
   *dataset* goals, at rest, never the evaluation goals), searched over the reward: the chain's encoder
   (GC-pi) and, beside it on the same dataset and budget, raw x, y. Both with the thesis' rule,
   -||f(s') - f(g)||^2 (eq. 2.11) at a constant step size: the PointMaze benchmark's tuned rule was chosen
   on another maze, so the thesis' setting is the row here.

Evaluation is the phase's own: the 7 U-maze goals, 10 episodes of 1000 steps each, success = the
torso's x, y within 0.5 of the goal; (0, 0) is the start cell, shown and never counted.

CPU scale. The thesis ran 10M exploration steps and 20M goal steps per run on a GPU (17-19 h a run). To
fit ~90 minutes on 2 cores, every TQC steps ``--envs`` envs per device dispatch at ``--utd`` updates per
env step, batch ``--batch``, 2 x ``--hidden``. The levers were measured with ``benchmarks/tqc_throughput.py
--peers ''`` (TQC alone on the ant, 3 interleaved rounds each, 2026-12-24, shared 2-core machine):

    envs  utd     batch  widths   env steps/s  updates/s
    1     1       512    256x256    82.7         82.7     (the thesis' setting)
    1     1       256    256x256   156.6        156.6
    4     0.25    256    256x256   495.0        123.8     (the default here)
    8     0.125   256    256x256   781.0         97.6
    8     0.25    256    256x256   513.2        128.3
    16    0.0625  256    256x256  1159.7         72.5
    4     0.25    256    128x128   821.7        205.4

An ant env step costs 0.40 ms here (a point-mass step 0.09 ms) against ~6 ms for one update at batch
256: stepping the envs is under a tenth of the loop, so threading them (MuJoCo releases the GIL) cannot
buy more than that, and the envs stay in gymnasium's synchronous vector env. The lever is more env
steps per update: at 4 envs and utd 0.25 the loop takes 3.2x the env steps of utd 1 for 79% of its
updates. Halving the widths would buy 1.66x the updates again; the thesis' 2x256 stays, so that the
networks are the thesis' and only the budget is cut (``--hidden 128`` to try it).

    nice -n 5 python benchmarks/pipeline_antmaze.py --out /tmp/bench-antmaze          # seed 2, ~90 min
    python benchmarks/pipeline_antmaze.py --out /tmp/bench-antmaze --assemble        # runs nothing

Measured (2026-12-24, seed 2, the defaults but a 300k-step goal stage run by ``--goal-from``; the 800k
stage was stopped at 30k: beside the test suite it ran at 65-89 steps/s a trial, ~3 h): RND covered 0.382
of the free area (4 cells) against random's 0.188 (2), but turned the ant over in 166 of 200 episodes (69%
of its steps on its back; random: 2 episodes), leaving 34 episodes for dataset goals; the temporal
distance scored geodesic 0.871 (x,y 0.854), leakage 0.052, wall ratio 2.53 (the data reach 4 cells); the
goal stage reached no non-start goal with either reward (x,y: final success 0.20 at (4, 0), 1.42 units off;
the encoder's agent stayed at the start). Steps/s: explore RND 110 (under load), random 1862; represent 68
updates/s; goal 122 (encoder) and 128 (x,y) a trial, two side by side. Wall: 46.9 min to the goal stage,
45.5 min for the 300k goal stage, both beside other work.

What is printed: the explore table (coverage of the free area, cells reached, flips and escapes, steps/s)
of RND beside random; the represent table (geodesic score, per reference, wall ratio, beside raw x, y);
the goal table (per goal: final success, its second-half mean, any-time success, final distance; the
start cell marked), each phase's steps/s, and what 20M goal steps would take at that rate.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import statistics
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_SPEC = importlib.util.spec_from_file_location("pipeline_pointmaze_benchmark", _HERE / "pipeline_pointmaze.py")
pm = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pm)  # the goal table, the ledger rows and the seed parser are the PointMaze benchmark's

NAME = re.compile(r"^(bench-antmaze-\d{8}-\d{6})(?:-(.+))?$")
"""A sweep of this benchmark: the pipeline, ``bench-antmaze-<time>``, or its random control ``<main>-random``."""
REWARDS = ["encoder", "xy"]
HELD_OUT = [2]
THESIS_GOAL_STEPS = 20_000_000
"""The thesis' goal budget per run (5.3.2), for the projection."""
RND_THESIS = {"target_hidden": [256] * 4, "predictor_hidden": [256] * 6, "feature_dim": 512}


def tqc_section(args: argparse.Namespace) -> dict:
    return {"hidden": [args.hidden] * 2, "batch_size": args.batch}


def train_section(args: argparse.Namespace, steps: int, report_every: int) -> dict:
    return {"total_steps": steps, "n_envs": args.envs, "utd": args.utd, "learning_starts": 5000,
            "buffer_size": steps, "report_every": report_every, "checkpoint_every": max(steps // 4, report_every)}


def random_control(args: argparse.Namespace, name: str) -> dict:
    """Uniform random actions over the explorer's steps: the coverage RND must beat."""
    return {"name": name, "seeds": list(args.seeds), "max_failures": 1, "resources": {"cpu": 1},
            "experiment": {"phase": "explore", "env": {"agent": "ant", "maze": "umaze"},
                           "train": train_section(args, args.explore_steps, 10_000),
                           "explore": {"method": "random", "plot_every": 0}}}


def pipeline(args: argparse.Namespace, name: str) -> dict:
    """explore (RND) -> represent (temporal distance) -> goal (encoder | x,y reward on dataset goals)."""
    env = {"agent": "ant", "maze": "umaze"}
    explore = {"env": env, "tqc": tqc_section(args), "rnd": RND_THESIS,
               "train": train_section(args, args.explore_steps, 10_000),
               "explore": {"method": "rnd", "plot_every": 0}}
    represent = {"data": {"eval_states": 20_000},
                 "represent": {"method": "temporal_distance", "negatives": "none", "epochs": args.represent_epochs,
                               "report_every": 100, "checkpoint_every": 500, "probe_retention": False},
                 "temporal_distance": {"n_states": 1000}}
    goal = {"env": env, "tqc": tqc_section(args),
            "train": train_section(args, args.goal_steps, 10_000),
            "evaluation": {"every": max(args.goal_steps // 5, 1), "episodes": 10},
            "goal": {"goals": "dataset", "distance": "squared"}}
    stages = {"explore": {"resources": {"cpu": 2}, "experiment": explore},
              "represent": {"resources": {"cpu": 2}, "experiment": represent},
              "goal": {"resources": {"cpu": 1}, "search": {"goal.reward": {"grid": REWARDS}}, "experiment": goal}}
    return {"name": name, "seeds": list(args.seeds), "pipeline": ["explore", "represent", "goal"],
            "max_failures": 1, "stages": stages}


def goal_stage(args: argparse.Namespace, name: str, upstream: str) -> dict:
    """The goal stage alone, each seed on the dataset and encoder of its chain in the earlier sweep
    ``upstream`` (``--goal-from``): another goal budget without exploring again."""
    goal = pipeline(args, upstream)["stages"]["goal"]
    source = {"sweep": upstream, "select": "same-seed"}
    return {"name": name, "seeds": list(args.seeds), "pipeline": ["goal"], "max_failures": 1,
            "stages": {"goal": {**goal, "inputs": {"goal.encoder": source, "data.dataset": source}}}}


# -- the tables, from the ledger ---------------------------------------------------------------------


def rate_of(client, run_id: str, key: str = "steps_per_s") -> float | None:
    """The median of a run's logged rate (each report's own window), None where it logged none."""
    values = [h.value for h in client.get_metric_history(run_id, key)]
    return statistics.median(values) if values else None


def phase_rows(workdir: Path, names: list[str] | None, phase: str) -> list[dict]:
    """Every finished-or-not trial of ``phase`` in the benchmark's sweeps: its tags, params, metrics and rates."""
    client, _, runs = pm.trials_of(workdir, phase, names, NAME)
    return [{"seed": int(r.data.tags.get("gcpi.seed", -1)), "status": r.info.status, "run_id": r.info.run_id,
             "params": r.data.params, "metrics": r.data.metrics,
             "steps_per_s": rate_of(client, r.info.run_id),
             "wall_s": ((r.info.end_time or r.info.start_time) - r.info.start_time) / 1000 if r.info.start_time else None}
            for r in runs]


def fmt(value: float | None, spec: str = ".3f") -> str:
    return "-" if value is None else format(value, spec)


def explore_table(rows: list[dict]) -> str:
    head = (f"{'method':<8} {'seed':>4} {'steps':>8} {'coverage':>9} {'cells':>6} {'flips':>6} {'escapes':>8} "
            f"{'steps/s':>8} {'min':>6}  status")
    lines = [head]
    for r in sorted(rows, key=lambda r: (r["params"].get("explore.method", ""), r["seed"])):
        m = r["metrics"]
        lines.append(f"{r['params'].get('explore.method', '?'):<8} {r['seed']:>4} "
                     f"{int(m.get('dataset/transitions', 0)):>8} {fmt(m.get('explore/coverage')):>9} "
                     f"{fmt(m.get('explore/cells_reached'), '.0f'):>6} {fmt(m.get('explore/flips'), '.0f'):>6} "
                     f"{fmt(m.get('explore/escapes'), '.0f'):>8} {fmt(r['steps_per_s'], '.1f'):>8} "
                     f"{fmt(r['wall_s'] and r['wall_s'] / 60, '.1f'):>6}  {r['status']}")
    return "\n".join(lines)


REPRESENT_COLUMNS = [("geodesic_score", "geodesic"), ("geodesic_score/0_0", "from (0,0)"),
                     ("geodesic_score/0_8", "from (0,8)"), ("wall_ratio", "wall ratio"),
                     ("xy/geodesic_score", "x,y geodesic"), ("leakage", "leakage")]


def represent_table(rows: list[dict]) -> str:
    lines = [f"{'seed':>4} " + " ".join(f"{title:>13}" for _, title in REPRESENT_COLUMNS)
             + f" {'updates/s':>10} {'min':>6}  status"]
    for r in sorted(rows, key=lambda r: r["seed"]):
        m = r["metrics"]
        lines.append(f"{r['seed']:>4} " + " ".join(f"{fmt(m.get(key)):>13}" for key, _ in REPRESENT_COLUMNS)
                     + f" {fmt(r['steps_per_s'], '.1f'):>10} {fmt(r['wall_s'] and r['wall_s'] / 60, '.1f'):>6}"
                     f"  {r['status']}")
    return "\n".join(lines)


def speed_lines(goal_rows: list[dict]) -> list[str]:
    """Each goal run's steps/s and what the thesis' 20M steps would take at that rate."""
    out = []
    for r in sorted(goal_rows, key=lambda r: (r["params"].get("goal.reward", ""), r["seed"])):
        rate = r["steps_per_s"]
        projection = f"; 20M steps: {THESIS_GOAL_STEPS / rate / 3600:.1f} h" if rate else ""
        out.append(f"  goal {r['params'].get('goal.reward', '?'):<8} seed {r['seed']}: {fmt(rate, '.1f')} steps/s"
                   f"{projection}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-antmaze"))
    parser.add_argument("--seeds", type=pm.parse_seeds, default=None, help="default 2 (held out)")
    parser.add_argument("--explore-steps", type=int, default=200_000)
    parser.add_argument("--represent-epochs", type=int, default=20)
    parser.add_argument("--goal-steps", type=int, default=800_000)
    parser.add_argument("--envs", type=int, default=4)
    parser.add_argument("--utd", type=float, default=0.25)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--goal-from", metavar="NAME", default=None,
                        help="run the goal stage only, on the datasets and encoders of the earlier sweep NAME "
                             "(bench-antmaze-<time>), as NAME-goal<steps>")
    parser.add_argument("--assemble", nargs="*", metavar="NAME", default=None,
                        help="run nothing: the tables of earlier runs in <out>/runs (all, or the sweeps NAME)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    names, wall = args.assemble or None, 0.0
    if args.assemble is None:
        args.seeds = args.seeds or HELD_OUT
        if warning := pm.tuning_warning(args.seeds):
            print(warning, flush=True)
        if args.goal_from:
            name = args.goal_from
            todo = [(f"{name}-goal{args.goal_steps}", goal_stage(args, f"{name}-goal{args.goal_steps}", name))]
        else:
            name = f"bench-antmaze-{time.strftime('%Y%m%d-%H%M%S')}"
            todo = [(f"{name}-random", random_control(args, f"{name}-random")), (name, pipeline(args, name))]
        names = [name]
        wall = pm.run_sweeps(todo, args.out)
    workdir = args.out / "runs"
    explore, represent, goal_runs = (phase_rows(workdir, names, p) for p in ("explore", "represent", "goal"))
    goal_rows, dropped = pm.results(workdir, names, pattern=NAME)
    if args.seeds is not None:
        keep = lambda rows: [r for r in rows if r["seed"] in args.seeds]
        explore, represent, goal_runs, goal_rows = map(keep, (explore, represent, goal_runs, goal_rows))
    print(f"\nGC-pi on AntMaze U-maze at CPU scale ({', '.join(names) if names else 'every bench-antmaze sweep'})")
    print("\nExplore: RND beside uniform random actions over the same steps\n" + explore_table(explore))
    print("\nRepresent: the temporal distance on the RND dataset (scores over ant states; x,y's geodesic "
          "score for scale)\n" + represent_table(represent))
    print("\nGoal: dataset goals, -||f(s') - f(g)||^2 at a constant step size (the thesis' rule)\n"
          + pm.table(goal_rows))
    print("\nSteps/s per phase (the median of each run's reports)")
    print("\n".join(f"  explore {r['params'].get('explore.method', '?'):<8} seed {r['seed']}: "
                    f"{fmt(r['steps_per_s'], '.1f')} env steps/s" for r in explore))
    print("\n".join(f"  represent seed {r['seed']}: {fmt(r['steps_per_s'], '.1f')} updates/s" for r in represent))
    print("\n".join(speed_lines(goal_runs)))
    if dropped:
        print(f"({dropped} older or unfinished goal runs of the same rows left out)")
    if wall:
        print(f"wall {wall / 60:.1f} min (target 90)")
    (args.out / "results.json").write_text(json.dumps(
        {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "wall_s": wall,
         "explore": explore, "represent": represent, "goal_runs": goal_runs, "goal_rows": goal_rows}, indent=1,
        default=str))


if __name__ == "__main__":
    main()
