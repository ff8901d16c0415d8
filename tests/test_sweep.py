"""The platform end to end: the CLI, a sweep on local Ray with its MLflow ledger, faults and resume, reproducibility.

Every test drives the real ``gcpi`` command in a subprocess (as a user would) on PointMaze with tiny
networks, and reads the ledger back with ``mlflow.MlflowClient``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow import MlflowClient

from gcpi.platform.execution import trial_checkpoints

GCPI = [sys.executable, "-m", "gcpi.platform.cli"]
TIMING = {"steps_per_s", "wall_s", "eta_s"}
REPORT_EVERY, CHECKPOINT_EVERY = 100, 400


def experiment(total_steps: int) -> dict:
    return {
        "phase": "baseline",
        "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 100},
        "tqc": {"hidden": [32, 32], "batch_size": 32},
        "train": {"total_steps": total_steps, "learning_starts": 200, "report_every": REPORT_EVERY,
                  "checkpoint_every": CHECKPOINT_EVERY, "buffer_size": 5000},
        "evaluation": {"every": 500, "episodes": 1, "max_episode_steps": 20},
        "baseline": {"reward": "xy", "goals": "eval_goals"},
    }


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def gcpi(*args: str, workdir: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*GCPI, *args, "--workdir", str(workdir)], capture_output=True, text=True, timeout=timeout,
                          check=False)


def client(workdir: Path) -> MlflowClient:
    return MlflowClient(tracking_uri=f"sqlite:///{workdir / 'mlflow.db'}")


def runs_of(mlflow: MlflowClient, experiment_name: str) -> list:
    exp = mlflow.get_experiment_by_name(experiment_name)
    return mlflow.search_runs([exp.experiment_id]) if exp else []


def trial_runs(mlflow: MlflowClient, sweep: str) -> dict[int, object]:
    return {int(r.data.tags["gcpi.trial_index"]): r for r in runs_of(mlflow, sweep)
            if r.data.tags.get("gcpi.kind") == "trial"}


def history_steps(mlflow: MlflowClient, run_id: str, metric: str) -> list[int]:
    return [m.step for m in mlflow.get_metric_history(run_id, metric)]


def histories(mlflow: MlflowClient, run_id: str) -> dict[str, list[tuple[int, float]]]:
    names = [n for n in mlflow.get_run(run_id).data.metrics if n not in TIMING]
    return {n: sorted((m.step, m.value) for m in mlflow.get_metric_history(run_id, n)) for n in names}


def wait_for(condition, timeout: float, what: str, proc: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {what}:\n{proc.stdout.read()[-3000:]}")
        time.sleep(0.25)
    raise AssertionError(f"timed out waiting for {what}")


def progress(mlflow: MlflowClient, sweep: str, index: int) -> float:
    run = trial_runs(mlflow, sweep).get(index)
    return run.data.metrics.get("env_step", 0.0) if run is not None else 0.0


def kill_sweep_when(path: Path, workdir: Path, name: str, ready, what: str) -> MlflowClient:
    """Start ``gcpi sweep path``, wait until ``ready(mlflow)``, then SIGKILL the driver and the local Ray it started."""
    proc = subprocess.Popen([*GCPI, "sweep", str(path), "--workdir", str(workdir)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        mlflow = wait_for(lambda: (workdir / "tune" / name).exists() and client(workdir), 120, "Tune", proc)
        wait_for(lambda: ready(mlflow), 300, what, proc)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    time.sleep(2)
    return mlflow


def assert_complete_history(mlflow: MlflowClient, run_id: str, total: int) -> None:
    """Training reports at every REPORT_EVERY step, once each: no gap, no duplicate."""
    assert history_steps(mlflow, run_id, "episodes") == list(range(REPORT_EVERY, total + 1, REPORT_EVERY))
    assert history_steps(mlflow, run_id, "eval/success") == [*range(0, total + 1, 500)]


# -- config errors ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "where", "key"), [
    ("phase: baseline\ntqc:\n  batch_sizee: 3\n", ":3:", "tqc.batch_sizee"),
    ("train:\n  total_steps: many\n", ":2:", "train.total_steps"),
    ("env:\n  agent: point\n  reset_noise: 3.0\n", ":3:", "env.reset_noise"),
])
def test_a_bad_experiment_stops_with_exit_2_naming_file_line_and_key(tmp_path, text, where, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = gcpi("run", str(path), workdir=tmp_path / "w", timeout=120)
    assert result.returncode == 2, result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith(f"gcpi: {path}{where} {key}:"), line
    assert not (tmp_path / "w" / "mlflow.db").exists()  # nothing ran


def test_a_sweep_with_a_missing_reference_stops_with_exit_2(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text("name: s\nseeds: [0]\nexperiment: nowhere.yaml\n")
    result = gcpi("sweep", str(path), workdir=tmp_path / "w", timeout=120)
    assert result.returncode == 2
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith(f"gcpi: {path}:3: experiment:"), line


def test_a_sweep_asking_more_cores_than_the_local_ray_has_stops_before_any_run(tmp_path):
    cores = os.cpu_count()
    path = write(tmp_path / "sweep.yaml", {"name": "big", "seeds": [0], "resources": {"cpu": cores + 1},
                                           "experiment": experiment(200)})
    result = gcpi("sweep", str(path), workdir=tmp_path / "w", timeout=120)
    assert result.returncode == 1, result.stderr[-3000:]
    assert result.stderr.strip().splitlines()[-1] == (
        f"gcpi: resources.cpu is {cores + 1} per trial, but the local Ray has {cores} cores: no trial could ever "
        "start (lower it, or join a cluster with --address)")
    assert runs_of(client(tmp_path / "w"), "big") == []  # no parent run was made


# -- a sweep on local Ray, with a worker killed mid-run --------------------------------------------


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """A 2-trial sweep whose trial 0 has its worker SIGKILLed after its first checkpoint; meanwhile a second
    `gcpi sweep` and a `gcpi resume` of it are tried, and the listening sockets of its Ray are read."""
    root = tmp_path_factory.mktemp("sweep")
    total = 1500
    path = write(root / "sweep.yaml", {"name": "ksweep", "seeds": [0, 1], "resources": {"cpu": 1},
                                       "max_failures": 2, "experiment": experiment(total)})
    workdir = root / "w"
    proc = subprocess.Popen([*GCPI, "sweep", str(path), "--workdir", str(workdir)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    rivals = []
    try:
        mlflow = wait_for(lambda: (workdir / "tune" / "ksweep").exists() and client(workdir), 120, "Tune", proc)
        rivals = [subprocess.Popen([*GCPI, *command, "--workdir", str(workdir)], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)
                  for command in (("sweep", str(path)), ("resume", "ksweep"))]
        wait_for(lambda: progress(mlflow, "ksweep", 0) >= CHECKPOINT_EVERY + REPORT_EVERY, 300,
                 "trial 0 past its first checkpoint", proc)
        listening = listening_sockets(process_tree(proc.pid))
        victim = trial_runs(mlflow, "ksweep")[0]
        killed_at = progress(mlflow, "ksweep", 0)
        assert killed_at < total, "trial 0 finished before it could be killed: make it longer"
        os.kill(int(victim.data.tags["gcpi.pid"]), signal.SIGKILL)
        refused = [(rival.wait(timeout=300), rival.stderr.read()) for rival in rivals]
        out, _ = proc.communicate(timeout=600)
    finally:
        for p in (proc, *rivals):
            if p.poll() is None:
                p.kill()
    return {"rc": proc.returncode, "out": out, "workdir": workdir, "total": total, "config": experiment(total),
            "driver": proc.pid, "listening": listening, "refused": refused}


def test_a_sweep_leaves_a_parent_and_a_child_run_per_trial_with_params_metrics_and_artifacts(killed_sweep):
    assert killed_sweep["rc"] == 0, killed_sweep["out"][-3000:]
    mlflow = client(killed_sweep["workdir"])
    runs = runs_of(mlflow, "ksweep")
    parents = [r for r in runs if r.data.tags["gcpi.kind"] == "sweep"]
    children = trial_runs(mlflow, "ksweep")
    assert len(runs) == 3 and len(parents) == 1 and sorted(children) == [0, 1]
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    assert [a.path for a in mlflow.list_artifacts(parent.info.run_id, "plots")] == ["plots/goal_distances.png"]
    for index, run in children.items():
        tags = run.data.tags
        assert run.info.status == "FINISHED"
        assert tags["mlflow.parentRunId"] == parent.info.run_id
        assert tags["gcpi.phase"] == "baseline" and tags["gcpi.seed"] == str(index) and tags["gcpi.sweep"] == "ksweep"
        assert tags["gcpi.trial_id"] and tags["gcpi.git_commit"] and tags["gcpi.host"]
        assert run.data.params["env.agent"] == "point" and run.data.params["tqc.hidden"] == "[32, 32]"
        assert run.data.params["seed"] == str(index)
        assert run.data.metrics["env_step"] == killed_sweep["total"]
        assert {"eval/goal_8_0/success", "eval/goal_8_0/final_distance", "eval/escapes"} <= set(run.data.metrics)
        artifacts = {a.path for a in mlflow.list_artifacts(run.info.run_id)}
        assert {"config.yaml", "final_agent"} <= artifacts
    assert "final evaluation: success per goal" in killed_sweep["out"]


def test_a_killed_worker_is_retried_from_its_checkpoint_with_no_gap_or_duplicate_step(killed_sweep):
    mlflow = client(killed_sweep["workdir"])
    runs = trial_runs(mlflow, "ksweep")
    assert runs[0].data.tags.get("gcpi.restarts") == "1" and "gcpi.restarts" not in runs[1].data.tags
    for run in runs.values():
        assert_complete_history(mlflow, run.info.run_id, killed_sweep["total"])
    # checkpoints at 400, 800, 1200 per trial: Tune deleted no directory (a snapshot may still name one), the
    # trials emptied all but the newest two (gcpi.platform.execution.trial_checkpoints)
    trial_dirs = sorted(p for p in (killed_sweep["workdir"] / "tune" / "ksweep").glob("ksweep-*") if p.is_dir())
    assert len(trial_dirs) == 2, trial_dirs
    for trial_dir in trial_dirs:
        contents = {d.name: sorted(p.name for p in d.iterdir()) for d in sorted(trial_dir.glob("checkpoint_*"))}
        assert len(contents) == 3, contents
        first, *kept = contents.values()
        assert first == [trial_checkpoints.SUPERSEDED] and all("manifest.json" in names for names in kept), contents


def test_the_same_config_and_seed_give_identical_metrics_in_process_twice_and_on_ray(killed_sweep, tmp_path):
    """Trial 1 (never interrupted) on Ray equals the same experiment run twice with `gcpi run`."""
    config = {**killed_sweep["config"], "seed": 1}
    path = write(tmp_path / "exp.yaml", config)
    mlflow_ray = client(killed_sweep["workdir"])
    on_ray = histories(mlflow_ray, trial_runs(mlflow_ray, "ksweep")[1].info.run_id)
    for attempt in range(2):
        workdir = tmp_path / f"w{attempt}"
        result = gcpi("run", str(path), "--threads", "1", "--no-progress", workdir=workdir)
        assert result.returncode == 0, result.stderr[-3000:]
        mlflow = client(workdir)
        (run,) = runs_of(mlflow, "runs")
        assert run.info.status == "FINISHED"
        local = histories(mlflow, run.info.run_id)
        assert local.keys() == on_ray.keys()
        for name in local:
            assert local[name] == on_ray[name], name


def test_a_second_driver_of_a_live_sweep_is_refused_naming_the_first(killed_sweep):
    """`gcpi sweep` of the same name and `gcpi resume` while the driver lives: one line each, exit 1, and the
    live sweep keeps its one parent run, FINISHED (the second no longer marks it FAILED)."""
    for code, err in killed_sweep["refused"]:
        assert code == 1 and err.count("\n") == 1, err[-3000:]
        assert err.startswith(f"gcpi: sweep 'ksweep' is in use by pid {killed_sweep['driver']} on "), err
    parents = [r for r in runs_of(client(killed_sweep["workdir"]), "ksweep") if r.data.tags["gcpi.kind"] == "sweep"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"


def test_the_local_ray_listens_on_loopback_only(killed_sweep):
    listening = killed_sweep["listening"]
    programs = {program for _, _, program in listening}
    assert {"gcs_server", "raylet"} <= programs, listening  # the check saw Ray's servers, not nothing
    beyond = [(ip, port, program) for ip, port, program in listening if not is_loopback(ip)]
    assert beyond == [], beyond


def test_the_ledger_lists_the_sweep_runs_as_json(killed_sweep):
    result = gcpi("ledger", "--format", "json", workdir=killed_sweep["workdir"], timeout=120)
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert len(rows) == 2
    for row in rows:
        assert set(row) >= {"run_id", "sweep", "phase", "status", "seed", "wall_s", "metrics"}
        assert row["sweep"] == "ksweep" and row["phase"] == "baseline" and row["status"] == "FINISHED"
        assert row["wall_s"] > 0 and "eval/success" in row["metrics"]
    assert sorted(r["seed"] for r in rows) == [0, 1]


# -- the driver killed: gcpi resume finishes the sweep in the same runs ------------------------------


def stop_sweep_when(command: list[str], workdir: Path, name: str, ready, what: str,
                    sig: int) -> subprocess.CompletedProcess:
    """Start ``gcpi <command>``, wait until ``ready(mlflow)``, send ``sig`` to the driver alone (SIGKILL: to its
    whole group, the local Ray with it), and return its exit code and what it printed (stdout and stderr)."""
    proc = subprocess.Popen([*GCPI, *command, "--workdir", str(workdir)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        # Tune's directory comes after the store's tables: a client opened sooner races their creation
        mlflow = wait_for(lambda: (workdir / "tune" / name).exists() and client(workdir), 120, "Tune", proc)
        wait_for(lambda: ready(mlflow), 300, what, proc)
        if sig == signal.SIGKILL:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, sig)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    time.sleep(1)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


def test_a_sweep_stopped_by_sigterm_or_sigint_never_reads_finished_and_resume_finishes_it(tmp_path):
    """One sweep, stopped as a supervisor and a user would stop it: SIGTERM to `gcpi sweep` (after a SIGTERM to
    a trial's worker, which Tune retries), SIGINT to `gcpi resume`. After each, neither the trial nor the sweep
    reads FINISHED and the driver printed the one command that continues it; the last `gcpi resume` finishes
    the trial in its own run. (A driver SIGKILLed with its Ray, its runs left RUNNING and resumed:
    tests/test_pipeline.py; a trial's worker SIGKILLed and retried: the fixture ``killed_sweep``.)"""
    total, name = 3000, "dsweep"
    # one trial: a second would run on to its end while the first one's retry starts (the fixture
    # killed_sweep has two trials, one of them SIGKILLed and retried)
    path = write(tmp_path / "sweep.yaml", {"name": name, "seeds": [0], "resources": {"cpu": 1},
                                           "experiment": experiment(total)})
    workdir = tmp_path / "w"
    hint = f"`gcpi resume {name} --workdir {workdir}` continues it from its trials' last checkpoints"

    def past(step: int):
        return lambda m: progress(m, name, 0) >= step

    def unfinished(mlflow: MlflowClient, sweep_status: str) -> None:
        runs = trial_runs(mlflow, name)
        assert {r.info.status for r in runs.values()} <= {"KILLED", "FAILED", "RUNNING"}
        assert max(r.data.metrics["env_step"] for r in runs.values()) < total
        (parent,) = [r for r in runs_of(mlflow, name) if r.data.tags["gcpi.kind"] == "sweep"]
        assert parent.info.status == sweep_status

    def trial_sigterm_then_driver(mlflow: MlflowClient) -> bool:
        if not past(CHECKPOINT_EVERY + REPORT_EVERY)(mlflow):
            return False
        victim = trial_runs(mlflow, name)[0]
        if "gcpi.restarts" not in victim.data.tags:
            if not trial_sigterm_then_driver.sent:
                os.kill(int(victim.data.tags["gcpi.pid"]), signal.SIGTERM)  # Ray's worker exits: a failure
                trial_sigterm_then_driver.sent = True
            return False
        return progress(mlflow, name, 0) >= 2 * CHECKPOINT_EVERY + REPORT_EVERY
    trial_sigterm_then_driver.sent = False

    stopped = stop_sweep_when(["sweep", str(path)], workdir, name, trial_sigterm_then_driver, "a trial retried", signal.SIGTERM)
    assert stopped.returncode == 128 + signal.SIGTERM, stopped.stdout[-3000:]
    assert stopped.stdout.splitlines()[-1] == f"gcpi: sweep {name} stopped by SIGTERM: closed KILLED; {hint}"
    assert "Tuner.restore" not in stopped.stdout
    mlflow = client(workdir)
    before = {i: r.info.run_id for i, r in trial_runs(mlflow, name).items()}
    assert trial_runs(mlflow, name)[0].data.tags["gcpi.restarts"] == "1"  # the trial's worker SIGTERMed: retried
    unfinished(mlflow, "KILLED")

    stopped = stop_sweep_when(["resume", name], workdir, name, past(3 * CHECKPOINT_EVERY + REPORT_EVERY), "resumed trials",
                              signal.SIGINT)
    assert stopped.returncode == 128 + signal.SIGINT, stopped.stdout[-3000:]
    assert stopped.stdout.splitlines()[-1] == f"gcpi: sweep {name} stopped by SIGINT: closed KILLED; {hint}"
    unfinished(mlflow, "KILLED")

    result = gcpi("resume", name, workdir=workdir)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    runs = trial_runs(mlflow, name)
    assert {i: r.info.run_id for i, r in runs.items()} == before  # no new run
    assert len(runs_of(mlflow, name)) == 2
    for run in runs.values():
        assert run.info.status == "FINISHED" and run.data.metrics["env_step"] == total
        assert int(run.data.tags["gcpi.restarts"]) == 3  # its retry, then two resumes
        assert_complete_history(mlflow, run.info.run_id, total)
    (parent,) = [r for r in runs_of(mlflow, name) if r.data.tags["gcpi.kind"] == "sweep"]
    assert parent.info.status == "FINISHED"


# -- the MLflow UI ------------------------------------------------------------------------------------


def process_tree(root: int) -> list[int]:
    """``root`` and every process descending from it (from /proc/<pid>/stat)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except OSError:
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    tree, todo = [], [root]
    while todo:
        pid = todo.pop()
        tree.append(pid)
        todo += children.get(pid, [])
    return tree


def listening_sockets(pids: list[int]) -> set[tuple[str, int, str]]:
    """(address, port, program) of every TCP socket in LISTEN state held by ``pids`` (/proc/net/tcp, tcp6)."""
    owners: dict[str, str] = {}
    for pid in pids:
        with contextlib.suppress(OSError):
            program = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    link = os.readlink(fd)
                    if link.startswith("socket:["):
                        owners[link[8:-1]] = Path(program).name
    found = set()
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A" or fields[9] not in owners:
                continue
            address, port = fields[1].split(":")
            raw = bytes.fromhex(address)
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))  # /proc prints 32-bit words LE
            found.add((socket.inet_ntop(family, raw), int(port, 16), owners[fields[9]]))
    return found


def is_loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip)
    return (getattr(address, "ipv4_mapped", None) or address).is_loopback


def listening_addresses(port: int) -> set[str]:
    """Local IPv4 addresses listening on ``port`` (from /proc/net/tcp; state 0A = LISTEN)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, port_hex = local.split(":")
        if state == "0A" and int(port_hex, 16) == port:
            found.add(".".join(str(int(address[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


def test_gcpi_ui_serves_the_sweep_on_loopback_only(killed_sweep):
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([*GCPI, "ui", "--port", str(port), "--workdir", str(killed_sweep["workdir"])],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    base = f"http://127.0.0.1:{port}"

    def page() -> bytes | None:
        try:
            with urllib.request.urlopen(base + "/", timeout=5) as response:
                return response.read() if response.status == 200 else None
        except OSError:
            return None

    try:
        assert b"<title>MLflow</title>" in wait_for(page, 180, "the MLflow UI", proc)
        request = urllib.request.Request(base + "/ajax-api/2.0/mlflow/experiments/search", method="POST",
                                         data=b'{"max_results": 100}', headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=20) as response:
            experiments = {e["name"]: e for e in json.load(response)["experiments"]}
        assert "ksweep" in experiments
        # the UI opens it as model training (its runs), not MLflow 3's GenAI view, and shows what it is
        tags = {t["key"]: t["value"] for t in experiments["ksweep"].get("tags", [])}
        assert tags["mlflow.experimentKind"] == "custom_model_development", tags
        assert tags["mlflow.note.content"].startswith("`gcpi sweep` ksweep, a sweep of "), tags
        columns = json.loads(tags["mlflow.sharedViewState.gcpi"])["selectedColumns"]  # the view gcpi ui links to
        assert columns[0] == "metrics.`env_step`" and len(columns) > 1, columns
        assert listening_addresses(port) == {"127.0.0.1"}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def session_processes(session: int) -> list[int]:
    """Live (not zombie) processes of a session, from /proc/<pid>/stat."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[3]) == session and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def test_sigterm_to_gcpi_ui_stops_the_server_with_it_and_leaves_no_process(tmp_path):
    """As a supervisor or `docker stop` does: SIGTERM to gcpi alone, not to its process group."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([*GCPI, "ui", "--port", str(port), "--workdir", str(tmp_path / "w")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: listening_addresses(port) == {"127.0.0.1"}, 180, "the MLflow UI", proc)
        assert [p for p in session_processes(proc.pid) if p != proc.pid], "mlflow ui runs as a child"
        os.kill(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        deadline = time.monotonic() + 5
        while (listening_addresses(port) or session_processes(proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert listening_addresses(port) == set() and session_processes(proc.pid) == []
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in session_processes(proc.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# -- an in-process run killed: gcpi run --resume ----------------------------------------------------


def test_a_killed_in_process_run_continues_from_its_checkpoint_with_gcpi_run_resume(tmp_path):
    total = 1500
    path = write(tmp_path / "exp.yaml", experiment(total))
    workdir = tmp_path / "w"
    proc = subprocess.Popen([*GCPI, "run", str(path), "--no-progress", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        checkpoints = workdir / "runs"
        wait_for(lambda: any(checkpoints.glob("*/checkpoint/state.msgpack")), 300, "a checkpoint", proc)
        mlflow = client(workdir)
        (run,) = runs_of(mlflow, "runs")
        wait_for(lambda: mlflow.get_run(run.info.run_id).data.metrics.get("env_step", 0) >= 500, 300,
                 "step 500", proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert mlflow.get_run(run.info.run_id).data.metrics["env_step"] < total
    # MLflow still has it RUNNING (nothing could close it); the ledger knows its process is gone
    assert mlflow.get_run(run.info.run_id).info.status == "RUNNING"
    listed = gcpi("ledger", "--format", "json", workdir=workdir)
    assert [(r["run_id"], r["status"]) for r in json.loads(listed.stdout)] == [(run.info.run_id, "LOST")]

    # resuming with another config is refused, naming the key, and touches nothing
    changed = gcpi("run", str(path), "--no-progress", "--resume", run.info.run_id, "--set", "tqc.gamma=0.9",
                   workdir=workdir)
    assert changed.returncode == 1 and changed.stderr.count("\n") == 1, changed.stderr[-3000:]
    assert f"gcpi: run {run.info.run_id} was started with another config: tqc.gamma (0.99 -> 0.9)" in changed.stderr
    assert mlflow.get_run(run.info.run_id).data.tags.get("gcpi.restarts") is None

    result = gcpi("run", str(path), "--no-progress", "--resume", run.info.run_id, workdir=workdir)
    assert result.returncode == 0, result.stderr[-3000:]
    (after,) = runs_of(mlflow, "runs")
    assert after.info.run_id == run.info.run_id and after.info.status == "FINISHED"
    assert after.data.metrics["env_step"] == total
    assert_complete_history(mlflow, run.info.run_id, total)
    assert not (checkpoints / run.info.run_id).exists()  # a finished run leaves no local checkpoint behind
    again = gcpi("run", str(path), "--no-progress", "--resume", run.info.run_id, workdir=workdir)
    assert again.returncode == 1 and again.stderr == (
        f"gcpi: run {run.info.run_id} finished: there is nothing to resume (start a new run instead)\n")


def stop_run_at_checkpoint(command: list[str], workdir: Path, sig: int, after: float = 0) -> tuple[int, str]:
    """Start ``gcpi <command>``, send ``sig`` once its run has a checkpoint past env step ``after``; (exit
    code, stderr)."""
    proc = subprocess.Popen([*GCPI, *command, "--no-progress", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def ready() -> bool:
            if not any((workdir / "runs").glob("*/checkpoint/state.msgpack")):
                return False
            (run,) = runs_of(client(workdir), "runs")
            return run.data.metrics.get("env_step", 0) > after
        wait_for(ready, 300, "a checkpoint", proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err


def test_gcpi_run_stopped_by_sigterm_or_sigint_is_killed_and_its_printed_command_finishes_it(tmp_path):
    """A supervisor's SIGTERM, then Ctrl-C of the resumed run: each time the run closes KILLED at its loop's
    next step (not FINISHED, not left RUNNING) and gcpi prints one line with the command that continues it;
    `--resume` with the ledger's 8 digits continues it, and the last resume finishes it in the same run."""
    total = 3000
    path = write(tmp_path / "exp.yaml", experiment(total))
    workdir = tmp_path / "w"
    code, err = stop_run_at_checkpoint(["run", str(path)], workdir, signal.SIGTERM)
    mlflow = client(workdir)
    (run,) = runs_of(mlflow, "runs")
    run_id, stopped_at = run.info.run_id, run.data.metrics["env_step"]
    command = f"gcpi run {path} --resume {run_id} --workdir {workdir}"
    line = "gcpi: run {} stopped by {}: closed KILLED; `{}` continues it from its last checkpoint"
    assert code == 128 + signal.SIGTERM and err.splitlines()[-1] == line.format(run_id, "SIGTERM", command), err
    assert "Traceback" not in err
    assert run.info.status == "KILLED" and stopped_at < total

    code, err = stop_run_at_checkpoint(["run", str(path), "--resume", run_id[:8]], workdir, signal.SIGINT,
                                       after=stopped_at)
    assert code == 128 + signal.SIGINT, err
    assert err.splitlines()[-1] == line.format(run_id, "SIGINT", command)  # the whole id, whatever was given
    (run,) = runs_of(mlflow, "runs")
    assert run.info.status == "KILLED" and stopped_at < run.data.metrics["env_step"] < total

    result = gcpi("run", str(path), "--no-progress", "--resume", run_id, workdir=workdir)
    assert result.returncode == 0, result.stderr[-3000:]
    (after,) = runs_of(mlflow, "runs")
    assert after.info.run_id == run_id and after.info.status == "FINISHED"
    assert after.data.metrics["env_step"] == total and after.data.tags["gcpi.restarts"] == "2"
    assert_complete_history(mlflow, run_id, total)


def test_gcpi_ui_on_a_tracking_server_points_at_the_servers_own_ui(capsys, tmp_path):
    """``mlflow ui`` cannot open an http:// store: gcpi says where the server's UI is instead of failing."""
    from gcpi.platform.cli import main

    assert main(["ui", "--workdir", str(tmp_path / "w"), "--tracking-uri", "http://127.0.0.1:9/"]) == 0
    assert "its UI is http://127.0.0.1:9/" in capsys.readouterr().out
