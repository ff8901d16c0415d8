"""Experiment and sweep configs: typed loading, located errors, overrides, sweep expansion, defaults."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pydantic
import pytest
import yaml

from gcpi._fields import option
from gcpi.algorithms.tqc import TQCConfig
from gcpi.envs import EnvConfig
from gcpi.phases import DEFAULT_PHASE, PHASES
from gcpi.phases.baseline import BaselineConfig, BaselineSections
from gcpi.phases.explore import ExploreSections
from gcpi.phases.online import OnlineConfig
from gcpi.platform.config.loading import (
    ConfigError,
    RunConfig,
    defaults_yaml,
    expand_trials,
    experiment_model,
    flatten,
    from_dict,
    load_run,
    load_sweep,
    section_model,
    to_yaml,
    variant_label,
)
from gcpi.platform.config.pipeline import PipelineConfig, expand_pipeline
from gcpi.platform.config.search import OptunaSweepConfig


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def error_of(load, *args) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load(*args)
    return info.value


# -- experiment files -----------------------------------------------------------------------------


def test_valid_file_converts_to_dataclasses(tmp_path):
    path = write(tmp_path, "run.yaml", """
        name: point-medium
        seed: 3
        env:
          agent: point
          maze: medium
        tqc:
          hidden: [64, 64]
          batch_size: 256
          learning_rate: 1.0e-3
        train:
          total_steps: 5000
        evaluation:
          every: 1000
        baseline:
          reward: state
          goal: [8, 8]
    """)
    cfg = load_run(path)
    assert (cfg.name, cfg.phase, cfg.seed) == ("point-medium", "baseline", 3)
    phase = cfg.phase_config()
    assert isinstance(phase, BaselineSections)
    assert phase.env == EnvConfig(agent="point", maze="medium")
    tqc = phase.tqc
    assert isinstance(tqc, TQCConfig) and tqc.hidden == (64, 64) and isinstance(tqc.hidden, tuple)
    assert (tqc.batch_size, tqc.learning_rate, tqc.gamma) == (256, 1e-3, TQCConfig().gamma)
    assert phase.train == OnlineConfig(total_steps=5000)
    assert phase.evaluation.every == 1000
    assert phase.baseline == BaselineConfig(reward="state", goal=(8.0, 8.0))


def test_unknown_key_names_file_line_and_key(tmp_path):
    path = write(tmp_path, "run.yaml", """
        name: demo
        tqc:
          batch_sizee: 3
    """)
    err = error_of(load_run, path)
    assert str(err).startswith(f"{path}:3: tqc.batch_sizee: unknown key (expected one of: hidden, n_critics,")
    assert (err.file, err.line, err.key) == (str(path), 3, "tqc.batch_sizee")
    assert "\n" not in str(err)


@pytest.mark.parametrize(("section", "key", "value", "message"), [
    ("train", "total_steps", "many", "Input should be a valid integer (got 'many')"),
    ("train", "total_steps", "2.5", "Input should be a valid integer (got 2.5)"),
    ("tqc", "batch_size", "0", "Input should be greater than or equal to 1 (got 0)"),
    ("env", "reset_noise", "3", "Input should be less than 2 (got 3)"),
    ("env", "agent", "cat", "Input should be 'ant' or 'point' (got 'cat')"),
])
def test_bad_values_are_located(tmp_path, section, key, value, message):
    path = write(tmp_path, "run.yaml", f"seed: 1\n{section}:\n\n  {key}: {value}\n")
    assert str(error_of(load_run, path)) == f"{path}:4: {section}.{key}: {message}"


def test_dataclass_post_init_error_lands_on_its_section(tmp_path):
    path = write(tmp_path, "run.yaml", """
        seed: 0
        tqc:
          n_quantiles: 5
          drop_per_critic: 5
    """)
    assert str(error_of(load_run, path)) == f"{path}:2: tqc: drop_per_critic must lie in [0, n_quantiles)"


def test_yaml_syntax_missing_file_and_non_mapping(tmp_path):
    bad = write(tmp_path, "bad.yaml", "name: x\nenv:\n  agent: [ant\n")
    err = error_of(load_run, bad)
    assert (err.file, err.line, err.key) == (str(bad), 4, "")
    assert err.message.startswith("YAML syntax error:")
    listed = write(tmp_path, "list.yaml", "- 1\n- 2\n")
    message = "expected a mapping of keys at the top level, not list"
    assert str(error_of(load_run, listed)) == f"{listed}:1: {message}"
    missing = tmp_path / "nowhere.yaml"
    err = error_of(load_run, missing)
    assert str(err) == f"{missing}: no such file"
    assert (err.file, err.line, err.key, err.message) == (str(missing), None, "", "no such file")
    duplicate = write(tmp_path, "dup.yaml", "seed: 1\nseed: 2\n")
    assert str(error_of(load_run, duplicate)) == f"{duplicate}:2: seed: duplicate key"


def test_empty_file_is_the_default_config(tmp_path):
    empty = load_run(write(tmp_path, "empty.yaml", ""))
    assert empty == experiment_model(DEFAULT_PHASE)() and isinstance(empty, RunConfig)
    assert empty.phase_config() == PHASES[DEFAULT_PHASE].config()


def test_goal_must_be_a_free_cell_of_the_maze(tmp_path):
    path = write(tmp_path, "run.yaml", """
        baseline:
          reward: xy
          goal: [1, 1]
    """)
    err = error_of(load_run, path)
    assert (err.line, err.key) == (3, "baseline.goal")
    assert err.message == ("not an evaluation goal of umaze; "
                           "expected one of (0,0) (4,0) (8,0) (8,4) (8,8) (4,8) (0,8)")
    assert load_run(path, ["baseline.goals=states"]).baseline.goal == (1.0, 1.0)  # unused there
    assert str(error_of(load_run, path, ["env.maze=medium", "baseline.goal=[8, 0]"])).startswith(
        "--set: baseline.goal=[8, 0]: not an evaluation goal of medium; expected one of (0,0) (4,0) (0,4)")


def test_name_must_match_the_pattern(tmp_path):
    path = write(tmp_path, "run.yaml", "name: -bad\n")
    err = error_of(load_run, path)
    assert (err.line, err.key) == (1, "name") and err.message.startswith("String should match pattern")


# -- overrides ------------------------------------------------------------------------------------


def test_set_overrides_are_typed(tmp_path):
    path = write(tmp_path, "run.yaml", "env:\n  agent: point\n")
    cfg = load_run(path, ["tqc.batch_size=256", "tqc.hidden=[32, 16]", "baseline.reward=state",
                          "train.utd=0.5", "name=x1", "env.agent=ant"])
    assert cfg.tqc.batch_size == 256 and type(cfg.tqc.batch_size) is int
    assert cfg.phase_config().tqc.hidden == (32, 16)
    assert (cfg.baseline.reward, cfg.train.utd, cfg.name, cfg.env.agent) == ("state", 0.5, "x1", "ant")


@pytest.mark.parametrize(("override", "message"), [
    ("tqc.batch_size", "expected KEY=VALUE, a dotted KEY, e.g. tqc.batch_size=256"),
    ("tqc..batch_size=3", "expected KEY=VALUE, a dotted KEY, e.g. tqc.batch_size=256"),
    ("tqc.batch_size=abc", "Input should be a valid integer (got 'abc')"),
    ("tqc.batch_size=0", "Input should be greater than or equal to 1 (got 0)"),
    ("env.agent.kind=x", "env.agent is not a mapping"),
    ("seed=-1", "Input should be greater than or equal to 0 (got -1)"),
])
def test_set_errors_name_the_override(tmp_path, override, message):
    path = write(tmp_path, "run.yaml", "env:\n  agent: point\n")
    err = error_of(load_run, path, [override])
    assert (err.file, err.line, err.key, err.message) == ("--set", None, override, message)
    assert str(err) == f"--set: {override}: {message}"


def test_set_unknown_key(tmp_path):
    path = write(tmp_path, "run.yaml", "seed: 0\n")
    assert str(error_of(load_run, path, ["tqc.batch_sizee=3"])).startswith(
        "--set: tqc.batch_sizee=3: unknown key (expected one of: hidden, n_critics,")
    assert str(error_of(load_run, path, ["trian.utd=2"])) == (
        "--set: trian.utd=2: unknown key (expected one of: name, phase, seed, env, tqc, train, evaluation,"
        " baseline)")


def test_a_run_has_only_its_phase_sections(tmp_path):
    """Another phase's section is an unknown key, in the file and in --set, with its line."""
    path = write(tmp_path, "run.yaml", "seed: 0\nrnd:\n  learning_rate: 1.0e-3\n")
    err = error_of(load_run, path)
    assert (err.line, err.key) == (2, "rnd")
    assert err.message == "unknown key (expected one of: name, phase, seed, env, tqc, train, evaluation, baseline)"
    explore = write(tmp_path, "explore.yaml", "phase: explore\nevaluation:\n  every: 10\n")
    assert error_of(load_run, explore).key == "evaluation"
    assert str(error_of(load_run, write(tmp_path, "b.yaml", "seed: 0\n"), ["explore.method=e3b"])).startswith(
        "--set: explore.method=e3b: unknown key (expected one of: name, phase, seed, env, tqc, train,")
    cfg = load_run(write(tmp_path, "ok.yaml", "phase: explore\n"), ["rnd.learning_rate=1.0e-3"])
    assert cfg.sections() == ["env", "tqc", "train", "explore", "rnd", "noveld", "e3b"]
    assert cfg.phase_config().rnd.learning_rate == 1e-3


