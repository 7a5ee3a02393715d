"""Where a receiver's antenna is, and how a distance to it moves with the pose.

Pure NumPy, shared by every measurement model in this package. A pose is given as its 4x4
homogeneous matrix ``base_T_body`` (``gtsam.Pose3.matrix()``); the antenna sits at
``body_t_antenna`` (metres, body frame; the body origin when none is given), so in the base
frame it is at ``p = t + R @ body_t_antenna``.

Tangent convention (GTSAM ``Pose3``): a perturbation ``xi = [omega (rad), v (m)]`` moves the pose
to ``base_T_body @ Exp(xi)``, so to first order ``dp/dxi = R @ [-[l]x | I]`` with ``l`` the lever
arm. The distance ``r = |x - p|`` to a point ``x`` then has ``dr/dxi = -u^T R [-[l]x | I]`` and
``dr/dx = u^T`` with ``u = (x - p) / r``.

Degenerate geometry: when ``r < MIN_DISTANCE_M`` (a point exactly at the antenna) the distance
has no derivative; ``u`` is taken as the zero vector there (the minimum-norm subgradient of the
norm at its cusp). Residuals and Jacobians stay finite, the measurement then carries no
first-order information, and no NaN ever reaches the solver.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TypeAlias, cast

import numpy as np

from rfgraph.errors import ConfigError

MIN_DISTANCE_M = 1e-12
"""Below this distance (metres) the unit vector to a point is taken as zero."""

Matrix4: TypeAlias = Sequence[Sequence[float]]
"""A 4x4 homogeneous pose as rows of floats (``Pose3.matrix().tolist()``) or an array."""

Vec3: TypeAlias = Sequence[float]


def range_terms(
    base_T_body: Matrix4, base_p_point: Vec3, body_t_antenna: Vec3 | None
) -> tuple[float, list[float], tuple[float, float, float]]:
    """Distance from an antenna to a point and its Jacobians: the building block of every model.

    Written on plain floats: on 3-vectors this is several times faster than NumPy, and it runs
    once per receiver in every factor callback.

    Args:
        base_T_body: 4x4 pose of the receiver's body in the base frame (rows).
        base_p_point: (3,) point in the base frame, metres.
        body_t_antenna: (3,) lever arm, metres, body frame, or ``None`` for the body origin.

    Returns:
        ``(r, dr_dpose, dr_dpoint)``: distance in metres, its derivative w.r.t. the pose
        tangent ``[omega, v]`` (6 floats) and w.r.t. the point (3 floats, the unit vector ``u``,
        zero below :data:`MIN_DISTANCE_M`).
    """
    row0, row1, row2 = base_T_body[0], base_T_body[1], base_T_body[2]
    r00, r01, r02, px = row0[0], row0[1], row0[2], row0[3]
    r10, r11, r12, py = row1[0], row1[1], row1[2], row1[3]
    r20, r21, r22, pz = row2[0], row2[1], row2[2], row2[3]
    if body_t_antenna is not None:
        lx, ly, lz = body_t_antenna
        px += r00 * lx + r01 * ly + r02 * lz
        py += r10 * lx + r11 * ly + r12 * lz
        pz += r20 * lx + r21 * ly + r22 * lz
    dx = base_p_point[0] - px
    dy = base_p_point[1] - py
    dz = base_p_point[2] - pz
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    if r < MIN_DISTANCE_M:
        return r, [0.0] * 6, (0.0, 0.0, 0.0)
    ux, uy, uz = dx / r, dy / r, dz / r
    # w = R^T u; dr/dv = -w^T; dr/domega = -w^T (-[l]x) = (w x l)^T.
    wx = r00 * ux + r10 * uy + r20 * uz
    wy = r01 * ux + r11 * uy + r21 * uz
    wz = r02 * ux + r12 * uy + r22 * uz
    if body_t_antenna is None:
        return r, [0.0, 0.0, 0.0, -wx, -wy, -wz], (ux, uy, uz)
    jac = [wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx, -wx, -wy, -wz]
    return r, jac, (ux, uy, uz)


def antenna_point(base_T_body: Matrix4, body_t_antenna: Vec3 | None) -> list[float]:
    """Antenna position in the base frame (3 floats, metres), on plain floats."""
    row0, row1, row2 = base_T_body[0], base_T_body[1], base_T_body[2]
    if body_t_antenna is None:
        return [row0[3], row1[3], row2[3]]
    lx, ly, lz = body_t_antenna
    return [
        row0[3] + row0[0] * lx + row0[1] * ly + row0[2] * lz,
        row1[3] + row1[0] * lx + row1[1] * ly + row1[2] * lz,
        row2[3] + row2[0] * lx + row2[1] * ly + row2[2] * lz,
    ]


def antenna_position(base_T_body: Matrix4, body_t_antenna: Vec3 | None) -> np.ndarray:
    """Antenna position (3,) in the base frame, metres."""
    m = np.asarray(base_T_body, dtype=float)
    if body_t_antenna is None:
        return m[:3, 3].copy()
    return m[:3, 3] + m[:3, :3] @ np.asarray(body_t_antenna, dtype=float)


def as_rows(base_T_body: Matrix4, where: str) -> list[list[float]]:
    """A 4x4 pose matrix as nested float lists, or ConfigError if it is not 4x4 and finite."""
    m = np.asarray(base_T_body, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ConfigError(f"{where}: a pose must be a finite 4x4 matrix, got shape {m.shape}")
    return m.tolist()


def as_point(base_p_point: Vec3, where: str) -> list[float]:
    """A (3,) point as a float list, or ConfigError."""
    p = np.asarray(base_p_point, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{where}: a point must be 3 finite numbers (m), got {base_p_point!r}")
    return p.tolist()


def lever_arms(
    body_t_antenna: object, n_receivers: int, where: str
) -> list[tuple[float, float, float] | None]:
    """Per-receiver lever arms from the ``body_t_antenna`` argument of a factor.

    Args:
        body_t_antenna: ``None`` (every antenna at its body origin), one (3,) lever arm shared by
            every receiver, or one row per receiver, (n_receivers, 3), in the factor's key order.
            Rows may be ``None``. Metres, body frame.
        n_receivers: Number of poses the factor involves.
        where: Name of the factor, for the error message.

    Returns:
        One entry per receiver: a tuple of 3 floats, or ``None`` for a zero lever arm.

    Raises:
        ConfigError: Wrong shape or a non-finite entry.
    """
    if body_t_antenna is None:
        return [None] * n_receivers
    if type(body_t_antenna) is tuple and len(body_t_antenna) == 3:
        if all(type(x) is float for x in body_t_antenna):  # one arm of plain floats: no NumPy
            return [_lever_arm(body_t_antenna, where)] * n_receivers
    # Anything else is taken as an iterable of rows (a non-iterable raises TypeError here).
    rows: list[object] = list(cast(Iterable[object], body_t_antenna))
    if len(rows) == 3 and all(_is_number(x) for x in rows):
        one = body_t_antenna if type(body_t_antenna) is tuple else rows
        rows = [one] * n_receivers
    if len(rows) != n_receivers:
        raise ConfigError(
            f"{where}: body_t_antenna must be (3,) or ({n_receivers}, 3) metres, "
            f"got {body_t_antenna!r}"
        )
    return [_lever_arm(row, where) for row in rows]


def _is_number(x: object) -> bool:
    return isinstance(x, int | float | np.number) and not isinstance(x, bool)


def _lever_arm(row: object, where: str) -> tuple[float, float, float] | None:
    if row is None:
        return None
    if type(row) is tuple and len(row) == 3 and all(type(x) is float for x in row):
        # the assembler's levers (sparse keyframes): plain floats, no NumPy round trip
        if not all(math.isfinite(x) for x in row):
            raise ConfigError(f"{where}: a lever arm must be 3 finite numbers (m), got {row!r}")
        return row if any(row) else None
    try:
        arm = np.array(row, dtype=float)
    except (TypeError, ValueError):
        arm = np.empty(0)
    if arm.shape != (3,) or not np.all(np.isfinite(arm)):
        raise ConfigError(f"{where}: a lever arm must be 3 finite numbers (m), got {row!r}")
    if not np.any(arm):
        return None
    return (float(arm[0]), float(arm[1]), float(arm[2]))
