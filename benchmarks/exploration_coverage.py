"""Exploration coverage on PointMaze U-maze: every intrinsic method and the random control, side by side.

Each run is the real explore phase (``gcpi.phases.explore.run``: TQC on the intrinsic reward, the
thesis' network sizes, every transition recorded in a dataset) on PointMaze U-maze for ``--steps``
env steps, in its own worker process with one XLA thread; ``--parallel`` of them run at once. The
table prints, per method over steps, coverage (fraction of the free area visited on the 0.5-unit
grid, mean over the seeds) / cells reached (min over the seeds). The target
(issue 4): RND reaches every free cell and >= 90% coverage within the budget in every seed, clearly
above the random control.

Why 200-step episodes: the point moves ~0.2 units per step at full thrust and keeps its momentum, so
with the env's 1000-step episodes even uniform random actions cover 97% of the U-maze within 20k
steps (measured: random 0.967 vs RND 0.964), which tells nothing. The shortest path from the start
to the far end of cell (0, 8) is ~120 steps; with 200-step episodes random actions reach 0.49 of the
free area and 5 of the 7 cells in 50k steps (measured), so covering it takes directed exploration,
as the ant's does in AntMaze. ``--utd 0.25`` with 4 envs keeps the 10 runs within the hour here.

    python benchmarks/exploration_coverage.py                    # all methods, seeds 0 1, 50k steps
    python benchmarks/exploration_coverage.py --methods rnd random --steps 20000
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing as mp
import os
import tempfile
import time

METHODS = ("rnd", "noveld", "e3b", "noveld_e3b", "random")


def _config(args: argparse.Namespace, method: str, seed: int) -> dict:
    return {
        "name": f"coverage-{method}", "phase": "explore", "seed": seed,
        "env": {"agent": "point", "maze": "umaze", "max_episode_steps": args.episode_steps},
        "train": {"total_steps": args.steps, "n_envs": args.envs, "utd": args.utd,
                  "learning_starts": args.learning_starts, "buffer_size": args.steps,
                  "report_every": args.report_every},
        "tqc": {"batch_size": args.batch},
        "explore": {"method": method, "plot_every": 0},
    }


def _run(config: dict) -> dict:
    """One explore run in this worker; returns its coverage curve and wall time."""
    from gcpi.phases import explore
    from gcpi.phases.context import MemoryContext
    from gcpi.platform.config.loading import from_dict

    with tempfile.TemporaryDirectory(prefix="gcpi-coverage-") as tmp:
        ctx = MemoryContext(seed=config["seed"], workdir=tmp, run_id=f"{config['name']}-{config['seed']}",
                            name=config["name"])
        start = time.perf_counter()
        explore.run(from_dict(config).phase_config(), ctx)  # validated as `gcpi run` would
        wall = time.perf_counter() - start
    curve = [(step, m["explore/coverage"], m["explore/cells_reached"]) for step, m in ctx.reports
             if "explore/coverage" in m]
    return {"method": config["explore"]["method"], "seed": config["seed"], "curve": curve, "wall_s": wall}


def _at(curve: list[tuple[int, float, float]], step: int) -> tuple[float, float]:
    """Coverage and cells of the last report at or before ``step``."""
    before = [c for c in curve if c[0] <= step]
    return (before[-1][1], before[-1][2]) if before else (0.0, 0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per run (the budget)")
    parser.add_argument("--envs", type=int, default=4, help="parallel envs per run")
    parser.add_argument("--utd", type=float, default=0.25, help="gradient updates per env step")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--learning-starts", type=int, default=2_000)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--report-every", type=int, default=2_500)
    parser.add_argument("--parallel", type=int, default=max(1, (os.cpu_count() or 1)), help="runs at once")
    args = parser.parse_args()

    from gcpi.analysis.coverage import Coverage
    from gcpi.platform.services.context import worker_environment

    cells_total = Coverage("umaze").cells_total()
    os.environ.update(worker_environment(1))  # the workers inherit it before JAX starts: one core each
    runs = [_config(args, m, s) for m in args.methods for s in args.seeds]
    print(f"{len(runs)} runs of {args.steps:,} steps (PointMaze U, {args.envs} envs, utd {args.utd}, "
          f"batch {args.batch}), {args.parallel} at a time", flush=True)
    start = time.perf_counter()
    results = []
    with cf.ProcessPoolExecutor(args.parallel, mp_context=mp.get_context("spawn")) as pool:
        for result in cf.as_completed([pool.submit(_run, c) for c in runs]):
            r = result.result()
            cov, cells = _at(r["curve"], args.steps)
            print(f"  done: {r['method']:<11} seed {r['seed']}: coverage {cov:.3f}, cells {cells:.0f}/{cells_total}, "
                  f"{r['wall_s']:.0f} s ({args.steps / r['wall_s']:.0f} steps/s)", flush=True)
            results.append(r)
    total = time.perf_counter() - start

    marks = sorted({min(args.steps, m) for m in (5_000, 10_000, 20_000, 30_000, 40_000, args.steps)})
    print(f"\ncoverage (mean over seeds {args.seeds}) / cells reached (min over seeds) of {cells_total}")
    print(f"{'method':<12}" + "".join(f"{m:>16,}" for m in marks))
    summary = {}
    for method in args.methods:
        mine = [r for r in results if r["method"] == method]
        row = []
        for m in marks:
            points = [_at(r["curve"], m) for r in mine]
            row.append(f"{sum(p[0] for p in points) / len(points):>9.3f} / {min(p[1] for p in points):>2.0f}")
        print(f"{method:<12}" + "".join(f"{c:>16}" for c in row))
        finals = [_at(r["curve"], args.steps) for r in mine]
        summary[method] = (min(f[0] for f in finals), min(f[1] for f in finals),
                           sum(f[0] for f in finals) / len(finals))
    print(f"\nwall time {total / 60:.1f} min")
    if "rnd" in summary:
        low_cov, low_cells, mean_cov = summary["rnd"]
        ok = low_cells == cells_total and low_cov >= 0.9
        line = f"target: RND every cell and >= 90% coverage in every seed: min coverage {low_cov:.3f}, min cells " \
               f"{low_cells:.0f}/{cells_total} -> {'MET' if ok else 'NOT MET'}"
        if "random" in summary:
            line += f"; random control mean coverage {summary['random'][2]:.3f} vs RND {mean_cov:.3f}"
        print(line)


if __name__ == "__main__":
    main()