def test_phase_is_validated_first(tmp_path):
    path = write(tmp_path, "run.yaml", "seed: 0\nphase: nonesuch\n")
    err = error_of(load_run, path)
    assert (err.line, err.key) == (2, "phase")
    assert err.message == f"unknown phase 'nonesuch' (expected one of: {', '.join(PHASES)})"
    err = error_of(load_run, write(tmp_path, "list.yaml", "phase: [explore]\n"))
    assert (err.line, err.key) == (1, "phase")


def test_a_required_key_left_out_is_an_error_at_its_section(tmp_path):
    err = error_of(load_run, write(tmp_path, "r.yaml", "phase: represent\ndata:\n  verify: false\n"))
    assert (err.line, err.key) == (2, "data.dataset")
    assert err.message.startswith("required key missing: run:<explore run id>/dataset")
    from gcpi.platform.cli import EXIT_CONFIG, main

    assert main(["run", str(tmp_path / "r.yaml"), "--workdir", str(tmp_path / "w")]) == EXIT_CONFIG
    assert not (tmp_path / "w").exists()  # nothing ran, nothing was made
    cfg = load_run(write(tmp_path, "ok.yaml", "phase: represent\n"), ["data.dataset=run:abc/dataset"])
    assert cfg.phase_config().data.dataset == "run:abc/dataset"
    sweep = {"name": "s", "seeds": [0], "experiment": {"phase": "represent"}}
    err = error_of(load_sweep, write(tmp_path, "s.yaml", yaml.safe_dump(sweep)))
    assert err.key == "experiment.data.dataset"
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text("{}")
    sweep["search"] = {"data.dataset": {"grid": [str(tmp_path / "a"), str(tmp_path / "b")]}}  # searched instead
    assert len(expand_trials(load_sweep(write(tmp_path, "s2.yaml", yaml.safe_dump(sweep))))) == 2


