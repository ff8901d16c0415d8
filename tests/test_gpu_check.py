"""``benchmarks/gpu_check.py``'s CPU path, so the GPU check works on the day a GPU is lent: its figures, the
one-line stop where JAX sees no GPU, and the pipeline sweep it runs (the sweep's mechanics are
``tests/test_pipeline.py``'s)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcpi.platform.config.loading import load_sweep

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import gpu_check


def check(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCHMARKS / "gpu_check.py"), *args], capture_output=True, text=True,
                          check=False, timeout=600, env={**os.environ, **(env or {})})


def test_the_cpu_path_measures_tqc_at_each_env_count_and_the_simclr_step_against_the_matmul_peak(tmp_path):
    out = tmp_path / "g.json"
    done = check("--cpu", "--out", str(out), "--skip", "sweep")
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(out.read_text())
    assert figures["path"] == "cpu" and figures["device"]["platform"] == "cpu"
    by_envs = figures["tqc"]["by_envs"]
    assert sorted(by_envs) == ["1", "4"]
    for measured in by_envs.values():
        assert len(measured["rounds"]) == gpu_check.CPU.tqc_rounds
        assert measured["steps_per_round"] == gpu_check.CPU.tqc_steps  # a multiple of every env count used
        assert all(r > 0 for r in measured["rounds"]) and min(measured["rounds"]) <= measured["steps_per_s"]
    simclr = figures["simclr"]
    assert simclr["batch"] == gpu_check.CPU.simclr_batch and simclr["update_flops"] > 0
    assert simclr["share_of_peak"] == pytest.approx(simclr["flop_per_s"] / simclr["peak_flop_per_s"])
    assert 0 < simclr["share_of_peak"] < 2  # XLA counts the elementwise work too: a little over 1 is possible
    assert "sweep" not in figures


def test_the_gpu_path_where_jax_sees_no_gpu_stops_in_one_line_before_measuring_anything(tmp_path):
    out = tmp_path / "g.json"
    done = check("--out", str(out), env={"JAX_PLATFORMS": "cpu"})
    assert done.returncode == gpu_check.NO_GPU
    assert len(done.stderr.strip().splitlines()) == 1 and "JAX sees no GPU" in done.stderr
    assert not out.exists() and not (tmp_path / "gpu_check_runs").exists()


@pytest.mark.parametrize("sizes, share", [(gpu_check.GPU, 0.5), (gpu_check.CPU, 0.0)])
def test_the_sweep_it_runs_is_a_valid_antmaze_pipeline_whose_trials_share_the_gpu(tmp_path, sizes, share):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(gpu_check.pipeline_sweep("gpu-check", sizes, share)))
    sweep = load_sweep(path)
    assert sweep.pipeline == ["explore", "represent", "goal"] and list(sweep.seeds) == [0, 1]
    for stage in sweep.pipeline:
        assert sweep.stages[stage].resources.gpu == share
    goal = sweep.stages["goal"].experiment
    assert goal["env"]["agent"] == "ant" and goal["goal"]["reward"] == "encoder"
    assert goal["train"]["total_steps"] == sizes.goal_steps


def test_overlap_is_the_time_both_trials_of_a_stage_ran():
    trials = [{"stage": "goal", "start_ms": 0, "end_ms": 10_000}, {"stage": "goal", "start_ms": 4_000, "end_ms": 12_000},
              {"stage": "explore", "start_ms": 0, "end_ms": 1_000}, {"stage": "explore", "start_ms": 2_000,
                                                                     "end_ms": 3_000},
              {"stage": "represent", "start_ms": 0, "end_ms": 1_000}]
    assert gpu_check.overlaps(trials) == {"goal": 6.0, "explore": 0.0}
