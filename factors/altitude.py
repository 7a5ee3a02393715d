"""Altitude of a receiver's antenna (barometer, laser altimeter): ``r = p_z - altitude_m`` (m).

Without a lever arm :func:`altitude_factor` returns GTSAM's C++ ``PoseTranslationPrior3D``
with sigmas ``(inf, inf, sigma_m)``. This is exact, not an approximation: an infinite sigma
whitens its row by ``1/inf = 0``, so the x and y rows of the linearised factor are exactly zero
(zero information, zero error), and the z row is ``[0, R[2, :]] / sigma_m``, the same as the
Python model's. A merely loose sigma (say 1e6 m) would not be: it adds a tiny but non-zero
pull towards whatever x, y the prior was given. The C++ factor linearises several times faster
than a Python callback (``benchmarks/factors.py``). Caveat for the integrator: that factor has
``dim() == 3`` although it carries one scalar measurement; count degrees of freedom (chi-square
tests, NEES) from the measurement, not from ``factor.dim()``.

With a lever arm (the z of ``t + R @ l`` depends on the attitude) it is GTSAM's C++
``GPSFactorArm`` (a position measurement of ``t + R @ l``) with the same ``(inf, inf, sigma_m)``
sigmas: its z row is exactly the Python model's (checked in the tests). ``native=False`` gives
a Python ``CustomFactor`` on :func:`altitude_residual_and_jacobian` either way.
"""

from __future__ import annotations

import gtsam
import numpy as np

from rfgraph.factors._checks import finite
from rfgraph.factors.antenna import Matrix4, Vec3, as_rows, lever_arms
from rfgraph.factors.noise import RobustKernel, noise_model, robust_estimator


def altitude_residual_and_jacobian(
    base_T_body: Matrix4, altitude_m: float, body_t_antenna: Vec3 | None = None
) -> tuple[float, np.ndarray]:
    """Residual ``p_z - altitude_m`` (metres) and its Jacobian w.r.t. the pose (6,).

    Args:
        base_T_body: 4x4 pose of the receiver.
        altitude_m: Measured z of the antenna in the base frame, metres.
        body_t_antenna: (3,) lever arm, metres, body frame, or ``None``.
    """
    (arm,) = lever_arms(body_t_antenna, 1, "altitude")
    r, jac = _altitude(as_rows(base_T_body, "altitude"), arm)
    return r - float(altitude_m), np.array(jac)


def _altitude(base_T_body: Matrix4, arm: Vec3 | None) -> tuple[float, list[float]]:
    """z of the antenna and its pose Jacobian ``e_z^T R [-[l]x | I]``, on plain floats."""
    r20, r21, r22, z = base_T_body[2]
    if arm is None:
        return z, [0.0, 0.0, 0.0, r20, r21, r22]
    lx, ly, lz = arm
    z += r20 * lx + r21 * ly + r22 * lz
    # e_z^T R (-[l]x) = -(R^T e_z)^T [l]x = -(w x l)^T with w = R[2, :].
    rot = [-(r21 * lz - r22 * ly), -(r22 * lx - r20 * lz), -(r20 * ly - r21 * lx)]
    return z, [*rot, r20, r21, r22]


def altitude_factor(
    key_pose: int,
    altitude_m: float,
    sigma_m: float,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: Vec3 | None = None,
    native: bool = True,
) -> gtsam.NonlinearFactor:
    """A unary factor on a pose for one altitude measurement.

    Args:
        key_pose: Key of the receiver's ``gtsam.Pose3``.
        altitude_m: Measured z of the antenna in the base frame, metres.
        sigma_m: Residual standard deviation, metres.
        robust: Optional kernel, see :func:`rfgraph.factors.noise.noise_model`.
        robust_k: Kernel threshold in sigmas (default per kernel).
        body_t_antenna: (3,) lever arm, metres, body frame, or ``None``.
        native: Use the exact C++ factor (default; see the module docstring).

    Raises:
        RecordError: Non-finite altitude or bad sigma.
        ConfigError: Bad kernel or lever arm.
    """
    where = "altitude factor"
    measured = finite("altitude_m", altitude_m, where)
    sigma = finite("sigma_m", sigma_m, where)
    model = noise_model(sigma, robust, robust_k)  # validates sigma and kernel
    (arm,) = lever_arms(body_t_antenna, 1, where)
    if native:
        base: gtsam.noiseModel.Base = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([np.inf, np.inf, sigma])
        )
        if robust is not None:
            base = gtsam.noiseModel.Robust.Create(robust_estimator(robust, robust_k), base)
        target = np.array([0.0, 0.0, measured])
        if arm is None:
            return gtsam.PoseTranslationPrior3D(key_pose, target, base)
        return gtsam.GPSFactorArm(key_pose, target, np.array(arm), base)

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        z, j_pose = _altitude(values.atPose3(key_pose).matrix().tolist(), arm)
        if jac is not None:
            jac[0] = np.array([j_pose])
        return np.array([z - measured])

    return gtsam.CustomFactor(model, [key_pose], error)
