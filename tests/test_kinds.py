"""The sweep kinds and the trial payload: each kind's trials, payloads and parent tags from its sweep file, and
the kind read back from those tags alone (what ``gcpi resume`` and the end of a sweep have); the payload's
wire form, which Tune keeps in its experiment state. No Ray runs here."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pytest

from gcpi.platform import tags as tagname
from gcpi.platform.config.loading import load_sweep
from gcpi.platform.execution import kinds
from gcpi.platform.records import SweepSite, TrialPayload

GRID = """\
name: g
seeds: [0, 1]
search:
  represent.method: {grid: [simclr, temporal_distance]}
experiment:
  phase: represent
  data: {dataset: "run:0123abcd/dataset"}
"""
STUDY = """\
name: s
seeds: [3]
search:
  algorithm: optuna
  metric: geodesic_score
  mode: max
  num_samples: 4
  pruner: {algorithm: asha}
  space:
    simclr.temperature: {loguniform: [0.01, 2.0]}
experiment:
  phase: represent
  data: {dataset: "run:0123abcd/dataset"}
  represent: {method: simclr}
"""
PIPELINE = """\
name: p
seeds: [0, 1]
pipeline: [explore, represent]
stages:
  explore:
    experiment: {train: {total_steps: 500, learning_starts: 100}}
"""
SITE = SweepSite(sweep="g", experiment_id="7", parent_run_id="parent", workdir="/w", tracking_uri="sqlite:///m.db",
                 storage="/w/tune")


def kind_of(tmp_path: Path, text: str) -> kinds.GridSweep:
    path = tmp_path / "sweep.yaml"
    path.write_text(textwrap.dedent(text))
    return kinds.kind_of(load_sweep(path))


def test_a_grid_is_its_explicit_trials_each_payload_naming_its_site_and_resources(tmp_path):
    kind = kind_of(tmp_path, GRID)
    assert type(kind) is kinds.GridSweep and kind.trial_count == 4 and kind.phases == ["represent"]
    payloads = kind.payloads(SITE)
    assert [(p.index, p.seed) for p in payloads] == [(0, 0), (1, 1), (2, 0), (3, 1)]
    assert payloads[2].variant == "represent.method=temporal_distance"
    assert payloads[2].config["represent"]["method"] == "temporal_distance"
    assert all(p.site == SITE and p.resources == {"cpu": 1.0, "gpu": 0.0} and p.stage is None for p in payloads)
    assert kind.parent_tags() == {} and kinds.kind_of_parent({tagname.KIND: "sweep"}) is kinds.GridSweep
    assert kind.searched() == {"represent.method": {"grid": ["simclr", "temporal_distance"]}}


def test_a_study_asks_optuna_for_its_trials_and_its_parent_tags_bring_its_kind_and_pruning_back(tmp_path):
    kind = kind_of(tmp_path, STUDY)
    assert type(kind) is kinds.StudySweep and kind.trials == [] and kind.trial_count == 4
    tags = {tagname.KIND: "sweep", **kind.parent_tags()}
    assert tags[tagname.SEARCH] == "optuna"
    assert kinds.kind_of_parent(tags) is kinds.StudySweep and kinds.StudySweep.pruning(tags)
    unpruned = {**tags, tagname.SEARCH_SPEC: tags[tagname.SEARCH_SPEC].replace('"asha"', '"none"')}
    assert not kinds.StudySweep.pruning(unpruned)


def test_a_study_storage_whose_variable_is_unset_is_refused_before_anything_starts(tmp_path, monkeypatch):
    monkeypatch.delenv("GCPI_TEST_STUDY_DB", raising=False)
    kind = kind_of(tmp_path, STUDY.replace("  pruner:", "  storage: env:GCPI_TEST_STUDY_DB\n  pruner:"))
    workdir = type("W", (), {"root": tmp_path})()
    with pytest.raises(kinds.SweepError, match="GCPI_TEST_STUDY_DB"):
        kind.check(None, workdir)
    tags = kind.parent_tags()
    with pytest.raises(kinds.SweepError, match="GCPI_TEST_STUDY_DB"):
        kinds.kind_of_parent(tags).check_restore(tags, workdir)


def test_a_pipeline_is_its_stage_trials_each_payload_naming_its_stage_chain_and_upstream(tmp_path):
    kind = kind_of(tmp_path, PIPELINE)
    assert type(kind) is kinds.PipelineSweep and kind.phases == ["explore", "represent"]
    payloads = kind.payloads(SITE)
    assert [(p.index, p.stage, p.chain, p.parent) for p in payloads] == [
        (0, "explore", "s0", None), (1, "explore", "s1", None), (2, "represent", "s0", 0), (3, "represent", "s1", 1)]
    assert payloads[3].upstream_trials() == [1] and payloads[0].upstream_trials() == []
    assert payloads[3].tags == {tagname.STAGE: "represent", tagname.CHAIN: "s1"}
    tags = kind.parent_tags()
    assert kinds.kind_of_parent(tags) is kinds.PipelineSweep and not kinds.PipelineSweep.pruning(tags)


def test_a_payload_travels_as_a_flat_dict_and_comes_back_equal(tmp_path):
    for payload in kind_of(tmp_path, PIPELINE).payloads(SITE):
        wire = payload.to_wire()
        assert wire["sweep"] == "g" and wire["index"] == payload.index and "site" not in wire
        assert TrialPayload.from_wire(wire) == payload
    bare = TrialPayload(site=SITE, index=0, seed=0, variant="default", config={})
    assert set(bare.to_wire()) == {*dataclasses.asdict(SITE), "index", "seed", "variant", "config"}
    with pytest.raises(ValueError, match="unknown keys"):
        TrialPayload.from_wire({**bare.to_wire(), "surprise": 1})
