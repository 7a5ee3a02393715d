"""Analytic trajectories: continuous, on plan, starting on the pad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfgraph.datasets import DroneSpec, Trajectory, TrajectorySpec

PAD = (3.0, -4.0, 1.0)
PAD_YAW = 2.5


def _traj(horizon_s: float = 300.0, **plan) -> Trajectory:
    return Trajectory(DroneSpec("d0", PAD, PAD_YAW, TrajectorySpec(**plan)), horizon_s)


PLANS = {
    "loop": dict(shape="loop", centre_m=(100.0, 50.0), radius_m=80.0, wobble_rad=0.05),
    "loop_cw": dict(shape="loop", centre_m=(-50.0, 0.0), radius_m=40.0, clockwise=True),
    "lawnmower": dict(
        shape="lawnmower",
        centre_m=(20.0, 20.0),
        lanes=3,
        lane_length_m=60.0,
        lane_spacing_m=15.0,
        heading_rad=0.7,
        speed_m_s=6.0,
    ),
    "waypoints": dict(
        shape="waypoints", waypoints_m=((40.0, 0.0, 30.0), (40.0, 40.0, 60.0), (0.0, 40.0, 45.0))
    ),
    "static": dict(shape="static"),
}


@pytest.mark.parametrize("name", list(PLANS))
def test_starts_on_pad_and_moves_continuously(name):
    plan = PLANS[name]
    traj = _traj(**plan)
    spec = TrajectorySpec(**plan)
    t = np.linspace(0.0, 300.0, 300_001)  # 1 ms steps
    pos, yaw = traj.position_yaw(t)
    np.testing.assert_allclose(pos[0], PAD)
    assert math.isclose(yaw[0], PAD_YAW)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    vmax = max(spec.speed_m_s, spec.climb_rate_m_s)
    assert step.max() <= vmax * 1e-3 * (1 + 1e-9)
    dyaw = np.abs(np.angle(np.exp(1j * np.diff(yaw))))
    assert dyaw.max() <= max(spec.yaw_rate_rad_s, spec.speed_m_s / spec.radius_m) * 1e-3 * 1.001
    rot = traj.rotation(t[::1000])
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )


def test_loop_flies_the_circle_at_speed_and_altitude():
    traj = _traj(shape="loop", centre_m=(100.0, 50.0), radius_m=80.0, cruise_altitude_m=70.0)
    t = np.linspace(150.0, 250.0, 1001)  # well after the climb and the transit
    pos = traj.position(t)
    np.testing.assert_allclose(np.hypot(pos[:, 0] - 100.0, pos[:, 1] - 50.0), 80.0, atol=1e-9)
    np.testing.assert_allclose(pos[:, 2], 70.0)
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(t)
    np.testing.assert_allclose(speed, 10.0, rtol=1e-3)
    # the body x axis points along the velocity (yaw follows the tangent)
    rot = traj.rotation(t[:-1])
    vel = np.diff(pos, axis=0)
    cos = np.einsum("ni,ni->n", rot[:, :, 0], vel) / np.linalg.norm(vel, axis=1)
    assert cos.min() > 0.999


def test_climb_is_vertical_and_hold_is_still():
    spec = TrajectorySpec(cruise_altitude_m=31.0, climb_rate_m_s=3.0, hold_s=2.0)
    traj = _traj(cruise_altitude_m=31.0, climb_rate_m_s=3.0, hold_s=2.0)
    pos = traj.position(np.array([0.0, 1.9, 2.0 + 15.0 / 3.0, 2.0 + 30.0 / 3.0]))
    np.testing.assert_allclose(pos[:2], [PAD, PAD])
    np.testing.assert_allclose(pos[2], [PAD[0], PAD[1], 16.0], atol=1e-12)
    np.testing.assert_allclose(pos[3], [PAD[0], PAD[1], spec.cruise_altitude_m], atol=1e-12)


def test_lawnmower_stays_in_its_rectangle_and_covers_it():
    plan = PLANS["lawnmower"]
    traj = _traj(horizon_s=400.0, **plan)
    t = np.linspace(60.0, 400.0, 20_000)  # after reaching the first corner
    pos = traj.position(t)
    u = np.array([math.cos(0.7), math.sin(0.7)])
    v = np.array([-u[1], u[0]])
    rel = pos[:, :2] - np.array([20.0, 20.0])
    along, across = rel @ u, rel @ v
    assert along.min() > -1e-6 and along.max() < 60.0 + 1e-6
    assert across.min() > -1e-6 and across.max() < 30.0 + 1e-6
    assert along.max() > 59.0 and across.max() > 29.0


def test_waypoints_are_visited_in_cycles():
    traj = _traj(horizon_s=600.0, **PLANS["waypoints"])
    t = np.linspace(0.0, 600.0, 600_001)
    pos = traj.position(t)
    for wp in PLANS["waypoints"]["waypoints_m"]:
        d = np.linalg.norm(pos - np.array(wp), axis=1)
        hits = t[d < 1e-2]
        assert hits.size > 0 and hits.max() - hits.min() > 100.0  # visited more than once


def test_static_never_moves_and_never_tilts():
    traj = _traj(shape="static", wobble_rad=0.1)
    t = np.linspace(0.0, 1000.0, 101)
    pos, rot = traj.pose(t)
    np.testing.assert_allclose(pos, np.broadcast_to(PAD, pos.shape))
    np.testing.assert_allclose(rot, np.broadcast_to(rot[0], rot.shape))


def test_wobble_tilts_only_when_airborne():
    traj = _traj(wobble_rad=0.05)
    _, rot = traj.pose(np.array([1.0, 150.0, 157.0]))
    assert rot[0, 2, 2] == pytest.approx(1.0)  # on the pad: level
    tilt = np.arccos(np.clip(rot[1:, 2, 2], -1, 1))
    assert tilt.max() > 0.01 and tilt.max() < 0.08
