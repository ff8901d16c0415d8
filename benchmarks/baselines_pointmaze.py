"""The thesis' chapter 4 baselines beside GC-pi on PointMaze U-maze, held-out seeds (issue 28 section 3).

What runs. The rows of the pipeline benchmark (``benchmarks/pipeline_pointmaze.py``: GC-pi's frozen encoder on
dataset goals, the thesis' setting of it, and the x,y and full-state rewards on the same dataset goals, each
seed on its own exploration dataset and encoder) and, beside them on the same seeds, budget (``--goal-steps``
goal steps), TQC (2 x ``--hidden``), reward rule (``--distance``) and step-size decay (``--lr-final``), the
baselines of chapter 4, each a goal sweep ``<main>-<baseline>`` that needs no dataset:

* ``online_simclr``: the encoder trained online from the replay buffer by SimCLR (thesis 4.2, temperature 0.1,
  figure 4.4), trained on the seven evaluation goals -- PRIVILEGED, as the thesis ran it;
* ``online_simclr_tanh``: the same with tanh on the encoder (figure 4.5: the thesis' chapter 4 baseline);
* ``online_inverse``: the encoder trained online by inverse dynamics, on the evaluation goals (PRIVILEGED);
* ``discern_random``, ``discern_diverse``: DISCERN's goal buffers of visited states (thesis 4.3, figure 4.7)
  with the reward of figure 4.5 -- nothing privileged.

Every online encoder is GC-pi's here, 2 x ``--encoder-hidden`` (the pipeline benchmark's 64x64; the thesis'
3x256 costs ~3x per update on this CPU), SimCLR's head 1 x ``--encoder-hidden``, learning on each TQC batch.

``--on NAME`` takes an earlier pipeline benchmark main sweep (``bench-pipeline-<time>`` in ``<out>/runs``) for
the GC-pi, x,y and state rows; without it a new one runs first (``pipeline_pointmaze.py``'s, with its thesis
row). ``--only`` narrows the baselines; ``--assemble [NAME ...]`` runs nothing and prints the tables from the
ledger. Per invocation, ``--seeds``: the held-out 2-6 (settings were chosen on 0-1), e.g.::

    nice -n 5 python benchmarks/baselines_pointmaze.py --out /tmp/bench-pipeline --on bench-pipeline-<time> --seeds 2
    python benchmarks/baselines_pointmaze.py --out /tmp/bench-pipeline --assemble --seeds 2-4

What is printed and logged: the pipeline benchmark's per-goal table (final success, its second-half mean,
any-time success, final distance; the start cell (0, 0) shown and never counted), a verdict per row, and one
figure (``baselines.png``: final success per non-start goal, mean over seeds, each seed a dot); table, rows
and figure are logged on the main sweep's parent run under ``report/`` (``gcpi ui`` shows them; ``gcpi report
<main>`` builds the sweep's own report).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_SPEC = importlib.util.spec_from_file_location("pipeline_pointmaze_benchmark", _HERE / "pipeline_pointmaze.py")
pm = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pm)  # the pipeline sweep, its rows, table and verdict are the pipeline benchmark's

HELD_OUT = [2, 3, 4]
BASELINES = {  # name -> (the goal section's changes, the encoder section's)
    "online_simclr": ({"reward": "simclr", "goals": "eval_goals"}, {"tanh": False}),
    "online_simclr_tanh": ({"reward": "simclr", "goals": "eval_goals"}, {"tanh": True}),
    "online_inverse": ({"reward": "inverse_dynamics", "goals": "eval_goals"}, {"tanh": False}),
    "discern_random": ({"reward": "simclr", "goals": "discern", "discern": "random"}, {"tanh": True}),
    "discern_diverse": ({"reward": "simclr", "goals": "discern", "discern": "diverse"}, {"tanh": True}),
}
PRIVILEGED = {"online_simclr", "online_simclr_tanh", "online_inverse"}
"""The baselines that train on the evaluation goals (as the thesis' chapter 4 did): not a fair comparison."""


def baseline_sweep(args: argparse.Namespace, main: str, name: str) -> dict:
    """The goal sweep ``<main>-<name>``: the pipeline benchmark's goal stage (budget, TQC, rule, schedule) with
    the baseline's goals and online encoder; no inputs."""
    experiment = pm.pipeline(args, main)["stages"]["goal"]["experiment"]
    goal, encoder = BASELINES[name]
    experiment = {**experiment, "phase": "goal", "goal": {**goal, "distance": args.distance},
                  "encoder": {"hidden": [args.encoder_hidden] * 2, **encoder},
                  "simclr": {"projection_hidden": [args.encoder_hidden], "temperature": 0.1}}
    return {"name": f"{main}-{name}", "seeds": list(args.seeds), "max_failures": 1, "resources": {"cpu": 1},
            "experiment": experiment}


def label(row: dict) -> dict:
    """A baseline's row named by its baseline (``simclr+online_simclr`` -> ``online_simclr (privileged)``)."""
    extra = row["variant"].partition("+")[2]
    if extra in BASELINES:
        row = {**row, "variant": extra + (" (privileged)" if extra in PRIVILEGED else "")}
    return row


def figure(rows: list[dict], path: Path) -> Path:
    """Final success per non-start goal: a bar per row group (mean over its seeds), each seed a dot."""
    import numpy as np
    from matplotlib.figure import Figure

    from gcpi.analysis.maps import save_figure

    groups: dict[str, list[dict]] = {}
    for row in pm.sort_rows(rows):
        groups.setdefault(row["variant"], []).append(row)
    fig = Figure(figsize=(max(6.0, 1.1 * len(pm.COUNTED) * len(groups) / 3), 3.8), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(len(groups), 1)
    for i, (group, members) in enumerate(groups.items()):
        x = np.arange(len(pm.COUNTED)) + (i - (len(groups) - 1) / 2) * width
        values = np.array([[r["final_success"].get(g) or 0.0 for g in pm.COUNTED] for r in members])
        ax.bar(x, values.mean(axis=0), width, label=group, color=f"C{i}")
        for seed_values in values:
            ax.plot(x, seed_values, "k.", markersize=3)
    ax.set_xticks(np.arange(len(pm.COUNTED)), [f"({g.replace('_', ',')})" for g in pm.COUNTED])
    ax.set_ylabel("final success (mean over seeds)")
    ax.set_ylim(0, 1.05)
    seeds = sorted({r["seed"] for r in rows})
    ax.set_title(f"PointMaze U, non-start goals, seeds {', '.join(map(str, seeds))}")
    fig.legend(loc="outside right upper", fontsize=7)
    return save_figure(fig, path)


def log_on_parent(workdir: Path, main: str, files: list[Path]) -> str | None:
    """Log ``files`` on the main sweep's parent run under ``report/``; its run id (None where there is none)."""
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}")
    experiment = client.get_experiment_by_name(main)
    if experiment is None:
        return None
    parents = client.search_runs([experiment.experiment_id], "tags.`gcpi.kind` = 'sweep'", max_results=1)
    if not parents:
        return None
    for file in files:
        client.log_artifact(parents[0].info.run_id, str(file), "report")
    return parents[0].info.run_id


def parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-pipeline"))
    parser.add_argument("--seeds", type=pm.parse_seeds, default=None, help="default 2,3,4 (held out)")
    parser.add_argument("--on", metavar="NAME", default=None,
                        help="the pipeline benchmark's main sweep (bench-pipeline-<time>) whose rows stand beside")
    parser.add_argument("--only", nargs="*", choices=list(BASELINES), default=list(BASELINES))
    parser.add_argument("--goal-steps", type=int, default=300_000)
    parser.add_argument("--explore-steps", type=int, default=20_000)
    parser.add_argument("--represent-epochs", type=int, default=5)
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--encoder-hidden", type=int, default=64)
    parser.add_argument("--utd", type=float, default=1.0)
    parser.add_argument("--distance", choices=["squared", "distance", "tldr"], default="distance")
    parser.add_argument("--lr-final", type=float, default=0.0)
    parser.add_argument("--assemble", nargs="*", metavar="NAME", default=None,
                        help="run nothing: the tables of the main sweeps NAME (default: every one in <out>/runs)")
    args = parser.parse_args()
    args.rewards, args.extra, args.no_thesis, args.state_weight = pm.REWARDS, [], False, 1.0
    return args


def main() -> None:
    args = parse()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.assemble is None:
        args.seeds = args.seeds or HELD_OUT
        if args.on is not None and not pm.NAME.match(args.on):
            raise SystemExit(f"--on: {args.on!r} is not a pipeline benchmark main sweep (bench-pipeline-<date>-<time>)")
        main_name = args.on or f"bench-pipeline-{time.strftime('%Y%m%d-%H%M%S')}"
        sweeps = {} if args.on else {main_name: pm.pipeline(args, main_name),
                                     f"{main_name}-thesis": pm.variant(args, f"{main_name}-thesis", main_name, "thesis")}
        sweeps |= {f"{main_name}-{b}": baseline_sweep(args, main_name, b) for b in args.only}
        wall = pm.run_sweeps(sweeps.items(), args.out)
        names = [main_name]
    else:
        wall, names = 0.0, args.assemble or None
    rows, dropped = pm.results(args.out / "runs", names)
    rows = [label(r) for r in rows if args.seeds is None or r["seed"] in args.seeds]
    seeds = args.seeds or sorted({r["seed"] for r in rows})
    print(f"\nChapter 4's baselines beside GC-pi, PointMaze U-maze, seeds {', '.join(map(str, seeds))} "
          f"({len(rows)} rows; {dropped} older or unfinished runs of the same rows left out)")
    text = pm.table(rows)
    verdicts = pm.verdict(rows, seeds=seeds)
    lines = [text, "", *(line for v in verdicts for line in v.lines)]
    if warning := pm.tuning_warning(seeds):
        lines.append(warning)
    print("\n".join(lines))
    if wall:
        print(f"wall {wall / 60:.1f} min")
    with tempfile.TemporaryDirectory(prefix="gcpi-baselines-") as tmp:
        table_file = Path(tmp) / "baselines.txt"
        table_file.write_text("\n".join(lines) + "\n")
        rows_file = Path(tmp) / "baselines.json"
        rows_file.write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=1))
        files = [table_file, rows_file] + ([figure(rows, Path(tmp) / "baselines.png")] if rows else [])
        for file in files:
            (args.out / file.name).write_bytes(file.read_bytes())
        for main_name in names or ():  # an assembly of every sweep names none to log on
            if (run_id := log_on_parent(args.out / "runs", main_name, files)) is not None:
                print(f"logged on {main_name}'s parent run {run_id} under report/; gcpi report {main_name} "
                      f"--workdir {args.out / 'runs'}; gcpi ui --workdir {args.out / 'runs'}")
    print(f"table, rows and figure: {args.out}/baselines.{{txt,json,png}}")


if __name__ == "__main__":
    main()
