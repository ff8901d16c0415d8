"""One check of gcpi on a machine with one NVIDIA GPU: does JAX see it, and how fast each part runs there.

``benchmarks/gpu_check.sh`` installs the ``cuda`` extra and runs this; ``--cpu`` runs every check on the
CPU at small sizes instead (``tests/test_gpu_check.py`` does, so the script works on the day a GPU is lent).
One JSON goes to ``--out``:

- ``device``: JAX's platform, device kind and count, its version. On the GPU path a JAX that sees no GPU
  stops the check here (exit 3, one line): every later figure would be a CPU's.
- ``tqc``: TQC steps/s on AntMaze U (batch 512, 2x256, 2 critics x 25 quantiles, 2 dropped per critic, one
  update per env step) at 1 and 16 envs, gcpi's own loop (``online.run_online``, as
  ``benchmarks/tqc_throughput.py``): ``learning_starts`` random steps and a compiled warm-up first, then the
  median of 5 timed rounds of the same env steps (and so updates) at each env count. The thesis' RTX 2080 Ti did about 310 steps/s at 1 env.
- ``simclr``: the SimCLR update at N = 8192 pairs (AntMaze states, 3x256 encoder, 1x256 head, as
  ``benchmarks/representation_speed.py``): seconds per update, its FLOP/s (XLA's cost analysis, else the
  analytic matmul count) and that as a share of the peak a square float32 matmul reaches in the same
  process, timed in turn with it.
- ``sweep``: ``gcpi sweep`` of the whole pipeline on AntMaze U (explore with RND -> represent, the temporal
  distance -> goal, the encoder reward on dataset goals), two seeds, every trial asking for half a GPU, so
  the two chains' trials share the one GPU side by side: per trial its phase, status, last steps/s and wall
  seconds, and per stage how long its two trials ran at the same time. The goal trials' steps/s are the
  pipeline's goal-phase figure, measured while they share the GPU.

    bash benchmarks/gpu_check.sh                      # on the GPU machine: install, then this
    python benchmarks/gpu_check.py --cpu --out /tmp/gpu_check.json   # the CPU path, small sizes
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # before JAX starts: the sweep's trials share it

import yaml

BENCHMARKS = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCHMARKS))  # the sibling benchmarks whose measurements this one reuses

NO_GPU = 3
"""Exit status of the GPU path when JAX sees no GPU."""


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much each check runs: the GPU's figures, or the CPU path's small ones (same code, fewer steps)."""

    tqc_rounds: int
    tqc_steps: int  # env steps (= updates, utd 1) per timed round, at every env count
    tqc_learning_starts: int
    tqc_warmup: int
    simclr_batch: int
    simclr_rounds: int
    peak_n: int
    explore_steps: int
    represent_epochs: int
    goal_steps: int
    episode_steps: int
    hidden: int
    tqc_envs: tuple[int, ...] = (1, 16)


GPU = Sizes(tqc_rounds=5, tqc_steps=1024, tqc_learning_starts=5000, tqc_warmup=512, simclr_batch=8192,
            simclr_rounds=5, peak_n=8192, explore_steps=20_000, represent_epochs=2, goal_steps=20_000,
            episode_steps=500, hidden=256)
CPU = Sizes(tqc_rounds=2, tqc_steps=32, tqc_learning_starts=256, tqc_warmup=32, simclr_batch=256, simclr_rounds=2,
            peak_n=512, explore_steps=1500, represent_epochs=1, goal_steps=1500, episode_steps=100, hidden=32,
            tqc_envs=(1, 4))


def device_figures(want_gpu: bool) -> dict[str, Any]:
    """What JAX runs on; on the GPU path, a ``SystemExit(NO_GPU)`` where it is not a GPU."""
    import jax

    devices = jax.devices()
    found = {"platform": devices[0].platform, "kind": devices[0].device_kind, "count": len(devices),
             "jax": jax.__version__, "backend": jax.default_backend()}
    if want_gpu and found["platform"] != "gpu":
        print(f"gpu_check: JAX sees no GPU (devices: {', '.join(str(d) for d in devices)}); is the cuda extra "
              "installed (pip install -e '.[cuda]') and does nvidia-smi show the GPU?", file=sys.stderr)
        raise SystemExit(NO_GPU)
    return found


