"""What the MLflow UI opens on: every gcpi experiment marked model training and described, with a view of its
runs whose columns are its phases' headline metrics, and ``gcpi ui`` listing the newest views' URLs."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from gcpi.platform import cli
from gcpi.platform import tags as tagname
from gcpi.platform.execution.runner import headline_metrics
from gcpi.platform.ledger import tracking
from gcpi.platform.services.workdir import Workdir


def test_an_experiment_is_model_training_with_its_description_kept_and_its_view_of_headline_columns(tmp_path):
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "s", workdir.artifact_root, "a sweep of goal")
    assert tracking.experiment_id(mlflow, "s", workdir.artifact_root) == experiment  # again: no description given
    tracking.set_run_view(mlflow, experiment, headline_metrics(["goal", "goal"]))
    tags = mlflow.get_experiment(experiment).tags
    assert tags[tagname.EXPERIMENT_KIND] == "custom_model_development" and tags[tagname.NOTE] == "a sweep of goal"
    columns = json.loads(tags[tagname.SHARED_VIEW])["selectedColumns"]
    assert columns == ["metrics.`env_step`", "metrics.`eval/success`", "metrics.`eval/final_distance`"]


def test_gcpi_ui_lists_the_newest_experiments_with_a_view_and_reads_nothing_that_is_not_there(tmp_path):
    workdir = Workdir.resolve(tmp_path / "w").create()
    assert cli._newest_views(workdir, "http://127.0.0.1:5000") == []
    assert not (workdir.root / "mlflow.db").exists()  # listing created no store
    mlflow = tracking.client(workdir.tracking_uri)
    older = tracking.experiment_id(mlflow, "older", workdir.artifact_root)  # made before gcpi kept views: no view
    viewed = tracking.experiment_id(mlflow, "viewed", workdir.artifact_root)
    tracking.set_run_view(mlflow, viewed, ["env_step"])
    assert older != viewed
    url = f"http://127.0.0.1:5000/#/experiments/{viewed}/runs?workflowType=machine_learning&viewStateShareKey=gcpi"
    assert cli._newest_views(workdir, "http://127.0.0.1:5000") == [("viewed", url)]


@pytest.mark.skipif(shutil.which("chromium") is None, reason="headless Chromium (Debian's chromium) not installed")
def test_the_view_gcpi_ui_links_to_opens_in_model_training_with_the_headline_columns(tmp_path):
    """The page as a browser renders it (headless Chromium, the DOM after MLflow's scripts ran): the runs table
    of the model-training view, a headline metric as a column of it, the experiment's description."""
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "viewed", workdir.artifact_root, "a sweep of goal")
    tracking.set_run_view(mlflow, experiment, headline_metrics(["goal"]))
    run = tracking.start_run(mlflow, experiment, "goal-s0", {tagname.KIND: "run", tagname.PHASE: "goal"})
    tracking.log_metrics(mlflow, run, {"env_step": 1000.0, "eval/success": 0.5, "eval/final_distance": 1.25}, 1000)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "gcpi.platform.cli", "ui", "--port", str(port), "--workdir",
                               str(workdir.root)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                              start_new_session=True)
    try:
        printed = [server.stdout.readline() for _ in range(2)]
        url = printed[1].split(": ", 1)[1].strip()  # the listed view of the newest experiment
        assert url == tracking.view_url(f"http://127.0.0.1:{port}", experiment), printed
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the server takes some seconds to start
            with contextlib.suppress(OSError), urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5):
                break
            time.sleep(0.5)
        dom = subprocess.run(["chromium", "--headless", "--disable-gpu", "--no-sandbox", "--disable-dev-shm-usage",
                              f"--user-data-dir={tmp_path / 'profile'}", "--no-first-run", "--disable-extensions",
                              "--virtual-time-budget=20000", "--dump-dom", url],
                             check=True, capture_output=True, text=True, timeout=120).stdout
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    assert "goal-s0" in dom  # the runs table, with the run in it (the GenAI view lists traces)
    # a headline column (without the view's key in the URL the table has no metric column: checked), and the
    # experiment's description above the table
    assert "eval/final_distance" in dom and "a sweep of goal" in dom
