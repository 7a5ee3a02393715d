"""Logs written by someone who only read log-format-v1.md, with the stock ``mcap`` writer:
what the spec allows must read, and what it does not must be a counted warning."""

from __future__ import annotations

import numpy as np
import pytest
from io_samples import ThirdPartyLog

from rfgraph.errors import LogError
from rfgraph.estimation.batch import smooth
from rfgraph.estimation.placement import place_emitter
from rfgraph.graph.assembler import GraphAssembler, Measurement
from rfgraph.io import open_log
from rfgraph.model import Altitude, Odometry
from rfgraph.outputs.plots import plot_top_view
from rfgraph.outputs.report import file_stem, write_outputs

Q = [0.0, 0.0, 0.0, 1.0]


def odo(stamp, drone="d1", **extra):
    return {"stamp": stamp, "drone": drone, "position": [stamp, 0, 0], "orientation": Q, **extra}


def with_one(path, schema, message, stamp=1.0):
    """d1's odometry over 0..2 s, then ``message`` (a dict, or raw bytes) at ``stamp``."""
    log = ThirdPartyLog(path)
    for t in (0.0, 1.0, 2.0):
        log.add("rfgraph.Odometry", "/odom", odo(t), t)
    log.add(schema, "/theirs", message, stamp)
    log.finish()
    return open_log(path)


ALT = {"stamp": 1.0, "drone": "d1", "altitude": 5.0, "sigma": 1.0}
HUGE = 10**400  # JSON allows integers of any length; Python's float() overflows on this one


@pytest.mark.parametrize(
    ("schema", "message", "key"),
    [
        ("rfgraph.Altitude", {"stamp": HUGE, "drone": "d1", "altitude": 1, "sigma": 1}, "stamp"),
        (
            "rfgraph.Range",
            {"stamp": 1, "drone": "d1", "emitter": "e1", "range": HUGE, "sigma": 1},
            "range",
        ),
        ("rfgraph.Odometry", odo(1.5, position=[HUGE, 0, 0]), "position[0]"),
        ("rfgraph.Odometry", odo(1.5, sigma_position=HUGE), "sigma_position"),
        (
            "rfgraph.EmitterPrior",
            {"stamp": 0, "emitter": "e1", "position": [0, 0, 0], "sigma": [HUGE, None, 1]},
            "sigma[0]",
        ),
    ],
    ids=["stamp", "range", "position", "sigma", "emitter-prior-sigma"],
)
def test_an_integer_beyond_the_float_range_is_a_skipped_message(tmp_path, schema, message, key):
    log = with_one(tmp_path / "huge.mcap", schema, message)
    assert log.summary().warnings == {f"skipped {schema}: {key} is infinite": 1}
    assert len(log) == 3


@pytest.mark.parametrize(
    "data",
    [b'{"a":' * 100_000 + b"1" + b"}" * 100_000, b"[" * 100_000],
    ids=["objects", "arrays"],
)
def test_deeply_nested_json_is_a_skipped_message(tmp_path, data):
    log = with_one(tmp_path / "deep.mcap", "rfgraph.Tdoa", data)
    assert log.summary().warnings == {"skipped rfgraph.Tdoa: not JSON": 1}
    assert log.warnings[0].endswith("not JSON (nested too deeply)")
    assert len(log) == 3


def two_drones(path, ids, stamps=(0.0, 1.0, 2.0, 3.0)):
    """Odometry and a PosePrior for each of ``ids``, nothing else."""
    log = ThirdPartyLog(path)
    for i, drone in enumerate(ids):
        prior = {"position": [0, 10.0 * i, 0], "orientation": Q}
        prior |= {"stamp": stamps[0], "drone": drone, "sigma_position": 0.1}
        log.add("rfgraph.PosePrior", "/prior", prior | {"sigma_rotation": 0.01}, stamps[0])
        for t in stamps:
            log.add("rfgraph.Odometry", f"/{drone}/odom", odo(t, drone, sigma_position=0.05), t)
    log.finish()
    return open_log(path)


def test_drone_ids_that_are_not_file_names_still_get_their_tum_files(tmp_path):
    ids = ["uav1/base_link", "../up", "D" * 300, "a_b", "a:b", "nul\x00id", "d1"]
    log = two_drones(tmp_path / "ids.mcap", ids)
    result = smooth(log)
    paths = write_outputs(result, tmp_path / "out", rendered=({}, []))
    tums = sorted(p for name, p in paths.items() if name.endswith(".tum"))
    assert len(tums) == len(ids)
    assert all(p.parent == tmp_path / "out" and p.is_file() for p in tums)
    assert "trajectory_d1.tum" in paths and "trajectory_a_b.tum" in paths
    assert file_stem("uav1/base_link").startswith("uav1_base_link-")
    assert len(file_stem("D" * 300)) == 64 + 9