def test_params_are_only_the_phase_sections(tmp_path):
    explore = load_run(write(tmp_path, "e.yaml", "phase: explore\n"))
    assert {key.split(".")[0] for key in flatten(explore)} == {
        "name", "phase", "seed", "env", "tqc", "train", "explore", "rnd", "noveld", "e3b"}
    assert isinstance(explore.phase_config(), ExploreSections)
    baseline = load_run(write(tmp_path, "b.yaml", "phase: baseline\n"))
    assert {key.split(".")[0] for key in flatten(baseline)} == {
        "name", "phase", "seed", "env", "tqc", "train", "evaluation", "baseline"}


# -- sweeps ---------------------------------------------------------------------------------------

SWEEP = """
    name: demo
    experiment: experiments/exp.yaml
    seeds: [0, 1, 2]
    search:
      baseline.reward: {grid: [xy, state]}
      tqc.learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      train.utd: {randint: [1, 4]}
      tqc.batch_size: {choice: [256, 512]}
    num_samples: 2
    search_seed: 7
"""


def sweep_files(tmp_path: Path, sweep: str = SWEEP) -> Path:
    (tmp_path / "experiments").mkdir(exist_ok=True)
    write(tmp_path, "experiments/exp.yaml", "env:\n  agent: point\ntrain:\n  total_steps: 2000\n")
    return write(tmp_path, "sweep.yaml", sweep)


