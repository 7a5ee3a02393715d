"""Spec JSON <-> typed records (:mod:`rfgraph.model`), one field table per message type.

The JSON field names are those of ``log-format-v1.md`` (``position``, ``tdoa``, ``sigma``);
the record attributes carry frames and units (``odom_p_body_m``, ``tdoa_s``, ``sigma_s``).
One table maps one to the other in both directions, so ``decode(encode(r)) == r``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from functools import cache
from typing import Any

from rfgraph.errors import RecordError
from rfgraph.io.schema import validator
from rfgraph.model import (
    SCHEMA_NAMES,
    Altitude,
    Clock,
    ClockOffset,
    EmitterPrior,
    Fdoa,
    Odometry,
    PosePrior,
    Range,
    Record,
    Tdoa,
    Truth,
)

# (JSON field, record attribute), in the order of the spec's table. Which fields are required
# is the schema's business; the optional ones are omitted from the JSON when None.
_FIELDS: dict[type, tuple[tuple[str, str], ...]] = {
    Odometry: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("position", "odom_p_body_m"),
        ("orientation", "odom_q_body_xyzw"),
        ("sigma_position", "sigma_position_m"),
        ("sigma_rotation", "sigma_rotation_rad"),
        ("velocity", "body_v_m_s"),
        ("sigma_velocity", "sigma_velocity_m_s"),
    ),
    Tdoa: (
        ("stamp", "stamp"),
        ("emitter", "emitter"),
        ("receiver_a", "receiver_a"),
        ("receiver_b", "receiver_b"),
        ("tdoa", "tdoa_s"),
        ("sigma", "sigma_s"),
    ),
    Fdoa: (
        ("stamp", "stamp"),
        ("emitter", "emitter"),
        ("receiver_a", "receiver_a"),
        ("receiver_b", "receiver_b"),
        ("fdoa", "fdoa_hz"),
        ("sigma", "sigma_hz"),
        ("carrier", "carrier_hz"),
    ),
    Range: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("emitter", "emitter"),
        ("peer", "peer"),
        ("range", "range_m"),
        ("sigma", "sigma_m"),
    ),
    Altitude: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("altitude", "altitude_m"),
        ("sigma", "sigma_m"),
    ),
    PosePrior: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("position", "base_p_body_m"),
        ("orientation", "base_q_body_xyzw"),
        ("sigma_position", "sigma_position_m"),
        ("sigma_rotation", "sigma_rotation_rad"),
    ),
    EmitterPrior: (
        ("stamp", "stamp"),
        ("emitter", "emitter"),
        ("position", "base_p_emitter_m"),
        ("sigma", "sigma_m"),
    ),
    Truth: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("emitter", "emitter"),
        ("position", "base_p_m"),
        ("orientation", "base_q_xyzw"),
        ("clock_offset", "clock_offset_s"),
    ),
    Clock: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("offset_sigma", "offset_sigma_s"),
        ("offset", "offset_s"),
        ("drift_sigma", "drift_sigma"),
        ("drift", "drift"),
        ("offset_density", "offset_density_s_per_sqrt_s"),
        ("drift_density", "drift_density_per_sqrt_s"),
    ),
    ClockOffset: (
        ("stamp", "stamp"),
        ("drone", "drone"),
        ("peer", "peer"),
        ("offset", "offset_s"),
        ("sigma", "sigma_s"),
    ),
}

# Required fields whose value may be null (written as null, not omitted, when None).
_NULLABLE: dict[type, frozenset[str]] = {Clock: frozenset({"offset_sigma_s", "drift_sigma"})}


_ID_FIELDS = frozenset({"drone", "emitter", "peer", "receiver_a", "receiver_b"})

_SHARED_SIGMAS = frozenset({"sigma_position_m", "sigma_rotation_rad", "sigma_velocity_m_s"})
"""Per-axis sigmas that are the same in (nearly) every message of a log: one tuple per
distinct value is kept, not one per message (two tuples of three floats per Odometry message
are over a third of its memory)."""

_MAX_SHARED = 4096
"""Distinct sigma triples remembered per schema; beyond, each message keeps its own."""


def decode(schema_name: str, obj: Any) -> Record:
    """Validate one JSON message (already parsed) and build its record.

    Args:
        schema_name: the MCAP schema name, e.g. ``"rfgraph.Tdoa"``.
        obj: the parsed JSON message.

    Raises:
        RecordError: unknown schema name, a schema violation, or a value the record refuses
            (NaN, bad quaternion, ...); the message is the reason.
    """
    return decoder(schema_name)(obj)


@cache
def decoder(schema_name: str) -> Callable[[Any], Record]:
    """:func:`decode` for one schema name, with its validator and field table bound.

    Raises:
        RecordError: ``schema_name`` is not a message type of log format v1.
    """
    cls = SCHEMA_NAMES.get(schema_name)
    if cls is None:
        raise RecordError(f"{schema_name!r} is not a message type of log format v1")
    validate = validator(schema_name)
    fields = _FIELDS[cls]
    ids = [attr for _, attr in fields if attr in _ID_FIELDS]
    sigmas = [attr for _, attr in fields if attr in _SHARED_SIGMAS]
    shared: dict[tuple[float, ...], tuple[float, ...]] = {}

    def build(obj: Any) -> Record:
        validate(obj)
        kwargs = {attr: obj[key] for key, attr in fields if key in obj}
        for attr in ids:  # one string object per id, not one per message
            if attr in kwargs:
                kwargs[attr] = sys.intern(kwargs[attr])
        if not sigmas:
            return cls(**kwargs)
        for attr in sigmas:
            value = kwargs.get(attr)
            # Only lists of floats (what the record keeps as they are): an equal tuple of a
            # record already built holds the same floats, so the record cannot differ.
            if type(value) is list and all(type(x) is float for x in value):
                kwargs[attr] = shared.get(key := tuple(value), key)
        record = cls(**kwargs)
        if len(shared) < _MAX_SHARED:
            for attr in sigmas:
                kept = getattr(record, attr)
                if kept is not None:
                    shared.setdefault(kept, kept)
        return record

    return build


def encode(record: Record) -> dict[str, Any]:
    """The spec JSON object of a record (tuples become lists, ``None`` optionals are omitted).

    Per-axis sigmas are written as lists of three (the record keeps no scalar form).
    """
    out: dict[str, Any] = {}
    nullable = _NULLABLE.get(type(record), frozenset())
    for key, attr in _FIELDS[type(record)]:
        value = getattr(record, attr)
        if value is not None:
            out[key] = list(value) if isinstance(value, tuple) else value
        elif attr in nullable:
            out[key] = None
    return out


def dumps(record: Record) -> bytes:
    """The compact JSON bytes of a record, as written into an MCAP message."""
    return json.dumps(encode(record), separators=(",", ":"), allow_nan=False).encode()


def ros_mapped_drone(topic: str, topic_drone: dict[str, str]) -> str | None:
    """The drone id the configured mapping gives a ROS 2 odometry topic (written with or
    without its leading slash), or None."""
    name = "/" + topic.strip("/")
    mapped = topic_drone.get(topic, topic_drone.get(name))
    return topic_drone.get(name[1:]) if mapped is None else mapped


def ros_drone_of_topic(topic: str, topic_drone: dict[str, str]) -> str | None:
    """The drone id a ROS 2 odometry topic names by itself: the configured mapping first, then
    the topic's namespace (``/d0/odom`` -> ``d0``); None when it names none (``/odom``)."""
    mapped = ros_mapped_drone(topic, topic_drone)
    if mapped is not None:
        return mapped
    segments = topic.strip("/").split("/")
    return segments[0] if len(segments) > 1 and segments[0] else None


