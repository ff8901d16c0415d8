"""Representation quality on the U-maze (issue 13, section 4): every learner of the represent phase
against raw x, y and the raw state, one table per maze.

What is measured. Two datasets are recorded with the explore phase in this process (or reused from
``--dataset-dir``): PointMaze U-maze explored by RND (TQC 64x64, ``--pointmaze-steps`` steps in
``--pointmaze-episode-steps``-step episodes) and AntMaze U-maze under uniform random actions
(``explore.method: random``, no learner; ``--antmaze-steps`` steps in ``--antmaze-envs`` envs of
``--antmaze-episode-steps``-step episodes: the random ant diffuses only ~1.2 units per 1000 steps, so
its episodes have to be long to leave the start cell). Each learner row is one real represent phase
(``gcpi.phases.represent.run`` with a :class:`~gcpi.phases.context.MemoryContext`), ``--seeds`` seeds
trained together; every figure is the mean over the seeds (the wall ratio is also given per seed).
The baselines are scored by the same functions: raw x, y, the raw state and the standardised state
(each as a Euclidean distance).

Columns, all from :func:`gcpi.analysis.geodesic.representation_metrics` (each distance averaged over the
8 dataset states nearest in x, y to each point) and :func:`gcpi.analysis.retention.probe`:

* ``geo``: mean over the 4 references of the Spearman correlation with the geodesic distance;
  ``(0,0)``, ``(0,8)``: the two references on either side of the block (raw x, y: 0.71 each);
* ``leak``: share of wall-crossing pairs closer than the free-line pairs one geodesic bin shorter
  (lower is better; raw x, y 0.28);
* ``wall``: ``d((0,0) -> (0,8)) / d((0,0) -> (8,0))`` for the Euclidean distance in z (geodesic 2.08,
  raw x, y 1.00), ``wall/seed`` each seed's, and ``wall d^2`` the same ratio of the *squared* z
  distance, which is what the temporal distance regresses onto steps (its ``||z||`` ratio is about the
  square root of its ratio in steps);
* ``ret mse``, ``ret |x|``: the retention decoder's test MSE over all state dimensions and mean |x|
  error, on held-out episodes (same decoder config for every row, ``--retention-epochs`` epochs);
* ``s``: wall seconds of the row (training, scores, heatmaps and retention).

Rows: raw x,y; raw state; standardised state; SimCLR at tau 0.1 and 1.5 and at tau 0.1 with tanh;
the thesis' temporal distance without negatives and with random, uniform, GMM and cheated negatives
(cheated reads the maze layout: PRIVILEGED, for diagnosis only, not a result); HILP's expectile
distance, with the discount set to the data's horizon (``--pointmaze-discount``, ``--antmaze-discount``;
see :mod:`gcpi.algorithms.representation.expectile`). A verdict line per maze names the unprivileged
rows that beat raw x, y on all four of from (0,0), from (0,8), leakage and wall ratio.

Budgets (CPU). The temporal distance trains ``--epochs`` passes over the episodes (one episode of up to
``--n-states`` states per update) on PointMaze, ``--antmaze-epochs`` on AntMaze (its episodes are few
and long); SimCLR and the expectile learner train about ``--updates`` updates (whole epochs over the
transitions, at least one). Networks, to fit the CPU: SimCLR's encoder 2x256 (the thesis' 3x256 costs
~1.6x), batch 512; the temporal distance's 64x64 (``--td-hidden``), Adam ``--td-learning-rate``; the
expectile's 2x256, batch 256, ``--polyak`` 0.05. Each row's heatmaps (the thesis' figures 5.7-5.17; other dimensions from
the standing goal pose) are copied to ``<out>/<maze>/<row>*.png``, the tables and every metric to
``<out>/results.json``.

Run (2 busy CPU cores: 21 minutes with the defaults, of which ~1 min records PointMaze and ~2 min
AntMaze; 3 seeds per row)::

    nice -n 5 python benchmarks/representation_quality.py
    nice -n 5 python benchmarks/representation_quality.py --dataset-dir /tmp/rq/data --mazes pointmaze

What to expect (measured with the defaults on this CPU, mean of 3 seeds). PointMaze, 20k RND steps in
100 episodes of 200 steps: the temporal distance beats raw x, y on every score (geodesic 0.91 vs 0.85,
from (0,0) 0.95 vs 0.71, from (0,8) 0.97 vs 0.71, leakage 0.12 vs 0.28, wall ratio 1.36 vs 1.00, per
seed 1.38/1.32/1.37, in steps 1.84) and its heatmaps bend round the block; every kind of negative
lowers its geodesic score (uniform ones raise the wall ratio to 1.54 but leak 0.33); SimCLR's large
wall ratios (1.6-2.6) come with leakage 0.43-0.61 and a negative Spearman from (0,8) at tau 0.1 (it
is no geodesic); the expectile distance ranks well (0.88) but does not bend from (0,0) (1.05).
AntMaze, 300k random steps in 9 episodes: the temporal distance with or without negatives again beats
x, y (wall ratio 1.42-1.57, but 1.25 to 1.83 from seed to seed) though the random ant came within 1 unit
of (0,8) in 2 of its 9 episodes only (~2k states); the expectile learner cannot carry a distance over the ~35k-step
paths of a random ant in ~1200 updates.

Why the episode length matters (issue 13): the temporal distance's loss takes the median of
``|t_i - t_j|`` over the pairs one episode holds, and an exploring point dwells and comes back, so in
500-step RND episodes the median time from the (0,0) area to the (8,0) area is that to the (0,8)
area (225 vs 203 steps; 1000-step episodes: 378 vs 474) and the wall ratio stays at 1.0-1.2 whatever
the epochs, widths, learning rate or negatives; in 200-step episodes travel dominates (90 vs 153
steps, ratio 1.7), and as the loss fits ``||z||^2`` to steps, the ``||z||`` ratio comes out near its
square root, 1.3-1.4.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.distance import cdist

from gcpi.analysis import retention
from gcpi.analysis.geodesic import NEIGHBOURS, NearestStates, representation_metrics, wall_ratio, xy_distance
from gcpi.analysis.heatmaps import distance_heatmaps
from gcpi.data.artifacts import load_encoder
from gcpi.data.store import Dataset, DatasetCorrupt
from gcpi.phases import explore, represent
from gcpi.phases import represent_learners as rl
from gcpi.phases.context import MemoryContext
from gcpi.platform.config.loading import from_dict

MAZES = ("pointmaze", "antmaze")
EVAL_SEED = 0  # the represent runs' ctx.seed: their scores read the dataset states of sample_rows(.., 0, 2)


@dataclasses.dataclass(frozen=True)
class Row:
    """One table row: a represent-phase run (``sections`` merged into the base config) or a baseline."""

    label: str
    sections: dict[str, dict[str, Any]] | None = None  # None: a baseline (``baseline`` names it)
    baseline: str = ""
    privileged: bool = False


# -- datasets ---------------------------------------------------------------------------------------


def _explore_config(args: argparse.Namespace, maze: str) -> dict[str, Any]:
    if maze == "pointmaze":
        steps, episode = args.pointmaze_steps, args.pointmaze_episode_steps
        return {"phase": "explore", "env": {"agent": "point", "maze": "umaze", "max_episode_steps": episode},
                "tqc": {"hidden": [64, 64], "batch_size": 128},
                "rnd": {"target_hidden": [64, 64], "predictor_hidden": [64, 64], "feature_dim": 32},
                "train": {"total_steps": steps, "learning_starts": 1000, "utd": 0.25, "report_every": 5000,
                          "checkpoint_every": 0, "buffer_size": steps},
                "explore": {"method": "rnd", "plot_every": 0}}
    steps, episode = args.antmaze_steps, args.antmaze_episode_steps
    # an ant that turns over stays over (one of 8 random episodes did, for 32k of its 37.5k steps): its
    # states would stand in for upright ones at the grid points, so a flip ends the episode
    return {"phase": "explore", "env": {"agent": "ant", "maze": "umaze", "max_episode_steps": episode,
                                        "terminate_on_flip": True},
            "train": {"total_steps": steps, "n_envs": args.antmaze_envs, "report_every": 50_000,
                      "checkpoint_every": 0, "buffer_size": args.antmaze_envs},
            "explore": {"method": "random", "plot_every": 0}}


def dataset(args: argparse.Namespace, maze: str, root: Path) -> tuple[Path, float]:
    """The maze's dataset directory under ``root`` (recorded there unless it is already complete) and
    the seconds its recording took (0 when reused)."""
    path = root / "datasets" / maze
    if (path / "manifest.json").exists():
        try:
            ds = Dataset(path, verify=False)
        except (DatasetCorrupt, OSError, ValueError) as err:  # say so rather than overwrite it
            raise SystemExit(f"{path} is not a readable dataset ({err}); remove it or pick another "
                             "--dataset-dir") from None
        if len(ds) == 0:
            raise SystemExit(f"{path} holds no transitions (an unfinished recording?); remove it")
        print(f"{maze}: reusing {path} ({len(ds):,} transitions, {ds.n_episodes} episodes)", flush=True)
        return path, 0.0
    print(f"{maze}: recording {path} ...", flush=True)
    start = time.perf_counter()
    metrics = explore.run(from_dict(_explore_config(args, maze)).phase_config(),
                          MemoryContext(seed=args.dataset_seed, workdir=root, run_id=maze, name=maze))
    seconds = time.perf_counter() - start
    ds = Dataset(path, verify=False)
    print(f"{maze}: {len(ds):,} transitions, {ds.n_episodes} episodes in {seconds:.0f} s, "
          f"coverage {metrics.get('explore/coverage', float('nan')):.2f}, "
          f"cells {metrics.get('explore/cells_reached', float('nan')):.0f}", flush=True)
    return path, seconds


# -- rows -------------------------------------------------------------------------------------------


def _epochs(units: int, batch: int, updates: int) -> int:
    return max(1, round(updates / max(1, units // batch)))


def rows(args: argparse.Namespace, maze: str, ds: Dataset) -> list[Row]:
    """The table's rows for ``maze``: budgets scaled to the dataset's size."""
    ant = maze == "antmaze"
    td_epochs = args.antmaze_epochs if ant else args.epochs
    n_states = args.antmaze_n_states if ant else args.n_states
    # negatives sit farther than anything one episode holds: the thesis' 1000 (its episode length), or
    # the episode length where the episodes are longer (the random ant's)
    negative_distance = float(max(1000, int(ds.episode_lengths.max())))
    simclr_batch, expectile_batch = 512, 256
    simclr = {"encoder": {"hidden": [256, 256]},
              "represent": {"method": "simclr", "epochs": _epochs(len(ds), simclr_batch, args.updates)}}

    def with_simclr(**over: Any) -> dict[str, dict[str, Any]]:
        return {**simclr, "simclr": {"batch_size": simclr_batch, **over}}

    def temporal(negatives: str = "none", n: int = 50) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {
            "encoder": {"hidden": list(args.td_hidden)},
            "represent": {"method": "temporal_distance", "epochs": td_epochs, "negatives": negatives},
            "temporal_distance": {"n_states": n_states, "learning_rate": args.td_learning_rate,
                                  "negative_distance": negative_distance}}
        if negatives != "none":
            out["represent"]["n_negatives"] = n
        if negatives == "gmm":
            out["gmm"] = {"n_components": [4, 8, 16], "covariance_types": ["full"], "max_samples": 20_000}
        return out

    expectile = {"represent": {"method": "expectile",
                               "epochs": _epochs(len(ds), expectile_batch, args.updates)},
                 "expectile": {"hidden": [256, 256], "batch_size": expectile_batch,
                               "discount": args.antmaze_discount if ant else args.pointmaze_discount,
                               "polyak": args.polyak}}
    return [
        Row("raw x,y", baseline="xy"),
        Row("raw state", baseline="state"),
        Row("standardised state", baseline="standardised"),
        Row("SimCLR tau 0.1", with_simclr(temperature=0.1)),
        Row("SimCLR tau 1.5", with_simclr(temperature=1.5)),
        Row("SimCLR tau 0.1 + tanh", {**with_simclr(temperature=0.1), "encoder": {"hidden": [256, 256], "tanh": True}}),
        Row("temporal distance", temporal()),
        Row("temporal + random neg", temporal("random")),
        Row("temporal + uniform neg", temporal("uniform")),
        Row("temporal + gmm neg", temporal("gmm")),
        Row("temporal + cheated neg", temporal("cheated", 10), privileged=True),
        Row(f"expectile (gamma {expectile['expectile']['discount']:g})", expectile),
    ]


def _merge(base: dict[str, Any], sections: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out = json.loads(json.dumps(base))
    for name, values in sections.items():
        out.setdefault(name, {}).update(values)
    return out


# -- scoring ----------------------------------------------------------------------------------------


def _squared_wall_ratio(encode: Callable[[np.ndarray], np.ndarray], near: NearestStates) -> float:
    return wall_ratio(lambda a, b: cdist(encode(a), encode(b), "sqeuclidean"), near)


def run_learner(row: Row, base: dict[str, Any], ds: Dataset, states: np.ndarray, seeds: int,
                out: Path) -> dict[str, Any]:
    """One represent-phase run: its metrics (means over seeds), each seed's wall ratio and the
    squared-distance wall ratio; its heatmaps copied under ``out``."""
    cfg = from_dict(_merge(base, row.sections or {})).phase_config()
    with tempfile.TemporaryDirectory(prefix="gcpi-rq-") as tmp:
        ctx = MemoryContext(seed=EVAL_SEED, workdir=tmp, name=row.label)
        start = time.perf_counter()
        metrics = represent.run(cfg, ctx)
        seconds = time.perf_counter() - start
        artifacts = Path(tmp) / "artifacts"
        for png in sorted((artifacts / "plots").glob("heatmaps*.png")):
            shutil.copy(png, out / f"{_slug(row.label)}{png.name.removeprefix('heatmaps')}")
        near = NearestStates(states, k=NEIGHBOURS)
        squared = []
        for i in range(seeds):
            params, _ = load_encoder(artifacts / ("encoder" if seeds == 1 else f"encoders/seed_{EVAL_SEED + i}"))
            squared.append(_squared_wall_ratio(rl.encode_fn(params), near))
    per_seed = ([metrics["wall_ratio"]] if seeds == 1 else
                [metrics[f"seed_{EVAL_SEED + i}/wall_ratio"] for i in range(seeds)])
    return {**{k: float(v) for k, v in metrics.items()}, "wall_ratio_per_seed": per_seed,
            "wall_ratio_squared": float(np.mean(squared)), "seconds": seconds,
            "epochs": cfg.represent.epochs}


def run_baseline(row: Row, ds: Dataset, env: Any, states: np.ndarray, retention_cfg: retention.RetentionConfig,
                 seeds: int, out: Path) -> dict[str, Any]:
    """A fixed representation (x, y, the state, the standardised state) through the same scores."""
    start = time.perf_counter()
    stats = rl.dataset_stats(ds)
    std = np.where(stats.std < 1e-8, 1.0, stats.std)
    encode: Callable[[np.ndarray], np.ndarray] = {
        "xy": lambda s: np.asarray(s, np.float64)[:, :2],
        "state": lambda s: np.asarray(s, np.float64),
        "standardised": lambda s: (np.asarray(s, np.float64) - stats.mean) / std}[row.baseline]
    distance = xy_distance if row.baseline == "xy" else (lambda a, b: cdist(encode(a), encode(b)))
    metrics: dict[str, Any] = dict(representation_metrics(distance, states, env.maze))
    metrics["wall_ratio_per_seed"] = [metrics["wall_ratio"]]
    metrics["wall_ratio_squared"] = _squared_wall_ratio(encode, NearestStates(states, k=NEIGHBOURS))
    finals = []
    for seed in range(EVAL_SEED, EVAL_SEED + seeds):  # the phase's probe, seed by seed
        index = represent.sample_rows(len(ds), retention_cfg.max_states, seed, 4)
        s = ds.gather("obs", index)
        finals.append(retention.probe(encode(s), s, retention_cfg, seed, groups=ds.episode_of(index)).final)
    metrics.update({k: float(np.mean([f[k] for f in finals])) for k in finals[0]})
    distance_heatmaps(distance, env.goal_state(0.0, 0.0), out / f"{_slug(row.label)}.png", env.maze,
                      title=f"{row.label}")
    metrics["seconds"] = time.perf_counter() - start
    return metrics


def _slug(label: str) -> str:
    return re.sub(r"[^0-9A-Za-z]+", "_", label).strip("_")


# -- the table --------------------------------------------------------------------------------------


COLUMNS = (("geo", "geodesic_score", "{:.3f}"), ("(0,0)", "geodesic_score/0_0", "{:.3f}"),
           ("(0,8)", "geodesic_score/0_8", "{:.3f}"), ("leak", "leakage", "{:.3f}"),
           ("wall", "wall_ratio", "{:.2f}"), ("wall d^2", "wall_ratio_squared", "{:.2f}"),
           ("ret mse", "retention/test_mse", "{:.4f}"), ("ret |x|", "retention/test_abs_x", "{:.3f}"),
           ("s", "seconds", "{:.0f}"))


def table(title: str, results: list[tuple[Row, dict[str, Any]]]) -> str:
    """The rows as a fixed-width text table (PRIVILEGED rows marked), and the verdict against x, y."""
    width = max(len(r.label) + (13 if r.privileged else 0) for r, _ in results)
    head = f"{'':<{width}}  " + "  ".join(f"{name:>8}" for name, _, _ in COLUMNS) + "  wall/seed"
    lines = [title, head, "-" * len(head)]
    for row, m in results:
        label = row.label + (" [PRIVILEGED]" if row.privileged else "")
        cells = "  ".join(f"{fmt.format(m[key]) if key in m else '-':>8}" for _, key, fmt in COLUMNS)
        lines.append(f"{label:<{width}}  {cells}  " + "/".join(f"{w:.2f}" for w in m["wall_ratio_per_seed"]))
    xy = next(m for r, m in results if r.baseline == "xy")
    winners = [r.label for r, m in results if r.sections is not None and not r.privileged
               and m["geodesic_score/0_0"] > xy["geodesic_score/0_0"]
               and m["geodesic_score/0_8"] > xy["geodesic_score/0_8"]
               and m["leakage"] < xy["leakage"] and m["wall_ratio"] > xy["wall_ratio"]]
    lines.append("beats raw x,y on from (0,0), from (0,8), leakage and wall ratio: "
                 + (", ".join(winners) if winners else "none"))
    return "\n".join(lines)


# -- main -------------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mazes", nargs="+", choices=MAZES, default=list(MAZES))
    p.add_argument("--pointmaze-steps", type=int, default=20_000, help="PointMaze RND env steps to record")
    p.add_argument("--pointmaze-episode-steps", type=int, default=200, help="PointMaze episode length")
    p.add_argument("--antmaze-steps", type=int, default=300_000, help="AntMaze random-action env steps to record")
    p.add_argument("--antmaze-episode-steps", type=int, default=37_500, help="AntMaze episode length")
    p.add_argument("--antmaze-envs", type=int, default=8, help="AntMaze envs stepped together")
    p.add_argument("--dataset-seed", type=int, default=0, help="seed of the recordings")
    p.add_argument("--dataset-dir", type=Path, default=None,
                   help="record the datasets here (<dir>/datasets/<maze>) or reuse them from here "
                        "(default: <out>)")
    p.add_argument("--epochs", type=int, default=30, help="temporal distance: passes over PointMaze's episodes")
    p.add_argument("--antmaze-epochs", type=int, default=250, help="temporal distance: passes over AntMaze's episodes")
    p.add_argument("--n-states", type=int, default=200,
                   help="temporal distance on PointMaze: states per episode batch (200 = whole episodes)")
    p.add_argument("--antmaze-n-states", type=int, default=1000,
                   help="temporal distance on AntMaze: states per batch (a random subset of an episode)")
    p.add_argument("--td-hidden", type=int, nargs="+", default=[64, 64], help="temporal distance encoder widths")
    p.add_argument("--td-learning-rate", type=float, default=3e-4, help="temporal distance Adam step size")
    p.add_argument("--updates", type=int, default=1500, help="SimCLR and expectile: about this many updates")
    p.add_argument("--pointmaze-discount", type=float, default=0.995, help="expectile discount on PointMaze")
    p.add_argument("--antmaze-discount", type=float, default=0.9999, help="expectile discount on AntMaze")
    p.add_argument("--polyak", type=float, default=0.05, help="expectile target averaging rate")
    p.add_argument("--seeds", type=int, default=3, help="seeds per learner row (trained together)")
    p.add_argument("--eval-states", type=int, default=20_000, help="dataset states the scores draw on")
    p.add_argument("--retention-epochs", type=int, default=20, help="retention decoder epochs")
    p.add_argument("--retention-states", type=int, default=10_000, help="retention probe states")
    p.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "gcpi-representation-quality")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    data_root = args.dataset_dir or args.out
    retention_section = {"epochs": args.retention_epochs, "max_states": args.retention_states,
                         "hidden": [256, 256, 256]}
    retention_cfg = retention.RetentionConfig(epochs=args.retention_epochs, max_states=args.retention_states,
                                              hidden=(256, 256, 256))
    tables, everything = [], {}
    for maze in args.mazes:
        path, record_s = dataset(args, maze, data_root)
        ds = Dataset(path, verify=False)
        _, env = represent.open_dataset(represent.DataConfig(dataset=str(path), verify=False), MemoryContext())
        states = ds.gather("obs", represent.sample_rows(len(ds), args.eval_states, EVAL_SEED, 2))
        base = {"phase": "represent", "name": f"rq-{maze}",
                "data": {"dataset": str(path), "verify": False, "eval_states": args.eval_states},
                "represent": {"seeds": args.seeds, "report_every": 1000, "checkpoint_every": 0,
                              "updates_per_dispatch": 16},
                "retention": retention_section}
        out = args.out / maze
        out.mkdir(exist_ok=True)
        results: list[tuple[Row, dict[str, Any]]] = []
        for row in rows(args, maze, ds):
            print(f"{maze}: {row.label} ...", flush=True)
            if row.sections is None:
                m = run_baseline(row, ds, env, states, retention_cfg, args.seeds, out)
            else:
                m = run_learner(row, base, ds, states, args.seeds, out)
            results.append((row, m))
            print(f"  geo {m['geodesic_score']:.3f}  (0,0) {m['geodesic_score/0_0']:.3f}  "
                  f"(0,8) {m['geodesic_score/0_8']:.3f}  leak {m['leakage']:.3f}  wall {m['wall_ratio']:.2f} "
                  f"({'/'.join(f'{w:.2f}' for w in m['wall_ratio_per_seed'])})  {m['seconds']:.0f} s", flush=True)
        title = (f"{maze} U-maze: {len(ds):,} transitions, {ds.n_episodes} episodes of up to "
                 f"{int(ds.episode_lengths.max()):,} steps ({ds.manifest.get('run', {}).get('method', '?')}"
                 f"{f', recorded in {record_s:.0f} s' if record_s else ', reused'}); {args.seeds} seed(s)")
        tables.append(table(title, results))
        everything[maze] = {"dataset": str(path), "transitions": len(ds), "episodes": ds.n_episodes,
                            "record_seconds": record_s,
                            "rows": [{"label": r.label, "privileged": r.privileged, "config": r.sections,
                                      "metrics": m} for r, m in results]}
        (args.out / "results.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                           **everything}, indent=1, default=float))
    print()
    print("\n\n".join(tables))
    print(f"\nheatmaps: {args.out}/<maze>/*.png; metrics: {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
