"""Run names in the MLflow UI: phase, the variant that matters, seed (``gcpi.platform.services.naming``).

The naming function on configs built from dicts; the names a real in-process run and a trial (with
Ray's trial context and the phase stubbed out) give their MLflow runs.
"""

from __future__ import annotations

import dataclasses
import sys
import types

import pytest
import yaml

from gcpi.phases import PHASES, Phase
from gcpi.platform.config.loading import expand_trials, from_dict, load_sweep, variant_label
from gcpi.platform.execution import runner
from gcpi.platform.ledger import tracking
from gcpi.platform.services import naming
from gcpi.platform.services.workdir import Workdir


def config(phase: str, **sections):
    data = {"phase": phase, **sections}
    if phase == "represent":
        data.setdefault("data", {"dataset": "run:0123456789abcdef0123456789abcdef/dataset"})
    return from_dict(data, file="test")


def test_the_default_name_stands_for_not_given():
    assert naming.DEFAULT_NAME == "run" == config("baseline").name


@pytest.mark.parametrize("phase, sections, name", [
    ("explore", {"seed": 1}, "explore-rnd-s1"),
    ("explore", {"explore": {"method": "noveld_e3b"}}, "explore-noveld_e3b-s0"),
    ("represent", {"represent": {"method": "temporal_distance", "negatives": "gmm"}},
     "represent-temporal_distance-gmm-s0"),
    ("represent", {"represent": {"method": "simclr"}, "seed": 2}, "represent-simclr-s2"),  # negatives none: left out
    ("baseline", {}, "baseline-xy-eval_goal-s0"),
    ("baseline", {"baseline": {"reward": "random", "goals": "states"}, "seed": 4}, "baseline-random-states-s4"),
])
def test_a_run_is_named_by_phase_label_and_seed(phase, sections, name):
    assert naming.run_name(config(phase, **sections)) == name


def test_a_name_the_experiment_gives_is_kept_and_a_trial_is_always_named():
    named = config("explore", name="my-rnd-run", seed=5)
    assert naming.run_name(named) == "my-rnd-run"
    # a trial's config name is its sweep's (``<sweep>-<index>``): with a variant the name is made
    assert naming.run_name(named, {}) == naming.run_name(named, "default") == "explore-rnd-s5"


def test_a_trial_shows_its_searched_values_that_the_label_does_not():
    cfg = config("represent", represent={"method": "simclr"})
    assert naming.run_name(cfg, {"represent.method": "simclr"}) == "represent-simclr-s0"
    assert (naming.run_name(cfg, {"simclr": {"temperature": 0.5}, "tqc.learning_rate": 0.000312345})
            == "represent-simclr-s0 (simclr.temperature=0.5, tqc.learning_rate=0.0003123)")
    assert naming.run_name(cfg, {"simclr": {}}) == "represent-simclr-s0"  # the ablation's default point
    # the sweep's label of a variant (what a trial receives) reads the same
    variant = {"represent.method": "simclr", "gmm.n_components": [100, 300], "gmm.covariance_types": ["full"],
               "train.flag": True, "simclr": {"temperature": 0.01}}
    assert (naming.run_name(cfg, variant_label(variant)) == naming.run_name(cfg, variant)
            == "represent-simclr-s0 (gmm.n_components=[100,300], gmm.covariance_types=[full], train.flag=true, "
               "simclr.temperature=0.01)")
    assert naming.run_name(cfg, "x.y=not a literal, z=[1") == "represent-simclr-s0 (x.y=not a literal, z=[1)"
    long = naming.run_name(cfg, {f"k{i}": "v" * 20 for i in range(20)})
    assert len(long) == naming.MAX_LENGTH and long.endswith("...")


def test_every_trial_of_a_thesis_like_sweep_has_its_own_readable_name(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({
        "name": "neg", "seeds": [0, 1],
        "search": {"represent.negatives": {"grid": ["none", "cheated", "gmm"]},
                   "represent.n_negatives": {"grid": [10, 50]}},
        "experiment": {"phase": "represent", "represent": {"method": "temporal_distance"},
                       "data": {"dataset": "run:0123456789abcdef0123456789abcdef/dataset"}},
    }, sort_keys=False))  # search dimensions cross in file order
    trials = expand_trials(load_sweep(path))
    names = [naming.run_name(t.config, variant_label(t.variant)) for t in trials]
    assert names[:4] == ["represent-temporal_distance-s0 (represent.n_negatives=10)",
                         "represent-temporal_distance-s1 (represent.n_negatives=10)",
                         "represent-temporal_distance-s0 (represent.n_negatives=50)",
                         "represent-temporal_distance-s1 (represent.n_negatives=50)"]
    assert names[4] == "represent-temporal_distance-cheated-s0 (represent.n_negatives=10)"
    assert len(set(names)) == len(trials) == 12
    assert trials[0].config.name == "neg-000"  # the trial's own config name (titles, manifests) is unchanged


def test_a_phase_label_must_name_a_section_field():
    record = PHASES["baseline"]
    assert record.label == ("baseline.reward", "baseline.goals")
    for bad in ("baseline.nope", "nope.reward", "baseline"):
        with pytest.raises(ValueError, match="label key"):
            dataclasses.replace(record, label=(bad,))
    assert all(isinstance(p, Phase) and p.label for p in PHASES.values())


def test_gcpi_run_names_its_mlflow_run(tmp_path):
    cfg = from_dict({"phase": "explore", "seed": 3,
                     "env": {"agent": "point", "maze": "umaze", "max_episode_steps": 50},
                     "train": {"total_steps": 100, "learning_starts": 10, "report_every": 50,
                               "checkpoint_every": 100, "buffer_size": 200},
                     "explore": {"method": "random", "plot_every": 100}}, file="test")
    workdir = Workdir.resolve(tmp_path / "w")
    run_id, _ = runner.run_local(cfg, workdir, show_progress=False)
    run = tracking.client(workdir.tracking_uri).get_run(run_id)
    assert run.info.run_name == "explore-random-s3" and run.info.status == "FINISHED"


def test_a_trial_names_its_mlflow_run_with_its_variant(tmp_path, monkeypatch):
    workdir = Workdir.resolve(tmp_path / "w")
    workdir.create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, "tsweep", workdir.artifact_root)
    parent = tracking.start_run(mlflow, experiment, "tsweep", {"gcpi.kind": "sweep", "gcpi.sweep": "tsweep"})
    cfg = config("represent", name="tsweep-003", seed=1, represent={"method": "simclr"})
    seen = []
    monkeypatch.setattr(runner, "_run_phase", lambda config, ctx: seen.append(ctx.name) or {})
    tune = types.SimpleNamespace(get_context=lambda: types.SimpleNamespace(get_trial_id=lambda: "t3"))
    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(tune=tune))
    monkeypatch.setitem(sys.modules, "ray.tune", tune)
    runner.run_trial({"trial": {
        "index": 3, "seed": 1, "variant": "represent.method=simclr, simclr={'temperature': 0.5}", "sweep": "tsweep",
        "config": cfg.model_dump(mode="json"), "experiment_id": experiment, "parent_run_id": parent,
        "workdir": str(workdir.root), "tracking_uri": workdir.tracking_uri, "storage": workdir.storage}})
    (run,) = [r for r in mlflow.search_runs([experiment]) if r.info.run_id != parent]
    assert run.info.run_name == "represent-simclr-s1 (simclr.temperature=0.5)"
    assert run.data.tags["gcpi.trial_id"] == "t3" and seen == ["tsweep-003"]  # the context keeps its name
