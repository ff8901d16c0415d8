"""Pipeline and Optuna sweep files (their errors at file:line, their expansion) and the pipeline's Tune
searcher, without Ray running: the searcher reads a real MLflow store."""

from __future__ import annotations

import textwrap
from pathlib import Path

import optuna
import pytest
from mlflow import MlflowClient
from ray.tune.search import Searcher

from gcpi.platform.config import search
from gcpi.platform.config.loading import ConfigError, load_sweep
from gcpi.platform.config.pipeline import RunInput, expand_pipeline
from gcpi.platform.execution.chains import ChainSearcher, external_references
from gcpi.platform.records import SweepSite, TrialPayload

EXPLORE = "    experiment: {train: {total_steps: 500, learning_starts: 100}}\n"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def error_of(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> ConfigError:
    with pytest.raises(ConfigError) as caught:
        load_sweep(write(tmp_path, text), overrides)
    return caught.value


# -- pipeline files ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "line", "key", "words"), [
    ("name: p\npipeline: [explore, nope]\n", 2, "pipeline.1", "unknown phase 'nope'"),
    ("name: datasets\npipeline: [explore]\n", 1, "name", "reserved"),
    ("name: p\npipeline: [explore, explore]\n", 2, "pipeline.1", "listed twice"),
    ("name: p\npipeline: [explore]\nstages:\n  represent: {}\n", 4, "stages.represent", "not a stage"),
    ("name: p\npipeline: [represent]\n", 1, "stages.represent.experiment.data.dataset", "required key missing"),
    ("name: p\npipeline: [explore, represent]\nstages:\n  represent:\n    inputs: {data.verify: explore}\n", 5,
     "stages.represent.inputs.data.verify", "not an input of phase 'represent'"),
    ("name: p\npipeline: [represent, explore]\nstages:\n  represent:\n    inputs: {data.dataset: explore}\n", 5,
     "stages.represent.inputs.data.dataset", "not a stage before 'represent'"),
    ("name: p\npipeline: [explore, represent]\nstages:\n  represent:\n    experiment: {phase: explore}\n", 5,
     "stages.represent.experiment.phase", "is of phase 'explore'"),
    (("name: p\npipeline: [explore, represent]\nstages:\n  represent:\n    search:\n"
     "      represent.nope: {grid: [1, 2]}\n"), 6, "stages.represent.search.represent.nope", "not a config key"),
    (("name: p\npipeline: [explore, represent]\nstages:\n  represent:\n    inputs: {data.dataset: {sweep: s, "
     "select: best}}\n"), 5, "stages.represent.inputs.data.dataset.metric", "needs the metric"),
])
def test_a_bad_pipeline_is_an_error_at_its_key_and_line(tmp_path, text, line, key, words):
    err = error_of(tmp_path, text)
    assert (err.line, err.key) == (line, key) and words in err.message


def test_a_stage_search_error_names_the_stage_search_key(tmp_path):
    err = error_of(tmp_path, """\
        name: p
        pipeline: [explore, represent]
        stages:
          represent:
            search:
              represent.epochs: {grid: [1, 0]}
        """)
    assert err.line == 6 and err.key == "stages.represent.search.represent.epochs"


def test_each_chain_takes_its_own_seeds_upstream_and_a_searched_stage_fans_out_over_it(tmp_path):
    pipeline = load_sweep(write(tmp_path, f"""\
        name: p
        seeds: [3, 5]
        pipeline: [explore, represent]
        stages:
          explore:
        {EXPLORE}
          represent:
            resources: {{cpu: 2, gpu: 0.5}}
            search:
              represent.negatives: {{grid: [none, random]}}
        """), ["stages.explore.experiment.train.total_steps=600"])
    trials = expand_pipeline(pipeline)
    explore = {t.seed: t for t in trials if t.stage == "explore"}
    represent = [t for t in trials if t.stage == "represent"]
    assert [t.index for t in trials] == list(range(6)) and set(explore) == {3, 5}
    assert explore[3].config.train.total_steps == 600  # the override reached the stage's experiment
    assert [(t.seed, t.config.represent.negatives) for t in represent] == [
        (3, "none"), (3, "random"), (5, "none"), (5, "random")]
    for t in represent:
        assert t.parent == explore[t.seed].index
        assert t.inputs == {"data.dataset": {"trial": explore[t.seed].index, "artifact": "dataset"}}
        assert t.chain == f"s{t.seed} represent:represent.negatives={t.config.represent.negatives}"
        assert (t.resources.cpu, t.resources.gpu) == (2, 0.5) and t.config.data.dataset == ""
    assert all(t.config.name == f"p-{t.index:03d}" for t in trials)


