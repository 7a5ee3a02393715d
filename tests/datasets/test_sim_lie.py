"""The simulator's vectorised Lie helpers agree with GTSAM."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from rfgraph.datasets._lie import (
    expmap_se3,
    expmap_so3,
    inverse,
    matrix_from_quat,
    quat_from_matrix,
    rot_zyx,
)


@pytest.mark.parametrize("scale", [1e-8, 1e-3, 0.5, 3.0])
def test_expmap_se3_matches_gtsam(scale):
    rng = np.random.default_rng(1)
    xi = rng.normal(size=(20, 6)) * scale
    ours = expmap_se3(xi)
    for k in range(len(xi)):
        ref = gtsam.Pose3.Expmap(xi[k]).matrix()
        np.testing.assert_allclose(ours[k], ref, atol=1e-12)
    np.testing.assert_allclose(expmap_so3(xi[:, :3]), ours[:, :3, :3], atol=1e-15)


def test_quaternion_round_trip_and_gtsam_order():
    rng = np.random.default_rng(2)
    # rotations near every pivot case: identity, half-turns about each axis, random
    w = np.concatenate([rng.normal(size=(50, 3)), np.diag([np.pi - 1e-3] * 3), np.zeros((1, 3))])
    rot = expmap_so3(w)
    q = quat_from_matrix(rot)
    assert np.all(q[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(matrix_from_quat(q), rot, atol=1e-12)
    for k in range(len(w)):
        g = gtsam.Rot3(rot[k]).toQuaternion()  # gtsam gives (w, x, y, z) coefficients
        ref = np.array([g.x(), g.y(), g.z(), g.w()]) * np.sign(g.w() or 1.0)
        np.testing.assert_allclose(q[k], ref, atol=1e-9)


def test_rot_zyx_and_inverse():
    yaw, pitch, roll = np.array([0.3, -2.0]), np.array([0.1, 0.4]), np.array([-0.2, 1.0])
    ours = rot_zyx(yaw, pitch, roll)
    for k in range(2):
        ref = gtsam.Rot3.Ypr(yaw[k], pitch[k], roll[k]).matrix()
        np.testing.assert_allclose(ours[k], ref, atol=1e-14)
    t = expmap_se3(np.random.default_rng(3).normal(size=(5, 6)))
    np.testing.assert_allclose(inverse(t) @ t, np.broadcast_to(np.eye(4), (5, 4, 4)), atol=1e-12)
