"""What batch and online share (rfgraph.estimation.shared), and the API's refusals."""

from __future__ import annotations

import dataclasses
from collections import Counter

import gtsam
import numpy as np
import pytest
from scenes import flight

from rfgraph.errors import EstimationError, RfgraphError
from rfgraph.estimation.batch import smooth
from rfgraph.estimation.online import OnlineEstimator, replay
from rfgraph.estimation.shared import (
    antenna,
    checked_records,
    counted_warnings,
    dead_reckoned,
    predicted,
    trajectory_poses,
)
from rfgraph.graph.assembler import Measurement, NewPose
from rfgraph.results import Result, SolverReport

RNG = np.random.default_rng(7)


def _pose(yaw: float, xyz) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3.Yaw(yaw), np.asarray(xyz, dtype=float))


POSES = {0: _pose(0.3, [1.0, 2.0, 3.0]), 1: _pose(-1.1, [40.0, -5.0, 12.0])}


def _position_of(key: int, lever=None) -> np.ndarray:
    return antenna(POSES[key], lever)


def test_antenna_applies_the_lever_arm_in_the_body_frame() -> None:
    pose = _pose(np.pi / 2, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(antenna(pose), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(antenna(pose, (1.0, 0.0, 0.0)), [1.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("kind", ["tdoa", "range"])
@pytest.mark.parametrize("levers", [(), ((0.5, 0.0, -0.2), None)])
def test_predicted_value_and_gradient_match_the_geometry(kind: str, levers) -> None:
    keys = (0, 1) if kind == "tdoa" else (0,)
    m = Measurement(kind, 0.0, {}, keys, "e", 0.0, 1.0, levers=levers[: len(keys)])
    e = np.array([100.0, 50.0, -20.0])
    a = antenna(POSES[0], levers[0] if levers else None)
    expected = np.linalg.norm(e - a)
    if kind == "tdoa":
        expected -= np.linalg.norm(e - POSES[1].translation())
    value, gradient = predicted(m, _position_of, e)
    assert value == pytest.approx(expected, abs=1e-12)
    step = 1e-6
    numeric = [
        (predicted(m, _position_of, e + step * d)[0] - predicted(m, _position_of, e - step * d)[0])
        / (2 * step)
        for d in np.eye(3)
    ]
    np.testing.assert_allclose(gradient, numeric, atol=1e-7)


def test_a_peer_range_predicts_the_distance_between_the_drones() -> None:
    m = Measurement("peer_range", 0.0, {}, (0, 1), None, 0.0, 1.0)
    value, gradient = predicted(m, _position_of)
    assert value == pytest.approx(np.linalg.norm(POSES[0].translation() - POSES[1].translation()))
    assert gradient is None
    with pytest.raises(ValueError, match="without its emitter"):
        predicted(dataclasses.replace(m, kind="range"), _position_of)


def test_a_new_pose_starts_where_dead_reckoning_puts_it() -> None:
    increment = _pose(0.1, [1.0, 0.0, 0.0])
    first = NewPose(5, "d0", 0.0, None, increment)
    assert dead_reckoned(first, POSES.__getitem__).equals(increment, 1e-12)
    nxt = NewPose(6, "d0", 0.1, 1, increment)
    assert dead_reckoned(nxt, POSES.__getitem__).equals(POSES[1].compose(increment), 1e-12)


def test_trajectory_poses_compose_offsets_and_read_each_keyframe_once() -> None:
    reads: list[int] = []

    def pose_of(k: int) -> gtsam.Pose3:
        reads.append(k)
        return POSES[k]

    offsets = [gtsam.Pose3(), _pose(0.2, [0.5, 0.0, 0.0]), gtsam.Pose3()]
    poses = trajectory_poses([0, 0, 1], offsets, pose_of)
    assert reads == [0, 1]
    assert poses[1].equals(POSES[0].compose(offsets[1]), 1e-12)
    plain = trajectory_poses([1, 0], None, POSES.__getitem__)
    assert plain[0].equals(POSES[1], 1e-12) and plain[1].equals(POSES[0], 1e-12)


def test_warnings_are_counted_once_each() -> None:
    assert counted_warnings(Counter(["a", "b", "a"])) == ["a (x2)", "b"]


@pytest.mark.parametrize("bad", [None, "flight.mcap", 3, [1.0], [{"stamp": 1.0}]])
def test_what_is_not_records_is_refused_at_the_boundary(bad) -> None:
    with pytest.raises(TypeError, match=r"smooth\(\)"):
        smooth(bad)
    with pytest.raises(TypeError, match=r"replay\(\)"):
        replay(bad)
    with pytest.raises(TypeError):
        checked_records(bad, "x")


def test_online_add_of_a_non_record_is_a_type_error() -> None:
    est = OnlineEstimator()
    with pytest.raises(TypeError, match="takes an rfgraph record, not dict"):
        est.add({"stamp": 0.0})  # type: ignore[arg-type]


def test_online_trajectory_of_a_drone_not_seen_is_a_project_error() -> None:
    est = OnlineEstimator()
    with pytest.raises(EstimationError, match="no trajectory of drone 'd0' yet.*none"):
        est.trajectory("d0")
    records = sorted(flight("default", duration=10.0, seed=3).records, key=lambda r: r.stamp)
    for r in records:
        est.add(r)
    est.finish()
    assert len(est.trajectory("d0")[0]) > 0
    with pytest.raises(RfgraphError, match="'d9'.*d0, d1"):
        est.trajectory("d9")


def test_results_are_frozen_and_take_more_warnings_by_replace() -> None:
    result = Result({}, {}, SolverReport("converged", 1, 1.0, 0.5), ["a"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.warnings = []  # type: ignore[misc]
    more = dataclasses.replace(result, warnings=[*result.warnings, "b"])
    assert more.warnings == ["a", "b"] and result.warnings == ["a"]
    assert result.with_warnings(["b", "c"]).warnings == ["a", "b", "c"]
    timed = result.with_timing(wall_s=2.0).with_timing(read_s=1.0)
    assert timed.timing_s == {"wall_s": 2.0, "read_s": 1.0} and result.timing_s == {}