def test_an_input_named_by_run_or_sweep_is_resolved_before_anything_runs(tmp_path):
    mlflow = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    other = mlflow.create_experiment("upstream")

    def trial(seed: int, score: float, status: str = "FINISHED", phase: str = "explore") -> str:
        run = mlflow.create_run(other, tags={"gcpi.sweep": "upstream", "gcpi.kind": "trial", "gcpi.seed": str(seed),
                                             "gcpi.phase": phase})
        mlflow.log_metric(run.info.run_id, "coverage", score)
        mlflow.set_terminated(run.info.run_id, status)
        return run.info.run_id

    low, high, _ = trial(0, 0.2), trial(1, 0.9), trial(1, 5.0, "FAILED")
    trial(1, 9.0, phase="represent")  # a later, better trial of a phase that leaves no dataset (a pipeline's)
    (tmp_path / "w").mkdir()

    def refs(inputs: str) -> dict:
        pipeline = load_sweep(write(tmp_path / "w", f"""\
            name: p
            seeds: [0, 1]
            pipeline: [represent]
            stages:
              represent:
                inputs: {{data.dataset: {inputs}}}
            """))
        return external_references(expand_pipeline(pipeline), mlflow)

    assert refs("{sweep: upstream}") == {0: {"data.dataset": f"run:{low}/dataset"},
                                          1: {"data.dataset": f"run:{high}/dataset"}}
    best = {"data.dataset": f"run:{high}/dataset"}
    assert refs("{sweep: upstream, select: best, metric: coverage}") == {0: best, 1: best}
    assert refs(f"{{run: {low}}}")[1] == {"data.dataset": f"run:{low}/dataset"}
    with pytest.raises(LookupError, match="no run 'nosuchrun'"):
        refs("{run: nosuchrun}")
    with pytest.raises(LookupError, match="no finished trial of seed 0"):
        mlflow.set_terminated(low, "FAILED")
        refs("{sweep: upstream}")


# -- the pipeline's searcher ------------------------------------------------------------------------


