"""Log format v1.1: the Clock and ClockOffset records, their schemas, and what the reader says.

What the reader cannot tell (a clock whose data cannot separate it from an emitter's
position, several Clock messages of one drone, a ClockOffset before its drone's Clock) is
left to the estimator.
"""

from __future__ import annotations

import json

import pytest
from io_samples import Q_UNIT, ThirdPartyLog

from rfgraph.errors import RecordError
from rfgraph.io import open_log, write_log
from rfgraph.io.codec import decode, dumps, encode
from rfgraph.io.schema import validator
from rfgraph.model import Clock, ClockOffset, Odometry, Tdoa, Truth

TCXO = {"offset_density": 6e-10, "drift_density": 1.2e-9}


def clock(drone: str = "d1", **changes: object) -> Clock:
    kwargs: dict = dict(
        stamp=0.0,
        drone=drone,
        offset_sigma_s=20e-9,
        drift_sigma=50e-9,
        offset_density_s_per_sqrt_s=6e-10,
        drift_density_per_sqrt_s=1.2e-9,
    )
    kwargs.update(changes)
    return Clock(**kwargs)


def flight(*extra, drones=("d1", "d2")) -> list:
    """Odometry of ``drones`` at 0 and 1 s, a Tdoa between the first two, and ``extra``."""
    out = [Odometry(t, d, (t, 0.0, 0.0), Q_UNIT) for t in (0.0, 1.0) for d in drones]
    return [*out, Tdoa(0.5, "e1", drones[0], drones[1], 1e-7, 1e-9), *extra]


def test_the_spec_examples_validate():
    validator("rfgraph.Clock")(
        {"stamp": 0, "drone": "d1", "offset_sigma": 2e-8, "drift_sigma": None, **TCXO}
    )
    validator("rfgraph.ClockOffset")({"stamp": 3, "drone": "d1", "offset": 1e-9, "sigma": 2e-9})
    validator("rfgraph.Truth")(
        {"stamp": 0, "drone": "d1", "position": [0, 0, 0], "clock_offset": 0}
    )


def test_round_trip_through_the_writer_and_the_reader(tmp_path):
    records = flight(
        clock("d1"),
        clock("d2", offset_sigma_s=None, drift_sigma=0.0, offset_s=1e-6, drift=-2e-8),
        ClockOffset(0.7, "d1", 3e-9, 1e-9, peer="d2"),
        ClockOffset(0.8, "d2", -1e-9, 2e-9),
        Truth(1.0, (1.0, 0.0, 0.0), drone="d1", clock_offset_s=4.5e-8),
        drones=("d1", "d2"),
    )
    write_log(tmp_path / "f.mcap", records)
    log = open_log(tmp_path / "f.mcap")
    assert sorted(map(repr, log.records())) == sorted(map(repr, records))
    counts = log.summary().counts
    assert counts["rfgraph.Clock"] == 2 and counts["rfgraph.ClockOffset"] == 2


def test_a_null_sigma_is_written_as_null_and_read_back_as_none():
    c = clock(offset_sigma_s=None)
    obj = json.loads(dumps(c))
    assert obj["offset_sigma"] is None and "offset_sigma" in obj
    assert decode("rfgraph.Clock", obj) == c
    assert decode("rfgraph.Clock", encode(clock())) == clock()


def test_offset_and_drift_default_to_zero():
    obj = {"stamp": 0, "drone": "d1", "offset_sigma": 1e-8, "drift_sigma": 1e-8, **TCXO}
    c = decode("rfgraph.Clock", obj)
    assert (c.offset_s, c.drift) == (0.0, 0.0)


def test_a_clock_for_a_drone_without_odometry_is_dropped_with_a_warning(tmp_path):
    write_log(tmp_path / "f.mcap", flight(clock("d9")))
    log = open_log(tmp_path / "f.mcap")
    assert not list(log.records(Clock))
    assert log.summary().warnings == {"skipped rfgraph.Clock: drone has no Odometry": 1}
    assert "(d9)" in log.warnings[0]


def test_a_null_sigma_prior_is_kept_with_one_warning(tmp_path):
    write_log(tmp_path / "f.mcap", flight(clock("d1", offset_sigma_s=None)))
    log = open_log(tmp_path / "f.mcap")
    assert len(list(log.records(Clock))) == 1
    assert log.summary().warnings == {"Clock with a null offset_sigma": 1}
    assert "nothing is known of its offset" in log.warnings[0]


def test_a_clock_offset_naming_an_unknown_peer_is_dropped_with_a_warning(tmp_path):
    write_log(tmp_path / "f.mcap", flight(clock("d1"), ClockOffset(0.5, "d1", 0.0, 1e-9, "dx")))
    log = open_log(tmp_path / "f.mcap")
    assert not list(log.records(ClockOffset))
    assert log.summary().warnings == {"skipped rfgraph.ClockOffset: drone has no Odometry": 1}
    assert "(dx)" in log.warnings[0]


def test_a_clock_offset_between_receivers_on_the_base_clock_is_said_to_measure_nothing(
    tmp_path,
):
    write_log(tmp_path / "f.mcap", flight(ClockOffset(0.5, "d1", 0.0, 1e-9, peer="d2")))
    log = open_log(tmp_path / "f.mcap")
    assert log.summary().warnings == {"ClockOffset between receivers on the base clock": 1}
    # against a peer that has a Clock it measures that peer's offset: no warning
    write_log(tmp_path / "g.mcap", flight(clock("d2"), ClockOffset(0.5, "d1", 0.0, 1e-9, "d2")))
    assert open_log(tmp_path / "g.mcap").summary().warnings == {}


@pytest.mark.parametrize("field", ["offset_density", "drift_density"])
def test_a_negative_density_is_a_skipped_message(tmp_path, field):
    log = ThirdPartyLog(tmp_path / "f.mcap")
    for t in (0.0, 1.0):
        msg = {"stamp": t, "drone": "d1", "position": [t, 0, 0], "orientation": list(Q_UNIT)}
        log.add("rfgraph.Odometry", "/odom", msg, t)
    bad = {"stamp": 0, "drone": "d1", "offset_sigma": 1e-8, "drift_sigma": 1e-8, **TCXO}
    bad[field] = -1e-9
    log.add("rfgraph.Clock", "/clock", bad, 0.0)
    log.finish()
    flight_log = open_log(tmp_path / "f.mcap")
    assert flight_log.summary().warnings == {
        f"skipped rfgraph.Clock: {field} must be bigger than or equal to 0": 1
    }


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"offset_density_s_per_sqrt_s": -1e-9}, "offset_density must not be negative"),
        ({"drift_sigma": -1e-9}, "drift_sigma must not be negative"),
        ({"offset_s": float("nan")}, "offset is NaN"),
    ],
)
def test_the_clock_record_refuses_bad_values(changes, reason):
    with pytest.raises(RecordError, match=reason):
        clock(**changes)


def test_the_clock_offset_record_refuses_bad_values():
    with pytest.raises(RecordError, match="peer is the drone itself"):
        ClockOffset(0.0, "d1", 0.0, 1e-9, peer="d1")
    with pytest.raises(RecordError, match="sigma must be positive"):
        ClockOffset(0.0, "d1", 0.0, 0.0)


def test_only_a_drone_truth_carries_a_clock_offset():
    with pytest.raises(RecordError, match="clock_offset is a drone's"):
        Truth(0.0, (0.0, 0.0, 0.0), emitter="e1", clock_offset_s=0.0)
