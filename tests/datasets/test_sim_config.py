"""Scenarios survive a trip through plain dicts, JSON and TOML-like tables."""

from __future__ import annotations

import json

import pytest

from rfgraph.datasets import preset, preset_names, scenario_from_dict, scenario_to_dict
from rfgraph.errors import ConfigError


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_round_trips_through_json(name):
    sc = preset(name, seed=5, outlier_fraction=0.02)
    data = json.loads(json.dumps(scenario_to_dict(sc)))
    assert scenario_from_dict(data) == sc


def test_missing_keys_take_defaults_and_values_are_validated():
    sc = scenario_from_dict({"duration_s": 30.0, "noise": {"tdoa_sigma_s": 1e-8}})
    assert sc.duration_s == 30.0 and sc.noise.tdoa_sigma_s == 1e-8
    assert sc.drones == preset("default").drones
    with pytest.raises(ConfigError, match="NoiseSpec.tdoa_sigma_s"):
        scenario_from_dict({"noise": {"tdoa_sigma_s": -1.0}})


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"bogus": 1}, "scenario: unknown field"),
        ({"noise": {"tdoa_sigma": 1e-9}}, r"scenario\.noise: unknown field"),
        ({"noise": 3}, "must be a table"),
        ({"drones": [{"pad_m": [0, 0, 0]}]}, "missing field"),
        ({"drones": {"id": "d0"}}, "list of drone tables"),
        ({"drones": [{"id": "d0", "trajectory": {"shape": "zigzag"}}]}, "TrajectorySpec.shape"),
    ],
)
def test_bad_tables_raise_config_errors(data, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(data)
