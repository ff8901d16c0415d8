"""Validating a config imports no heavy library (issue 25): ``gcpi run bad.yaml`` answers in under a second.

Each test runs a fresh interpreter under ``python -X importtime`` and reads the modules it imported: loading
and validating experiments of every phase, sweeps (a grid, the demo pipeline, an Optuna study) and a bad file
(``gcpi.platform.config.loading``); ``gcpi defaults`` and ``gcpi run bad.yaml`` through the CLI's ``main``; and
``gcpi ledger`` on a store with runs, which reads MLflow (its import is the command's cost) and nothing of
the learners'. The config dataclasses live in light modules (``gcpi/*/configs.py``, the phase modules), the
learners and loops (JAX, flax, scikit-learn, MuJoCo) load when a run starts, Ray and MLflow when a sweep or
a run does.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]

LEARNERS = ("jax", "jaxlib", "flax", "optax", "sklearn", "mujoco", "gymnasium", "torch", "scipy", "matplotlib")
"""Top-level packages of the learners, the envs and the plots: loaded when a run starts, never to check one."""
PLATFORM = ("ray", "mlflow", "optuna")
"""Top-level packages of running and recording: loaded when a sweep or a run starts (the ledger reads MLflow)."""


def _imports(code: str, *args: str) -> tuple[set[str], str]:
    """The modules ``code`` imports in a fresh interpreter (``-X importtime``), and what it printed."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", textwrap.dedent(code), *args],
                          check=False, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    modules = {line.rsplit("|", 1)[1].strip() for line in proc.stderr.splitlines()
               if line.startswith("import time:") and "|" in line}
    return modules - {"imported package"}, proc.stdout


def _of(modules: set[str], packages: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if m.split(".")[0] in packages)


@pytest.fixture
def files(tmp_path: Path) -> Path:
    """An experiment of every phase (its inputs given as ``run:`` references), a grid sweep, a bad file."""
    (tmp_path / "bad.yaml").write_text("phase: baseline\ntqc:\n  gamma: 2.0\n")
    (tmp_path / "sweep.yaml").write_text(textwrap.dedent("""\
        name: light
        seeds: [0, 1]
        search:
          tqc.gamma: {grid: [0.9, 0.99]}
        experiment: baseline.yaml
        """))
    return tmp_path


VALIDATE = """
    import sys
    from pathlib import Path

    import yaml

    from gcpi.phases import PHASES
    from gcpi.platform.config.loading import ConfigError, expand_trials, load_run, load_sweep, to_yaml

    root = Path(sys.argv[1])
    for name, phase in PHASES.items():  # every phase's model, defaults, checks and inputs
        data = {"phase": name}
        for key, artifact in phase.inputs.items():
            section, _, field = key.partition(".")
            data.setdefault(section, {})[field] = f"run:0123abcd/{artifact}"
        (root / f"{name}.yaml").write_text(yaml.safe_dump(data))
        print(name, len(to_yaml(load_run(root / f"{name}.yaml", ["seed=3"]))))
    print("trials", len(expand_trials(load_sweep(root / "sweep.yaml"))))
    print("pipeline", type(load_sweep("sweeps/demo.yaml")).__name__)
    optuna = load_sweep("sweeps/search/simclr_temperature_batch.yaml",
                        ["experiment.data.dataset=run:0123abcd/dataset"])
    print("optuna", type(optuna).__name__)
    try:
        load_run(root / "bad.yaml")
    except ConfigError as err:
        print("bad", err)
    else:
        raise SystemExit("bad.yaml validated")
"""


def test_validating_configs_imports_no_learner_ray_or_mlflow(files):
    modules, out = _imports(VALIDATE, str(files))
    assert "gcpi.platform.config.loading" in modules and "pydantic" in modules  # the check saw the validation
    assert "trials 4" in out and "pipeline PipelineConfig" in out and "optuna OptunaSweepConfig" in out
    assert "bad.yaml:3: tqc.gamma" in out
    assert not _of(modules, LEARNERS + PLATFORM), _of(modules, LEARNERS + PLATFORM)


CLI = """
    import contextlib
    import io
    import sys

    from gcpi.platform.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        defaults = main(["defaults"])
        bad = main(["run", sys.argv[1], "--workdir", sys.argv[2]])
    print(defaults, bad, len(out.getvalue().splitlines()), err.getvalue().strip())
"""


def test_gcpi_defaults_and_a_bad_run_import_no_learner_ray_or_mlflow(files):
    modules, out = _imports(CLI, str(files / "bad.yaml"), str(files / "runs"))
    codes = out.split()
    assert codes[:2] == ["0", "2"] and int(codes[2]) > 50, out  # the defaults printed; the bad file: exit 2
    assert "bad.yaml:3: tqc.gamma" in out
    assert not _of(modules, LEARNERS + PLATFORM), _of(modules, LEARNERS + PLATFORM)


LEDGER = """
    import contextlib
    import io
    import sys

    from mlflow import MlflowClient

    from gcpi.platform.cli import main

    root = sys.argv[1]
    client = MlflowClient(f"sqlite:///{root}/mlflow.db")
    experiment = client.create_experiment("runs", artifact_location=f"file://{root}/artifacts")
    run = client.create_run(experiment, tags={"gcpi.kind": "run", "gcpi.phase": "baseline", "gcpi.seed": "0"})
    client.log_metric(run.info.run_id, "eval/success", 0.5, step=100)
    client.set_terminated(run.info.run_id, "FINISHED")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["ledger", "--workdir", root, "--format", "csv"])
    print(code, run.info.run_id in out.getvalue())
"""


def test_gcpi_ledger_reads_mlflow_and_nothing_of_the_learners(tmp_path):
    modules, out = _imports(LEDGER, str(tmp_path))
    assert out.split() == ["0", "True"], out
    assert "gcpi.platform.ledger.rows" in modules and "mlflow" in modules
    learners = tuple(p for p in LEARNERS if p != "scipy")  # MLflow's own models module reads scipy.sparse
    assert not _of(modules, learners + ("ray", "optuna")), _of(modules, learners + ("ray", "optuna"))
    assert "gcpi.platform.config.loading" not in modules  # the config models are not the ledger's
