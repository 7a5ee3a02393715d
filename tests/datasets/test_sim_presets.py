"""Every preset builds, simulates and writes a valid log that open_log reads back unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from rfgraph.datasets import (
    preset,
    preset_names,
    simulate,
    write_flight,
    write_scenario_log,
)
from rfgraph.errors import ConfigError
from rfgraph.io import open_log
from rfgraph.model import Altitude, EmitterPrior, Odometry, Range, Tdoa, Truth


def _short(name: str, **changes):
    return preset(name, duration_s=20.0, **changes)


@pytest.mark.parametrize("name", preset_names())
def test_preset_round_trips_through_a_log(tmp_path, name):
    flight = simulate(_short(name))
    path = write_flight(flight, tmp_path / "sub" / f"{name}.mcap")
    log = open_log(path, strict=True)
    summary = log.summary().to_dict()
    assert summary["drones"] == sorted(flight.drone_ids)
    named = {r.emitter for r in flight.records if getattr(r, "emitter", None)}
    assert summary["emitters"] == sorted(named)
    assert set(named) == set(flight.emitter_ids)
    assert summary["counts"] == flight.counts()
    assert summary["warnings"] == {}
    assert list(log.records()) == list(flight.records)  # bit for bit, in the same order


def test_same_scenario_writes_the_same_bytes(tmp_path):
    sc = _short("default", outlier_fraction=0.05, seed=4)
    a = write_scenario_log(sc, tmp_path / "a.mcap").read_bytes()
    b = write_scenario_log(sc, tmp_path / "b.mcap").read_bytes()
    assert a == b


def test_preset_overrides_for_the_cli():
    sc = preset(
        "default",
        seed=7,
        duration_s=33.0,
        drones=5,
        emitters=2,
        tdoa_sigma_s=12e-9,
        outlier_fraction=0.04,
    )
    assert (sc.seed, sc.duration_s, len(sc.drones), sc.emitters.count) == (7, 33.0, 5, 2)
    assert (sc.noise.tdoa_sigma_s, sc.outlier_fraction) == (12e-9, 0.04)
    f = simulate(sc)
    assert {r.sigma_s for r in f.records if isinstance(r, Tdoa)} == {12e-9}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(name="nope"), "unknown preset"),
        (dict(name="default", drones=0), "drones"),
        (dict(name="default", emitters=-1), "emitters"),
        (dict(name="default", flux=3), "unknown scenario field"),
        (dict(name="static", outlier_fraction=2.0), "outlier_fraction"),
    ],
)
def test_bad_preset_arguments(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        preset(**kwargs)


def test_range_only_planar_is_planar_with_z_only_beacon_priors():
    f = simulate(_short("range_only_planar"))
    counts = f.counts()
    assert "rfgraph.Tdoa" not in counts and counts["rfgraph.EmitterPrior"] == 4
    z = np.array([r.base_p_m[2] for r in f.records if isinstance(r, Truth)])
    np.testing.assert_allclose(z, 0.0, atol=1e-12)
    alt = np.array([r.altitude_m for r in f.records if isinstance(r, Altitude)])
    assert np.all(np.abs(alt) < 5 * 0.01)
    for r in f.records:
        if isinstance(r, EmitterPrior):
            assert r.sigma_m[:2] == (None, None) and r.sigma_m[2] is not None
    ranges = [r for r in f.records if isinstance(r, Range)]
    assert ranges and all(r.emitter is not None for r in ranges)
    odo = [r for r in f.records if isinstance(r, Odometry)]
    assert odo[-1].odom_p_body_m != odo[0].odom_p_body_m  # the robot drives


def test_drone_base_station_ranges_a_known_station():
    f = simulate(_short("drone_base_station"))
    assert f.drone_ids == ("d0",) and f.emitter_ids == ("base0",)
    assert {r.SCHEMA for r in f.records} >= {"rfgraph.Range", "rfgraph.EmitterPrior"}
    assert "rfgraph.Tdoa" not in f.counts()
    prior = next(r for r in f.records if isinstance(r, EmitterPrior))
    assert None not in prior.sigma_m


def test_team_ranging_and_static():
    team = simulate(_short("team_ranging"))
    ranges = [r for r in team.records if isinstance(r, Range)]
    assert any(r.peer for r in ranges) and any(r.emitter for r in ranges)
    assert "rfgraph.Tdoa" not in team.counts()
    static = simulate(_short("static"))
    for d in static.drone_ids:
        p = static.position(d, np.linspace(0.0, 20.0, 50))
        np.testing.assert_allclose(p, np.broadcast_to(p[0], p.shape))
    assert static.counts()["rfgraph.Tdoa"] > 0


def test_cli_style_aliases():
    sc = preset("default", tdoa_sigma_ns=5.0, duration=45.0)
    assert sc.noise.tdoa_sigma_s == pytest.approx(5e-9) and sc.duration_s == 45.0
    with pytest.raises(ConfigError, match="not both"):
        preset("default", duration=45.0, duration_s=40.0)
    with pytest.raises(ConfigError, match="tdoa_sigma_s"):
        preset("default", tdoa_sigma_ns=-1.0)