def test_sweep_expansion_order_and_ranges(tmp_path):
    path = sweep_files(tmp_path)
    sweep = load_sweep(path)
    assert (sweep.source, sweep.experiment_file) == (str(path), str(tmp_path / "experiments/exp.yaml"))
    assert sweep.experiment_config.env.agent == "point"
    trials = expand_trials(sweep)
    assert len(trials) == 12
    assert [t.index for t in trials] == list(range(12))
    assert [t.seed for t in trials] == [0, 1, 2] * 4
    assert [t.variant["baseline.reward"] for t in trials] == ["xy"] * 6 + ["state"] * 6
    groups = [trials[i : i + 3] for i in range(0, 12, 3)]
    for group in groups:
        assert group[0].variant == group[1].variant == group[2].variant
    assert len({tuple(g[0].variant.items()) for g in groups}) == 4  # fresh draws per grid point
    for t in trials:
        assert list(t.variant) == ["baseline.reward", "tqc.learning_rate", "train.utd", "tqc.batch_size"]
        assert 1e-4 <= t.variant["tqc.learning_rate"] < 1e-3
        assert t.variant["train.utd"] in (1, 2, 3, 4) and type(t.variant["train.utd"]) is int
        assert t.variant["tqc.batch_size"] in (256, 512)
        cfg = t.config
        assert (cfg.name, cfg.seed) == (f"demo-{t.index:03d}", t.seed)
        assert (cfg.baseline.reward, cfg.tqc.learning_rate, cfg.train.utd, cfg.tqc.batch_size) == tuple(
            t.variant.values())
        assert (cfg.env.agent, cfg.train.total_steps) == ("point", 2000)
    again = expand_trials(load_sweep(path))
    assert [t.variant for t in again] == [t.variant for t in trials]
    other = expand_trials(load_sweep(path, ["search_seed=8"]))
    assert [t.variant for t in other] != [t.variant for t in trials]


def test_sweep_without_random_dimensions_ignores_num_samples(tmp_path):
    path = sweep_files(tmp_path, """
        name: g
        experiment: {env: {agent: point}}
        search:
          env.maze: {grid: [umaze]}
          baseline.goals: {grid: [eval_goals, states]}
        num_samples: 5
    """)
    trials = expand_trials(load_sweep(path))
    assert [t.variant for t in trials] == [{"env.maze": "umaze", "baseline.goals": "eval_goals"},
                                           {"env.maze": "umaze", "baseline.goals": "states"}]
    assert [t.seed for t in trials] == [0, 0]
    assert variant_label(trials[1].variant) == "env.maze=umaze, baseline.goals=states"
    assert variant_label({}) == "default"
    assert variant_label({"tqc.gamma": 0.981234}) == "tqc.gamma=0.9812"


