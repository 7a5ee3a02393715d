"""open_log: round trips, logs written by others, bad messages, bad files, the summary."""

from __future__ import annotations

import json
import math
import os
import time

import pytest
from io_samples import Q_UNIT, ThirdPartyLog, every_kind, odometry_track

from rfgraph.errors import LogError
from rfgraph.io import LogWriter, open_log, write_log
from rfgraph.io.reader import MAX_WARNING_LINES
from rfgraph.model import (
    Altitude,
    EmitterPrior,
    Odometry,
    PosePrior,
    Range,
    Tdoa,
    Truth,
)

Q = [0.0, 0.0, 0.0, 1.0]


def odo(stamp, drone="d1", **extra):
    return {"stamp": stamp, "drone": drone, "position": [stamp, 0, 0], "orientation": Q, **extra}


def rng(stamp, drone="d1", **extra):
    return {"stamp": stamp, "drone": drone, "emitter": "e1", "range": 5.0, "sigma": 0.5, **extra}


# -- round trips ---------------------------------------------------------------------------


def test_round_trip_of_every_record_type(tmp_path):
    records = every_kind()
    write_log(tmp_path / "log.mcap", records)
    log = open_log(tmp_path / "log.mcap")
    assert list(log.records()) == sorted(records, key=lambda r: r.stamp)
    assert log.warnings == []
    assert {type(r) for r in log.records()} == {
        Odometry,
        Tdoa,
        Range,
        Altitude,
        PosePrior,
        EmitterPrior,
        Truth,
    }


def test_records_are_sorted_by_stamp_and_ties_keep_file_order(tmp_path):
    a = Odometry(2.0, "d1", (0, 0, 0), Q_UNIT)
    b = Range(1.0, "d1", 1.0, 0.1, emitter="e1")
    c = Range(1.0, "d1", 2.0, 0.1, emitter="e1")
    d = Odometry(1.0, "d1", (1, 0, 0), Q_UNIT)
    with LogWriter(tmp_path / "log.mcap") as w:
        for r in (a, b, c, d):  # log times all equal: file order breaks the ties
            w.write(r, log_time_ns=5)
    assert list(open_log(tmp_path / "log.mcap").records()) == [b, c, d, a]


def test_records_filters_by_kind_and_inclusive_stamp_window(tmp_path):
    records = odometry_track(10)  # stamps 0.0, 0.1, ... 0.9
    write_log(tmp_path / "log.mcap", records)
    log = open_log(tmp_path / "log.mcap")
    window = list(log.records(start=0.2, end=0.5))
    assert [r.stamp for r in window] == [r.stamp for r in records if 0.2 <= r.stamp <= 0.5]
    assert {r.stamp for r in window} == {0.2, 0.30000000000000004, 0.4, 0.5}
    odometry = list(log.records(kinds=(Odometry,), start=0.5))
    assert [r.stamp for r in odometry] == [0.5, 0.6000000000000001, 0.7000000000000001, 0.8, 0.9]
    assert all(isinstance(r, Odometry) for r in odometry)
    assert list(log.records(kinds=(Tdoa,))) == []
    assert list(log.records(start=5.0)) == []


# -- a log written by someone who only read the spec ---------------------------------------