def tqc_figures(sizes: Sizes, seed: int) -> dict[str, Any]:
    """TQC steps/s on AntMaze U at each of ``sizes.tqc_envs``: median and every round."""
    from tqc_throughput import BATCH, CRITICS, DROP, HIDDEN, QUANTILES, Gcpi

    by_envs = {}
    for n_envs in sizes.tqc_envs:
        args = argparse.Namespace(envs=n_envs, learning_starts=sizes.tqc_learning_starts, utd=1.0,
                                  buffer=max(100_000, sizes.tqc_learning_starts * 4), seed=seed, batch=BATCH,
                                  hidden=HIDDEN)
        learner = Gcpi(args)
        steps, warmup = (-(-k // n_envs) * n_envs for k in (sizes.tqc_steps, sizes.tqc_warmup))  # whole dispatches
        learner.run(sizes.tqc_learning_starts + warmup)  # random steps, compile, warm-up
        learner.run(warmup)  # the resumed loop, as every round runs it
        rates = [steps / learner.run(steps) for _ in range(sizes.tqc_rounds)]
        learner.envs.close()
        by_envs[str(n_envs)] = {"steps_per_s": statistics.median(rates), "rounds": rates, "steps_per_round": steps}
    return {"batch": BATCH, "hidden": list(HIDDEN), "critics": CRITICS, "quantiles": QUANTILES,
            "drop_per_critic": DROP, "utd": 1.0, "by_envs": by_envs}


def simclr_figures(sizes: Sizes, seed: int) -> dict[str, Any]:
    """The SimCLR update at ``sizes.simclr_batch`` pairs against a square float32 matmul, timed in turn."""
    import jax
    from representation_speed import Step, _jitted

    n = sizes.peak_n
    a = jax.random.normal(jax.random.PRNGKey(seed), (n, n))
    b = jax.random.normal(jax.random.PRNGKey(seed + 1), (n, n))
    peak = _jitted(f"matmul {n}^3", lambda x, y: x @ y, (a, b), 2 * n**3)
    step = Step(sizes.simclr_batch, "cosine", 2, seed)
    for _ in range(sizes.simclr_rounds):
        peak.time_round()
        step.timed.time_round()
    peak_flops, step_flops = peak.flops / peak.seconds, step.flops / step.timed.seconds
    return {"batch": sizes.simclr_batch, "update_s": step.timed.seconds, "update_flops": step.flops,
            "flops_source": step.source, "flop_per_s": step_flops, "peak_matmul_n": n, "peak_flop_per_s": peak_flops,
            "share_of_peak": step_flops / peak_flops, "states_per_s": 2 * sizes.simclr_batch / step.timed.seconds}


def pipeline_sweep(name: str, sizes: Sizes, gpu_share: float) -> dict[str, Any]:
    """The sweep: explore -> represent -> goal on AntMaze U, seeds 0 and 1, each trial ``gpu_share`` of a GPU."""
    resources = {"cpu": 1, "gpu": gpu_share}
    env = {"agent": "ant", "maze": "umaze", "max_episode_steps": sizes.episode_steps}
    hidden = [sizes.hidden, sizes.hidden]
    train = {"learning_starts": min(2000, sizes.explore_steps // 4), "report_every": max(sizes.explore_steps // 10, 1),
             "checkpoint_every": sizes.explore_steps}
    return {"name": name, "seeds": [0, 1], "pipeline": ["explore", "represent", "goal"], "max_failures": 0, "stages": {
        "explore": {"resources": resources, "experiment": {
            "env": env, "tqc": {"hidden": hidden},
            "train": {**train, "total_steps": sizes.explore_steps, "buffer_size": sizes.explore_steps},
            "explore": {"method": "rnd", "plot_every": 0}}},
        "represent": {"resources": resources, "experiment": {
            "represent": {"method": "temporal_distance", "negatives": "random", "epochs": sizes.represent_epochs,
                          "probe_retention": False},
            "encoder": {"hidden": [sizes.hidden] * 3},
            "temporal_distance": {"n_states": sizes.episode_steps}}},
        "goal": {"resources": resources, "experiment": {
            "env": env, "tqc": {"hidden": hidden},
            "train": {**train, "total_steps": sizes.goal_steps, "buffer_size": sizes.goal_steps},
            "evaluation": {"every": sizes.goal_steps, "episodes": 1},
            "goal": {"reward": "encoder", "goals": "dataset"}}}}}


def sweep_figures(sizes: Sizes, gpu_share: float, workdir: Path) -> dict[str, Any]:
    """Run :func:`pipeline_sweep` with ``gcpi sweep`` and read each trial's figures back from the ledger."""
    from gcpi.platform.ledger import rows as ledger
    from gcpi.platform.ledger import tracking
    from gcpi.platform.services.workdir import Workdir

    name = f"gpu-check-{time.strftime('%Y%m%d-%H%M%S')}"
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / f"{name}.yaml"
    path.write_text(yaml.safe_dump(pipeline_sweep(name, sizes, gpu_share), sort_keys=False))
    started = time.perf_counter()
    done = subprocess.run([str(Path(sys.executable).with_name("gcpi")), "sweep", str(path), "--workdir",
                           str(workdir / "runs")], check=False)
    wall = time.perf_counter() - started
    uri = Workdir.resolve(workdir / "runs").tracking_uri  # the one the sweep used
    rows = ledger.ledger_rows(uri, name)
    client = tracking.client(uri)
    trials = []
    for row in sorted(rows, key=lambda r: (r["stage"] or "", r["seed"] or 0)):
        info = client.get_run(row["run_id"]).info
        trials.append({"stage": row["stage"], "seed": row["seed"], "status": row["status"], "wall_s": row["wall_s"],
                       "steps_per_s": row["metrics"].get("steps_per_s"), "start_ms": info.start_time,
                       "end_ms": info.end_time})
    return {"name": name, "rc": done.returncode, "wall_s": wall, "gpu_per_trial": gpu_share, "trials": trials,
            "overlap_s": overlaps(trials)}


def overlaps(trials: list[dict[str, Any]]) -> dict[str, float]:
    """Per stage, the seconds its trials ran at the same time (latest start to earliest end, at least 0)."""
    by_stage: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        if t["start_ms"] is not None and t["end_ms"] is not None:
            by_stage.setdefault(t["stage"], []).append(t)
    return {stage: max(0.0, (min(t["end_ms"] for t in ts) - max(t["start_ms"] for t in ts)) / 1000)
            for stage, ts in by_stage.items() if len(ts) > 1}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("gpu_check.json"), help="the JSON of figures")
    parser.add_argument("--cpu", action="store_true", help="the CPU path: every check on the CPU, small sizes")
    parser.add_argument("--workdir", type=Path, default=None, help="the sweep's workdir (default: beside --out)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["tqc", "simclr", "sweep"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.cpu:
        os.environ["JAX_PLATFORMS"] = "cpu"
    sizes = CPU if args.cpu else GPU
    workdir = args.workdir or args.out.resolve().parent / "gpu_check_runs"
    figures: dict[str, Any] = {"path": "cpu" if args.cpu else "gpu", "host": platform.node(),
                               "cpus": os.cpu_count(), "sizes": dataclasses.asdict(sizes),
                               "device": device_figures(want_gpu=not args.cpu)}
    checks = {"tqc": lambda: tqc_figures(sizes, args.seed), "simclr": lambda: simclr_figures(sizes, args.seed),
              "sweep": lambda: sweep_figures(sizes, 0.0 if args.cpu else 0.5, workdir)}
    for check, measure in checks.items():
        if check in args.skip:
            continue
        started = time.perf_counter()
        figures[check] = measure() | {"check_s": time.perf_counter() - started}
        args.out.write_text(json.dumps(figures, indent=1))  # after each check: a later failure keeps these
        print(f"gpu_check: {check} done in {figures[check]['check_s']:.0f} s", flush=True)
    print(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
