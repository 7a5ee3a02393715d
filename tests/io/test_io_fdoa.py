"""Log format v1.2: Fdoa records, Odometry velocity, ROS 2 twist and the spec's ROS 2 ids."""

from __future__ import annotations

import numpy as np
import pytest
from io_samples import Q_UNIT, ThirdPartyLog, log_bytes
from rosbags import rosbag2
from test_io_ros2 import STORE, T, odometry_msg

from rfgraph.errors import RecordError
from rfgraph.io import open_log
from rfgraph.model import Altitude, Fdoa, Odometry

FDOA = {
    "stamp": 0.5,
    "emitter": "e1",
    "receiver_a": "d1",
    "receiver_b": "d2",
    "fdoa": -3.25,
    "sigma": 0.1,
    "carrier": 433e6,
}


def _odometry_json(stamp: float, drone: str) -> dict:
    return {"stamp": stamp, "drone": drone, "position": [stamp, 0, 0], "orientation": [0, 0, 0, 1]}


def _log(tmp_path, fdoas, odometry_extra=None):
    path = tmp_path / "fdoa.mcap"
    log = ThirdPartyLog(path)
    for t in (0.0, 1.0):
        for d in ("d1", "d2"):
            msg = {**_odometry_json(t, d), **(odometry_extra or {})}
            log.add("rfgraph.Odometry", f"/{d}/odom", msg, t)
    for f in fdoas:
        log.add("rfgraph.Fdoa", "/fdoa", f, 0.5)
    log.finish()
    return open_log(path)


def test_fdoa_and_velocity_round_trip_through_writer_and_reader(tmp_path):
    records = [
        Odometry(0.0, "d1", (0.0, 0.0, 0.0), Q_UNIT, body_v_m_s=(1.0, -2.0, 0.5)),
        Odometry(0.0, "d2", (1.0, 0.0, 0.0), Q_UNIT, None, None, (0.0, 3.0, 0.0), 0.05),
        Fdoa(0.5, "e1", "d1", "d2", -3.25, 0.1, 433e6),
        Odometry(1.0, "d1", (1.0, 0.0, 0.0), Q_UNIT, body_v_m_s=(1.0, -2.0, 0.5)),
        Odometry(1.0, "d2", (1.0, 3.0, 0.0), Q_UNIT, None, None, (0.0, 3.0, 0.0), (0.1, 0.1, 0.2)),
    ]
    path = tmp_path / "rt.mcap"
    path.write_bytes(log_bytes(records))
    log = open_log(path)
    assert log.warnings == []
    assert list(log.records()) == records
    assert log.summary().counts["rfgraph.Fdoa"] == 1
    assert log.summary().emitters == ["e1"]
    assert records[1].sigma_velocity_m_s == (0.05, 0.05, 0.05)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"carrier": 0.0}, "carrier must be bigger than 0"),
        ({"carrier": -433e6}, "carrier must be bigger than 0"),
        ({"sigma": -0.1}, "sigma must be bigger than 0"),
        ({"sigma": 0.0}, "sigma must be bigger than 0"),
        ({"fdoa": 1e9}, "fdoa is beyond"),
        ({"carrier": 1e13}, "carrier is above"),
        ({"receiver_b": "d1"}, "receiver_a and receiver_b are the same drone"),
    ],
)
def test_a_bad_fdoa_is_skipped_with_a_counted_warning(tmp_path, change, reason):
    log = _log(tmp_path, [FDOA, {**FDOA, **change}])
    assert len(list(log.records(Fdoa))) == 1
    [(key, n)] = log.summary().warnings.items()
    assert n == 1 and key.startswith("skipped rfgraph.Fdoa: " + reason.split(" (")[0])


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_building_an_fdoa_with_a_bad_carrier_or_sigma_is_a_clear_error(value):
    with pytest.raises(RecordError, match="carrier") as caught:
        Fdoa(0.0, "e1", "d1", "d2", 0.0, 0.1, value)
    assert "\n" not in str(caught.value)
    with pytest.raises(RecordError, match="sigma"):
        Fdoa(0.0, "e1", "d1", "d2", 0.0, value, 433e6)