def test_a_third_party_log_with_foreign_channels_and_odd_topics(tmp_path):
    path = tmp_path / "theirs.mcap"
    log = ThirdPartyLog(path, chunk_size=4096)
    for i in range(20):
        t = i * 0.5
        log.add("rfgraph.Odometry", "/alpha/vio", odo(t, "alpha", sigma_position=0.02), t)
        log.add(
            "rfgraph.Odometry", "beta odom", odo(t, "beta", sigma_rotation=[1e-3, 1e-3, 1e-2]), t
        )
        log.add(
            "rfgraph.Tdoa",
            "/ünïcode/tdoa",
            {
                "stamp": t,
                "emitter": "tx-7",
                "receiver_a": "alpha",
                "receiver_b": "beta",
                "tdoa": 1.5e-8,
                "sigma": 2e-9,
            },
            t,
        )
        log.add("rfgraph.Range", "", rng(t, "alpha") | {"emitter": "tx-7"}, t)
        log.add(
            "rfgraph.Range",
            "//",
            {"stamp": t, "drone": "beta", "peer": "alpha", "range": 3, "sigma": 0.1},
            t,
        )
        log.add("foxglove.PoseInFrame", "/viz/pose", {"timestamp": {"sec": i, "nsec": 0}}, t)
        log.add(
            "std_msgs/msg/String",
            "/chatter",
            b"\x00\x01\x00\x00",
            t,
            schema_encoding="ros2msg",
            message_encoding="cdr",
        )
    log.add(
        "rfgraph.Altitude",
        "/alpha/baro",
        {"stamp": 3, "drone": "alpha", "altitude": 12, "sigma": 0.5},
        3,
    )
    log.add(
        "rfgraph.PosePrior",
        "/prior",
        {
            "stamp": 0,
            "drone": "alpha",
            "position": [0, 0, 0],
            "orientation": Q,
            "sigma_position": [0.1, 0.1, 0.5],
            "sigma_rotation": 0.01,
        },
        0,
    )
    log.add(
        "rfgraph.EmitterPrior",
        "/prior",
        {"stamp": 0, "emitter": "tx-7", "position": [50, 20, 1], "sigma": [None, None, 0.5]},
        0,
    )
    log.add("rfgraph.Truth", "/gt", {"stamp": 0, "emitter": "tx-7", "position": [51, 19, 1]}, 0)
    log.add("rfgraph.Doppler", "/future", {"stamp": 0}, 0)
    log.finish()

    flight = open_log(path)
    summary = flight.summary()
    assert flight.warnings == []
    assert summary.counts == {
        "rfgraph.Odometry": 40,
        "rfgraph.Tdoa": 20,
        "rfgraph.Range": 40,
        "foxglove.PoseInFrame": 20,
        "std_msgs/msg/String": 20,
        "rfgraph.Altitude": 1,
        "rfgraph.PosePrior": 1,
        "rfgraph.EmitterPrior": 1,
        "rfgraph.Truth": 1,
        "rfgraph.Doppler": 1,
    }
    assert summary.drones == ["alpha", "beta"]
    assert summary.emitters == ["tx-7"]
    assert (summary.start, summary.end) == (0.0, 9.5)
    assert len(list(flight.records())) == 40 + 20 + 40 + 4
    first_beta = next(r for r in flight.records(kinds=(Odometry,)) if r.drone == "beta")
    assert first_beta.sigma_position_m is None
    assert first_beta.sigma_rotation_rad == (1e-3, 1e-3, 1e-2)
    [prior] = flight.records(kinds=(EmitterPrior,))
    assert prior.sigma_m == (None, None, 0.5)


# -- bad messages: skipped with a warning, or LogError when strict -------------------------

BAD_MESSAGES = [
    # (schema, message, the warning's reason, its class)
    ("rfgraph.Range", b"{not json", "not JSON (", "not JSON"),
    ("rfgraph.Range", b"\xff\xfe\x00", "not JSON (", "not JSON"),
    (
        "rfgraph.Range",
        '{"stamp": 1, "drone": "d1", "emitter": "e1", "range": NaN, "sigma": 1}',
        "range is NaN",
        "range is NaN",
    ),
    (
        "rfgraph.Range",
        '{"stamp": 1, "drone": "d1", "emitter": "e1", "range": 1, "sigma": Infinity}',
        "sigma is infinite",
        "sigma is infinite",
    ),
    (
        "rfgraph.Range",
        '{"stamp": -Infinity, "drone": "d1", "emitter": "e1", "range": 1, "sigma": 1}',
        "stamp is infinite",
        "stamp is infinite",
    ),
    (
        "rfgraph.Range",
        rng(1.0) | {"sigma": -0.5},
        "sigma must be bigger than 0",
        "sigma must be bigger than 0",
    ),
    (
        "rfgraph.Range",
        {"drone": "d1", "emitter": "e1", "range": 1, "sigma": 1},
        "missing field stamp",
        "missing field stamp",
    ),
    (
        "rfgraph.Range",
        rng(1.0) | {"peer": "d2"},
        "needs exactly one of emitter or peer",
        "needs exactly one of emitter or peer",
    ),
    ("rfgraph.Range", rng(1.0) | {"range": "5"}, "range must be number", "range must be number"),
    (
        "rfgraph.Odometry",
        odo(1.0) | {"orientation": [0, 0, 0, 2]},
        "orientation is not a unit quaternion (norm 2)",
        "orientation is not a unit quaternion",
    ),
    (
        "rfgraph.Odometry",
        odo(1.0) | {"orientation": [0, 0, 0, 0]},
        "orientation is not a unit quaternion (norm 0)",
        "orientation is not a unit quaternion",
    ),
    (
        "rfgraph.Odometry",
        odo(1.0) | {"sigma_position": [0.1, None, 0.1]},
        "sigma_position[1] must be number",
        "sigma_position[1] must be number",
    ),
    (
        "rfgraph.EmitterPrior",
        {"stamp": 0, "emitter": "e1", "position": [0, 0, 0], "sigma": [None, None, None]},
        "sigma is null on every axis",
        "sigma is null on every axis: the prior says nothing",
    ),
    (
        "rfgraph.Tdoa",
        {
            "stamp": 1,
            "emitter": "e1",
            "receiver_a": "d1",
            "receiver_b": "d1",
            "tdoa": 0,
            "sigma": 1e-9,
        },
        "receiver_a and receiver_b are the same drone (d1)",
        "receiver_a and receiver_b are the same drone",
    ),
]


