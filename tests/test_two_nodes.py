"""Two Ray nodes on this machine, a sweep joining them with ``--address`` (issue 16, section 2).

Node A is a Ray head started with ``ray start --head``; node B joins it as a second process tree, in its own
session, as ``ray start --address`` would, each with a custom resource of its own. Both listen on 127.0.0.1
only: every node is started with ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``. (``ray start`` cannot start such a
worker node on Linux: with the flag it refuses, "Multi-node Ray clusters are not supported on Windows and
OSX"; without it, it rewrites ``--node-ip-address=127.0.0.1`` and ``--address=127.0.0.1:PORT`` to the
machine's routable address, and a node at any other address, even 127.0.0.2, listens on every interface.
So node B is started by the few lines of ``ray start``'s worker branch: ``RayParams`` and ``Node``.)

Node B has no filesystem of A's to read: it runs in a mount namespace of its own in which the workdir's
``datasets/``, ``cache/`` and ``resolved/`` are empty directories of B's; the tracking store (SQLite, with
MLflow's artifacts beside it) stands in for a tracking server both reach, and the storage is a ``file://``
URI standing in for a bucket. (Hence the test needs ``unshare`` and ``mount``: it is skipped where the
kernel refuses a mount namespace.)

1. With only node A up, a pipeline sweep explores (random actions, 1,000 PointMaze steps) and trains a tiny
   encoder on that dataset; node B joins while the encoder trains.
2. A goal sweep of two seeds (one CPU each; each node has one) consumes that dataset and encoder by
   reference: one trial runs on each node. Once the trial on B is past its first checkpoint, B is killed
   (SIGKILL to every process of its session: a power cut), and Tune retries the trial on A from its
   checkpoint, in the same MLflow run.

What the tests read back: every trial's ``gcpi.node`` / ``gcpi.nodes`` tags, the retried run's metric
history and Tune's results log in the storage, B's own cache (the dataset downloaded from the storage, hash
checked) and the lineage tags, and the listening sockets of both nodes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from test_sweep import (
    GCPI,
    is_loopback,
    listening_sockets,
    process_tree,
    runs_of,
    session_processes,
    trial_runs,
    write,
)

from gcpi.data import Dataset
from gcpi.platform.execution import runner
from gcpi.platform.execution import sweep as sweep_module
from gcpi.platform.execution.sweep import LOOPBACK_ENV
from gcpi.platform.ledger import tracking

RAY = str(Path(sys.executable).with_name("ray"))
PRODUCE, CONSUME = "produce", "consume"
# 2,600 steps left after the stop condition (~5 s here): with warm compiles (one JAX cache for the suite) a
# trial of 1,500 steps once finished between the poll that saw step 400 and the SIGSTOP
TOTAL, REPORT_EVERY, CHECKPOINT_EVERY = 3000, 100, 300
PRIVATE = ("datasets", "cache", "resolved")  # what node B sees of the workdir: directories of its own

EXPLORE = {
    "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 100},
    "train": {"total_steps": 1000, "report_every": 500, "checkpoint_every": 0, "buffer_size": 1000},
    "explore": {"method": "random", "plot_every": 0, "shard_size": 400},
}
REPRESENT = {
    "data": {"eval_states": 500},
    "represent": {"method": "simclr", "epochs": 1, "report_every": 10, "probe_retention": False},
    "simclr": {"batch_size": 128, "projection_hidden": [16], "projection_dim": 4},
    "encoder": {"hidden": [16], "z_dim": 4},
}


def goal(dataset: str, encoder: str) -> dict:
    return {
        "phase": "goal",
        "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 100},
        "tqc": {"hidden": [32, 32], "batch_size": 32},
        "train": {"total_steps": TOTAL, "learning_starts": 100, "report_every": REPORT_EVERY,
                  "checkpoint_every": CHECKPOINT_EVERY, "buffer_size": 5000},
        "evaluation": {"every": 0, "episodes": 1, "max_episode_steps": 20},
        "goal": {"reward": "encoder", "goals": "dataset", "encoder": encoder},
        "data": {"dataset": dataset},
    }


# -- the nodes ------------------------------------------------------------------------------------------

NODE = """
import json, signal, sys
import ray._private.node, ray._private.parameter

