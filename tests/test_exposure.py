"""Nothing reachable from the network, nothing writable by others (issue 12, section 1).

A live sweep's listening sockets are read in test_sweep.py (``test_the_local_ray_listens_on_loopback_only``),
the MLflow UI's there too; here: the refusal when Ray would not stay on loopback, and the workdir's mode.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import warnings

import pytest

from gcpi.platform.execution import sweep
from gcpi.platform.execution.sweep import LOOPBACK_ENV, SweepError
from gcpi.platform.ledger import tracking
from gcpi.platform.services.workdir import UnsafeWorkdirWarning, Workdir


def test_a_local_ray_that_would_not_stay_on_loopback_is_refused_and_shut_down(monkeypatch):
    import ray

    calls = []
    for name in LOOPBACK_ENV:
        monkeypatch.delenv(name, raising=False)  # restored afterwards
    constants = sys.modules["ray._private.ray_constants"]
    monkeypatch.setattr(constants, "ENABLE_RAY_CLUSTER", True)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **options: calls.append(("init", options.get("address"))))
    monkeypatch.setattr(ray, "shutdown", lambda: calls.append(("shutdown", None)))
    monkeypatch.setattr(ray.util, "get_node_ip_address", lambda: "192.0.2.2")
    with pytest.raises(SweepError, match="the local Ray would listen on 192.0.2.2, not on loopback only"):
        sweep._init_ray(None, 1)
    assert calls == [("init", None), ("shutdown", None)]
    assert {k: os.environ[k] for k in LOOPBACK_ENV} == LOOPBACK_ENV and constants.ENABLE_RAY_CLUSTER is False
    monkeypatch.setattr(ray.util, "get_node_ip_address", lambda: "127.0.0.1")
    sweep._init_ray(None, 1)  # on loopback: goes on
    assert calls[-1] == ("init", None)


def test_joining_a_cluster_keeps_its_own_network_settings(monkeypatch):
    import ray

    for name in LOOPBACK_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **options: None)
    sweep._init_ray("10.0.0.1:6379", 1)
    assert not any(name in os.environ for name in LOOPBACK_ENV)


def test_a_new_workdir_is_private_and_a_shared_one_is_warned_of(tmp_path):
    previous = os.umask(0o022)  # with a umask of 077 the first check would pass without the code
    try:
        Workdir.resolve(tmp_path / "new").create()
    finally:
        os.umask(previous)
    for path in (tmp_path / "new", tmp_path / "new" / "tune"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o700
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o775)
    with pytest.warns(UnsafeWorkdirWarning, match=f"{shared} is writable by other users"):
        Workdir.resolve(shared).create()
    shared.chmod(0o755)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnsafeWorkdirWarning)
        Workdir.resolve(shared).create()  # not writable by others: no warning


def test_a_shared_compilation_cache_serves_every_workdir_and_is_checked_like_one(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("GCPI_JAX_CACHE", str(cache))
    first, second = Workdir.resolve(tmp_path / "a").create(), Workdir.resolve(tmp_path / "b").create()
    assert first.jax_cache == second.jax_cache == cache.resolve()
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700 and not (tmp_path / "a" / "jax-cache").exists()
    cache.chmod(0o777)  # compiled code others can write: warned of, as a workdir is
    with pytest.warns(UnsafeWorkdirWarning, match=f"{cache.resolve()} is writable by other users"):
        Workdir.resolve(tmp_path / "a").create()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GCPI_JAX_CACHE", "cache")  # relative: the trials, elsewhere, inherit it absolute
    Workdir.resolve(tmp_path / "a")
    assert os.environ["GCPI_JAX_CACHE"] == str(cache.resolve())
    monkeypatch.delenv("GCPI_JAX_CACHE")
    assert Workdir.resolve(tmp_path / "a").jax_cache == (tmp_path / "a" / "jax-cache").resolve()


def test_a_workdir_of_another_user_is_warned_of(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir(mode=0o700)
    monkeypatch.setattr(os, "getuid", lambda: mine.stat().st_uid + 1)
    with pytest.warns(UnsafeWorkdirWarning, match=f"{mine} belongs to uid {mine.stat().st_uid}, not to you"):
        Workdir.resolve(mine).create()


def test_resume_warns_of_a_shared_workdir_and_refuses_trials_bigger_than_the_machine(tmp_path, monkeypatch):
    """``gcpi resume`` unpickles Tune's state: the warning comes before; and the trial size it reads from the
    parent run is checked against this machine as a new sweep's is."""
    from ray import tune

    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "s", workdir.artifact_root)
    tracking.start_run(mlflow, experiment, "s", {"gcpi.kind": "sweep", "gcpi.sweep": "s", "gcpi.resources":
                                                json.dumps({"cpu": (os.cpu_count() or 1) + 1, "gpu": 0})})
    monkeypatch.setattr(tune.Tuner, "can_restore", staticmethod(lambda path: True))
    workdir.root.chmod(0o777)
    with pytest.warns(UnsafeWorkdirWarning, match="is writable by other users"), \
            pytest.raises(SweepError, match=r"resources.cpu is \d+ per trial, but the local Ray has"):
        sweep.resume_sweep("s", workdir)
    workdir.root.chmod(0o700)
