"""Analytic drone trajectories: the true pose ``base_T_body(t)`` at any time, vectorised.

A :class:`Trajectory` is a chain of segments (hold, straight line, turn in place, circular
arc) built from a :class:`~rfgraph.datasets.scenario.DroneSpec`. Position and yaw are
continuous in time (turns happen in place), so a measurement at any stamp uses the exact
true pose at that stamp. The body frame is x forward, z up; orientation is
``Rz(yaw) Ry(pitch) Rx(roll)`` with roll and pitch a slow sway of ``wobble_rad`` while the
drone is airborne (zero on the pad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._lie import rot_zyx, transforms
from .scenario import DroneSpec, TrajectorySpec

WOBBLE_PERIODS_S = (7.3, 11.9)
"""Periods of the roll and pitch sway, s (incommensurate so the sway never repeats)."""

WOBBLE_FULL_HEIGHT_M = 5.0
"""Height above the pad at which the sway reaches its full amplitude, m."""

_EPS_M = 1e-9


@dataclass(frozen=True)
class _Segment:
    """One piece of the path: position and yaw as functions of local time ``tau`` (s).

    kind "line": ``p0 -> p1`` over ``duration`` at constant yaw ``yaw0``;
    kind "turn": at ``p0``, yaw from ``yaw0`` by ``dyaw`` over ``duration``;
    kind "hold": at ``p0`` with ``yaw0`` (any duration, possibly infinite);
    kind "arc": circle of ``radius`` around ``p1`` (its z is the altitude) from angle
    ``yaw0`` (polar angle, rad) at angular rate ``dyaw`` (rad/s, signed).
    """

    kind: str
    t0: float
    duration: float
    p0: tuple[float, float, float]
    p1: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw0: float = 0.0
    dyaw: float = 0.0
    radius: float = 0.0

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) local times (s) -> (n, 3) positions (m), (n,) yaws (rad)."""
        n = tau.shape[0]
        p0 = np.asarray(self.p0)
        if self.kind == "arc":
            ang = self.yaw0 + self.dyaw * tau
            c = np.asarray(self.p1)
            pos = np.stack([c[0] + self.radius * np.cos(ang), c[1] + self.radius * np.sin(ang)], -1)
            pos = np.concatenate([pos, np.full((n, 1), c[2])], -1)
            return pos, ang + math.copysign(math.pi / 2, self.dyaw)
        frac = np.clip(tau / self.duration, 0.0, 1.0) if self.duration > 0 else np.zeros(n)
        if self.kind == "line":
            pos = p0 + frac[:, None] * (np.asarray(self.p1) - p0)
            return pos, np.full(n, self.yaw0)
        if self.kind == "turn":
            return np.broadcast_to(p0, (n, 3)).copy(), self.yaw0 + frac * self.dyaw
        return np.broadcast_to(p0, (n, 3)).copy(), np.full(n, self.yaw0)


class _PathBuilder:
    """Appends segments from the current state (time, position, yaw)."""

    def __init__(self, p: tuple[float, float, float], yaw: float, yaw_rate: float) -> None:
        self.t, self.p, self.yaw, self.yaw_rate = 0.0, p, yaw, yaw_rate
        self.segments: list[_Segment] = []

    def _add(self, seg: _Segment) -> None:
        self.segments.append(seg)
        self.t += seg.duration

    def hold(self, duration: float) -> None:
        if duration > 0:
            self._add(_Segment("hold", self.t, duration, self.p, yaw0=self.yaw))

    def turn_to(self, yaw: float) -> None:
        d = math.remainder(yaw - self.yaw, 2 * math.pi)
        if abs(d) > 1e-12:
            self._add(
                _Segment("turn", self.t, abs(d) / self.yaw_rate, self.p, yaw0=self.yaw, dyaw=d)
            )
            self.yaw += d

    def line_to(self, p: tuple[float, float, float], speed: float, face: bool = True) -> None:
        delta = np.subtract(p, self.p)
        length = float(np.linalg.norm(delta))
        if length < _EPS_M:
            return
        if face and math.hypot(delta[0], delta[1]) > 1e-6:
            self.turn_to(math.atan2(delta[1], delta[0]))
        self._add(_Segment("line", self.t, length / speed, self.p, p, yaw0=self.yaw))
        self.p = p

    def arc_forever(
        self, centre: tuple[float, float], radius: float, speed: float, cw: bool
    ) -> None:
        ang = math.atan2(self.p[1] - centre[1], self.p[0] - centre[0])
        rate = (-1.0 if cw else 1.0) * speed / radius
        self.turn_to(ang + math.copysign(math.pi / 2, rate))
        c = (centre[0], centre[1], self.p[2])
        self._add(_Segment("arc", self.t, math.inf, self.p, c, yaw0=ang, dyaw=rate, radius=radius))

    def hold_forever(self) -> None:
        self._add(_Segment("hold", self.t, math.inf, self.p, yaw0=self.yaw))