def write_with_bad(path, schema, bad, *, message_encoding="json"):
    """Two drones' odometry, one good Range, then the bad message on /uwb at 12.3 s."""
    log = ThirdPartyLog(path)
    for t in (0.0, 20.0):
        log.add("rfgraph.Odometry", "/odom", odo(t, "d1"), t)
        log.add("rfgraph.Odometry", "/odom", odo(t, "d2"), t)
    log.add("rfgraph.Range", "/uwb", rng(1.0), 1.0)
    log.add(schema, "/uwb", bad, 12.3, message_encoding=message_encoding)
    log.finish()


@pytest.mark.parametrize(("schema", "bad", "reason", "key"), BAD_MESSAGES)
def test_a_bad_message_is_skipped_with_a_warning(tmp_path, schema, bad, reason, key):
    path = tmp_path / "bad.mcap"
    write_with_bad(path, schema, bad)
    log = open_log(path)
    [line] = log.warnings
    assert line.startswith(f"skipped {schema} on /uwb at 12.300 s: {reason}")
    assert log.summary().warnings == {f"skipped {schema}: {key}": 1}
    assert log.summary().counts[schema] == (2 if schema == "rfgraph.Range" else 1) + (
        4 if schema == "rfgraph.Odometry" else 0
    )
    assert len(list(log.records())) == 5


@pytest.mark.parametrize(("schema", "bad", "reason", "key"), BAD_MESSAGES)
def test_strict_raises_at_a_bad_message(tmp_path, schema, bad, reason, key):
    path = tmp_path / "bad.mcap"
    write_with_bad(path, schema, bad)
    with pytest.raises(LogError) as err:
        open_log(path, strict=True)
    assert str(err.value).startswith(f"{path}: skipped {schema} on /uwb at 12.300 s: {reason}")


def test_a_message_encoding_other_than_json_is_a_bad_message(tmp_path):
    path = tmp_path / "bad.mcap"
    write_with_bad(path, "rfgraph.Range", b"\x00\x01", message_encoding="cbor")
    log = open_log(path)
    assert log.warnings == [
        "skipped rfgraph.Range on /uwb at 12.300 s: message encoding is 'cbor', not 'json'"
    ]


ID_PROBLEMS = [
    # a Range from a drone that never has Odometry
    (rng(5.0, "d9"), "drone has no Odometry (d9)", "drone has no Odometry"),
    # a Tdoa whose second receiver never has Odometry
    (
        {
            "stamp": 5,
            "emitter": "e1",
            "receiver_a": "d1",
            "receiver_b": "d7",
            "tdoa": 0,
            "sigma": 1e-9,
        },
        "drone has no Odometry (d7)",
        "drone has no Odometry",
    ),
    # an inter-drone range to a peer without Odometry
    (
        {"stamp": 5, "drone": "d1", "peer": "d8", "range": 1, "sigma": 1},
        "drone has no Odometry (d8)",
        "drone has no Odometry",
    ),
    # a drone id used as an emitter id
    (
        rng(5.0, "d1") | {"emitter": "d2"},
        "id is both a drone and an emitter (d2)",
        "id is both a drone and an emitter",
    ),
]


