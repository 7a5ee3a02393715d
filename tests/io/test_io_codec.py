"""Spec JSON <-> records: exact round trips and the field names of the spec."""

from __future__ import annotations

import json
import math
import random

import pytest
from io_samples import Q_UNIT, every_kind

from rfgraph.errors import RecordError
from rfgraph.io.codec import decode, dumps, encode
from rfgraph.model import EmitterPrior, Odometry, Range, Tdoa, Truth


@pytest.mark.parametrize("record", every_kind(), ids=lambda r: type(r).__name__)
def test_round_trip_is_exact(record):
    assert decode(record.SCHEMA, encode(record)) == record
    assert decode(record.SCHEMA, json.loads(dumps(record))) == record


def test_encode_gives_the_spec_json():
    assert encode(Tdoa(2.5, "e1", "d1", "d2", -1.25e-7, 1e-9)) == {
        "stamp": 2.5,
        "emitter": "e1",
        "receiver_a": "d1",
        "receiver_b": "d2",
        "tdoa": -1.25e-7,
        "sigma": 1e-9,
    }
    assert encode(Odometry(1.0, "d1", (1, 2, 3), Q_UNIT, 0.5)) == {
        "stamp": 1.0,
        "drone": "d1",
        "position": [1.0, 2.0, 3.0],
        "orientation": [0.0, 0.0, 0.0, 1.0],
        "sigma_position": [0.5, 0.5, 0.5],
    }
    assert encode(Range(1.0, "d1", 4.0, 0.1, peer="d2")) == {
        "stamp": 1.0,
        "drone": "d1",
        "peer": "d2",
        "range": 4.0,
        "sigma": 0.1,
    }
    assert encode(EmitterPrior(0.0, "e1", (1, 2, 3), (None, 2.0, None)))["sigma"] == [
        None,
        2.0,
        None,
    ]
    assert "orientation" not in encode(Truth(0.0, (1, 2, 3), emitter="e1"))


def test_decode_maps_spec_names_to_record_fields():
    odo = decode(
        "rfgraph.Odometry",
        {
            "stamp": 3,
            "drone": "d1",
            "position": [1, 2, 3],
            "orientation": [0, 0, 0, 1],
            "sigma_position": 0.2,
            "sigma_rotation": [0.01, 0.02, 0.03],
        },
    )
    assert odo == Odometry(3.0, "d1", (1.0, 2.0, 3.0), Q_UNIT, (0.2, 0.2, 0.2), (0.01, 0.02, 0.03))
    tdoa = decode(
        "rfgraph.Tdoa",
        {
            "stamp": 1,
            "emitter": "e",
            "receiver_a": "a",
            "receiver_b": "b",
            "tdoa": 1e-8,
            "sigma": 1e-9,
        },
    )
    assert (tdoa.tdoa_s, tdoa.sigma_s) == (1e-8, 1e-9)


@pytest.mark.parametrize(
    ("obj", "reason"),
    [
        (
            {"stamp": 1, "drone": "d1", "range": math.nan, "sigma": 1, "emitter": "e"},
            "range is NaN",
        ),
        (
            {"stamp": 1, "drone": "d1", "range": 1, "sigma": math.inf, "emitter": "e"},
            "sigma is inf",
        ),
        (
            {"stamp": 1, "drone": "d1", "range": 1, "sigma": 1},
            "needs exactly one of emitter or peer",
        ),
        ({"stamp": 1, "drone": "d1", "range": 1, "sigma": 1, "peer": "d1"}, "peer is the ranging"),
        ({"drone": "d1", "range": 1, "sigma": 1, "emitter": "e"}, "missing field stamp"),
    ],
)
def test_decode_refuses_bad_messages_with_a_reason(obj, reason):
    with pytest.raises(RecordError, match=reason):
        decode("rfgraph.Range", obj)


def test_decode_refuses_a_bad_quaternion():
    obj = {"stamp": 1, "drone": "d1", "position": [0, 0, 0], "orientation": [0, 0, 0, 2]}
    with pytest.raises(RecordError, match="orientation is not a unit quaternion"):
        decode("rfgraph.Odometry", obj)


def test_decode_refuses_an_unknown_schema():
    with pytest.raises(RecordError, match="not a message type"):
        decode("rfgraph.Doppler", {})


def test_dumps_is_compact_json():
    data = dumps(Range(1.0, "d1", 4.0, 0.1, emitter="e1"))
    assert data == b'{"stamp":1.0,"drone":"d1","emitter":"e1","range":4.0,"sigma":0.1}'


def test_round_trip_is_exact_for_arbitrary_quaternions():
    rng = random.Random(7)
    changed = 0
    for _ in range(1000):
        q = [rng.gauss(0.0, 1.0) for _ in range(4)]
        n = math.sqrt(sum(x * x for x in q))
        record = Odometry(0.0, "d1", (0.0, 0.0, 0.0), tuple(x / n for x in q))
        changed += decode(record.SCHEMA, encode(record)) != record
    assert changed == 0