def test_sweep_missing_reference(tmp_path):
    path = write(tmp_path, "sweep.yaml", "name: demo\nexperiment: nowhere.yaml\n")
    err = error_of(load_sweep, path)
    assert (err.file, err.line, err.key) == (str(path), 2, "experiment")
    assert str(err) == f"{path}:2: experiment: missing reference: no such file {tmp_path / 'nowhere.yaml'}"
    write(tmp_path, "list.yaml", "- 1\n")
    err = error_of(load_sweep, path, ["experiment=list.yaml"])
    assert (err.file, err.key) == ("--set", "experiment=list.yaml")
    assert err.message.startswith("missing reference:") and err.message.endswith("is not a mapping of keys")
    assert str(error_of(load_sweep, write(tmp_path, "s2.yaml", "name: demo\n"))) == (
        f"{tmp_path / 's2.yaml'}:1: experiment: required key missing")


@pytest.mark.parametrize(("key", "message"), [
    ("tqc.batch_sizee", "not a config key: 'batch_sizee' is not one of: hidden, n_critics,"),
    ("seed", "seeds go in `seeds`, not in `search`"),
    ("name", "name cannot be searched"),
    ("phase", "phase cannot be searched"),
    ("tqc.hidden.width", "not a config key: tqc.hidden has no sub-keys"),
])
def test_bad_search_key(tmp_path, key, message):
    path = sweep_files(tmp_path, f"""
        name: demo
        experiment: experiments/exp.yaml
        search:
          tqc.gamma: {{uniform: [0.9, 0.99]}}
          {key}: {{grid: [1]}}
    """)
    err = error_of(load_sweep, path)
    assert (err.file, err.line, err.key) == (str(path), 5, f"search.{key}")
    assert err.message.startswith(message)


def test_a_search_outside_the_phase_sections_is_an_error_at_its_key(tmp_path):
    """A baseline sweep searching an explore section would launch identical trials: refused, located."""
    path = sweep_files(tmp_path, """
        name: demo
        experiment: experiments/exp.yaml
        search:
          tqc.gamma: {uniform: [0.9, 0.99]}
          rnd.learning_rate: {grid: [1.0e-4, 1.0e-3]}
    """)
    err = error_of(load_sweep, path)
    assert (err.file, err.line, err.key) == (str(path), 5, "search.rnd.learning_rate")
    assert err.message == ("not a config key: 'rnd' is not one of: name, phase, seed, env, tqc, train, evaluation,"
                           " baseline")
    explore = load_sweep(path, ["experiment.phase=explore", "search.tqc.gamma={grid: [0.9]}"])
    assert [t.config.phase_config().rnd.learning_rate for t in expand_trials(explore)] == [1e-4, 1e-3]


@pytest.mark.parametrize(("spec", "key", "message"), [
    ("{grid: []}", "search.tqc.gamma.grid", "List should have at least 1 item after validation, not 0"),
    ("{uniform: [0.99, 0.9]}", "search.tqc.gamma.uniform", "need lo < hi, got [0.99, 0.9]"),
    ("{loguniform: [0, 0.9]}", "search.tqc.gamma.loguniform", "need lo > 0, got 0.0"),
    ("{randint: [1, 2.5]}", "search.tqc.gamma.randint.1", "Input should be a valid integer (got 2.5)"),
    ("{grid: [0.9], choice: [0.9]}", "search.tqc.gamma",
     "give exactly one of: grid, choice, uniform, loguniform, randint"),
    ("{grdi: [0.9]}", "search.tqc.gamma.grdi",
     "unknown key (expected one of: grid, choice, uniform, loguniform, randint)"),
])
def test_bad_search_spec(tmp_path, spec, key, message):
    path = sweep_files(tmp_path, f"name: d\nexperiment: experiments/exp.yaml\nsearch:\n  tqc.gamma: {spec}\n")
    assert str(error_of(load_sweep, path)) == f"{path}:4: {key}: {message}"


def test_bad_grid_value_is_reported_at_its_search_key(tmp_path):
    path = sweep_files(tmp_path, """
        name: demo
        experiment: experiments/exp.yaml
        search:
          tqc.gamma: {uniform: [0.9, 0.99]}
          tqc.batch_size:
            grid: [256, 0]
    """)
    assert str(error_of(load_sweep, path)) == (
        f"{path}:5: search.tqc.batch_size: Input should be greater than or equal to 1 (got 0)")


