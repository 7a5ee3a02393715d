"""Quaternions ``(qx, qy, qz, qw)`` in NumPy, the order of the log format (and of
``rfgraph.graph.poses.pose3``, which builds GTSAM rotations from them).

NumPy only, so that the simulator (``rfgraph.datasets``) and the two-step baseline use the
same helpers without importing GTSAM. Every function takes a leading batch dimension
``(..., 4)`` / ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of (..., 4) xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        -1,
    )


def qconj(q: np.ndarray) -> np.ndarray:
    """The conjugate (the inverse rotation, for unit quaternions) of (..., 4) xyzw."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations -> (n, 4) unit quaternions ``(x, y, z, w)`` with ``w >= 0``.

    Shepperd's method: the largest of the four diagonal combinations is used as the pivot,
    so the result is accurate for every rotation.
    """
    r = np.asarray(rot, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    diag = np.stack([m00 + m11 + m22, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], -1)
    pivot = np.argmax(diag, axis=-1)
    q = np.empty((*r.shape[:-2], 4))
    s = np.sqrt(np.maximum(1.0 + np.take_along_axis(diag, pivot[..., None], -1)[..., 0], 0.0))
    s = 2.0 * s  # s = 4 * |pivot component|
    cases = (
        (
            (r[..., 2, 1] - r[..., 1, 2]),
            (r[..., 0, 2] - r[..., 2, 0]),
            (r[..., 1, 0] - r[..., 0, 1]),
            0.25 * s * s,
        ),
        (
            0.25 * s * s,
            (r[..., 0, 1] + r[..., 1, 0]),
            (r[..., 0, 2] + r[..., 2, 0]),
            (r[..., 2, 1] - r[..., 1, 2]),
        ),
        (
            (r[..., 0, 1] + r[..., 1, 0]),
            0.25 * s * s,
            (r[..., 1, 2] + r[..., 2, 1]),
            (r[..., 0, 2] - r[..., 2, 0]),
        ),
        (
            (r[..., 0, 2] + r[..., 2, 0]),
            (r[..., 1, 2] + r[..., 2, 1]),
            0.25 * s * s,
            (r[..., 1, 0] - r[..., 0, 1]),
        ),
    )
    for k, (x, y, z, w) in enumerate(cases):
        sel = pivot == k
        q[sel] = np.stack([x[sel], y[sel], z[sel], w[sel]], -1) / s[sel, None]
    q *= np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions ``(x, y, z, w)`` (any norm) -> (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out