gcs, resources, temp_dir, store = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], int(sys.argv[4])
params = ray._private.parameter.RayParams(
    gcs_address=gcs, node_ip_address="127.0.0.1", num_cpus=1, resources=resources, temp_dir=temp_dir,
    object_store_memory=store, include_log_monitor=False, node_manager_port=0, min_worker_port=0,
    max_worker_port=0)
params.dashboard_agent_listen_port = None  # a free port, not the head's
node = ray._private.node.Node(params, head=False, shutdown_at_exit=True, spawn_reaper=True)
print("joined", node.node_id, flush=True)
signal.sigwait({signal.SIGTERM, signal.SIGINT})
"""

# Bind node B's own directories over the workdir's, then run the node: argv = pairs of (own, workdir's) dirs,
# "--", the command.
MOUNTS = 'while [ "$1" != "--" ]; do mount --bind "$1" "$2" || exit 97; shift 2; done; shift; exec "$@"'
STORE_BYTES = 100 * 1024 * 1024


def wait_for(condition, timeout: float, what: str, proc: subprocess.Popen, log: Path, every: float = 0.25):
    """``condition()`` once it is truthy; fails with ``log``'s tail if ``proc`` ends first or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args[:3]} ended (rc {proc.returncode}) before {what}:\n{tail(log)}")
        time.sleep(every)
    raise AssertionError(f"timed out waiting for {what}:\n{tail(log)}")


def tail(log: Path, chars: int = 3000) -> str:
    return log.read_text(errors="replace")[-chars:] if log.exists() else ""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_env() -> dict[str, str]:
    """Both nodes' environment: loopback only; node deaths noticed within seconds (5 failed health checks
    1 s apart, not 3 s); no MLflow telemetry."""
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_health_check_period_ms": "1000",
           "MLFLOW_DISABLE_TELEMETRY": "true"}
    env.pop("PYTEST_CURRENT_TEST", None)
    env.pop("RAY_ADDRESS", None)
    return env


def namespace_command() -> list[str]:
    """``unshare`` for a private mount namespace (as root, or in a user namespace of one's own)."""
    return ["unshare", "--mount", "--propagation", "private",
            *([] if os.geteuid() == 0 else ["--user", "--map-root-user"])]


def check_namespaces(tmp: Path) -> None:
    """Skip unless this machine lets a process bind-mount in a mount namespace of its own."""
    (tmp / "probe-a").mkdir()
    (tmp / "probe-b").mkdir()
    try:
        done = subprocess.run([*namespace_command(), "sh", "-c", MOUNTS, "sh", str(tmp / "probe-a"),
                               str(tmp / "probe-b"), "--", "true"], check=False, capture_output=True, text=True,
                              timeout=60)
    except FileNotFoundError:
        pytest.skip("no `unshare` here: node B cannot get a filesystem view of its own")
    if done.returncode != 0:
        pytest.skip(f"no mount namespace here (node B cannot get a filesystem view of its own): {done.stderr[-500:]}")


def kill_session(proc: subprocess.Popen) -> None:
    """SIGKILL every process of ``proc``'s session (a node: its raylet, agents and workers), until none is left."""
    for _ in range(20):
        pids = session_processes(proc.pid)
        if not pids:
            break
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)