def test_an_id_with_a_lone_surrogate_is_a_skipped_message(tmp_path):
    # "\ud800" is valid JSON syntax, but no UTF-8 text (CSV, terminal) can hold the id
    data = b'{"stamp": 1, "drone": "d1", "emitter": "e\\ud800", "range": 5, "sigma": 1}'
    log = with_one(tmp_path / "surrogate.mcap", "rfgraph.Range", data)
    assert log.summary().warnings == {
        "skipped rfgraph.Range: emitter is not valid Unicode (a lone surrogate)": 1
    }
    assert len(log) == 3
    log = with_one(tmp_path / "unicode.mcap", "rfgraph.Range", data.replace(b"ud800", b"u00fc"))
    assert log.summary().emitters == ["eü"]


def test_ids_with_dollar_signs_are_drawn_as_written(tmp_path):
    log = two_drones(tmp_path / "tex.mcap", ["drone $x^$", "$\\frac{"])
    path = plot_top_view(smooth(log), tmp_path / "top_view.png")  # mathtext: a ValueError
    assert path.stat().st_size > 0


def odometry_log(path, stamps_and_x):
    """d1 flying along x (odometry ``(stamp, x)``), with a PosePrior at the origin."""
    log = ThirdPartyLog(path)
    t0 = stamps_and_x[0][0]
    prior = {"stamp": t0, "drone": "d1", "position": [0, 0, 0], "orientation": Q}
    log.add(
        "rfgraph.PosePrior", "/prior", prior | {"sigma_position": 0.01, "sigma_rotation": 1e-3}, t0
    )
    for t, x in stamps_and_x:
        odom = {"stamp": t, "drone": "d1", "position": [x, 0, 0], "orientation": Q}
        log.add("rfgraph.Odometry", "/odom", odom | {"sigma_position": 0.01}, t)
    log.finish()
    return open_log(path)


def test_odometry_faster_than_the_snap_tolerance_keeps_its_whole_path(tmp_path):
    # 2 kHz (0.5 ms apart, under the 1 ms tolerance): 10 m along x in one second
    track = [(i / 2000, i / 200) for i in range(2001)]
    d1 = smooth(odometry_log(tmp_path / "fast.mcap", track)).drones["d1"]
    assert len(d1.stamps_s) == 2001
    # a message merged into a keyframe (1 ms at most before it) has the keyframe's pose
    np.testing.assert_allclose(d1.base_p_body_m[:, 0], [x for _, x in track], atol=0.01)
    np.testing.assert_allclose(d1.base_p_body_m[:, 1:], 0.0, atol=1e-6)


def test_a_repeated_stamp_with_another_pose_keeps_the_odometry_chain(tmp_path):
    track = [(0.0, 0.0), (1.0, 1.0), (1.0, 1.5), (2.0, 2.5)]  # 2.5 m from the start at 2 s
    d1 = smooth(odometry_log(tmp_path / "repeat.mcap", track)).drones["d1"]
    np.testing.assert_allclose(d1.base_p_body_m[:, 0], [0.0, 1.0, 1.0, 2.5], atol=1e-6)


def test_a_measurement_attaches_to_the_nearest_keyframe_within_the_tolerance():
    asm = GraphAssembler()
    for t in (0.0, 1.0, 1.0015, 2.0):
        asm.add(Odometry(t, "d1", (t, 0.0, 0.0), tuple(Q)))
    [(_, m)] = asm.add(Altitude(1.0009, "d1", 5.0, 0.5)).factors
    track = asm.tracks["d1"]
    assert track.key_stamps[track.keys.index(m.pose_keys[0])] == 1.0015


def test_a_tdoa_sigma_whose_square_overflows_leaves_the_emitter_unplaced(tmp_path):
    log = ThirdPartyLog(tmp_path / "tiny.mcap")
    emitter = np.array([40.0, 30.0, 0.0])
    start = {"a": np.array([0.0, 0.0, 5.0]), "b": np.array([0.0, 80.0, 5.0])}
    start["c"] = np.array([80.0, 0.0, 5.0])
    prior = {"stamp": 0, "emitter": "e1", "position": [0, 0, 0], "sigma": [None, None, 0.1]}
    log.add("rfgraph.EmitterPrior", "/ep", prior, 0)
    for d, p in start.items():
        prior = {"stamp": 0, "drone": d, "position": list(p), "orientation": Q}
        log.add(
            "rfgraph.PosePrior", "/p", prior | {"sigma_position": 0.1, "sigma_rotation": 0.01}, 0
        )
    for k in range(40):
        t = 0.5 * k
        pos = {
            d: p + [20 * np.sin(0.2 * t), 20 * np.cos(0.2 * t) - 20, 0] for d, p in start.items()
        }
        for d, p in pos.items():
            log.add("rfgraph.Odometry", f"/{d}", odo(t, d) | {"position": list(p - start[d])}, t)
        for a, b in (("a", "b"), ("a", "c")):
            d_m = np.linalg.norm(emitter - pos[a]) - np.linalg.norm(emitter - pos[b])
            msg = {"stamp": t, "emitter": "e1", "receiver_a": a, "receiver_b": b}
            log.add("rfgraph.Tdoa", "/tdoa", msg | {"tdoa": d_m / 299792458.0, "sigma": 1e-300}, t)
    log.finish()
    result = smooth(open_log(tmp_path / "tiny.mcap"))  # was: ValueError from np.argmin
    # The sigma is floored when the graph is built (attach.min_measurement_sigma_m), counted.
    assert any("rfgraph.Tdoa sigma below" in w for w in result.warnings)
    assert result.emitters["e1"].status in ("ok", "unobservable")
    # Below the floor (a caller's own Measurement), the placement itself refuses it.
    tdoa = [
        Measurement("tdoa", 0.0, {}, (0, 1), "e1", 1.0, 1e-300),
        Measurement("tdoa", 1.0, {}, (0, 2), "e1", 2.0, 1e-300),
    ] * 8
    poses = [np.eye(4) for _ in range(3)]
    for T, name in zip(poses, "abc", strict=True):
        T[:3, 3] = start[name]
    with np.errstate(over="ignore"):
        pl = place_emitter(tdoa, lambda k: poses[k], force=True)
    assert pl.position_m is None and "no finite fit" in pl.reason


