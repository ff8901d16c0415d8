"""A sweep that searches a key its phase does not read in that configuration is refused at the key (issue 25,
section 3): its trials would differ in nothing but their names (``Phase.ignores``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from gcpi.platform.config import ConfigError, expand_trials, load_sweep


def sweep_file(tmp_path: Path, represent: dict, search: dict, optuna: bool = False) -> Path:
    (tmp_path / "ds").mkdir(exist_ok=True)
    (tmp_path / "ds" / "manifest.json").write_text("{}")
    experiment = {"phase": "represent", "data": {"dataset": str(tmp_path / "ds")}, "represent": represent}
    data = {"name": "s", "seeds": [0], "experiment": experiment}
    data["search"] = ({"algorithm": "optuna", "metric": "geodesic_gain", "mode": "max", "num_samples": 2,
                       "space": search} if optuna else search)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_searching_the_gmm_model_without_gmm_negatives_is_an_error_at_its_search_key(tmp_path):
    path = sweep_file(tmp_path, {"negatives": "random"}, {"represent.gmm_model": {"grid": ["", str(tmp_path)]}})
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert (err.value.key, err.value.message) == (
        "search.represent.gmm_model",
        "the phase does not read it in this sweep: read by gmm negatives only, not represent.negatives random")


def test_searching_another_learners_section_is_an_error_in_a_grid_and_in_a_study(tmp_path):
    search = {"simclr.temperature": {"grid": [0.1, 0.5]}}
    for optuna in (False, True):
        with pytest.raises(ConfigError) as err:
            load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, search, optuna))
        assert err.value.key == ("search.space." if optuna else "search.") + "simclr.temperature"
        assert "read by represent.method simclr only, not temporal_distance" in err.value.message


def test_a_key_read_by_some_of_the_searched_settings_is_searched(tmp_path):
    search = {"represent.negatives": {"grid": ["random", "uniform"]}, "represent.negatives_widen": {"grid": [0.1, 0.2]}}
    sweep = load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, search))
    assert len(expand_trials(sweep)) == 4
    study = {"represent.negatives": {"choice": ["random", "uniform"]}, "represent.negatives_widen": {"uniform": [0, 1]}}
    assert load_sweep(sweep_file(tmp_path, {"method": "temporal_distance"}, study, optuna=True)).search.num_samples == 2
    read = load_sweep(sweep_file(tmp_path, {"method": "simclr"}, {"simclr.temperature": {"grid": [0.1, 0.5]}}))
    assert [t.config.simclr.temperature for t in expand_trials(read)] == [0.1, 0.5]
