"""ROS 2 nav_msgs/msg/Odometry (ros2msg/cdr), in a bag written by rosbags, read as Odometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from io_samples import ThirdPartyLog
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags import rosbag2
from rosbags.typesys import Stores, get_typestore

from rfgraph.config import RosParams, SmootherParams, params_from_dict
from rfgraph.errors import ConfigError, LogError
from rfgraph.io import open_log
from rfgraph.io.reader import ROS2_ODOMETRY
from rfgraph.model import Altitude, Odometry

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


def write_team_bag(root: Path, topics_children, measurements=True) -> Path:
    """A rosbag2 directory: three drones' Odometry on the given (topic, child_frame_id)
    pairs, and (as the rfgraph JSON a bridge node would publish) Altitudes of d0, d1, d2."""
    bag = root / "team"
    odom = "nav_msgs/msg/Odometry"
    with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        conns = [(w.add_connection(t, odom, typestore=STORE), c) for t, c in topics_children]
        for i in range(8):
            t = 10.0 + 0.5 * i
            for k, (conn, child) in enumerate(conns):
                msg = odometry_msg(t, child, float(i + 10 * k), 0.0)
                w.write(conn, round(t * 1e9), STORE.serialize_cdr(msg, odom))
    if measurements:
        log = ThirdPartyLog(bag / "rfgraph.mcap")
        for i in range(8):
            t = 10.0 + 0.5 * i
            for d in ("d0", "d1", "d2"):
                alt = {"stamp": t, "drone": d, "altitude": 5.0, "sigma": 0.5}
                log.add("rfgraph.Altitude", "/altitude", alt, t)
        log.finish()
    return bag


def _drones(log):
    return {r.drone: r.odom_p_body_m[0] for r in log.records(Odometry, end=10.0)}


@pytest.mark.parametrize(
    "topics_children",
    [
        [("/d0/odom", "base_link"), ("/d1/odom", "base_link"), ("/d2/odom", "base_link")],
        [("/odom0", "d0/base_link"), ("/odom1", "d1/base_link"), ("/odom2", "/d2/base_link")],
        [("/d0/odom", "uav/base_link"), ("/d1/odom", ""), ("/d2/mavros/odom", "x")],
    ],
    ids=["namespace", "frame-prefix", "namespace-first"],
)
def test_the_drone_id_comes_from_the_namespace_or_the_frame_prefix(tmp_path, topics_children):
    log = open_log(write_team_bag(tmp_path, topics_children))  # the bag directory itself
    assert log.warnings == []
    assert log.summary().drones == ["d0", "d1", "d2"]
    assert _drones(log) == {"d0": 0.0, "d1": 10.0, "d2": 20.0}
    assert len(list(log.records(Altitude))) == 24


def test_a_mapping_names_what_topic_and_frame_do_not(tmp_path):
    bag = write_team_bag(
        tmp_path, [("/uav/odom", "base_link"), ("/d1/odom", "base_link"), ("/odom", "d2")]
    )
    # the mapping comes first, even over a namespace
    ros = RosParams(topic_drone={"/uav/odom": "d0", "d1/odom": "d2", "/odom": "d1"})
    log = open_log(bag, ros=ros)
    assert log.warnings == []
    assert _drones(log) == {"d0": 0.0, "d2": 10.0, "d1": 20.0}


def test_drones_all_named_base_link_are_one_clear_error(tmp_path):
    """Three drones' odometry on topics without namespace, all base_link: merging them into
    one drone and skipping every measurement would "succeed" with nothing in it."""
    bag = write_team_bag(
        tmp_path, [("/odom_a", "base_link"), ("/odom_b", "base_link"), ("/odom_c", "base_link")]
    )
    with pytest.raises(LogError) as caught:
        open_log(bag)
    message = str(caught.value)
    assert "\n" not in message
    assert "measurements name drones that have no Odometry (d0, d1, d2)" in message
    assert "while the Odometry of base_link (on /odom_a, /odom_b, /odom_c)" in message
    assert '[ros] topic_drone = { "/uav/odom" = "d0" }' in message
    with pytest.raises(
        LogError, match=r"no Odometry \(d2\), while the Odometry of base_link \(on /odom_c\)"
    ):
        open_log(bag, ros=RosParams(topic_drone={"/odom_a": "d0", "/odom_b": "d1"}))


def test_a_stray_message_naming_an_unknown_drone_is_only_skipped(tmp_path):
    """One message never ends a read, even while some odometry is named by nothing."""
    bag = write_team_bag(
        tmp_path, [("/d0/odom", ""), ("/d1/odom", ""), ("/d2/odom", ""), ("/d3/odom", "")]
    )
    log = ThirdPartyLog(bag / "stray.mcap")
    log.add("rfgraph.Altitude", "/a", {"stamp": 11.0, "drone": "d9", "altitude": 1, "sigma": 1}, 11)
    log.finish()
    log = open_log(bag)
    assert log.summary().warnings == {"skipped rfgraph.Altitude: drone has no Odometry": 1}
    assert log.summary().drones == ["d0", "d1", "d2", "d3"]


def test_a_rosbag2_directory_needs_metadata_and_mcap_files(tmp_path):
    bag = write_team_bag(tmp_path, [("/d0/odom", ""), ("/d1/odom", ""), ("/d2/odom", "")])
    for f in bag.glob("*.mcap"):
        f.unlink()
    with pytest.raises(LogError, match=r"^rosbag2 directory without \.mcap files: "):
        open_log(bag)
    (bag / "team_0.db3").write_bytes(b"SQLite format 3\0")
    with pytest.raises(LogError, match=r"its storage is sqlite3, team_0\.db3: convert it"):
        open_log(bag)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(LogError, match=r"a directory, and no rosbag2 metadata\.yaml in it"):
        open_log(bag)


PARTIAL = {
    "empty": ("", {}),
    "no-pose": (
        "std_msgs/Header header\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
        "builtin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 + "\n"
        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
        {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "odom"}},
    ),
    "no-header": ("string child_frame_id\n", {"child_frame_id": "d0/base_link"}),
}


@pytest.mark.parametrize("case", sorted(PARTIAL))
def test_a_partial_odometry_schema_is_a_counted_warning_per_message(tmp_path, case):
    """A nav_msgs/msg/Odometry schema that lacks the fields read (was an AttributeError)."""
    text, message = PARTIAL[case]
    path = tmp_path / "partial.mcap"
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        schema = writer.register_msgdef("nav_msgs/msg/Odometry", text)
        for i in range(3):
            writer.write_message("/d0/odom", schema, message, log_time=i * 10**9)
        writer.finish()
    log = open_log(path)
    assert len(log) == 0
    [(key, count)] = log.summary().warnings.items()
    field = {"empty": "header", "no-pose": "pose", "no-header": "header"}[case]
    assert (key, count) == (f"skipped nav_msgs/msg/Odometry: the schema lacks field {field}", 3)


def test_ros_params_are_checked():
    with pytest.raises(ConfigError, match="is not a topic name"):
        RosParams(topic_drone={"/": "d0"})
    with pytest.raises(ConfigError, match="must be a non-empty string"):
        RosParams(topic_drone={"/odom": 3})
    params = params_from_dict(SmootherParams, {"ros": {"topic_drone": {"/uav/odom": "d0"}}})
    assert params.ros == RosParams(topic_drone={"/uav/odom": "d0"})


def test_an_unparsable_odometry_schema_is_counted_and_prints_nothing(tmp_path, capfd):
    path = tmp_path / "bad.mcap"
    log = ThirdPartyLog(path, schema_data=b"std_msgs/Header\n")  # a type without a name
    for i in range(2):
        log.add(ROS2_ODOMETRY, "/d0/odom", b"\0\1\0\0", i, schema_encoding="ros2msg",
                message_encoding="cdr")  # fmt: skip
    log.finish()
    log = open_log(path)
    assert len(log) == 0
    [(key, count)] = log.summary().warnings.items()
    assert key.startswith("skipped nav_msgs/msg/Odometry: cannot parse the ros2msg schema")
    assert count == 2
    assert capfd.readouterr() == ("", "")
