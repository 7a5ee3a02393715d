"""Fuzzing the reader: small valid logs with bytes flipped, cut, duplicated or dropped, and
messages whose fields hold whatever JSON can hold. Reading must end with records or with one
RfgraphError, never with another exception; every record kept must be one the model builds.

Derandomised so that CI runs the same examples every time; ~1 s per test."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from io_samples import ThirdPartyLog, every_kind, log_bytes, odometry_track
from rosbags import rosbag2
from rosbags.typesys import Stores, get_typestore

from rfgraph.errors import RfgraphError
from rfgraph.io import open_log
from rfgraph.io.codec import encode
from rfgraph.model import MAX_ABS_STAMP_S, RECORD_TYPES

FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

SMALL = [*every_kind(), *odometry_track(20, "d1", dt=0.05)]
LOGS = {
    "zstd": log_bytes(SMALL, chunk_size=512),
    "lz4": log_bytes(SMALL, chunk_size=1024, compression="lz4"),
    "none": log_bytes(SMALL, chunk_size=256, compression="none"),
}


def _ros_bag_bytes() -> bytes:
    """A rosbag2 MCAP file with two drones' nav_msgs/msg/Odometry (written by rosbags)."""
    import tempfile
    from pathlib import Path

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    odom = "nav_msgs/msg/Odometry"
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
            conns = [w.add_connection(f"/d{k}/odom", odom, typestore=store) for k in (1, 2)]
            for i in range(6):
                for conn in conns:
                    header = t["std_msgs/msg/Header"](
                        stamp=t["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="odom"
                    )
                    pose = t["geometry_msgs/msg/Pose"](
                        position=t["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=1.0),
                        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    )
                    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
                    msg = t[odom](
                        header=header,
                        child_frame_id="base_link",
                        pose=t["geometry_msgs/msg/PoseWithCovariance"](
                            pose=pose, covariance=np.zeros(36)
                        ),
                        twist=t["geometry_msgs/msg/TwistWithCovariance"](
                            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                            covariance=np.zeros(36),
                        ),
                    )
                    w.write(conn, i * 10**9, store.serialize_cdr(msg, odom))
        [path] = bag.glob("*.mcap")
        return path.read_bytes()


LOGS["ros2"] = _ros_bag_bytes()


def _read(tmp_path, data: bytes) -> None:
    path = tmp_path / "fuzzed.mcap"
    path.write_bytes(data)
    try:
        log = open_log(path)
    except RfgraphError as exc:
        assert "\n" not in str(exc)  # one line for the CLI
        return
    for record in log.records():
        assert isinstance(record, RECORD_TYPES)
        assert abs(record.stamp) <= MAX_ABS_STAMP_S
    json.dumps(log.summary().to_dict(), allow_nan=False)
    assert len(log.warnings) <= sum(log.summary().warnings.values())


@st.composite
def damaged(draw):
    """One of the small logs with a few byte-level edits."""
    data = bytearray(LOGS[draw(st.sampled_from(sorted(LOGS)))])
    for _ in range(draw(st.integers(1, 4))):
        n = len(data)
        if n < 2:
            break
        at = draw(st.integers(0, n - 1))
        edit = draw(st.sampled_from(["flip", "set", "cut", "duplicate", "drop", "insert"]))
        if edit == "flip":
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif edit == "set":
            data[at] = draw(st.sampled_from([0x00, 0xFF, 0x7F, 0x80, ord("{"), ord('"')]))
        elif edit == "cut":
            del data[at:]
        else:
            length = draw(st.integers(1, min(64, n - at)))
            piece = bytes(data[at : at + length])
            if edit == "duplicate":
                data[at:at] = piece
            elif edit == "drop":
                del data[at : at + length]
            else:
                data[at:at] = draw(st.binary(min_size=1, max_size=16))
    return bytes(data)


@FUZZ
@given(data=damaged())
def test_damaged_bytes_give_records_or_one_rfgraph_error(tmp_path, data):
    _read(tmp_path, data)


JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([1e308, -1e308, 5e-324, 0.0, -0.0, 1e12, 1.7e18, 2**64])
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner),
    max_leaves=8,
)


def _dumps(obj: object) -> bytes:
    """JSON as a careless logger writes it: NaN and Infinity included."""
    return json.dumps(obj, allow_nan=True).encode()


@st.composite
def odd_messages(draw):
    """The small log, written as JSON by hand, with some fields of some messages replaced,
    removed or added, and some messages duplicated or dropped."""
    records = list(SMALL)
    out = []
    for record in records:
        message = encode(record)
        action = draw(st.sampled_from(["keep"] * 6 + ["replace", "remove", "add", "twice", "drop"]))
        if action == "replace":
            key = draw(st.sampled_from(sorted(message)))
            message[key] = draw(JSON_VALUES)
        elif action == "remove":
            del message[draw(st.sampled_from(sorted(message)))]
        elif action == "add":
            message[draw(st.text(max_size=6))] = draw(JSON_VALUES)
        elif action == "drop":
            continue
        out.append((record.SCHEMA, record.stamp, message))
        if action == "twice":
            out.append((record.SCHEMA, record.stamp, message))
    return out


@FUZZ
@given(messages=odd_messages())
def test_messages_with_odd_values_give_records_or_one_rfgraph_error(tmp_path, messages):
    path = tmp_path / "odd.mcap"
    log = ThirdPartyLog(path)
    for schema, stamp, message in messages:
        t = stamp if math.isfinite(stamp) and stamp >= 0 else 0.0
        log.add(schema, "/" + schema, _dumps(message), t)
    log.finish()
    _read(tmp_path, path.read_bytes())


def test_the_fuzzed_logs_are_valid_to_start_with(tmp_path):
    """The fuzzing starts from logs that read without a warning."""
    for name, data in LOGS.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data)
        log = open_log(path)
        assert log.warnings == [], name
        assert len(log) > 10, name