def ros_drone_of_frame(child_frame_id: str, topic: str) -> str:
    """The drone id of a ROS 2 odometry message on a topic without namespace or mapping: the
    child frame's prefix (``d0/base_link`` -> ``d0``), else ``child_frame_id`` as is, else
    the topic's name."""
    frame = child_frame_id.strip("/")
    if "/" in frame:
        return frame.split("/", 1)[0]
    return frame or topic.strip("/")


def ros_drone_of_spec(child_frame_id: str, topic: str) -> str:
    """The drone id the log format's rule gives a ROS 2 odometry message: ``child_frame_id``
    as it is, or the topic's first path segment when it is empty (``/d0/odom`` -> ``d0``)."""
    return child_frame_id or topic.strip("/").split("/", 1)[0]


def ros_drone_ids(msg: Any, topic: str, topic_drone: dict[str, str]) -> tuple[str, str]:
    """``(spec id, fallback id)`` of a decoded ROS 2 odometry message.

    A mapped topic gives its mapping for both. Otherwise the spec id is
    :func:`ros_drone_of_spec`'s, the fallback the namespace, then the frame rules
    (:func:`ros_drone_of_topic`, :func:`ros_drone_of_frame`), which tell drones apart in logs
    whose messages all say ``base_link``; the reader keeps the ids the measurements name.

    Raises:
        RecordError: the schema has no ``child_frame_id``, or it is not a string.
    """
    mapped = ros_mapped_drone(topic, topic_drone)
    if mapped is not None:
        return mapped, mapped
    by_topic = ros_drone_of_topic(topic, topic_drone)
    child = getattr(msg, "child_frame_id", None)
    if child is None and by_topic is None:
        raise RecordError("the schema lacks field child_frame_id")
    child = "" if child is None else child
    if not isinstance(child, str):
        raise RecordError(f"child_frame_id is not a string ({child!r})")
    fallback = by_topic if by_topic is not None else ros_drone_of_frame(child, topic)
    return ros_drone_of_spec(child, topic), fallback


