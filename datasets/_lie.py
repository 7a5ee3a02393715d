"""Vectorised rotations and rigid transforms for the simulator (NumPy only, no GTSAM).

Conventions match GTSAM's ``Pose3``: a tangent vector is ``[omega (3, rad), v (3, m)]``
(rotation first), ``expmap_se3`` is ``Pose3.Expmap``, and a homogeneous transform ``a_T_b``
maps points of frame b into frame a. Quaternions are ``(qx, qy, qz, qw)`` with ``qw >= 0``.
Every function takes a leading batch dimension ``(n, ...)``. The quaternion helpers are
:mod:`rfgraph.quaternions` (NumPy only, shared with the two-step baseline), re-exported here.
"""

from __future__ import annotations

import numpy as np

from rfgraph.quaternions import matrix_from_quat, quat_from_matrix

__all__ = [
    "expmap_se3",
    "expmap_so3",
    "inverse",
    "matrix_from_quat",
    "quat_from_matrix",
    "rot_zyx",
    "skew",
    "transforms",
]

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