@pytest.fixture
def chain(tmp_path):
    """A 2-seed explore -> represent pipeline's searcher over a real MLflow store, and a way to finish a trial."""
    pipeline = load_sweep(write(tmp_path, f"name: p\nseeds: [0, 1]\npipeline: [explore, represent]\nstages:\n"
                                          f"  explore:\n{EXPLORE}"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    mlflow = MlflowClient(uri)
    experiment = mlflow.create_experiment("p")
    parent = mlflow.create_run(experiment).info.run_id
    site = SweepSite(sweep="p", experiment_id=experiment, parent_run_id=parent, workdir=str(tmp_path),
                     tracking_uri=uri, storage=str(tmp_path / "ray"))
    payloads = [TrialPayload(site=site, index=t.index, seed=t.seed, variant="default",
                             config=t.config.model_dump(mode="json"), inputs=t.inputs) for t in expand_pipeline(pipeline)]

    def finish(index: int, status: str = "FINISHED") -> str:
        run = mlflow.create_run(experiment, tags={"gcpi.sweep": "p", "gcpi.trial_index": str(index),
                                                  "mlflow.parentRunId": parent})
        mlflow.set_terminated(run.info.run_id, status)
        return run.info.run_id

    return ChainSearcher(payloads, poll_s=0.0), finish


def test_a_stage_is_suggested_once_its_own_chains_upstream_finished_with_its_artifact(chain):
    searcher, finish = chain
    first = [searcher.suggest(f"t{i}")["trial"]["index"] for i in range(2)]
    assert first == [0, 1] and searcher.suggest("t2") is None  # both represents wait
    explore_1 = finish(1)
    searcher.on_trial_complete("t1")
    suggested = searcher.suggest("t2")["trial"]
    assert suggested["index"] == 3 and suggested["config"]["data"]["dataset"] == f"run:{explore_1}/dataset"
    assert searcher.suggest("t3") is None
    explore_0 = finish(0)  # finished while the driver was down: the ledger says so, no callback needed
    assert searcher.suggest("t3")["trial"]["config"]["data"]["dataset"] == f"run:{explore_0}/dataset"
    assert searcher.suggest("t4") == Searcher.FINISHED


def test_an_errored_or_stopped_stage_blocks_its_chain_only_and_a_restore_unblocks_it(chain, tmp_path):
    searcher, finish = chain
    assert [searcher.suggest(f"t{i}")["trial"]["index"] for i in range(2)] == [0, 1]
    searcher.on_trial_complete("t0", error=True)
    assert searcher.suggest("t2") is None  # seed 1's represent still waits for its explore
    finish(1, "KILLED")
    searcher.on_trial_complete("t1")  # returned, but its run did not finish (a stop criterion)
    assert searcher.suggest("t2") == Searcher.FINISHED
    state = tmp_path / "state.json"
    searcher.save(str(state))
    searcher.restore(str(state))  # `gcpi resume` retries the errored trial: its chain may go on
    finish(0)
    assert searcher.suggest("t0-retried")["trial"]["index"] == 2


def test_a_searcher_state_from_elsewhere_is_refused(chain, tmp_path):
    searcher, _ = chain
    (tmp_path / "other.json").write_text('{"format": "something", "suggested": {}}')
    with pytest.raises(ValueError, match="not a gcpi pipeline searcher state"):
        searcher.restore(str(tmp_path / "other.json"))


# -- Optuna sweep files ---------------------------------------------------------------------------------

STUDY = """\
name: s
seeds: [0]
search:
  algorithm: optuna
  metric: geodesic_score
  mode: max
  num_samples: 3
  space:
    simclr.temperature: {loguniform: [0.01, 2.0]}
    simclr.batch_size: {choice: [512, 16384]}
experiment:
  phase: represent
  data: {dataset: "run:0123abcd/dataset"}
  represent: {method: simclr}
"""


@pytest.mark.parametrize(("change", "line", "key", "words"), [
    (("seeds: [0]", "seeds: [0, 1]"), 2, "seeds", "one seed here"),
    (("{choice: [512, 16384]}", "{choice: [512, 0]}"), 10, "search.space.simclr.batch_size", "0"),
    (("{loguniform: [0.01, 2.0]}", "{grid: [0.1, 1.0]}"), 9, "search.space.simclr.temperature",
     "every dimension as a grid"),
    (("simclr.batch_size", "simclr.nope"), 10, "search.space.simclr.nope", "not a config key"),
    (("mode: max", "mode: up"), 6, "search.mode", "'max' or 'min'"),
    (("name: s", "name: datasets"), 1, "name", "reserved"),
])
def test_a_bad_optuna_sweep_is_an_error_at_its_key_and_line(tmp_path, change, line, key, words):
    err = error_of(tmp_path, STUDY.replace(*change))
    assert (err.line, err.key) == (line, key) and words in err.message


def test_an_override_reaches_the_optuna_space(tmp_path):
    sweep = load_sweep(write(tmp_path, STUDY), ["search.space.simclr.batch_size={choice: [1024]}",
                                                "search.num_samples=7"])
    assert sweep.search.space["simclr.batch_size"].choice == [1024] and sweep.search.num_samples == 7


def test_grid_values_that_are_lists_go_through_optuna_as_json_and_come_back(tmp_path):
    sweep = load_sweep(Path(__file__).parents[1] / "sweeps" / "search" / "gmm.yaml",
                       ["experiment.data.dataset=run:0123abcd/dataset"])
    spec = sweep.search
    assert spec.is_grid and spec.grid_size() == 12
    distributions = search.distributions(spec)
    assert distributions["gmm.n_components"].choices == ("[100]", "[300]", "[500]")
    assert search.decode(spec, {"gmm.n_components": "[300]", "gmm.covariance_types": '["diag"]'}) == {
        "gmm.n_components": [300], "gmm.covariance_types": ["diag"]}
    study = optuna.create_study(sampler=optuna.samplers.GridSampler(
        {k: list(d.choices) for k, d in distributions.items()}, seed=0))
    study.optimize(lambda t: [t.suggest_categorical(k, d.choices) for k, d in distributions.items()] and 0.0,
                   n_trials=12)
    seen = {tuple(search.decode(spec, t.params).values()).__repr__() for t in study.trials}
    assert len(seen) == 12  # each grid point once


def test_a_study_storage_with_a_password_is_refused_and_env_gives_it(tmp_path, monkeypatch):
    err = error_of(tmp_path, STUDY.replace("  num_samples: 3\n",
                                           "  num_samples: 3\n  storage: postgresql://me:secret@db/optuna\n"))
    assert err.key == "search.storage" and "password" in err.message and "secret" not in err.message
    sweep = load_sweep(write(tmp_path, STUDY.replace("  num_samples: 3\n", "  num_samples: 3\n  storage: env:OPTUNA_URL\n")))
    with pytest.raises(KeyError, match="OPTUNA_URL is not set"):
        sweep.search.storage_url(tmp_path)
    monkeypatch.setenv("OPTUNA_URL", "postgresql://me:secret@db/optuna")
    assert sweep.search.storage_url(tmp_path) == "postgresql://me:secret@db/optuna"
    assert load_sweep(write(tmp_path, STUDY)).search.storage_url(tmp_path) == f"sqlite:///{tmp_path / 'optuna.db'}"


@pytest.mark.parametrize(("status", "tags", "reported"), [
    ("FINISHED", {}, {"geodesic_score": 0.5, "gcpi_complete": 1.0}),  # finished while the driver was down
    ("KILLED", {"gcpi.pruned": "true"}, {"geodesic_score": 0.5}),  # pruned after Tune's last snapshot
])
def test_a_restored_trial_whose_run_ended_reports_it_and_never_runs_again(tmp_path, monkeypatch, status, tags,
                                                                           reported):
    import sys
    import types

    from gcpi.platform.config.loading import from_dict
    from gcpi.platform.execution import runner
    from gcpi.platform.ledger import tracking
    from gcpi.platform.services.workdir import Workdir

    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "s", workdir.artifact_root)
    parent = tracking.start_run(mlflow, experiment, "s", {"gcpi.kind": "sweep", "gcpi.sweep": "s"})
    earlier = tracking.start_run(mlflow, experiment, "t", {**runner.trial_identity("s", 4, parent), **tags})
    tracking.log_metrics(mlflow, earlier, {"geodesic_score": 0.5}, 100)
    tracking.terminate(mlflow, earlier, status)
    ran, reports = [], []
    monkeypatch.setattr(runner, "_run_phase", lambda config, ctx: ran.append(ctx.run_id) or {})
    tune = types.SimpleNamespace(get_context=lambda: types.SimpleNamespace(get_trial_id=lambda: "t4"),
                                 report=reports.append)
    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(tune=tune))
    monkeypatch.setitem(sys.modules, "ray.tune", tune)
    config = from_dict({"phase": "represent", "data": {"dataset": "/d"}})
    runner.run_trial({"trial": {
        "index": 4, "seed": 0, "variant": "default", "sweep": "s", "config": config.model_dump(mode="json"),
        "experiment_id": experiment, "parent_run_id": parent, "workdir": str(workdir.root),
        "tracking_uri": workdir.tracking_uri, "storage": workdir.storage}})
    assert ran == [] and reports == [reported]
    assert mlflow.get_run(earlier).info.status == status