@pytest.mark.parametrize(
    ("extra", "reason"),
    [
        ({"velocity": [1e5, 0, 0]}, "velocity[0] is beyond ±10000 m/s"),
        ({"velocity": [0, "x", 0]}, "velocity"),
        ({"velocity": [0, 0, 0], "sigma_velocity": -0.05}, "sigma_velocity"),
    ],
)
def test_a_bad_velocity_skips_its_odometry_message(tmp_path, extra, reason):
    log = _log(tmp_path, [], odometry_extra=extra)
    assert list(log.records(Odometry)) == []
    assert any(reason in line for line in log.warnings), log.warnings


def _twist_msg(stamp, child, velocity, variance):
    msg = odometry_msg(stamp, child, stamp, 0.0)
    linear = T["geometry_msgs/msg/Vector3"](x=velocity[0], y=velocity[1], z=velocity[2])
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    cov = np.zeros(36)
    cov[[0, 7, 14]] = variance
    msg.twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=linear, angular=zero), covariance=cov
    )
    return msg


def _bag(tmp_path, topics_children, named, variance=0.0025):
    bag = tmp_path / "bag"
    odom = "nav_msgs/msg/Odometry"
    with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        conns = [(w.add_connection(t, odom, typestore=STORE), c) for t, c in topics_children]
        for i in range(4):
            t = 10.0 + 0.5 * i
            for conn, child in conns:
                msg = _twist_msg(t, child, (1.0, -0.5, 0.25), variance)
                w.write(conn, round(t * 1e9), STORE.serialize_cdr(msg, odom))
    log = ThirdPartyLog(bag / "rfgraph.mcap")
    for i in range(4):
        t = 10.0 + 0.5 * i
        for d in named:
            alt = {"stamp": t, "drone": d, "altitude": 5, "sigma": 1}
            log.add("rfgraph.Altitude", "/alt", alt, t)
    log.finish()
    return bag


def test_ros2_twist_linear_is_the_body_velocity_with_its_covariance(tmp_path):
    log = open_log(_bag(tmp_path, [("/d0/odom", "")], ["d0"]))
    odo = list(log.records(Odometry))
    assert len(odo) == 4
    assert odo[0].body_v_m_s == (1.0, -0.5, 0.25)
    assert odo[0].sigma_velocity_m_s == pytest.approx((0.05, 0.05, 0.05))


def test_ros2_twist_without_covariance_leaves_the_sigma_to_the_configuration(tmp_path):
    log = open_log(_bag(tmp_path, [("/d0/odom", "")], ["d0"], variance=0.0))
    [first, *_] = log.records(Odometry)
    assert first.body_v_m_s == (1.0, -0.5, 0.25) and first.sigma_velocity_m_s is None


TOPICS = [("/d0/odom", "uav0"), ("/d1/odom", "uav1"), ("/d2/odom", "uav2")]


def test_ros2_drone_ids_follow_the_spec_when_the_measurements_name_them(tmp_path):
    """child_frame_id is the drone id (log-format-v1.md), even on a namespaced topic."""
    log = open_log(_bag(tmp_path, TOPICS, ["uav0", "uav1", "uav2"]))
    assert log.warnings == []
    assert log.summary().drones == ["uav0", "uav1", "uav2"]
    assert len(list(log.records(Altitude))) == 12


def test_ros2_drone_ids_fall_back_to_the_namespace_when_the_measurements_name_those(tmp_path):
    log = open_log(_bag(tmp_path, TOPICS, ["d0", "d1", "d2"]))
    assert log.warnings == []
    assert log.summary().drones == ["d0", "d1", "d2"]
    assert len(list(log.records(Altitude))) == 12


def test_ros2_spec_ids_with_an_empty_child_frame_take_the_first_topic_segment(tmp_path):
    log = open_log(_bag(tmp_path, [("/uav7/mavros/odom", ""), ("/d1/odom", "d1")], ["uav7", "d1"]))
    assert log.summary().drones == ["d1", "uav7"]


def test_inspect_counts_fdoa(tmp_path, capsys):
    from rfgraph.cli import main

    _log(tmp_path, [FDOA, FDOA | {"stamp": 0.6}])
    assert main(["inspect", str(tmp_path / "fdoa.mcap"), "--json"]) == 0
    out = capsys.readouterr().out
    assert '"rfgraph.Fdoa": 2' in out
