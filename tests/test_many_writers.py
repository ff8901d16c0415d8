"""Many writers on one SQLite tracking store lose no metric (issue 16, section 2).

8 processes, as 8 trials of a sweep would, each open the store through ``gcpi.platform.ledger.tracking``, make a
run and then, all released at once, log 200 reports of 5 metrics (one ``log_batch`` each, as
``ctx.report`` does): every one of the 8,000 metrics must be in the store, counted back with a fresh MLflow
client, at its step with its value. Each writer also counts the store's transient failures it retried
("database is locked"), and the test prints the throughput; ``benchmarks/many_writers.py`` runs the same
writers at 1 to 32 processes (the figures are in docs/reference.md, "Ledger").
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from mlflow import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
WRITERS, STEPS, KEYS = 8, 200, 5
EXPERIMENT = "writers"

WRITER = """
import json, sys, time
from pathlib import Path
from gcpi.platform.ledger import tracking

uri, index, steps, keys, signals = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), Path(sys.argv[5])
retried = []
transient = tracking.is_transient


def counted(err):  # what the client's retry loop asks of every failed call: counted when it retries
    if transient(err):
        text = str(err)
        lines = [line for line in text.splitlines() if "OperationalError" in line] or text.splitlines() or [text]
        retried.append("database is locked" if "database is locked" in text else lines[0][:200])
        return True
    return False


tracking.is_transient = counted
mlflow = tracking.client(uri)
experiment = tracking.experiment_id(mlflow, "writers")
run = tracking.start_run(mlflow, experiment, f"writer-{index}", {"test.writer": str(index)})
(signals / f"ready-{index}").touch()
while not (signals / "go").exists():
    time.sleep(0.005)
latencies = []
started = time.monotonic()
for step in range(steps):
    before = time.monotonic()
    tracking.log_metrics(mlflow, run, {f"m{k}": index * 1e6 + step * 10 + k for k in range(keys)}, step)
    latencies.append(time.monotonic() - before)
seconds = time.monotonic() - started
tracking.terminate(mlflow, run, "FINISHED")
print(json.dumps({"index": index, "run_id": run, "seconds": seconds, "latencies": latencies, "retried": retried}))
"""


def _env() -> dict[str, str]:
    """A writer's environment: this checkout importable, no MLflow telemetry, a generous retry deadline."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MLFLOW_DISABLE_TELEMETRY": "true", "GCPI_TRACKING_RETRY_S": "300"}
    env.pop("PYTEST_CURRENT_TEST", None)  # MLflow's read-only-session check is for its own tests
    return env


def run_writers(directory: Path, writers: int, steps: int, keys: int, uri: str | None = None) -> dict:
    """``writers`` processes logging ``steps`` batches of ``keys`` metrics each to one store (a new SQLite file
    in ``directory`` unless ``uri``), released together once every one has opened the store and made its run.
    Returns the wall time from the release to the last exit and each writer's report."""
    uri = uri or f"sqlite:///{directory / 'mlflow.db'}"
    MlflowClient(uri).search_experiments()  # the schema made before anyone contends for it
    signals = directory / "signals"
    signals.mkdir()
    script = directory / "writer.py"
    script.write_text(textwrap.dedent(WRITER))
    # output to files, not pipes: MLflow logs a traceback per failed try, which could fill a pipe and block
    logs = [directory / f"writer-{i}.log" for i in range(writers)]
    procs = [subprocess.Popen([sys.executable, str(script), uri, str(i), str(steps), str(keys), str(signals)],
                              env=_env(), stdout=log.open("w"), stderr=subprocess.STDOUT)
             for i, log in enumerate(logs)]
    try:
        deadline = time.monotonic() + 300
        while not all((signals / f"ready-{i}").exists() for i in range(writers)):
            failed = [(i, p.returncode) for i, p in enumerate(procs) if p.poll() is not None]
            assert not failed, f"writer {failed[0][0]} exited {failed[0][1]} before the start:\n{_tail(logs[failed[0][0]])}"
            assert time.monotonic() < deadline, "the writers did not start in time"
            time.sleep(0.05)
        released = time.monotonic()
        (signals / "go").touch()
        codes = [p.wait(timeout=600) for p in procs]
        wall = time.monotonic() - released
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    failed = [i for i, code in enumerate(codes) if code != 0]
    assert not failed, "\n\n".join(f"writer {i} exited {codes[i]}:\n{_tail(logs[i])}" for i in failed)
    reports = [json.loads(log.read_text().strip().splitlines()[-1]) for log in logs]
    return {"uri": uri, "wall_s": wall, "writers": reports}


def summary(result: dict, steps: int, keys: int) -> dict:
    """Throughput and latency of one ``run_writers`` result."""
    latencies = sorted(x for w in result["writers"] for x in w["latencies"])
    batches = len(latencies)
    return {"writers": len(result["writers"]), "metrics": batches * keys, "batches": batches,
            "wall_s": result["wall_s"], "metrics_per_s": batches * keys / result["wall_s"],
            "batches_per_s": batches / result["wall_s"],
            "batch_ms_p50": 1000 * statistics.median(latencies),
            "batch_ms_p99": 1000 * latencies[min(batches - 1, int(0.99 * batches))],
            "batch_ms_max": 1000 * latencies[-1],
            "retried": sum(len(w["retried"]) for w in result["writers"]),
            "locked": sum("database is locked" in e for w in result["writers"] for e in w["retried"])}


def _tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:] if path.exists() else ""


def test_eight_writers_on_one_sqlite_store_lose_no_metric(tmp_path: Path) -> None:
    result = run_writers(tmp_path, WRITERS, STEPS, KEYS)
    fresh = MlflowClient(result["uri"])
    experiment = fresh.get_experiment_by_name(EXPERIMENT)
    runs = fresh.search_runs([experiment.experiment_id], max_results=100)
    assert sorted(int(r.data.tags["test.writer"]) for r in runs) == list(range(WRITERS))  # one run each
    counted = 0
    for run in runs:
        index = int(run.data.tags["test.writer"])
        assert run.info.status == "FINISHED"
        for k in range(KEYS):
            history = sorted((m.step, m.value) for m in fresh.get_metric_history(run.info.run_id, f"m{k}"))
            assert history == [(step, index * 1e6 + step * 10 + k) for step in range(STEPS)], (index, k)
            counted += len(history)
            assert run.data.metrics[f"m{k}"] == index * 1e6 + (STEPS - 1) * 10 + k  # the latest value
    assert counted == WRITERS * STEPS * KEYS == 8000
    figures = summary(result, STEPS, KEYS)
    print(f"\n{WRITERS} writers x {STEPS} batches x {KEYS} metrics: {counted} of {WRITERS * STEPS * KEYS} counted back; "
          f"{figures['wall_s']:.1f} s, {figures['metrics_per_s']:.0f} metrics/s ({figures['batches_per_s']:.0f} "
          f"batches/s), batch p50 {figures['batch_ms_p50']:.1f} ms, p99 {figures['batch_ms_p99']:.1f} ms, max "
          f"{figures['batch_ms_max']:.0f} ms; {figures['retried']} retried failures ({figures['locked']} 'database "
          "is locked')")
