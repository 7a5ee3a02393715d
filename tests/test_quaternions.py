"""The NumPy quaternion helpers agree with GTSAM's rotations."""

from __future__ import annotations

import gtsam
import numpy as np

from rfgraph.graph.poses import xyzw
from rfgraph.quaternions import matrix_from_quat, qconj, qmul, quat_from_matrix


def test_the_hamilton_product_composes_rotations_as_gtsam_does():
    rng = np.random.default_rng(3)
    for _ in range(20):
        ra, rb = (gtsam.Rot3.Expmap(rng.normal(size=3)) for _ in range(2))
        q = qmul(xyzw(ra), xyzw(rb))
        np.testing.assert_allclose(matrix_from_quat(q), ra.compose(rb).matrix(), atol=1e-12)
        ident = qmul(xyzw(ra), qconj(xyzw(ra)))
        np.testing.assert_allclose(ident, [0.0, 0.0, 0.0, 1.0], atol=1e-12)


def test_matrix_and_quaternion_round_trip_in_a_batch():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(10, 4))
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0) / np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(quat_from_matrix(matrix_from_quat(q)), q, atol=1e-12)