def test_sweep_fields_are_validated(tmp_path):
    path = sweep_files(tmp_path)
    assert str(error_of(load_sweep, path, ["seeds=[]"])) == (
        "--set: seeds=[]: List should have at least 1 item after validation, not 0")
    dup = write(tmp_path, "dup.yaml", SWEEP.replace("[0, 1, 2]", "[0, 1, 0]"))
    assert str(error_of(load_sweep, dup)) == f"{dup}:3: seeds.2: duplicate seed 0"
    assert error_of(load_sweep, path, ["resources.cpu=0"]).message == "Input should be greater than 0 (got 0)"
    sweep = load_sweep(path, ["resources={cpu: 2, gpu: 0.5}", "stop={train/step: 1000}"])
    assert (sweep.resources.cpu, sweep.resources.gpu, sweep.stop) == (2.0, 0.5, {"train/step": 1000.0})
    assert (sweep.max_concurrent, sweep.max_failures, sweep.num_samples) == (0, 2, 2)


def test_sweep_overrides_reach_the_experiment(tmp_path):
    path = sweep_files(tmp_path)
    sweep = load_sweep(path, ["experiment.train.total_steps=500", "seeds=[0]",
                              "search.tqc.batch_size={grid: [128]}"])
    assert sweep.seeds == [0] and sweep.experiment_config.train.total_steps == 500
    trials = expand_trials(sweep)
    assert len(trials) == 4 and {t.config.train.total_steps for t in trials} == {500}
    assert {t.config.tqc.batch_size for t in trials} == {128}
    err = error_of(load_sweep, path, ["experiment.train.total_steps=lots"])
    assert str(err) == ("--set: experiment.train.total_steps=lots: "
                        "Input should be a valid integer (got 'lots')")


def test_inline_experiment_errors_are_located_in_the_sweep(tmp_path):
    path = write(tmp_path, "sweep.yaml", """
        name: inline
        experiment:
          env:
            agent: point
          tqc:
            batch_size: 0
    """)
    assert str(error_of(load_sweep, path)) == (
        f"{path}:6: experiment.tqc.batch_size: Input should be greater than or equal to 1 (got 0)")
    sweep = load_sweep(path, ["experiment.tqc.batch_size=64"])
    assert (sweep.experiment_file, sweep.experiment_config.tqc.batch_size) == (str(path), 64)


# -- defaults, flattening, round trips ------------------------------------------------------------


def test_defaults_yaml_documents_and_round_trips(tmp_path):
    for phase in PHASES:
        text = defaults_yaml(phase)
        assert from_dict(yaml.safe_load(text)) == experiment_model(phase)()
        required = PHASES[phase].required  # the defaults file runs once they are given
        if callable(required):
            required = required(from_dict(yaml.safe_load(text)))
        given = {(s, k): f"run:0123abcd/{PHASES[phase].inputs.get(f'{s}.{k}', 'x')}" for s, k in required}
        loaded = load_run(write(tmp_path, "defaults.yaml", text), [f"{s}.{k}={v}" for (s, k), v in given.items()])
        expected = experiment_model(phase)().model_dump()
        for (section, key), value in given.items():
            expected[section][key] = value
        assert loaded.model_dump() == expected
        lines = text.splitlines()
        if "tqc" in experiment_model(phase).model_fields:
            assert f"  batch_size: {TQCConfig().batch_size}  # replay batch per update (>= 1; <= 65536)" in lines
            assert ("  hidden: [256, 256]  # hidden layer widths of the actor and of each critic"
                    " (each >= 1; each <= 8192; at most 16 items)") in lines
        assert all("  # " in line for line in lines[1:])
        assert f"phase: {phase}  # the phase to run: {' | '.join(PHASES)}" in lines
        assert "eval_every" not in text  # the evaluation cadence is evaluation.every
    documents = list(yaml.safe_load_all(defaults_yaml()))
    assert [d["phase"] for d in documents] == [DEFAULT_PHASE, *(p for p in PHASES if p != DEFAULT_PHASE)]