def explore_then_goal(search: str, experiment: str = "{}") -> str:
    """A pipeline explore -> goal whose goal stage searches ``search`` over ``experiment``."""
    return textwrap.dedent("""\
        name: p
        pipeline: [explore, goal]
        stages:
          explore:
        {EXPLORE}
          goal:
            search: {search}
            experiment: {experiment}
        """).format(EXPLORE=EXPLORE, search=search, experiment=experiment)


def test_a_stage_whose_searched_value_requires_a_key_nobody_gives_is_refused_at_load(tmp_path):
    """Trajectory subgoals need an encoder: a goal stage after explore searching them on, with no encoder
    wired or given, stops before anything runs; given, it loads."""
    text = explore_then_goal("{subgoals.method: {grid: [none, trajectory]}}", "{goal: {reward: xy, goals: eval_goals}}")
    err = error_of(tmp_path, text)
    assert err.key == "stages.goal.experiment.goal.encoder" and "required key missing" in err.message
    given = load_sweep(write(tmp_path, text), ["stages.goal.experiment.goal.encoder=run:given/encoder"])
    assert [t.stage for t in expand_pipeline(given)] == ["explore", "goal", "goal"]


def test_a_searched_value_that_makes_a_default_requirement_moot_loads(tmp_path):
    """The goal phase's default reward needs an encoder; a stage that searches only rewards without one does
    not: its trials are what counts, not the base experiment."""
    pipeline = load_sweep(write(tmp_path, explore_then_goal("{goal.reward: {grid: [state, xy]}}")))
    assert [t.stage for t in expand_pipeline(pipeline)] == ["explore", "goal", "goal"]


PIPELINE_WITH_INPUT = """name: p
pipeline: [explore, represent]
seeds: [0]
stages:
  represent:
    experiment: {phase: represent}
    inputs: {data.dataset: explore}
"""


def test_a_dotted_input_or_search_key_of_a_stage_is_one_key_for_set_and_errors_name_what_the_user_wrote(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(PIPELINE_WITH_INPUT)
    pipeline = load_sweep(path, ["stages.represent.inputs.data.dataset={run: abc}"])
    assert pipeline.wiring[1] == {"data.dataset": RunInput(run="abc")}
    text = "stages.represent.inputs.data.datasett=explore"
    with pytest.raises(ConfigError) as err:
        load_sweep(path, [text])
    assert str(err.value) == (f"--set: {text}: not an input of phase 'represent' "
                              "(its inputs: data.dataset, represent.gmm_model)")
    searched = load_sweep(path, ["stages.represent.search.temporal_distance.n_states={grid: [100, 200]}"])
    assert [t.config.temporal_distance.n_states for t in expand_pipeline(searched) if t.stage == "represent"] == [
        100, 200]
    text = "stages.represent.search.data.dataset={grid: [a, b]}"
    with pytest.raises(ConfigError) as err:
        load_sweep(path, [text])
    assert str(err.value) == f"--set: {text}: 'a' is neither run:<run id>/<artifact> nor an existing path"