def _ros_velocity(msg: Any) -> tuple[tuple[float, float, float] | None, list[float] | None]:
    """``twist.twist.linear`` (child = body frame, m/s) and its sigmas from the twist
    covariance's diagonal (None unless all three are positive and finite: ROS writes zeros
    for "unknown"). A schema without a twist gives no velocity."""
    try:
        v = msg.twist.twist.linear
        velocity = (v.x, v.y, v.z)
    except AttributeError:
        return None, None
    try:
        cov = [float(msg.twist.covariance[i]) for i in (0, 7, 14)]
    except (AttributeError, IndexError, TypeError, ValueError):
        return velocity, None
    if all(math.isfinite(c) and c > 0.0 for c in cov):
        return velocity, [math.sqrt(c) for c in cov]
    return velocity, None


def odometry_from_ros(msg: Any, topic: str, drone: str | None) -> Odometry:
    """A decoded ``nav_msgs/msg/Odometry`` (ROS 2) as an Odometry record.

    Drone id = ``drone`` (see :func:`ros_drone_ids`), else what the child frame says
    (:func:`ros_drone_of_frame`); stamp = header stamp; pose = ``pose.pose``; velocity
    (v1.2) = ``twist.twist.linear``, in the child (body) frame. The increment sigmas are left
    ``None``: the pose covariance describes the absolute pose, not the increment, so the
    configured defaults apply. The velocity sigma is the twist covariance's, when it gives one.

    Raises:
        RecordError: the message lacks a field read (a partial schema), no drone id can be
            found, or the pose is bad (NaN, zero quaternion).
    """
    try:
        if drone is None:
            child = msg.child_frame_id
            if not isinstance(child, str):
                raise RecordError(f"child_frame_id is not a string ({child!r})")
            drone = ros_drone_of_frame(child, topic)
        stamp = msg.header.stamp
        sec, nanosec = stamp.sec, stamp.nanosec
        p = msg.pose.pose.position
        q = msg.pose.pose.orientation
        position, orientation = (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)
    except AttributeError as exc:  # a schema that does not define every field read
        field = f"field {exc.name}" if exc.name else "a field that is read"
        raise RecordError(f"the schema lacks {field}") from None
    for name, value in (("header.stamp.sec", sec), ("header.stamp.nanosec", nanosec)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise RecordError(f"{name} is not an integer ({value!r})")
    velocity, sigma_velocity = _ros_velocity(msg)
    return Odometry(
        stamp=sec + nanosec * 1e-9,
        drone=drone,
        odom_p_body_m=position,
        odom_q_body_xyzw=orientation,
        body_v_m_s=velocity,
        sigma_velocity_m_s=sigma_velocity,  # type: ignore[arg-type]  # a list: made a Vec3
    )
