"""Vectorised rotations and rigid transforms for the simulator (NumPy only, no GTSAM).

Conventions match GTSAM's ``Pose3``: a tangent vector is ``[omega (3, rad), v (3, m)]``
(rotation first), ``expmap_se3`` is ``Pose3.Expmap``, and a homogeneous transform ``a_T_b``
maps points of frame b into frame a. Quaternions are ``(qx, qy, qz, qw)`` with ``qw >= 0``.
Every function takes a leading batch dimension ``(n, ...)``.
"""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE_RAD = 1e-5
"""Below this rotation angle the series expansions are used (error far below 1e-15)."""


def skew(w: np.ndarray) -> np.ndarray:
    """(n, 3) vectors -> (n, 3, 3) cross-product matrices ``[w]x``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros((*w.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def expmap_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: (n, 3) rotation vectors (rad) -> (n, 3, 3) rotation matrices."""
    w = np.asarray(w, dtype=float)
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(w)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def expmap_se3(xi: np.ndarray) -> np.ndarray:
    """(n, 6) tangent vectors ``[omega, v]`` -> (n, 4, 4) transforms, as ``Pose3.Expmap``."""
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe**3)
    k = skew(w)
    k2 = k @ k
    jac = np.eye(3) + b[..., None, None] * k + c[..., None, None] * k2
    out = np.zeros((*xi.shape[:-1], 4, 4))
    out[..., :3, :3] = expmap_so3(w)
    out[..., :3, 3] = np.einsum("...ij,...j->...i", jac, v)
    out[..., 3, 3] = 1.0
    return out


def rot_z(yaw_rad: np.ndarray) -> np.ndarray:
    """(n,) angles -> (n, 3, 3) rotations about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    out = np.zeros((*np.shape(yaw_rad), 3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def rot_zyx(yaw_rad: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray) -> np.ndarray:
    """Aerospace convention ``Rz(yaw) Ry(pitch) Rx(roll)``, each (n,) -> (n, 3, 3)."""
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    out = np.empty((*np.shape(yaw_rad), 3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def transforms(p: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(n, 3) translations and (n, 3, 3) rotations -> (n, 4, 4) homogeneous transforms."""
    out = np.zeros((*p.shape[:-1], 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def inverse(t: np.ndarray) -> np.ndarray:
    """(n, 4, 4) rigid transforms -> their inverses."""
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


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
    """(n, 4) quaternions ``(x, y, z, w)`` (any norm) -> (n, 3, 3) rotations."""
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
