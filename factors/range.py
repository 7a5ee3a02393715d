"""Range from a receiver's antenna to an emitter: ``r = |e - p| - range_m`` (metres).

GTSAM has this model in C++ (``RangeFactor3D``: error = measured-model minus measurement, the
same sign as here; ``RangeFactorWithTransform3D`` with ``body_T_sensor = (I, body_t_antenna)``
for a lever arm), so :func:`range_factor` returns those: ~20x cheaper to linearise than a
Python callback. ``native=False`` returns the equivalent Python ``CustomFactor`` built on
:func:`range_residual_and_jacobians` (tests check both agree).

At zero distance the C++ factors use GTSAM's own convention (a finite gradient of ones in the
antenna frame) while the Python one uses a zero unit vector; both are finite.
"""

from __future__ import annotations

import gtsam
import numpy as np

from rfgraph.factors._checks import distinct_keys, finite
from rfgraph.factors.antenna import Matrix4, Vec3, as_point, as_rows, lever_arms, range_terms
from rfgraph.factors.noise import RobustKernel, noise_model


def range_residual_and_jacobians(
    base_T_body: Matrix4,
    base_p_emitter: Vec3,
    range_m: float,
    body_t_antenna: Vec3 | None = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Residual ``|e - p| - range_m`` (metres) and its Jacobians.

    Args:
        base_T_body: 4x4 pose of the receiver.
        base_p_emitter: (3,) emitter position, metres, base frame.
        range_m: Measured range, metres.
        body_t_antenna: (3,) lever arm, metres, body frame, or ``None``.

    Returns:
        ``(r, dr_dpose (6,), dr_demitter (3,))``.
    """
    where = "range"
    (arm,) = lever_arms(body_t_antenna, 1, where)
    r, j_pose, u = range_terms(as_rows(base_T_body, where), as_point(base_p_emitter, where), arm)
    return r - float(range_m), np.array(j_pose), np.array(u)


_IDENTITY = gtsam.Rot3()


def range_factor(
    key_pose: int,
    key_emitter: int,
    range_m: float,
    sigma_m: float,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: Vec3 | None = None,
    native: bool = True,
) -> gtsam.NonlinearFactor:
    """A factor on (pose, emitter) for one measured range.

    Args:
        key_pose: Key of the receiver's ``gtsam.Pose3``.
        key_emitter: Key of the emitter's ``gtsam.Point3``.
        range_m: Measured range, metres.
        sigma_m: Residual standard deviation, metres.
        robust: Optional kernel, see :func:`rfgraph.factors.noise.noise_model`.
        robust_k: Kernel threshold in sigmas (default per kernel).
        body_t_antenna: (3,) lever arm, metres, body frame, or ``None``.
        native: Use GTSAM's C++ factor (default); ``False`` forces the Python CustomFactor.

    Raises:
        RecordError: Non-finite range, bad sigma, or the same key twice.
        ConfigError: Bad kernel or lever arm.
    """
    where = "range factor"
    distinct_keys([key_pose, key_emitter], where)
    measured = finite("range_m", range_m, where)
    model = noise_model(finite("sigma_m", sigma_m, where), robust, robust_k)
    (arm,) = lever_arms(body_t_antenna, 1, where)
    if native and arm is None:
        return gtsam.RangeFactor3D(key_pose, key_emitter, measured, model)
    if native:
        body_T_antenna = gtsam.Pose3(_IDENTITY, np.array(arm))
        return gtsam.RangeFactorWithTransform3D(
            key_pose, key_emitter, measured, model, body_T_antenna
        )

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        r, j_pose, u = range_terms(
            values.atPose3(key_pose).matrix().tolist(), values.atPoint3(key_emitter).tolist(), arm
        )
        if jac is not None:
            jac[0] = np.array([j_pose])
            jac[1] = np.array([u])
        return np.array([r - measured])

    return gtsam.CustomFactor(model, [key_pose, key_emitter], error)