def schema_of(msg):
    return "rfgraph.Tdoa" if "tdoa" in msg else "rfgraph.Range"


@pytest.mark.parametrize(("msg", "reason", "key"), ID_PROBLEMS)
def test_ids_that_break_the_rules_are_skipped_after_reading(tmp_path, msg, reason, key):
    path = tmp_path / "ids.mcap"
    write_with_bad(path, schema_of(msg), msg)
    log = open_log(path)
    schema = schema_of(msg)
    assert log.warnings == [f"skipped {schema} on /uwb at 12.300 s: {reason}"]
    assert log.summary().warnings == {f"skipped {schema}: {key}": 1}
    assert log.summary().drones == ["d1", "d2"]
    assert log.summary().emitters == ["e1"]


@pytest.mark.parametrize(("msg", "reason", "key"), ID_PROBLEMS)
def test_strict_raises_at_an_id_problem(tmp_path, msg, reason, key):
    path = tmp_path / "ids.mcap"
    write_with_bad(path, schema_of(msg), msg)
    with pytest.raises(LogError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        open_log(path, strict=True)


def test_a_drone_whose_odometry_is_all_bad_loses_its_other_messages(tmp_path):
    path = tmp_path / "ids.mcap"
    log = ThirdPartyLog(path)
    log.add("rfgraph.Odometry", "/odom", odo(0.0, "d1"), 0.0)
    log.add("rfgraph.Odometry", "/odom", odo(1.0, "d2") | {"position": [0, math.nan, 0]}, 1.0)
    log.add("rfgraph.Altitude", "/baro", {"stamp": 1, "drone": "d2", "altitude": 1, "sigma": 1}, 1)
    log.finish()
    flight = open_log(path)
    assert flight.summary().warnings == {
        "skipped rfgraph.Odometry: position[1] is NaN": 1,
        "skipped rfgraph.Altitude: drone has no Odometry": 1,
    }
    assert flight.summary().drones == ["d1"]


def test_warning_lines_are_capped_but_all_are_counted(tmp_path):
    path = tmp_path / "many.mcap"
    log = ThirdPartyLog(path)
    log.add("rfgraph.Odometry", "/odom", odo(0.0), 0.0)
    n = MAX_WARNING_LINES + 250
    for i in range(n):
        log.add("rfgraph.Range", "/uwb", rng(1.0) | {"sigma": -1.0 - i}, 1.0)
    log.finish()
    flight = open_log(path)
    assert len(flight.warnings) == MAX_WARNING_LINES
    assert flight.summary().warnings == {"skipped rfgraph.Range: sigma must be bigger than 0": n}


# -- files that are not flight logs --------------------------------------------------------


def test_a_missing_file(tmp_path):
    with pytest.raises(LogError, match=r"^no such file: .*nowhere\.mcap$"):
        open_log(tmp_path / "nowhere.mcap")


def test_a_directory(tmp_path):
    with pytest.raises(LogError, match="^not a file: "):
        open_log(tmp_path)


def test_a_fifo_is_refused_before_it_is_opened(tmp_path):
    """Opening a FIFO for reading waits for a writer: forever, if there is none."""
    fifo = tmp_path / "log.mcap"
    os.mkfifo(fifo)
    with pytest.raises(LogError, match=r"^not a regular file: .*log\.mcap \(a FIFO\)"):
        open_log(fifo)


def test_a_character_device_is_refused(tmp_path):
    with pytest.raises(LogError, match=r"^not a regular file: /dev/null \(a character device\)"):
        open_log("/dev/null")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"path": None}, "open_log: path must be a str or os.PathLike, got None"),
        ({"path": 3}, "open_log: path must be a str or os.PathLike, got 3"),
        ({"path": b"x.mcap"}, "open_log: path must be a str or os.PathLike, got b'x.mcap'"),
        ({"path": "x", "strict": "yes"}, "open_log: strict must be a bool, got 'yes'"),
        ({"path": "x", "progress": 1}, "open_log: progress must be callable or None, got 1"),
        ({"path": "x", "ros": {}}, "open_log: ros must be a RosParams or None, got {}"),
    ],
)
def test_arguments_of_the_wrong_type_are_a_type_error_at_the_boundary(kwargs, message):
    path = kwargs.pop("path")
    with pytest.raises(TypeError) as caught:
        open_log(path, **kwargs)
    assert str(caught.value) == message