class Nodes:
    """Node A (the head) and node B, each a session of its own; ``close`` kills both."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.temp = Path(tempfile.mkdtemp(prefix="gcpi-2n-", dir="/tmp"))  # Ray's socket paths must stay short
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.a: subprocess.Popen | None = None
        self.b: subprocess.Popen | None = None

    def start_head(self) -> None:
        out = (self.root / "node-a.log").open("w")
        self.a = subprocess.Popen(
            [RAY, "start", "--head", f"--port={self.port}", "--num-cpus=1", '--resources={"node_a": 1}',
             f"--object-store-memory={STORE_BYTES}", f"--temp-dir={self.temp / 'a'}", "--include-dashboard=false",
             f"--ray-client-server-port={free_port()}", f"--dashboard-agent-listen-port={free_port()}",
             "--disable-usage-stats", "--block"],
            env=node_env(), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        log = self.root / "node-a.log"
        wait_for(lambda: "Ray runtime started" in log.read_text(), 180, "node A", self.a, log)

    def start_b(self, workdir: Path) -> None:
        """Node B, seeing its own empty ``datasets/``, ``cache/`` and ``resolved/`` in the workdir."""
        mounts = []
        for name in PRIVATE:
            (workdir / name).mkdir(exist_ok=True)
            (self.root / "node-b" / name).mkdir(parents=True)
            mounts += [str(self.root / "node-b" / name), str(workdir / name)]
        out = (self.root / "node-b.log").open("w")
        self.b = subprocess.Popen(
            [*namespace_command(), "sh", "-c", MOUNTS, "sh", *mounts, "--", sys.executable, "-c", NODE,
             self.address, json.dumps({"node_b": 1}), str(self.temp / "b"), str(STORE_BYTES)],
            env=node_env(), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        log = self.root / "node-b.log"
        wait_for(lambda: "joined" in log.read_text(), 180, "node B", self.b, log)

    def close(self) -> None:
        for proc in (self.b, self.a):
            if proc is not None:
                kill_session(proc)
        shutil.rmtree(self.temp, ignore_errors=True)


def sweep(path: Path, workdir: Path, storage: str, address: str, log: Path) -> subprocess.Popen:
    """``gcpi sweep path --address address`` in the background, output to ``log``."""
    return subprocess.Popen([*GCPI, "sweep", str(path), "--workdir", str(workdir), "--storage", storage,
                             "--address", address], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env={k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"})


def finished(proc: subprocess.Popen, log: Path, timeout: float) -> None:
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError(f"the sweep still ran after {timeout:.0f} s:\n{tail(log)}") from None
    assert proc.returncode == 0, tail(log)


def node_ids(mlflow, sweep_name: str) -> dict[int, list[str]]:
    """Trial index -> the nodes its attempts ran on (``gcpi.nodes``)."""
    return {index: run.data.tags.get("gcpi.nodes", "").split(",") for index, run in trial_runs(mlflow, sweep_name).items()}


@pytest.fixture(scope="module")
def two_nodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("two_nodes")
    check_namespaces(root)
    workdir, store = root / "w", root / "store"
    workdir.mkdir(mode=0o700)
    storage = store.as_uri()
    nodes, drivers = Nodes(root), []
    try:
        started = time.monotonic()
        nodes.start_head()
        head_up = time.monotonic() - started

        # 1. explore -> represent, on node A alone; B joins while the encoder trains
        produce = write(root / "produce.yaml", {
            "name": PRODUCE, "seeds": [0], "pipeline": ["explore", "represent"], "max_failures": 0,
            "stages": {"explore": {"resources": {"cpu": 1}, "experiment": EXPLORE},
                       "represent": {"resources": {"cpu": 1}, "experiment": REPRESENT}}})
        log = root / "produce.log"
        driver = sweep(produce, workdir, storage, nodes.address, log)
        drivers.append(driver)
        mlflow = tracking.client(f"sqlite:///{workdir / 'mlflow.db'}")  # its open lock keeps the driver's creation whole

        def stage(name: str):
            return next((r for r in trial_runs(mlflow, PRODUCE).values() if r.data.tags.get("gcpi.stage") == name), None)

        wait_for(lambda: stage("represent"), 300, "the represent stage", driver, log)
        nodes.start_b(workdir)
        finished(driver, log, 600)
        explore_id, represent_id = stage("explore").info.run_id, stage("represent").info.run_id

        # 2. two goal trials on the dataset and encoder, one per node; node B dies past the first checkpoint
        consume = write(root / "consume.yaml", {
            "name": CONSUME, "seeds": [0, 1], "resources": {"cpu": 1}, "max_failures": 2,
            "experiment": goal(f"run:{explore_id}/dataset", f"run:{represent_id}/encoder")})
        log = root / "consume.log"
        driver = sweep(consume, workdir, storage, nodes.address, log)
        drivers.append(driver)
        node_b = (root / "node-b.log").read_text().split("joined", 1)[1].split()[0]

        def on_b():
            return next((r for r in trial_runs(mlflow, CONSUME).values() if r.data.tags.get("gcpi.node") == node_b), None)

        victim = wait_for(on_b, 300, "a goal trial on node B", driver, log)
        index = int(victim.data.tags["gcpi.trial_index"])
        wait_for(lambda: len(trial_runs(mlflow, CONSUME)) == 2, 300, "both goal trials", driver, log)
        listening = listening_sockets([*session_processes(nodes.a.pid), *session_processes(nodes.b.pid),
                                       *process_tree(driver.pid)])

        # Past its first checkpoint (in the storage) and one report beyond, the trial is frozen (SIGSTOP: it
        # could otherwise finish before the kill on a fast machine), then node B dies with it.
        checkpoint = store / CONSUME / f"{CONSUME}-{index:03d}-s{index}" / "checkpoint_000000"

        def past_checkpoint() -> bool:
            return checkpoint.is_dir() and mlflow.get_run(victim.info.run_id).data.metrics.get(
                "env_step", 0) >= CHECKPOINT_EVERY + REPORT_EVERY

        wait_for(past_checkpoint, 300, "the trial on B past its first checkpoint", driver, log, every=0.02)
        os.kill(int(victim.data.tags["gcpi.pid"]), signal.SIGSTOP)
        kill_session(nodes.b)
        killed_ms = int(time.time() * 1000)
        killed_at = int(mlflow.get_run(victim.info.run_id).data.metrics["env_step"])  # all B logged
        finished(driver, log, 600)
        yield {"mlflow": mlflow, "workdir": workdir, "store": store, "root": root, "node_b": node_b,
               "node_a": stage("explore").data.tags["gcpi.node"], "explore": explore_id, "represent": represent_id,
               "victim": victim.info.run_id, "victim_index": index, "killed_at": killed_at, "killed_ms": killed_ms,
               "listening": listening, "log": log.read_text(), "head_up_s": head_up,
               "total_s": time.monotonic() - started}
    finally:
        for driver in drivers:  # a failure above leaves the driver running
            if driver.poll() is None:
                driver.kill()
                driver.wait(timeout=30)
        nodes.close()


def test_trials_ran_on_both_nodes(two_nodes):
    mlflow, a, b = two_nodes["mlflow"], two_nodes["node_a"], two_nodes["node_b"]
    assert a != b and len(a) == len(b) == 56  # Ray node ids, 28 bytes in hex
    produced = node_ids(mlflow, PRODUCE)
    assert sorted(produced.values()) == [[a], [a]]  # explore and represent, on A alone
    consumed = node_ids(mlflow, CONSUME)
    victim = two_nodes["victim_index"]
    assert consumed[victim] == [b, a]  # first on B, retried on A
    assert consumed[1 - victim] == [a]
    for run in [*trial_runs(mlflow, PRODUCE).values(), *trial_runs(mlflow, CONSUME).values()]:
        assert run.info.status == "FINISHED"
        assert run.data.tags["gcpi.node"] == run.data.tags["gcpi.nodes"].split(",")[-1]
        assert run.data.tags["gcpi.host"] == socket.gethostname()
    print(f"\ntrials per node (two-node test, {two_nodes['total_s']:.0f} s, head up in {two_nodes['head_up_s']:.0f} s):",
          f"A {a}: explore {two_nodes['explore']}, represent {two_nodes['represent']},",
          ", ".join(f"goal trial {i} (run {r.info.run_id})" for i, r in trial_runs(mlflow, CONSUME).items()),
          f"| B {b}: goal trial {victim} until killed at env step {two_nodes['killed_at']}")


def test_the_trial_whose_node_died_continued_its_run_on_the_other_node_from_its_checkpoint(two_nodes):
    mlflow, run_id, index = two_nodes["mlflow"], two_nodes["victim"], two_nodes["victim_index"]
    killed_at, killed_ms = two_nodes["killed_at"], two_nodes["killed_ms"]
    run = mlflow.get_run(run_id)
    assert run.data.tags["gcpi.restarts"] == "1" and run.info.status == "FINISHED"
    assert len(trial_runs(mlflow, CONSUME)) == 2 and len(runs_of(mlflow, CONSUME)) == 3  # no second run
    assert CHECKPOINT_EVERY < killed_at < TOTAL
    # one metric history, every report once: up to the kill logged from B, the rest from A afterwards
    history = sorted(mlflow.get_metric_history(run_id, "env_step"), key=lambda m: m.step)
    assert [m.step for m in history] == list(range(REPORT_EVERY, TOTAL + 1, REPORT_EVERY))
    assert [m.step for m in history if m.timestamp <= killed_ms] == list(range(REPORT_EVERY, killed_at + 1, REPORT_EVERY))
    assert all(m.timestamp > killed_ms for m in history if m.step > killed_at)

    # Tune's results log (the driver's, in the storage): two attempts, two processes; the second's first report
    # is the first after the last checkpoint the first one made (not step 100: no start from scratch), and
    # Tune counts its iterations on from that checkpoint's
    trial_dir = two_nodes["store"] / CONSUME / f"{CONSUME}-{index:03d}-s{index}"
    rows = [json.loads(line) for line in (trial_dir / "result.json").read_text().splitlines()]
    starts = [i for i, row in enumerate(rows) if row["iterations_since_restore"] == 1]
    assert len(starts) == 2, rows
    first, second = rows[:starts[1]], rows[starts[1]:]
    assert len({row["pid"] for row in first}) == len({row["pid"] for row in second}) == 1
    assert first[0]["pid"] != second[0]["pid"]
    saved = [row for row in first if row.get("checkpoint_dir_name")][-1]
    resumed_from = int(saved["env_step"])
    assert resumed_from % CHECKPOINT_EVERY == 0 and CHECKPOINT_EVERY <= resumed_from <= killed_at
    assert int(second[0]["env_step"]) == resumed_from + REPORT_EVERY
    assert second[0]["training_iteration"] == saved["training_iteration"] + 1
    assert int(second[-1]["env_step"]) == TOTAL
    restored = f"from checkpoint: Checkpoint(filesystem=local, path={trial_dir / saved['checkpoint_dir_name']})"
    assert restored in two_nodes["log"]
    print(f"\nretried trial: run {run_id} (trial {index}), steps {REPORT_EVERY}..{killed_at} logged on B, killed there; "
          f"resumed from the checkpoint at step {resumed_from} on A, which logged {killed_at + REPORT_EVERY}..{TOTAL}; "
          f"gcpi.nodes {run.data.tags['gcpi.nodes']}")


def test_the_trial_on_b_fetched_the_dataset_and_encoder_made_on_a_from_the_storage(two_nodes):
    mlflow, workdir, store = two_nodes["mlflow"], two_nodes["workdir"], two_nodes["store"]
    explore_id, represent_id = two_nodes["explore"], two_nodes["represent"]
    producers = {r.info.run_id: r for r in trial_runs(mlflow, PRODUCE).values()}
    assert {producers[explore_id].data.tags["gcpi.nodes"], producers[represent_id].data.tags["gcpi.nodes"]} == {
        two_nodes["node_a"]}
    run = mlflow.get_run(two_nodes["victim"])
    assert run.data.tags["gcpi.upstream.dataset"] == explore_id
    assert run.data.tags["gcpi.upstream.encoder"] == represent_id
    sources = {json.loads(i.dataset.source)["uri"] for i in run.inputs.dataset_inputs}
    assert f"{store.as_uri()}/datasets/{explore_id}" in sources  # the producer's dataset, as uploaded
    assert f"run:{represent_id}/encoder" in sources

    own = two_nodes["root"] / "node-b"  # what B's trial saw as the workdir's datasets/, cache/, resolved/
    assert not (own / "datasets" / explore_id).exists()  # A's copy was never there
    copy = own / "cache" / "datasets" / explore_id  # ... so it came from the storage
    assert (copy / "manifest.json").read_bytes() == (store / "datasets" / explore_id / "manifest.json").read_bytes()
    assert len(Dataset(copy)) == 1000  # every shard's sha256 checked
    assert (own / "resolved" / represent_id / "encoder" / "manifest.json").is_file()  # downloaded through MLflow
    # A's trials read A's own copy: nothing was downloaded on A
    assert (workdir / "datasets" / explore_id / "manifest.json").is_file()
    assert not (workdir / "cache" / "datasets" / explore_id).exists()


def test_both_nodes_listen_on_loopback_only(two_nodes):
    listening = two_nodes["listening"]
    programs = {program for _, _, program in listening}
    assert {"gcs_server", "raylet"} <= programs, listening
    raylets = {port for _, port, program in listening if program == "raylet"}
    assert len(raylets) >= 4, listening  # two raylets (node manager and object manager ports each)
    beyond = [(ip, port, program) for ip, port, program in listening if not is_loopback(ip)]
    assert beyond == [], beyond


# -- what the platform does for it --------------------------------------------------------------------


@pytest.mark.parametrize(("address", "loopback"), [
    ("127.0.0.1:6379", True), ("localhost:6379", True), ("[::1]:6379", True), ("ray://127.0.0.1:10001", True),
    ("10.0.0.1:6379", False), ("head.example.org:6379", False), ("auto", False)])
def test_a_loopback_address_is_told_apart(address, loopback):
    assert sweep_module._is_loopback(address) is loopback


def test_a_driver_joining_a_loopback_address_dials_it_as_given(monkeypatch):
    """Ray rewrites 127.0.0.1 to the machine's address unless its cluster flag is off: the driver turns it off."""
    import ray

    for name in LOOPBACK_ENV:
        monkeypatch.delenv(name, raising=False)  # restored afterwards
    constants = sys.modules["ray._private.ray_constants"]
    monkeypatch.setattr(constants, "ENABLE_RAY_CLUSTER", True)
    dialled = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **options: dialled.append(options["address"]))
    sweep_module._init_ray("127.0.0.1:6379", 1)
    assert dialled == ["127.0.0.1:6379"]
    assert {k: os.environ[k] for k in LOOPBACK_ENV} == LOOPBACK_ENV and constants.ENABLE_RAY_CLUSTER is False


def test_the_node_history_keeps_every_attempt_up_to_its_cap():
    assert runner.node_history("", "a") == "a"
    assert runner.node_history("a", "b") == "a,b"
    assert runner.node_history("a,b", "") == "a,b"  # no node known (outside Ray): nothing added
    full = ",".join(f"n{i}" for i in range(runner.MAX_NODES))
    kept = runner.node_history(full, "new").split(",")
    assert len(kept) == runner.MAX_NODES and kept[0] == "n1" and kept[-1] == "new"
