"""The way home: the vector from a drone to the base origin, with its uncertainty.

What a drone without GPS needs to fly back is this vector: how far (``distance_m``), which
way relative to where it points (``bearing_deg``), how far up or down (``elevation_deg``),
and how sure the team is of each. It follows from the drone's pose in the base frame and the
pose's 6x6 marginal covariance by first-order propagation; pure NumPy, a few microseconds, so
the online estimator gives it at every update.

Conventions (GTSAM's): a pose covariance is over the body-frame tangent ``[rotation (3, rad),
translation (3, m)]``, the pose perturbed as ``base_T_body @ Exp(xi)``, so the base-frame
position moves by ``base_R_body @ xi[3:]``. The heading frame is the base frame turned by the
drone's yaw about base +z (z up): its x axis is the drone's nose projected on the horizontal.
A bearing is measured from the nose, counter-clockwise seen from above (home on the drone's
left is +90 degrees), in (-180, 180].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_GENERATORS = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ]
)
"""[e_i]x for the three axes: the derivatives of a rotation R Exp(w) are R @ _GENERATORS[i]."""


@dataclass(frozen=True)
class HomeVector:
    """The vector from a drone to the base origin, at one pose.

    Attributes:
        base_v_home_m: (3,) the vector from the drone to the base origin, base axes, metres.
        covariance_m2: (3, 3) its covariance, base axes, square metres.
        heading_v_home_m: (3,) the same vector in the drone's heading frame, metres.
        distance_m: its length, metres.
        sigma_distance_m: standard deviation of the distance, metres.
        bearing_deg: direction of home from the drone's nose, counter-clockwise from above.
        sigma_bearing_deg: its standard deviation (position and yaw), degrees.
        elevation_deg: angle of home above the drone's horizontal (negative: below).
    """

    base_v_home_m: np.ndarray
    covariance_m2: np.ndarray
    heading_v_home_m: np.ndarray
    distance_m: float
    sigma_distance_m: float
    bearing_deg: float
    sigma_bearing_deg: float
    elevation_deg: float

    def to_dict(self) -> dict[str, object]:
        """The report.json form (plain floats and lists)."""
        return {
            "distance_m": self.distance_m,
            "sigma_distance_m": self.sigma_distance_m,
            "bearing_deg": self.bearing_deg,
            "sigma_bearing_deg": self.sigma_bearing_deg,
            "elevation_deg": self.elevation_deg,
            "base_v_home_m": [float(v) for v in self.base_v_home_m],
            "heading_v_home_m": [float(v) for v in self.heading_v_home_m],
            "covariance_m2": [[float(v) for v in row] for row in self.covariance_m2],
        }


def home_vector(base_T_body: np.ndarray, covariance: np.ndarray | None) -> HomeVector:
    """The home vector of a drone at pose ``base_T_body`` with marginal ``covariance``.

    Args:
        base_T_body: (4, 4) the drone's pose in the base frame.
        covariance: (6, 6) the pose's marginal covariance (GTSAM's convention, see the
            module docstring), or None: then the covariance and sigmas are NaN.

    Returns:
        The :class:`HomeVector`. Straight above or below the base the bearing is 0 and its
        sigma NaN; at the base origin itself the elevation is 0 and so are the others.
    """
    T = np.asarray(base_T_body, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    v = -t
    yaw = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    heading_v = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
    distance = float(np.linalg.norm(v))
    horizontal2 = float(v[0] ** 2 + v[1] ** 2)
    bearing = elevation = 0.0
    if horizontal2 > 0:
        bearing = _wrap_deg(math.degrees(math.atan2(heading_v[1], heading_v[0])))
    if distance > 0:
        elevation = math.degrees(math.atan2(v[2], math.sqrt(horizontal2)))
    if covariance is None:
        nan3 = np.full((3, 3), np.nan)
        return HomeVector(v, nan3, heading_v, distance, math.nan, bearing, math.nan, elevation)
    P = np.asarray(covariance, dtype=float)
    # d v / d xi: the position moves by R dxi[3:], the home vector the opposite way.
    J_v = np.hstack([np.zeros((3, 3)), -R])
    cov_v = J_v @ P @ J_v.T
    cov_v = 0.5 * (cov_v + cov_v.T)
    sigma_distance = math.nan
    if distance > 0:
        g = v / distance
        sigma_distance = math.sqrt(max(float(g @ cov_v @ g), 0.0))
    sigma_bearing = math.nan
    if horizontal2 > 0:
        # bearing = azimuth(v) - yaw; yaw = atan2(R10, R00) moves with R Exp(w) as dR = R [w]x
        dR = R @ _GENERATORS  # (3, 3, 3): dR/dw_i
        denom = R[0, 0] ** 2 + R[1, 0] ** 2
        j_yaw = (R[0, 0] * dR[:, 1, 0] - R[1, 0] * dR[:, 0, 0]) / max(denom, 1e-300)
        j_az = np.array([-v[1], v[0], 0.0]) / horizontal2
        J_b = np.concatenate([-j_yaw, np.zeros(3)]) + j_az @ J_v
        sigma_bearing = math.degrees(math.sqrt(max(float(J_b @ P @ J_b), 0.0)))
    return HomeVector(
        v, cov_v, heading_v, distance, sigma_distance, bearing, sigma_bearing, elevation
    )


def home_at(
    base_p_body_m: np.ndarray, base_q_body_xyzw: np.ndarray, covariance: np.ndarray | None
) -> HomeVector:
    """:func:`home_vector` of a pose given as a position and a quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(base_q_body_xyzw, dtype=float) / np.linalg.norm(base_q_body_xyzw)
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = base_p_body_m
    return home_vector(T, covariance)


def covariance_after(covariance: np.ndarray, body_T_offset: np.ndarray) -> np.ndarray:
    """The 6x6 covariance of ``base_T_body @ body_T_offset`` from that of ``base_T_body``
    (the offset taken as exact: the odometry between a keyframe and the newest message).

    With both covariances in their own body frames, xi' = Ad(offset^-1) xi."""
    off = np.asarray(body_T_offset, dtype=float)
    Ri = off[:3, :3].T
    ti = -Ri @ off[:3, 3]
    tx = np.array([[0.0, -ti[2], ti[1]], [ti[2], 0.0, -ti[0]], [-ti[1], ti[0], 0.0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = Ri
    Ad[3:, :3] = tx @ Ri
    Ad[3:, 3:] = Ri
    P = np.asarray(covariance, dtype=float)
    return Ad @ P @ Ad.T


def _wrap_deg(angle_deg: float) -> float:
    """An angle in (-180, 180] degrees."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0