def test_a_path_with_a_nul_byte(tmp_path):
    with pytest.raises(LogError, match="^cannot read "):
        open_log(str(tmp_path / "a\0b.mcap"))


def test_an_empty_file(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(LogError, match=r"^not an MCAP file: .*empty\.mcap \(empty\)$"):
        open_log(tmp_path / "empty.mcap")


def test_a_file_that_is_not_mcap(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text(json.dumps({"stamp": 1.0}))
    with pytest.raises(LogError, match=r"^not an MCAP file: .*notes\.mcap \(bad magic\)$"):
        open_log(path)


def test_a_file_shorter_than_the_magic(tmp_path):
    path = tmp_path / "short.mcap"
    path.write_bytes(b"\x89MCA")
    with pytest.raises(LogError, match=r"\(too short\)$"):
        open_log(path)


# -- summary and progress ------------------------------------------------------------------


def test_summary_to_dict_has_exactly_the_documented_keys_and_is_json(tmp_path):
    write_log(tmp_path / "log.mcap", every_kind())
    summary = open_log(tmp_path / "log.mcap").summary()
    d = summary.to_dict()
    assert list(d) == ["counts", "drones", "emitters", "start", "end", "warnings"]
    assert json.loads(json.dumps(d)) == d
    assert d["drones"] == ["d1", "d2"]
    assert d["emitters"] == ["e1"]
    assert (d["start"], d["end"]) == (0.0, 1.0)
    assert d["counts"]["rfgraph.Odometry"] == 4
    d["drones"].append("x")  # a copy: the summary itself is unchanged
    assert summary.drones == ["d1", "d2"]


def test_an_empty_log_has_an_empty_summary(tmp_path):
    write_log(tmp_path / "log.mcap", [])
    log = open_log(tmp_path / "log.mcap")
    assert log.summary().to_dict() == {
        "counts": {},
        "drones": [],
        "emitters": [],
        "start": None,
        "end": None,
        "warnings": {},
    }
    assert len(log) == 0


def test_progress_reports_messages_read_and_the_total(tmp_path):
    write_log(tmp_path / "log.mcap", odometry_track(5000))
    calls = []
    open_log(tmp_path / "log.mcap", progress=lambda n, total: calls.append((n, total)))
    assert calls[-1] == (10_000, 10_000)
    assert len(calls) >= 3
    assert [n for n, _ in calls] == sorted(n for n, _ in calls)
    assert {total for _, total in calls} == {10_000}


def test_kinds_may_be_one_class(tmp_path):
    write_log(tmp_path / "log.mcap", every_kind())
    log = open_log(tmp_path / "log.mcap")
    assert list(log.records(kinds=Tdoa)) == list(log.records(kinds=(Tdoa,)))
    assert len(list(log.records(kinds=Tdoa))) == 1


def test_reading_speed(tmp_path):
    """A regression guard far below the measured ~30,000 messages/s (10^6 in well under a
    minute is what a one-hour, three-drone log needs)."""
    write_log(tmp_path / "log.mcap", odometry_track(5000))
    t0 = time.perf_counter()
    log = open_log(tmp_path / "log.mcap")
    rate = len(log) / (time.perf_counter() - t0)
    assert len(log) == 10_000
    assert rate > 5_000, f"{rate:.0f} messages/s"


def test_a_field_the_spec_does_not_list_is_ignored_and_counted(tmp_path):
    """Third-party loggers add fields (frame_id, seq): the message is kept, the field is
    reported once per message class so a misspelt optional field is still noticed."""
    path = tmp_path / "extra.mcap"
    write_with_bad(path, "rfgraph.Range", rng(1.0) | {"frame_id": "map"})
    log = open_log(path)
    ranges = [r for r in log.records() if isinstance(r, Range)]
    assert len(ranges) == 2  # the good one and the one with the extra field
    assert log.summary().warnings == {"ignored unknown field frame_id of rfgraph.Range": 1}
    [line] = log.warnings
    assert line.startswith("ignored unknown field frame_id of rfgraph.Range on /uwb at 12.300 s")