def test_one_drone_with_odometry_on_several_topics_is_a_counted_warning(tmp_path):
    # e.g. ROS 2 drones that all say child_frame_id "base_link": one drone, three sources
    log = ThirdPartyLog(tmp_path / "merged.mcap")
    for t in (0.0, 1.0):
        for topic in ("/uav1/odom", "/uav2/odom", "/uav3/odom", "/uav4/odom"):
            log.add("rfgraph.Odometry", topic, odo(t, "base_link"), t)
    log.finish()
    log = open_log(tmp_path / "merged.mcap")
    assert len(log) == 8  # kept: the warning says what is wrong
    assert log.summary().warnings == {"drone has Odometry on several topics": 1}
    assert log.warnings == [
        "drone base_link has Odometry on 4 topics (/uav1/odom, /uav2/odom, /uav3/odom, ...): "
        "increments between them mix odometry frames"
    ]


@pytest.mark.parametrize(
    ("written", "meant"),
    [
        ("rfgraph.TDOA", "rfgraph.Tdoa"),
        ("rfgraph.odometry", "rfgraph.Odometry"),
        ("rfgraph/Range", "rfgraph.Range"),
        ("PosePrior", "rfgraph.PosePrior"),
        ("rfgraph.Altitdue", "rfgraph.Altitude"),
        ("nav_msgs/Odometry", "nav_msgs/msg/Odometry"),
    ],
)
def test_a_misspelt_schema_name_is_skipped_with_a_hint(tmp_path, written, meant):
    log = ThirdPartyLog(tmp_path / "typo.mcap")
    log.add(written, "/x", odo(0.0, "d1"), 0.0)
    log.add("foxglove.PosesInFrame", "/y", {"poses": []}, 0.0)  # foreign and far: no hint
    log.finish()
    log = open_log(tmp_path / "typo.mcap")
    assert len(log) == 0
    assert log.summary().warnings == {"schema name close to a v1 name": 1}
    assert log.warnings == [
        f"schema {written!r} on /x is not a v1 schema name (did you mean {meant!r}?): "
        "its messages are skipped as foreign"
    ]


def test_stamps_in_nanoseconds_are_one_clear_error(tmp_path):
    """Every interval would be 1e9 times too long: no solve of it could be meant."""
    log = ThirdPartyLog(tmp_path / "ns.mcap")
    for k in range(3):
        t = 1.7e18 + k * 1e8  # 0.1 s steps, written in ns
        log.add("rfgraph.Odometry", "/d1", odo(t, "d1"), k * 0.1)
    log.finish()
    with pytest.raises(LogError, match=r"stamps look like nanoseconds written as seconds: 3 of 3 "):
        open_log(tmp_path / "ns.mcap")


def test_stamps_near_zero_times_1e9_are_one_clear_error(tmp_path):
    """Stamps from 0 multiplied by 1e9 stay below 1e12 s; the odometry rate gives them away."""
    log = ThirdPartyLog(tmp_path / "ns.mcap")
    for k in range(20):
        t = k * 0.1 * 1e9
        log.add("rfgraph.Odometry", "/d1", odo(t, "d1") | {"position": [k, 0, 0]}, k * 0.1)
        log.add("rfgraph.Altitude", "/a", {"stamp": t, "drone": "d1", "altitude": 5, "sigma": 1}, k)
    log.finish()
    with pytest.raises(LogError, match=r"Odometry comes every 1e\+08 s \(median interval\)"):
        open_log(tmp_path / "ns.mcap")


def test_one_stamp_in_nanoseconds_is_a_skipped_message(tmp_path):
    log = with_one(tmp_path / "ns.mcap", "rfgraph.Altitude", {**ALT, "stamp": 1.7e18})
    assert log.summary().warnings == {"skipped rfgraph.Altitude: stamp is beyond ±1e+12 s": 1}
    assert len(log) == 3
