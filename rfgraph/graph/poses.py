"""Poses from records (position + quaternion) and between stamps (constant twist)."""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence

import gtsam
import numpy as np


def pose3(position: Sequence[float], quat_xyzw: Sequence[float]) -> gtsam.Pose3:
    """A Pose3 from a position and a quaternion (qx, qy, qz, qw)."""
    qx, qy, qz, qw = quat_xyzw
    return gtsam.Pose3(gtsam.Rot3.Quaternion(qw, qx, qy, qz), np.asarray(position, dtype=float))


def xyzw(rot: gtsam.Rot3) -> np.ndarray:
    """The quaternion (qx, qy, qz, qw) of a rotation (the inverse of :func:`pose3`'s)."""
    q = rot.toQuaternion()
    # gtsam's stub types toQuaternion() through Rot3.Quaternion (a method), not the class.
    return np.array([q.x(), q.y(), q.z(), q.w()])  # type: ignore[attr-defined]


def interpolate_pose(p0: gtsam.Pose3, p1: gtsam.Pose3, alpha: float) -> gtsam.Pose3:
    """The pose a fraction ``alpha`` of the way from ``p0`` to ``p1`` at constant twist."""
    return p0.compose(gtsam.Pose3.Expmap(alpha * gtsam.Pose3.Logmap(p0.between(p1))))


def pose_at(
    stamps: Sequence[float], pose_of: Callable[[int], gtsam.Pose3], stamp: float
) -> gtsam.Pose3:
    """The pose at ``stamp`` of a track whose i-th pose (``pose_of(i)``) is at ``stamps[i]``
    (ascending): interpolated at constant twist between the two around it, the end pose
    outside the span."""
    i = bisect.bisect_left(stamps, stamp)
    if i == len(stamps):
        return pose_of(i - 1)
    if i == 0 or stamps[i] == stamp:
        return pose_of(i)
    t0, t1 = stamps[i - 1], stamps[i]
    return interpolate_pose(pose_of(i - 1), pose_of(i), (stamp - t0) / (t1 - t0))
