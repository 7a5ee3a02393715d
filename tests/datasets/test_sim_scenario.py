"""Scenario parameters: the default follows the paper, bad values raise one-line ConfigErrors."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from rfgraph.datasets import (
    DroneSpec,
    EmitterField,
    NoiseSpec,
    Scenario,
    SensorRates,
    SensorSet,
    TrajectorySpec,
    default_scenario,
    loop_team,
    vary,
)
from rfgraph.errors import ConfigError


def test_default_scenario_is_the_papers_experiment():
    sc = default_scenario()
    assert sc == Scenario()
    assert sc.drone_ids == ("d0", "d1", "d2")
    plans = [d.trajectory for d in sc.drones]
    assert [p.cruise_altitude_m for p in plans] == [40.0, 60.0, 80.0]
    assert all(150.0 <= p.radius_m <= 270.0 and p.shape == "loop" for p in plans)
    assert all(p.speed_m_s == 10.0 for p in plans)
    assert len({d.pad_yaw_rad for d in sc.drones}) == 3  # odometry frames differ
    assert sc.rates.odometry_hz == 10.0 and sc.rates.emission_hz == 1.0
    assert sc.noise.odometry_sigma_position_m == 0.02
    assert sc.noise.odometry_sigma_rotation_rad == 0.002
    assert sc.noise.tdoa_sigma_s == 3e-9
    assert sc.emitters.count == 4 and sc.emitters.area_radius_m == 600.0
    assert sc.sensors.tdoa and sc.sensors.altitude and sc.sensors.peer_ranges
    assert sc.duration_s == 120.0


@pytest.mark.parametrize("n", [1, 2, 12])
def test_loop_team_sizes(n):
    team = loop_team(n)
    assert len(team) == n and len({d.id for d in team}) == n
    radii = [d.trajectory.radius_m for d in team]
    assert min(radii) == 150.0 and (n == 1 or max(radii) == 270.0)


BAD = [
    (lambda: TrajectorySpec(shape="spiral"), "TrajectorySpec.shape"),
    (lambda: TrajectorySpec(speed_m_s=0.0), "TrajectorySpec.speed_m_s"),
    (lambda: TrajectorySpec(radius_m=math.nan), "TrajectorySpec.radius_m"),
    (lambda: TrajectorySpec(lanes=0), "TrajectorySpec.lanes"),
    (lambda: TrajectorySpec(shape="waypoints"), "waypoints_m"),
    (lambda: TrajectorySpec(waypoints_m=((1.0, 2.0),)), "waypoints_m[0]"),
    (lambda: TrajectorySpec(centre_m="origin"), "TrajectorySpec.centre_m"),
    (lambda: DroneSpec(""), "DroneSpec.id"),
    (lambda: DroneSpec("d0", pad_m=(0.0, 0.0, math.inf)), "pad_m[2]"),
    (lambda: EmitterField(count=-1), "EmitterField.count"),
    (lambda: EmitterField(count=2.5), "EmitterField.count"),
    (lambda: EmitterField(min_radius_m=700.0), "min_radius_m"),
    (lambda: EmitterField(height_m=(5.0, 1.0)), "height_m"),
    (lambda: EmitterField(count=2, positions_m=((0.0, 0.0, 0.0),)), "positions_m"),
    (lambda: SensorRates(odometry_hz=-10.0), "SensorRates.odometry_hz"),
    (lambda: SensorRates(emission_hz=True), "SensorRates.emission_hz"),
    (lambda: NoiseSpec(tdoa_sigma_s=0.0), "NoiseSpec.tdoa_sigma_s"),
    (lambda: NoiseSpec(tdoa_noise_model="gaussian"), "NoiseSpec.tdoa_noise_model"),
    (lambda: SensorSet(emitter_priors="xy"), "SensorSet.emitter_priors"),
    (lambda: SensorSet(tdoa="yes"), "SensorSet.tdoa"),
    (lambda: Scenario(drones=()), "Scenario.drones"),
    (lambda: Scenario(drones=(DroneSpec("a"), DroneSpec("a"))), "duplicate"),
    (lambda: Scenario(drones=(DroneSpec("e0"),)), "both a drone and an emitter"),
    (lambda: Scenario(outlier_fraction=1.5), "Scenario.outlier_fraction"),
    (lambda: Scenario(duration_s=-1.0), "Scenario.duration_s"),
    (lambda: Scenario(seed=-3), "Scenario.seed"),
    (lambda: Scenario(seed=1.0), "Scenario.seed"),
    (lambda: Scenario(duration_s=1e9), "exceed the limit"),
    (lambda: Scenario(noise=None), "Scenario.noise"),
]


@pytest.mark.parametrize(("build", "where"), BAD)
def test_bad_values_raise_one_line_config_errors(build, where):
    with pytest.raises(ConfigError) as info:
        build()
    message = str(info.value)
    assert where in message and "\n" not in message


def test_replace_revalidates():
    with pytest.raises(ConfigError, match="outlier_fraction"):
        replace(default_scenario(), outlier_fraction=-0.1)


def test_vary_reaches_nested_fields():
    sc = vary(
        default_scenario(),
        drones=6,
        emitters=7,
        tdoa_sigma_s=10e-9,
        rates__odometry_hz=20.0,
        outlier_fraction=0.05,
        duration_s=600.0,
        seed=9,
    )
    assert len(sc.drones) == 6 and sc.emitters.count == 7
    assert sc.noise.tdoa_sigma_s == 10e-9 and sc.rates.odometry_hz == 20.0
    assert (sc.outlier_fraction, sc.duration_s, sc.seed) == (0.05, 600.0, 9)
    assert default_scenario().noise.tdoa_sigma_s == 3e-9  # nothing shared was mutated


@pytest.mark.parametrize(("key", "match"), [("bogus", "unknown"), ("noise__bogus", "unknown")])
def test_vary_rejects_unknown_keys(key, match):
    with pytest.raises(ConfigError, match=match):
        vary(default_scenario(), **{key: 1.0})


def test_vary_value_errors_are_config_errors():
    with pytest.raises(ConfigError, match="NoiseSpec.tdoa_sigma_s"):
        vary(default_scenario(), tdoa_sigma_s=-1.0)
