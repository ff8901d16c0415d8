"""Bad input is a clear error (issue 12, section 5): exit 2 and one line ``file:line: key: message``.

Every case below passed validation, crashed with a traceback or took seconds before the models were
made strict: booleans and strings where numbers belong, NaN and infinities, zero or negative layer
widths, sizes and seeds beyond what can run, an explore ``resolution`` that fails later in coverage,
recursive YAML aliases, deep nesting, alias bombs and huge files, and sweep draws and resources that
crashed after the sweep's parent run existed. Each goes through ``gcpi run`` / ``gcpi sweep`` with the
runners replaced by a failure: a config that passes validation fails the test instead of running.
"""

from __future__ import annotations

import dataclasses
import time
import typing
from pathlib import Path

import pytest

from gcpi.phases import PHASES
from gcpi.platform import cli
from gcpi.platform.config.loading import ConfigError, expand_trials, load_run, load_sweep, to_yaml
from gcpi.platform.config.yaml_source import MAX_FILE_BYTES

SWEEPS = Path(__file__).parents[1] / "sweeps"


@dataclasses.dataclass(frozen=True)
class Case:
    """One bad input: the command, the file, and where and what the error must say."""

    id: str
    command: str  # "run" | "sweep"
    text: str
    line: int | None  # None: the error names an override (``--set``), which has no line
    key: str  # the dotted key (for --set: the override's text); "" for a whole-file error
    message: str  # a fragment of the message
    overrides: tuple[str, ...] = ()


def sweep_text(search: str = "", extra: str = "") -> str:
    """A sweep file with an inline point-maze experiment: ``search`` on line 5, ``extra`` from line 6."""
    return ("name: strict\n"
            "experiment: {env: {agent: point}, train: {total_steps: 100}}\n"
            "seeds: [0]\n"
            "search:\n"
            f"{search or '  tqc.gamma: {grid: [0.99]}'}\n"
            f"{extra}")