def test_flatten_and_round_trips(tmp_path):
    cfg = load_run(write(tmp_path, "run.yaml", "env: {agent: point}\ntqc: {hidden: [64]}\n"))
    flat = flatten(cfg)
    assert flat["env.agent"] == "point" and flat["tqc.hidden"] == "[64]" and flat["seed"] == "0"
    assert flat["baseline.goal"] == "[8.0, 0.0]" and flat["tqc.target_entropy"] == "None"
    assert len(flat) == len(flatten(experiment_model(DEFAULT_PHASE)()))
    assert from_dict(cfg.model_dump(mode="json")) == cfg
    assert load_run(write(tmp_path, "again.yaml", to_yaml(cfg))) == cfg
    assert "  hidden: [64]\n" in to_yaml(cfg)
    err = error_of(from_dict, {"seed": "x"}, "trial-3")
    assert str(err) == "trial-3: seed: Input should be a valid integer (got 'x')"


def test_section_model_mirrors_a_dataclass():
    @dataclasses.dataclass(frozen=True)
    class Toy:
        width: int = option(4, "a width", ge=1)
        ratio: float = option(0.5, "a ratio", gt=0.0, le=1.0)
        sizes: tuple[int, ...] = option((1, 2), "sizes")
        hidden_knob: int = option(0, "left out")

        def __post_init__(self) -> None:
            if self.width < len(self.sizes):
                raise ValueError("width must cover sizes")

    Model = section_model(Toy, exclude={"hidden_knob"})
    assert list(Model.model_fields) == ["width", "ratio", "sizes"]
    assert Model.model_fields["ratio"].description == "a ratio"
    assert Model().to_dataclass() == Toy()
    made = Model.model_validate({"sizes": [3, 4, 5], "width": 3}).to_dataclass(hidden_knob=9)
    assert made == Toy(width=3, sizes=(3, 4, 5), hidden_knob=9) and isinstance(made.sizes, tuple)
    for bad in ({"width": 0}, {"width": "4"}, {"width": True}, {"ratio": 1.5}, {"hidden_knob": 1},
                {"width": 1, "sizes": [1, 2]}):
        with pytest.raises(pydantic.ValidationError):
            Model.model_validate(bad)


SWEEPS = sorted((Path(__file__).parents[1] / "sweeps").rglob("*.yaml"))


def required_overrides(path: Path) -> list[str]:
    """``--set`` overrides for the keys a shipped sweep leaves to its user (a represent sweep's dataset;
    a pipeline wires its stages' inputs itself)."""
    data = yaml.safe_load(path.read_text())
    if "pipeline" in data:
        return []
    phase = data["experiment"].get("phase", DEFAULT_PHASE)
    required = PHASES[phase].required
    if callable(required):  # keys some settings need: read them off the experiment as given
        sections = {k: v for k, v in data["experiment"].items() if k != "phase"}
        required = required(experiment_model(phase).model_validate(sections))
    return [f"experiment.{s}.{k}=run:given/dataset" for s, k in required]


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.relative_to(p.parents[1]).as_posix())
def test_every_shipped_sweep_loads_and_expands(path):
    sweep = load_sweep(path, required_overrides(path))
    if isinstance(sweep, PipelineConfig):
        configs = [t.config for t in expand_pipeline(sweep)]
    elif isinstance(sweep, OptunaSweepConfig):  # Optuna draws the trials; every edge value was validated
        configs = [sweep.experiment_config]
    else:
        configs = [t.config for t in expand_trials(sweep)]
    assert configs and all(c.phase in PHASES for c in configs)


