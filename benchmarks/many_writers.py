"""How many writers one SQLite tracking store takes: 1 to 32 processes logging to it at once.

Each writer is a process of ``tests/test_many_writers.py``'s kind: it opens the store through
``gcpi.platform.ledger.tracking``, makes a run and, released with the others, logs ``--steps`` reports of ``--keys``
metrics (one ``log_batch`` each, as ``ctx.report`` does) as fast as it can; every metric is then counted
back. Printed per writer count: the wall time, the store's throughput (batches and metrics per second, all
writers together), the latency of one report (p50, p99, max) and the failures the client retried ("database
is locked": SQLite's 20 s busy timeout ran out). A trial reports every ``train.report_every`` steps, so what
a sweep asks of the store is (trials) x (steps/s) / report_every reports per second: compare that with
the throughput here. ``python benchmarks/many_writers.py`` (~5 min on the 2-core machine).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from mlflow import MlflowClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_many_writers import EXPERIMENT, run_writers, summary


def counted(uri: str) -> int:
    """Every metric value in the store, through the MLflow client."""
    mlflow = MlflowClient(uri)
    runs = mlflow.search_runs([mlflow.get_experiment_by_name(EXPERIMENT).experiment_id], max_results=1000)
    return sum(len(mlflow.get_metric_history(r.info.run_id, key)) for r in runs for key in r.data.metrics)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writers", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    parser.add_argument("--steps", type=int, default=200, help="reports per writer")
    parser.add_argument("--keys", type=int, default=5, help="metrics per report")
    args = parser.parse_args()
    print(f"{'writers':>7} {'metrics':>8} {'wall s':>7} {'batches/s':>9} {'metrics/s':>9} {'p50 ms':>7} "
          f"{'p99 ms':>7} {'max ms':>7} {'retried':>7} {'locked':>6} {'lost':>5}", flush=True)
    for writers in args.writers:
        with tempfile.TemporaryDirectory(prefix="gcpi-writers-") as tmp:
            result = run_writers(Path(tmp), writers, args.steps, args.keys)
            s = summary(result, args.steps, args.keys)
            lost = s["metrics"] - counted(result["uri"])
        print(f"{writers:>7} {s['metrics']:>8} {s['wall_s']:>7.1f} {s['batches_per_s']:>9.0f} {s['metrics_per_s']:>9.0f} "
              f"{s['batch_ms_p50']:>7.1f} {s['batch_ms_p99']:>7.0f} {s['batch_ms_max']:>7.0f} {s['retried']:>7} "
              f"{s['locked']:>6} {lost:>5}", flush=True)
        reasons = sorted({e[:160] for w in result["writers"] for e in w["retried"]})
        for reason in reasons:  # what the client retried
            print(f"{'':>7} retried: {reason}", flush=True)


if __name__ == "__main__":
    main()
