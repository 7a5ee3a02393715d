"""ROS 2 nav_msgs/msg/Odometry (ros2msg/cdr), in a bag written by rosbags, read as Odometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags import rosbag2
from rosbags.typesys import Stores, get_typestore

from rfgraph.io import open_log
from rfgraph.model import Odometry

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types


def odometry_msg(stamp_s: float, child: str, x: float, yaw: float):
    sec = int(stamp_s)
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp_s - sec) * 1e9)),
        frame_id="odom",
    )
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=2.0, z=3.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.eye(6).ravel()),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36),
        ),
    )


def write_bag(root: Path) -> Path:
    """Two drones' odometry (one names itself only through its topic) and a String topic."""
    bag = root / "bag"
    odom = "nav_msgs/msg/Odometry"
    with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        by_topic = w.add_connection("/uav1/odom", odom, typestore=STORE)
        by_child = w.add_connection("/odom_b", odom, typestore=STORE)
        chatter = w.add_connection("/chatter", "std_msgs/msg/String", typestore=STORE)
        for i in range(10):
            t = 100.0 + 0.25 * i
            log_ns = round(t * 1e9)
            msg = odometry_msg(t, "", float(i), 0.1 * i)
            w.write(by_topic, log_ns, STORE.serialize_cdr(msg, odom))
            msg = odometry_msg(t, "uav2", -float(i), 0.0)
            w.write(by_child, log_ns, STORE.serialize_cdr(msg, odom))
            text = T["std_msgs/msg/String"](data=f"hello {i}")
            w.write(chatter, log_ns, STORE.serialize_cdr(text, "std_msgs/msg/String"))
    [path] = bag.glob("*.mcap")
    return path


def test_ros2_odometry_is_read_as_odometry(tmp_path):
    log = open_log(write_bag(tmp_path))
    summary = log.summary()
    assert log.warnings == []
    assert summary.counts == {"nav_msgs/msg/Odometry": 20, "std_msgs/msg/String": 10}
    assert summary.drones == ["uav1", "uav2"]
    assert (summary.start, summary.end) == (100.0, 102.25)
    uav1 = [r for r in log.records() if r.drone == "uav1"]
    assert len(uav1) == 10
    r = uav1[3]
    assert isinstance(r, Odometry)
    assert r.stamp == pytest.approx(100.75, abs=1e-9)
    assert r.odom_p_body_m == (3.0, 2.0, 3.0)
    assert r.odom_q_body_xyzw == pytest.approx((0.0, 0.0, math.sin(0.15), math.cos(0.15)))
    # pose.covariance is absolute, not incremental: the configured sigmas apply
    assert r.sigma_position_m is None and r.sigma_rotation_rad is None
    assert [r.odom_p_body_m[0] for r in log.records() if r.drone == "uav2"] == [
        -float(i) for i in range(10)
    ]


def test_a_bad_ros2_pose_is_skipped_with_a_warning(tmp_path):
    bag = tmp_path / "bag"
    odom = "nav_msgs/msg/Odometry"
    with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        c = w.add_connection("/uav1/odom", odom, typestore=STORE)
        w.write(c, 10**9, STORE.serialize_cdr(odometry_msg(1.0, "", 0.0, 0.0), odom))
        bad = odometry_msg(2.0, "", math.nan, 0.0)
        w.write(c, 2 * 10**9, STORE.serialize_cdr(bad, odom))
        w.write(c, 3 * 10**9, b"\x00\x01\x00\x00\x01")  # not a valid Odometry CDR blob
    [path] = bag.glob("*.mcap")
    log = open_log(path)
    assert len(log) == 1
    assert log.warnings[0] == (
        "skipped nav_msgs/msg/Odometry on /uav1/odom at 2.000 s: position[0] is NaN"
    )
    assert log.warnings[1].startswith(
        "skipped nav_msgs/msg/Odometry on /uav1/odom at 3.000 s: not valid CDR ("
    )
