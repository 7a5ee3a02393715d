"""FDOA (log format v1.2): the difference of two receivers' Doppler shifts of one emission.

Model. Receiver i at antenna ``p_i`` moves at ``v_i`` (base frame); ``u_i = (p_i − e) / |p_i − e|``
is the unit vector from the emitter to it, and ``ṙ_i = u_i · v_i`` its range rate (m/s). The
log's ``fdoa = −(carrier/c)·(ṙ_a − ṙ_b) − carrier·(β_a − β_b)`` (Hz) is, divided by
``−carrier/c``, a range-rate difference: the time derivative of TDOA's ``c·tdoa``::

    rate_difference_m_s = −fdoa_hz · c / carrier_hz = ṙ_a − ṙ_b + c·β_a − c·β_b

The residual here is in m/s (``r = ṙ_a − ṙ_b + x_a[1] − x_b[1] − rate_difference_m_s``),
because the receiver-clock state of :mod:`rfgraph.factors.clock` is ``[c·δ, c·β]`` in m and
m/s: its rate enters with a Jacobian of ±1 instead of ``carrier/c``. In Hz the clock term is
``−(carrier/c)·(x_a[1] − x_b[1])``, the same thing. A receiver's clock is given as the same
:data:`rfgraph.factors.clock.ClockReads` as a TDOA's; only the rate component is read (it is
constant between states), so ``dt_s`` does not enter. Empty reads: the base clock (β = 0).

Velocity. A receiver's velocity is not a constant of the factor but nuisance variables: its
odometry's measured body-frame velocities, one ``Point3`` per Odometry message, each held by
its own prior (:func:`velocity_prior_factor`). At the measurement's stamp the body velocity is
a weighted sum of them (``(key, weight)`` reads: the linear interpolation between the two
messages around the stamp, or one read of weight 1), rotated into the base frame by the pose:
``v = R · key_R_body · Σ w_j v_j``. ``key_R_body`` is the body at the stamp relative to the
pose variable the factor is on (sparse keyframes; identity when the pose is at the stamp).
This makes the velocity error what it is: shared by every FDOA of that drone near that
Odometry message, whatever the emitter and the partner, and independent between messages.

Jacobians (GTSAM tangent ``[ω, t]``, see :mod:`rfgraph.factors.antenna`): with
``a = Rᵀ (v − u (u·v)) / r`` and ``b = Rᵀ u``, ``w = key_R_body Σ w_j v_j`` and ``l`` the
lever arm, ``dṙ/dω = (l × a + w × b)ᵀ``, ``dṙ/dt = aᵀ``, ``dṙ/de = −(v − u(u·v))ᵀ / r``,
``dṙ/dv_j = w_j bᵀ key_R_body``. At ``r`` below :data:`MIN_DISTANCE_M` (an emitter at the
antenna) the range rate has no derivative: ``u`` is taken as zero, as for ranges.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeAlias

import gtsam
import numpy as np

from rfgraph.errors import RecordError
from rfgraph.factors._checks import distinct_keys, finite
from rfgraph.factors.antenna import MIN_DISTANCE_M, Matrix4, Vec3, as_point, as_rows
from rfgraph.factors.clock import ClockReads
from rfgraph.factors.noise import RobustKernel, noise_model
from rfgraph.model import SPEED_OF_LIGHT_M_S

VelocityRead: TypeAlias = tuple[int, float]
"""``(key of a body-velocity variable (Point3, m/s), weight)``."""

VelocityReads: TypeAlias = Sequence[VelocityRead]
"""A receiver's body velocity at a stamp: ``Σ weight · variable`` (one or two reads)."""


def rate_difference_m_s(fdoa_hz: float, carrier_hz: float) -> float:
    """``−fdoa · c / carrier``: the measured ``ṙ_a − ṙ_b (+ c·β_a − c·β_b)``, m/s."""
    return -fdoa_hz * SPEED_OF_LIGHT_M_S / carrier_hz


