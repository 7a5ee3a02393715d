"""Range between the antennas of two drones: ``r = |p_a - p_b| - range_m`` (metres).

C++ factors where GTSAM has the exact model: ``RangeFactorPose3`` without lever arms,
``RangeFactorWithTransformPose3`` when only one drone has a lever arm (that drone is put first,
the range being symmetric); a Python ``CustomFactor`` when both have one (or ``native=False``).
"""

from __future__ import annotations

import gtsam
import numpy as np

from rfgraph.factors._checks import distinct_keys, finite
from rfgraph.factors.antenna import (
    Matrix4,
    antenna_point,
    as_rows,
    lever_arms,
    range_terms,
)
from rfgraph.factors.noise import RobustKernel, noise_model
from rfgraph.factors.tdoa import LeverArms


def peer_range_residual_and_jacobians(
    base_T_a: Matrix4,
    base_T_b: Matrix4,
    range_m: float,
    body_t_antenna: LeverArms = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Residual ``|p_a - p_b| - range_m`` (metres) and its Jacobians.

    Args:
        base_T_a: 4x4 pose of drone a.
        base_T_b: 4x4 pose of drone b.
        range_m: Measured range, metres.
        body_t_antenna: ``None``, (3,) shared lever arm, or (2, 3) for (a, b); metres, body.

    Returns:
        ``(r, dr_dpose_a (6,), dr_dpose_b (6,))``.
    """
    where = "peer range"
    la, lb = lever_arms(body_t_antenna, 2, where)
    ta, tb = as_rows(base_T_a, where), as_rows(base_T_b, where)
    r, ja, jb = _peer(ta, tb, la, lb)
    return r - float(range_m), np.array(ja), np.array(jb)


def _peer(
    base_T_a: Matrix4, base_T_b: Matrix4, la: tuple | None, lb: tuple | None
) -> tuple[float, list[float], list[float]]:
    """Distance between the two antennas and its Jacobians, on plain floats."""
    r, ja, _ = range_terms(base_T_a, antenna_point(base_T_b, lb), la)
    # By symmetry, dr/dpose_b is the range Jacobian from b's antenna towards a's.
    _, jb, _ = range_terms(base_T_b, antenna_point(base_T_a, la), lb)
    return r, ja, jb


class PeerRangeFactor(gtsam.CustomFactor):
    """The Python peer range (both antennas on lever arms), carrying what it was made of in
    ``row``: ``(key_a, key_b, lever_a, lever_b, range_m, sigma_m, robust, robust_k)``, levers
    ``None`` or 3 floats. An optimiser may linearise the whole family at once from these
    (:mod:`rfgraph.estimation.batched`) instead of calling each factor back; the callback
    stays the model's reference."""

    def __init__(self, model: gtsam.noiseModel.Base, keys: list[int], error, row: tuple) -> None:
        super().__init__(model, keys, error)
        self.row = row


def peer_range_factor(
    key_a: int,
    key_b: int,
    range_m: float,
    sigma_m: float,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: LeverArms = None,
    native: bool = True,
) -> gtsam.NonlinearFactor:
    """A factor on (pose a, pose b) for one inter-drone range.

    Args:
        key_a: Key of drone a's ``gtsam.Pose3``.
        key_b: Key of drone b's ``gtsam.Pose3``.
        range_m: Measured range, metres.
        sigma_m: Residual standard deviation, metres.
        robust: Optional kernel, see :func:`rfgraph.factors.noise.noise_model`.
        robust_k: Kernel threshold in sigmas (default per kernel).
        body_t_antenna: ``None``, (3,) shared lever arm, or (2, 3) for (a, b); metres, body.
        native: Use GTSAM's C++ factors where exact (default); ``False`` forces Python.

    Raises:
        RecordError: Non-finite range, bad sigma, or ``key_a == key_b``.
        ConfigError: Bad kernel or lever arm.
    """
    where = "peer range factor"
    distinct_keys([key_a, key_b], where)
    measured = finite("range_m", range_m, where)
    model = noise_model(finite("sigma_m", sigma_m, where), robust, robust_k)
    la, lb = lever_arms(body_t_antenna, 2, where)
    if native and la is None and lb is None:
        return gtsam.RangeFactorPose3(key_a, key_b, measured, model)
    if native and (la is None or lb is None):
        first, second, arm = (key_a, key_b, la) if lb is None else (key_b, key_a, lb)
        body_T_antenna = gtsam.Pose3(gtsam.Rot3(), np.array(arm))
        return gtsam.RangeFactorWithTransformPose3(first, second, measured, model, body_T_antenna)

    memo: list = [None, None, None]  # the last linearisation: inputs, residual, blocks

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        ma, mb = values.atPose3(key_a).matrix(), values.atPose3(key_b).matrix()
        point = ma.tobytes() + mb.tobytes()
        if jac is not None and memo[0] == point:  # see factors.LINEARISATION_MEMO
            jac[0], jac[1] = memo[2]
            return memo[1]
        r, ja, jb = _peer(ma.tolist(), mb.tolist(), la, lb)
        res = np.array([r - measured])
        if jac is not None:
            a = np.array([ja + jb])
            jac[0], jac[1] = blocks = (a[:, :6], a[:, 6:])
            memo[:] = [point, res, blocks]
        return res

    row = (key_a, key_b, la, lb, measured, float(sigma_m), robust, robust_k)
    return PeerRangeFactor(model, [key_a, key_b], error, row)