DEEP_FLOW = "tqc:\n  hidden: " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_BLOCK = "env:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 60)) + "  " * 60 + "v: 1\n"
BOMB = ('a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n'
        + "".join(f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdef", "bcdefg", strict=True)))
BIG = "seed: 1\n" + "# a comment line of padding\n" * (MAX_FILE_BYTES // 28 + 10)

CASES = [
    # -- booleans and strings are no numbers -----------------------------------------------------
    Case("bool-learning-rate", "run", "tqc:\n  learning_rate: true\n", 2, "tqc.learning_rate",
         "Input should be a valid number (got True)"),
    Case("quoted-float-string", "run", 'tqc:\n  learning_rate: "3e-4"\n', 2, "tqc.learning_rate",
         "Input should be a valid number (got '3e-4')"),
    Case("yaml11-yes", "run", "tqc:\n  gamma: yes\n", 2, "tqc.gamma", "valid number (got True)"),
    Case("string-utd", "run", "train:\n  utd: '1.5'\n", 2, "train.utd", "valid number (got '1.5')"),
    Case("false-reset-noise", "run", "env:\n  reset_noise: false\n", 2, "env.reset_noise", "valid number"),
    Case("string-in-goal", "run", "baseline:\n  goal: [8, '0']\n", 2, "baseline.goal.1", "valid number"),
    Case("string-optional-float", "run", 'tqc:\n  target_entropy: "-8"\n', 2, "tqc.target_entropy",
         "valid number"),
    Case("bool-width", "run", "tqc:\n  hidden: [256, true]\n", 2, "tqc.hidden.1", "valid integer (got True)"),
    Case("float-width", "run", "tqc:\n  hidden: [256.0, 256]\n", 2, "tqc.hidden.0", "valid integer (got 256.0)"),
    Case("bool-cpu", "sweep", sweep_text(extra="resources: {cpu: true}\n"), 6, "resources.cpu", "valid number"),
    Case("string-stop", "sweep", sweep_text(extra='stop: {env_step: "1000"}\n'), 6, "stop.env_step",
         "valid number"),
    Case("string-uniform-bound", "sweep", sweep_text('  tqc.learning_rate: {uniform: ["0.001", 0.01]}'), 5,
         "search.tqc.learning_rate.uniform.0", "valid number"),
    Case("bool-override", "run", "seed: 0\n", None, "train.utd=true", "valid number", ("train.utd=true",)),
    # -- NaN and infinities --------------------------------------------------------------------
    Case("inf-learning-rate", "run", "tqc:\n  learning_rate: .inf\n", 2, "tqc.learning_rate",
         "Input should be a finite number"),
    Case("nan-log-std", "run", "tqc:\n  log_std_min: .nan\n", 2, "tqc.log_std_min", "finite number"),
    Case("inf-optional-float", "run", "tqc:\n  target_entropy: -.inf\n", 2, "tqc.target_entropy",
         "finite number"),
    Case("nan-goal", "run", "baseline:\n  goals: states\n  goal: [.nan, 0]\n", 3, "baseline.goal.0",
         "finite number"),
    Case("inf-noveld-beta", "run", "phase: explore\nnoveld:\n  beta: .inf\n", 3, "noveld.beta", "finite number"),
    Case("inf-success-radius", "run", "evaluation:\n  success_radius: .inf\n", 2, "evaluation.success_radius",
         "finite number"),
    Case("inf-obs-clip", "run", "phase: explore\nrnd:\n  obs_clip: .inf\n", 3, "rnd.obs_clip", "finite number"),
    Case("nan-stop", "sweep", sweep_text(extra="stop: {env_step: .nan}\n"), 6, "stop.env_step", "finite number"),
    Case("inf-gpu", "sweep", sweep_text(extra="resources: {gpu: .inf}\n"), 6, "resources.gpu", "finite number"),
    Case("inf-override", "run", "seed: 0\n", None, "train.utd=.inf", "finite number", ("train.utd=.inf",)),
    # -- zero and negative widths --------------------------------------------------------------
    Case("zero-width", "run", "tqc:\n  hidden: [256, 0]\n", 2, "tqc.hidden.1",
         "greater than or equal to 1 (got 0)"),
    Case("negative-width", "run", "tqc:\n  hidden: [-64]\n", 2, "tqc.hidden.0", "greater than or equal to 1"),
    Case("zero-rnd-width", "run", "phase: explore\nrnd:\n  predictor_hidden: [256, 0, 256]\n", 3,
         "rnd.predictor_hidden.1", "greater than or equal to 1"),
    Case("negative-e3b-width", "run", "phase: explore\ne3b:\n  inverse_hidden: [-5]\n", 3, "e3b.inverse_hidden.0",
         "greater than or equal to 1"),
    Case("zero-repr-width", "run", "baseline:\n  repr_hidden: [0, 256]\n", 2, "baseline.repr_hidden.0",
         "greater than or equal to 1"),
    # -- sizes and seeds beyond what can run ---------------------------------------------------
    Case("buffer-1e12", "run", "train:\n  buffer_size: 1000000000000\n", 2, "train.buffer_size",
         "less than or equal to 100000000"),
    Case("total-steps-1e14", "run", "train:\n  total_steps: 100000000000000\n", 2, "train.total_steps",
         "less than or equal to 10000000000"),
    Case("n-envs", "run", "train:\n  n_envs: 100000\n", 2, "train.n_envs", "less than or equal to 1024"),
    Case("batch-size", "run", "tqc:\n  batch_size: 10000000\n", 2, "tqc.batch_size", "less than or equal to"),
    Case("width-1e6", "run", "tqc:\n  hidden: [1000000]\n", 2, "tqc.hidden.0", "less than or equal to 8192"),
    Case("twenty-layers", "run", f"tqc:\n  hidden: {[64] * 20}\n", 2, "tqc.hidden", "at most 16 items"),
    Case("quantiles", "run", "tqc:\n  n_quantiles: 100000\n", 2, "tqc.n_quantiles", "less than or equal to 1024"),
    Case("shard-size", "run", "phase: explore\nexplore:\n  shard_size: 1000000000000\n", 3, "explore.shard_size",
         "less than or equal to"),
    Case("e3b-features", "run", "phase: explore\ne3b:\n  feature_dim: 100000\n", 3, "e3b.feature_dim",
         "less than or equal to 4096"),
    Case("eval-episodes", "run", "evaluation:\n  episodes: 100000\n", 2, "evaluation.episodes",
         "less than or equal to 100"),
    Case("goal-buffer", "run", "baseline:\n  goals: states\n  goal_buffer_size: 1000000000000\n", 3,
         "baseline.goal_buffer_size", "less than or equal to"),
    Case("seed-2**32", "run", "seed: 4294967296\n", 1, "seed", "less than or equal to 2147483647"),
    Case("huge-name", "run", f"name: {'a' * 300}\n", 1, "name", "at most 240 characters"),
    Case("sweep-seed", "sweep", sweep_text(extra="seeds: [0, 2147483648]\n").replace("seeds: [0]\n", ""), 5,
         "seeds.1", "less than or equal to 2147483647"),
    Case("num-samples", "sweep", sweep_text("  tqc.gamma: {uniform: [0.9, 0.99]}", "num_samples: 1000000000\n"),
         6, "num_samples", "less than or equal to 10000"),
    Case("too-many-trials", "sweep", sweep_text("  tqc.gamma: {uniform: [0.9, 0.99]}",
                                                f"num_samples: 10000\nseeds: {list(range(11))}\n")
         .replace("seeds: [0]\n", ""), 3, "search", "expands to 110000 trials, more than 100000"),
    # -- an explore resolution that coverage refuses later --------------------------------------
    *(Case(f"resolution-{value}", "run", f"phase: explore\nexplore:\n  resolution: {value}\n", 3,
           "explore.resolution", message)
      for value, message in [("0.3", "does not divide the 4-unit cell"), ("3", "does not divide"),
                             ("1.5", "does not divide"), ("8", "less than or equal to 4 (got 8)"),
                             ("1.0e-6", "greater than or equal to 0.04")]),
    # -- YAML: recursive aliases, deep nesting, alias bombs, huge files -------------------------
    Case("recursive-alias", "run", "tqc: &x\n  hidden: *x\n", 2, "tqc.hidden", "recursive YAML alias *x"),
    Case("recursive-list-alias", "run", "seed: &s [1, *s]\n", 1, "seed.1", "recursive YAML alias *s"),
    Case("deep-flow", "run", DEEP_FLOW, 2, "tqc.hidden" + ".0" * 30, "YAML nested deeper than 32 levels"),
    Case("deep-block", "run", DEEP_BLOCK, 32, "env." + ".".join(f"k{i}" for i in range(1, 31)),
         "YAML nested deeper than 32 levels"),
    Case("alias-bomb", "run", BOMB, 6, "f", "more than 100000 YAML nodes with aliases expanded"),
    Case("huge-file", "run", BIG, BIG.encode()[:MAX_FILE_BYTES].count(b"\n") + 1, "", "file too large"),
    Case("deep-override", "run", "seed: 0\n", None, "tqc.hidden=" + "[" * 5000 + "]" * 5000,
         "bad value: YAML nested deeper than 32 levels", ("tqc.hidden=" + "[" * 5000 + "]" * 5000,)),
    Case("recursive-in-sweep", "sweep", sweep_text(extra="stop: &a {x: *a}\n"), 6, "stop.x", "recursive YAML alias"),
    # -- sweep draws and resources ----------------------------------------------------------------
    Case("uniform-overflow", "sweep", sweep_text("  tqc.learning_rate: {uniform: [-1.0e+308, 1.0e+308]}"), 5,
         "search.tqc.learning_rate.uniform", "hi - lo overflows a float"),
    Case("uniform-inf", "sweep", sweep_text("  tqc.gamma: {uniform: [0.9, .inf]}"), 5,
         "search.tqc.gamma.uniform.1", "finite number"),
    Case("loguniform-inf", "sweep", sweep_text("  tqc.learning_rate: {loguniform: [1.0e-4, .inf]}"), 5,
         "search.tqc.learning_rate.loguniform.1", "finite number"),
    Case("loguniform-nan", "sweep", sweep_text("  tqc.learning_rate: {loguniform: [.nan, 1.0]}"), 5,
         "search.tqc.learning_rate.loguniform.0", "finite number"),
    Case("randint-beyond-int64", "sweep", sweep_text("  train.total_steps: {randint: [0, 9223372036854775808]}"), 5,
         "search.train.total_steps.randint.1", "less than or equal to 9223372036854775807"),
    Case("randint-below-int64", "sweep", sweep_text("  train.total_steps: {randint: [-9223372036854775809, 0]}"),
         5, "search.train.total_steps.randint.0", "greater than or equal to -9223372036854775808"),
    Case("randint-draws-too-many-envs", "sweep", sweep_text("  train.n_envs: {randint: [1, 100000]}",
                                                            "num_samples: 5\n"), 5, "search.train.n_envs",
         "less than or equal to 1024"),
    Case("choice-inf", "sweep", sweep_text("  tqc.learning_rate: {choice: [0.001, .inf]}"), 5,
         "search.tqc.learning_rate", "finite number"),
    Case("grid-buffer-1e12", "sweep", sweep_text("  train.buffer_size: {grid: [1000, 1000000000000]}"), 5,
         "search.train.buffer_size", "less than or equal to 100000000"),
    Case("cpu-inf", "sweep", sweep_text(extra="resources: {cpu: .inf}\n"), 6, "resources.cpu", "finite number"),
    Case("cpu-1e6", "sweep", sweep_text(extra="resources: {cpu: 1000000}\n"), 6, "resources.cpu",
         "less than or equal to 1024"),
    Case("gpu-1e3", "sweep", sweep_text(extra="resources: {gpu: 1000}\n"), 6, "resources.gpu",
         "less than or equal to 64"),
]


@pytest.fixture
def no_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """``gcpi run`` / ``gcpi sweep`` fail the test instead of running: a bad config must stop before."""
    from gcpi.platform.execution import runner, sweep

    def refuse(*_args: object, **_kwargs: object) -> typing.NoReturn:
        raise AssertionError("the config passed validation and would have run")

    monkeypatch.setattr(runner, "run_local", refuse)
    monkeypatch.setattr(sweep, "run_sweep", refuse)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_bad_input_is_exit_2_and_one_located_line(case: Case, tmp_path: Path, capsys, no_runs) -> None:
    path = tmp_path / f"{case.id}.yaml"
    path.write_text(case.text)
    sets = [arg for text in case.overrides for arg in ("--set", text)]
    start = time.perf_counter()
    code = cli.main([case.command, str(path), *sets, "--workdir", str(tmp_path / "runs")])
    seconds = time.perf_counter() - start
    out, err = capsys.readouterr()
    assert code == cli.EXIT_CONFIG, err
    assert "Traceback" not in out + err and out == ""
    assert err.endswith("\n") and "\n" not in err[:-1], err  # one line
    if case.line is None:
        where = f"gcpi: --set: {case.key}: "
    else:
        where = f"gcpi: {path}:{case.line}: " + (f"{case.key}: " if case.key else "")
    assert err.startswith(where), err[:300]
    assert case.message in err, err[:300]
    assert seconds < 0.5, f"{seconds:.2f} s"  # the bomb took 7.6 s; nothing is expanded now


def test_load_functions_raise_config_error_for_the_same_inputs(tmp_path: Path) -> None:
    """``load_run`` / ``load_sweep`` raise ``ConfigError`` (what the CLI turns into exit 2)."""
    for case in CASES:
        path = tmp_path / f"{case.id}.yaml"
        path.write_text(case.text)
        load = load_run if case.command == "run" else load_sweep
        with pytest.raises(ConfigError) as info:
            load(path, list(case.overrides))
        assert (info.value.line, info.value.key if case.line is not None else case.key) == (case.line, case.key)


def test_a_recursive_experiment_file_is_located_in_that_file(tmp_path: Path) -> None:
    experiment = tmp_path / "exp.yaml"
    experiment.write_text("env: {agent: point}\ntrain: &t\n  total_steps: 100\n  other: *t\n")
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("name: s\nexperiment: exp.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep)
    assert str(info.value).startswith(f"{experiment}:4: train.other: recursive YAML alias *t")


# -- what must still load --------------------------------------------------------------------------


def test_ints_for_floats_and_yaml12_floats_still_load(tmp_path: Path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text("tqc:\n  learning_rate: 1\n  gamma: 1\n  polyak: 1\n  target_entropy: -8\n"
                    "baseline:\n  goal: [8, 0]\ntrain:\n  utd: 2\n")
    cfg = load_run(path)
    assert (cfg.tqc.learning_rate, cfg.tqc.gamma, cfg.tqc.target_entropy, cfg.train.utd) == (1.0, 1.0, -8.0, 2.0)
    assert cfg.baseline.goal == (8.0, 0.0)
    path.write_text("tqc:\n  learning_rate: 3e-4\nphase: baseline\nenv:\n  reset_noise: 1E-1\n")
    cfg = load_run(path, ["tqc.init_alpha=5e-1"])
    assert (cfg.tqc.learning_rate, cfg.env.reset_noise, cfg.tqc.init_alpha) == (3e-4, 0.1, 0.5)
    assert load_run(path, ["tqc.learning_rate=1e-3"]).tqc.learning_rate == 1e-3
    with pytest.raises(ConfigError, match="valid string"):  # 1e5 is a float (YAML 1.2): a name quotes it
        load_run(path, ["name=1e5"])
    cfg = load_run(path, ["name='1e5'"])
    path.write_text(to_yaml(cfg))  # the resolved config.yaml quotes it, so it reads back equal
    assert "name: '1e5'" in path.read_text() and load_run(path) == cfg


def test_the_largest_allowed_values_still_load(tmp_path: Path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text(f"seed: {2**31 - 1}\n"
                    "train: {buffer_size: 100000000, total_steps: 10000000000, n_envs: 1024, utd: 1024}\n"
                    f"tqc: {{hidden: {[8192] * 16}, batch_size: 65536, n_quantiles: 1024, n_critics: 64}}\n"
                    "evaluation: {episodes: 100, success_radius: 3.99, max_episode_steps: 100000}\n"
                    "env: {max_episode_steps: 100000}\n")
    cfg = load_run(path)
    assert (cfg.seed, cfg.train.buffer_size, len(cfg.tqc.hidden)) == (2**31 - 1, 10**8, 16)
    explore = tmp_path / "explore.yaml"
    explore.write_text("phase: explore\n")
    for resolution in ("4", "2", "1.3333333333333333", "1", "0.5", "0.25", "0.04"):
        assert load_run(explore, [f"explore.resolution={resolution}"]).explore.resolution == float(resolution)


def test_moderate_aliases_nesting_and_size_still_load(tmp_path: Path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text("phase: explore\ntqc: {hidden: &h [64, 64]}\ne3b: {hidden: *h}\nrnd:\n"
                    "  target_hidden: *h\n  predictor_hidden: *h\n" + "# padding\n" * 50_000)
    cfg = load_run(path)
    assert cfg.tqc.hidden == cfg.e3b.hidden == cfg.rnd.target_hidden == (64, 64)
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("name: nested\nexperiment: run.yaml\nsearch:\n"
                     "  tqc.hidden: {grid: [[64, 64], [256, 256, 256]]}\n  tqc.gamma: {uniform: [0, 1]}\n"
                     "  tqc.learning_rate: {loguniform: [1.0e-4, 1]}\n"
                     "resources: {cpu: 2, gpu: 1}\nstop: {env_step: 1000}\n")
    trials = expand_trials(load_sweep(sweep))
    assert [t.config.tqc.hidden for t in trials] == [(64, 64), (256, 256, 256)]
    assert all(1e-4 <= t.config.tqc.learning_rate <= 1 and 0 <= t.config.tqc.gamma <= 1 for t in trials)


def test_every_int_and_tuple_field_of_a_phase_declares_its_bounds() -> None:
    """New sections get bounds too: every int (and each element of a tuple of ints) has an upper
    bound, every variable-length tuple a ``max_length``."""
    missing = []
    for name, phase in PHASES.items():
        hints = typing.get_type_hints(phase.config)
        for section in dataclasses.fields(phase.config):
            dc = hints[section.name]
            for f in dataclasses.fields(dc):
                hint = typing.get_type_hints(dc)[f.name]
                args = typing.get_args(hint)
                if hint is int and not {"le", "lt"} & set(f.metadata):
                    missing.append(f"{name}: {section.name}.{f.name} (no le / lt)")
                unbounded = "max_length" not in f.metadata or (bool(args) and args[0] is int and not {"le", "lt"} & set(f.metadata))
                if typing.get_origin(hint) is tuple and args[-1] is Ellipsis and unbounded:
                    missing.append(f"{name}: {section.name}.{f.name} (no max_length or element bound)")
    assert not missing, missing