def _pattern_points(spec: TrajectorySpec) -> list[tuple[float, float, float]]:
    """The corner points a lawnmower or waypoint plan visits in one cycle."""
    if spec.shape == "waypoints":
        return list(spec.waypoints_m)
    ux, uy = math.cos(spec.heading_rad), math.sin(spec.heading_rad)
    vx, vy = -uy, ux
    x0, y0 = spec.centre_m
    z = spec.cruise_altitude_m
    pts = []
    for lane in range(spec.lanes):
        ends = (0.0, spec.lane_length_m) if lane % 2 == 0 else (spec.lane_length_m, 0.0)
        off = lane * spec.lane_spacing_m
        for a in ends:
            pts.append((x0 + a * ux + off * vx, y0 + a * uy + off * vy, z))
    return pts + pts[-2:0:-1]  # forth then back: a closed cycle


def _build(drone: DroneSpec, horizon_s: float) -> list[_Segment]:
    spec = drone.trajectory
    b = _PathBuilder(drone.pad_m, drone.pad_yaw_rad, spec.yaw_rate_rad_s)
    b.hold(spec.hold_s)
    if spec.shape == "static":
        b.hold_forever()
        return b.segments
    px, py, _ = drone.pad_m
    b.line_to((px, py, spec.cruise_altitude_m), spec.climb_rate_m_s, face=False)
    if spec.shape == "loop":
        cx, cy = spec.centre_m
        ang = math.atan2(py - cy, px - cx) if math.hypot(px - cx, py - cy) > 1e-9 else 0.0
        entry = (cx + spec.radius_m * math.cos(ang), cy + spec.radius_m * math.sin(ang), b.p[2])
        b.line_to(entry, spec.speed_m_s)
        b.arc_forever(spec.centre_m, spec.radius_m, spec.speed_m_s, spec.clockwise)
        return b.segments
    points = _pattern_points(spec)
    t_cycle_start = -1.0
    while b.t <= horizon_s and b.t > t_cycle_start:  # stop when a cycle adds no time
        t_cycle_start = b.t
        for p in points:
            b.line_to(p, spec.speed_m_s)
            if b.t > horizon_s:
                break
    b.hold_forever()
    return b.segments


class Trajectory:
    """The true pose of one drone as an analytic function of time.

    Args:
        drone: the drone and its flight plan.
        horizon_s: the plan is laid out at least until this time, s (after the last
            segment of a finite pattern the drone hovers).
    """

    def __init__(self, drone: DroneSpec, horizon_s: float) -> None:
        self.drone = drone
        self._segments = _build(drone, horizon_s)
        self._starts = np.array([s.t0 for s in self._segments])

    def position_yaw(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) times (s) -> (n, 3) base-frame positions (m), (n,) yaws (rad)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        idx = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, None)
        pos = np.empty((t.shape[0], 3))
        yaw = np.empty(t.shape[0])
        for k in np.unique(idx):
            sel = idx == k
            seg = self._segments[k]
            pos[sel], yaw[sel] = seg.evaluate(np.maximum(t[sel] - seg.t0, 0.0))
        return pos, yaw

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """(n,) times (s) -> (n, 3) base-frame positions ``base_p_body`` (m)."""
        return self.position_yaw(t_s)[0]

    def rotation(self, t_s: np.ndarray) -> np.ndarray:
        """(n,) times (s) -> (n, 3, 3) orientations ``base_R_body``."""
        return self.pose(t_s)[1]

    def pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) times (s) -> (n, 3) positions (m) and (n, 3, 3) rotations ``base_R_body``."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        pos, yaw = self.position_yaw(t)
        amp = self.drone.trajectory.wobble_rad
        if amp > 0:
            lift = pos[:, 2] - self.drone.pad_m[2]
            env = amp * np.clip(lift / WOBBLE_FULL_HEIGHT_M, 0.0, 1.0)
            roll = env * np.sin(2 * np.pi * t / WOBBLE_PERIODS_S[0])
            pitch = env * np.sin(2 * np.pi * t / WOBBLE_PERIODS_S[1])
        else:
            roll = pitch = np.zeros_like(t)
        return pos, rot_zyx(yaw, pitch, roll)

    def transforms(self, t_s: np.ndarray) -> np.ndarray:
        """(n,) times (s) -> (n, 4, 4) homogeneous ``base_T_body``."""
        return transforms(*self.pose(t_s))