def test_the_thesis_representation_sweeps_are_its_ablations_negatives_and_gmm_grid():
    sweeps = Path(__file__).parents[1] / "sweeps" / "thesis"
    load = lambda name: expand_trials(load_sweep(sweeps / name, required_overrides(sweeps / name)))
    simclr = {(t.config.simclr.temperature, t.config.simclr.batch_size, t.config.simclr.max_k) for t in load(
        "simclr_ablation.yaml")}
    assert simclr == {(0.1, 512, 1), (0.01, 512, 1), (1.0, 512, 1), (1.5, 512, 1), (0.1, 16384, 1), (0.1, 512, 4)}
    negatives = load("temporal_negatives.yaml")
    assert sorted(t.config.represent.negatives for t in negatives) == sorted(
        ["none", "cheated", "random", "uniform", "gmm"])
    assert {t.config.represent.seeds for t in negatives} == {3}
    grid = load("gmm_grid.yaml")
    assert len(grid) == 12 and {t.seed for t in grid} == {0}  # one seed: every BIC on the same subsample
    assert {(t.config.gmm.n_components, t.config.gmm.covariance_types) for t in grid} == {
        ((k,), (c,)) for k in (100, 300, 500) for c in ("full", "spherical", "diag", "tied")}


def test_the_thesis_exploration_sweep_is_four_methods_by_three_seeds_of_10m_antmaze_steps():
    sweeps = Path(__file__).parents[1] / "sweeps" / "thesis"
    trials = expand_trials(load_sweep(sweeps / "explore_methods.yaml"))
    assert sorted((t.config.explore.method, t.seed) for t in trials) == sorted(
        (m, s) for m in ("rnd", "noveld", "e3b", "noveld_e3b") for s in (0, 1, 2))
    assert {(t.config.env.agent, t.config.env.maze, t.config.train.total_steps) for t in trials} == {
        ("ant", "umaze", 10_000_000)}
    (dataset,) = expand_trials(load_sweep(sweeps / "explore_dataset.yaml"))
    assert (dataset.config.explore.method, dataset.config.train.total_steps) == ("rnd", 100_000_000)


def test_an_unknown_exploration_method_names_its_key_and_line(tmp_path):
    path = write(tmp_path, "run.yaml", """
        phase: explore
        explore:
          method: count
        """)
    err = error_of(load_run, path)
    assert (err.line, err.key) == (3, "explore.method") and "rnd" in err.message


def test_gcpi_defaults_prints_one_phase_or_all_and_refuses_an_unknown_one(capsys):
    from gcpi.platform.cli import EXIT_CONFIG, main

    assert main(["defaults", "explore"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["phase"] == "explore"
    assert main(["defaults"]) == 0
    assert [d["phase"] for d in yaml.safe_load_all(capsys.readouterr().out)] == [
        DEFAULT_PHASE, *(p for p in PHASES if p != DEFAULT_PHASE)]
    assert main(["defaults", "nonesuch"]) == EXIT_CONFIG
    assert capsys.readouterr().err == (
        f"gcpi: defaults: unknown phase 'nonesuch' (expected one of: {', '.join(PHASES)})\n")


def test_a_searched_value_that_requires_a_key_is_refused_before_anything_runs(tmp_path):
    """The goal phase needs an encoder for subgoals: a sweep that searches them on, with none given, stops."""
    path = write(tmp_path, "s.yaml", """\
        name: guided
        search:
          subgoals.method: {grid: [none, trajectory]}
        experiment:
          phase: goal
          goal: {reward: xy, goals: eval_goals}
        """)
    err = error_of(load_sweep, path)
    assert err.key == "experiment.goal.encoder" and err.message.startswith("required key missing")
    given = load_sweep(path, ["experiment.goal.encoder=run:given/encoder", "experiment.data.dataset=run:given/dataset"])
    assert len(expand_trials(given)) == 2


def test_a_sweep_searching_only_rewards_that_need_no_encoder_loads_without_one(tmp_path):
    path = write(tmp_path, "s.yaml", """\
        name: simple
        search:
          goal.reward: {grid: [state, xy]}
        experiment:
          phase: goal
          goal: {goals: eval_goals}
        """)
    assert len(expand_trials(load_sweep(path))) == 2