def rate_sigma_m_s(sigma_hz: float, carrier_hz: float) -> float:
    """An FDOA sigma (Hz) as a range-rate-difference sigma, m/s."""
    return sigma_hz * SPEED_OF_LIGHT_M_S / carrier_hz


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def range_rate_terms(
    base_T_body: np.ndarray | Matrix4,
    base_p_emitter: np.ndarray,
    key_v_body: np.ndarray,
    body_t_antenna: Vec3 | None = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """``ṙ = u · R w`` of one receiver and its Jacobians.

    Args:
        base_T_body: 4x4 pose of the receiver (the pose variable).
        base_p_emitter: (3,) emitter position, metres, base frame.
        key_v_body: (3,) ``w``: the receiver's velocity in the pose variable's body frame, m/s.
        body_t_antenna: (3,) lever arm of the antenna, metres, body frame, or None.

    Returns:
        ``(ṙ (m/s), dṙ/dpose (6,), dṙ/demitter (3,), dṙ/dw (3,))``.
    """
    m = np.asarray(base_T_body, dtype=float)
    rot = m[:3, :3]
    lever = np.zeros(3) if body_t_antenna is None else np.asarray(body_t_antenna, dtype=float)
    p = m[:3, 3] + rot @ lever
    d = p - base_p_emitter
    r = math.sqrt(float(d @ d))
    w = np.asarray(key_v_body, dtype=float)
    v = rot @ w
    if r < MIN_DISTANCE_M:
        return 0.0, np.zeros(6), np.zeros(3), np.zeros(3)
    u = d / r
    rate = float(u @ v)
    v_perp = (v - u * rate) / r
    a = rot.T @ v_perp
    b = rot.T @ u
    j_pose = np.concatenate([np.cross(lever, a) + np.cross(w, b), a])
    return rate, j_pose, -v_perp, b


def _rate_terms(
    T: list[list[float]], e: list[float], w: list[float], lever: Vec3 | None
) -> tuple[float, list[float], list[float], list[float]]:
    """:func:`range_rate_terms` on plain floats (the factor's hot path: NumPy's cross and
    small products cost more than the model on 3-vectors). Same returns, as lists."""
    r00, r01, r02, tx = T[0][0], T[0][1], T[0][2], T[0][3]
    r10, r11, r12, ty = T[1][0], T[1][1], T[1][2], T[1][3]
    r20, r21, r22, tz = T[2][0], T[2][1], T[2][2], T[2][3]
    lx, ly, lz = (0.0, 0.0, 0.0) if lever is None else (lever[0], lever[1], lever[2])
    dx = tx + r00 * lx + r01 * ly + r02 * lz - e[0]
    dy = ty + r10 * lx + r11 * ly + r12 * lz - e[1]
    dz = tz + r20 * lx + r21 * ly + r22 * lz - e[2]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    if r < MIN_DISTANCE_M:
        return 0.0, [0.0] * 6, [0.0] * 3, [0.0] * 3
    ux, uy, uz = dx / r, dy / r, dz / r
    wx, wy, wz = w
    vx = r00 * wx + r01 * wy + r02 * wz
    vy = r10 * wx + r11 * wy + r12 * wz
    vz = r20 * wx + r21 * wy + r22 * wz
    rate = ux * vx + uy * vy + uz * vz
    px, py, pz = (vx - ux * rate) / r, (vy - uy * rate) / r, (vz - uz * rate) / r
    ax = r00 * px + r10 * py + r20 * pz  # a = Rᵀ v_perp / r
    ay = r01 * px + r11 * py + r21 * pz
    az = r02 * px + r12 * py + r22 * pz
    bx = r00 * ux + r10 * uy + r20 * uz  # b = Rᵀ u
    by = r01 * ux + r11 * uy + r21 * uz
    bz = r02 * ux + r12 * uy + r22 * uz
    j_pose = [
        ly * az - lz * ay + wy * bz - wz * by,
        lz * ax - lx * az + wz * bx - wx * bz,
        lx * ay - ly * ax + wx * by - wy * bx,
        ax,
        ay,
        az,
    ]
    return rate, j_pose, [-px, -py, -pz], [bx, by, bz]


def fdoa_residual_and_jacobians(
    base_T_a: Matrix4,
    base_T_b: Matrix4,
    base_p_emitter: Vec3,
    rate_difference: float,
    velocity_a: Sequence[tuple[Sequence[float], float]],
    velocity_b: Sequence[tuple[Sequence[float], float]],
    key_R_body_a: np.ndarray | None = None,
    key_R_body_b: np.ndarray | None = None,
    rate_a_m_s: Sequence[float] = (),
    rate_b_m_s: Sequence[float] = (),
    body_t_antenna: Sequence[Sequence[float] | None] | None = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Residual (m/s) of one FDOA pair and its Jacobians, on plain arrays.

    ``r = ṙ_a − ṙ_b + Σ rate_a − Σ rate_b − rate_difference``.

    Args:
        base_T_a, base_T_b: 4x4 poses of receivers a and b.
        base_p_emitter: (3,) emitter, metres, base frame.
        rate_difference: :func:`rate_difference_m_s` of the measurement, m/s.
        velocity_a, velocity_b: each receiver's ``(body velocity (3,) m/s, weight)`` reads.
        key_R_body_a, key_R_body_b: 3x3 body-at-stamp rotation relative to the pose, or None.
        rate_a_m_s, rate_b_m_s: each receiver's clock-rate reads ``c·β`` (m/s); empty: base
            clock. Their Jacobians are +1 (a) and −1 (b).
        body_t_antenna: ``None`` or per receiver (a, b) a (3,) lever arm or None.

    Returns:
        ``(r, dr/dpose_a (6,), dr/dpose_b (6,), dr/demitter (3,), dr/dvelocity_a, dr/dvelocity_b)``
        with one (3,) row per velocity read.
    """
    where = "fdoa"
    e = np.asarray(as_point(base_p_emitter, where))
    arms = [None, None] if body_t_antenna is None else list(body_t_antenna)
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    sides = ((base_T_a, velocity_a, key_R_body_a), (base_T_b, velocity_b, key_R_body_b))
    for pose, reads, key_R in sides:
        k_R = np.eye(3) if key_R is None else np.asarray(key_R, dtype=float)
        body_v = sum((wt * np.asarray(x, dtype=float) for x, wt in reads), np.zeros(3))
        out.append((np.asarray(as_rows(pose, where), dtype=float), k_R, body_v))
    (ma, ra, va), (mb, rb, vb) = out
    rate_a, ja, jea, jwa = range_rate_terms(ma, e, ra @ va, arms[0])
    rate_b, jb, jeb, jwb = range_rate_terms(mb, e, rb @ vb, arms[1])
    r = rate_a - rate_b + sum(rate_a_m_s) - sum(rate_b_m_s) - float(rate_difference)
    j_va = [wt * (jwa @ ra) for _, wt in velocity_a]
    j_vb = [-wt * (jwb @ rb) for _, wt in velocity_b]
    return r, ja, -jb, jea - jeb, j_va, j_vb


def fdoa_factor(
    key_a: int,
    key_b: int,
    key_emitter: int,
    rate_difference: float,
    sigma_m_s: float,
    *,
    velocity_a: VelocityReads,
    velocity_b: VelocityReads,
    key_R_body_a: np.ndarray | None = None,
    key_R_body_b: np.ndarray | None = None,
    clock_a: ClockReads = (),
    clock_b: ClockReads = (),
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: Sequence[Sequence[float] | None] | None = None,
) -> gtsam.CustomFactor:
    """A factor on (pose a, pose b, emitter, a's velocities, b's velocities, clocks).

    Args:
        key_a, key_b: keys of the receivers' ``gtsam.Pose3``.
        key_emitter: key of the emitter's ``gtsam.Point3``.
        rate_difference: :func:`rate_difference_m_s` of the measurement, m/s.
        sigma_m_s: its sigma (:func:`rate_sigma_m_s`), m/s, > 0.
        velocity_a, velocity_b: each receiver's :data:`VelocityReads` (at least one each).
        key_R_body_a, key_R_body_b: 3x3 body-at-stamp rotation relative to each pose, or None.
        clock_a, clock_b: each receiver's clock reads (:data:`ClockReads`, Vector2 states
            ``[c·δ, c·β]``); only ``c·β`` enters. Empty: the base clock.
        robust, robust_k: optional kernel, see :func:`rfgraph.factors.noise_model`.
        body_t_antenna: ``None`` or (a, b) lever arms (3,) or None, metres, body frame.

    Raises:
        RecordError: a non-finite measurement or weight, a sigma that is not positive, a
            receiver without velocity reads, or a repeated key.
    """
    where = "fdoa factor"
    m = finite("rate_difference", rate_difference, where)
    sigma = finite("sigma_m_s", sigma_m_s, where)
    if sigma <= 0.0:
        raise RecordError(f"{where}: sigma must be positive, got {sigma:g} m/s")
    if not velocity_a or not velocity_b:
        raise RecordError(f"{where}: each receiver needs its velocity (no velocity reads given)")
    va = [(int(k), finite("weight", w, where)) for k, w in velocity_a]
    vb = [(int(k), finite("weight", w, where)) for k, w in velocity_b]
    ca = [int(k) for k, _ in clock_a]
    cb = [int(k) for k, _ in clock_b]
    keys = [key_a, key_b, key_emitter, *(k for k, _ in va), *(k for k, _ in vb), *ca, *cb]
    distinct_keys(keys, where)
    given_a = None if key_R_body_a is None else np.asarray(key_R_body_a, dtype=float)
    given_b = None if key_R_body_b is None else np.asarray(key_R_body_b, dtype=float)
    rot_a = np.eye(3) if given_a is None else given_a
    rot_b = np.eye(3) if given_b is None else given_b
    arms = [None, None] if body_t_antenna is None else list(body_t_antenna)
    clock_rows = [np.array([[0.0, 1.0]])] * len(ca) + [np.array([[0.0, -1.0]])] * len(cb)

    def body_v(
        values: gtsam.Values, reads: list[tuple[int, float]], rot: np.ndarray | None
    ) -> list[float]:
        v = sum((w * values.atPoint3(k) for k, w in reads), np.zeros(3))
        return (v if rot is None else rot @ v).tolist()

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        e = values.atPoint3(key_emitter).tolist()
        wa, wb = body_v(values, va, given_a), body_v(values, vb, given_b)
        rate_a, ja, jea, jwa = _rate_terms(values.atPose3(key_a).matrix().tolist(), e, wa, arms[0])
        rate_b, jb, jeb, jwb = _rate_terms(values.atPose3(key_b).matrix().tolist(), e, wb, arms[1])
        clock = sum(values.atVector(k)[1] for k in ca) - sum(values.atVector(k)[1] for k in cb)
        if jac is not None:
            jac[0] = np.array([ja])
            jac[1] = -np.array([jb])
            jac[2] = np.array([[jea[0] - jeb[0], jea[1] - jeb[1], jea[2] - jeb[2]]])
            row_a, row_b = np.array([jwa]) @ rot_a, np.array([jwb]) @ rot_b
            i = 3
            for _, w in va:
                jac[i] = w * row_a
                i += 1
            for _, w in vb:
                jac[i] = -w * row_b
                i += 1
            for row in clock_rows:
                jac[i] = row
                i += 1
        return np.array([rate_a - rate_b + clock - m])

    return gtsam.CustomFactor(noise_model(sigma, robust, robust_k), keys, error)


def velocity_prior_factor(
    key: int, body_v_m_s: Sequence[float], sigma_m_s: Sequence[float]
) -> gtsam.PriorFactorPoint3:
    """The odometry's measured body velocity as the prior of its nuisance variable (C++).

    Raises:
        RecordError: a non-finite velocity, or a sigma that is not positive.
    """
    where = "velocity prior"
    v = np.array([finite(f"velocity[{i}]", x, where) for i, x in enumerate(body_v_m_s)])
    s = np.array([finite(f"sigma[{i}]", x, where) for i, x in enumerate(sigma_m_s)])
    if v.shape != (3,) or s.shape != (3,):
        raise RecordError(f"{where}: a velocity and its sigma have 3 components")
    if np.any(s <= 0.0):
        raise RecordError(f"{where}: sigma must be positive, got {s.tolist()}")
    return gtsam.PriorFactorPoint3(key, v, gtsam.noiseModel.Diagonal.Sigmas(s))


def base_velocity(base_T_body: np.ndarray, key_v_body: np.ndarray) -> np.ndarray:
    """A body-frame velocity (m/s) in the base frame, by the pose's rotation."""
    return np.asarray(base_T_body, dtype=float)[:3, :3] @ np.asarray(key_v_body, dtype=float)


__all__ = [
    "VelocityRead",
    "VelocityReads",
    "base_velocity",
    "fdoa_factor",
    "fdoa_residual_and_jacobians",
    "range_rate_terms",
    "rate_difference_m_s",
    "rate_sigma_m_s",
    "velocity_prior_factor",
]
