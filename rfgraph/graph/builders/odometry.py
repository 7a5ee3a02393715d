"""Odometry: the sigmas of an increment between keyframes, and its ``BetweenFactorPose3``.

An Odometry message's sigmas are its own when given, else the configured random-walk density
times sqrt(dt); either way clipped to the configured range (warned above it). Messages merged
into one keyframe carry their given sigmas over to the next increment (variances add).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import gtsam
import numpy as np

from rfgraph.config import OdometryParams
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement, Row
from rfgraph.graph.track import DroneTrack
from rfgraph.model import Odometry


class OdometryNoise:
    """Increment sigmas from the odometry configuration (warns through ``warn``)."""

    def __init__(self, params: OdometryParams, warn: Callable[[str], None]):
        self.params = params
        self._warn = warn

    def increment_sigmas(self, msg: Odometry, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and rotation (rad) sigmas per axis of an increment of ``dt`` seconds
        ending at ``msg``."""
        # On plain floats: NumPy on 3-vectors cost ~25 us a message, a tenth of a team's
        # assembly (every Odometry message passes here).
        p = self.params
        if msg.sigma_position_m is not None:
            sp = tuple(msg.sigma_position_m)
        else:
            sp = (p.position_density_m_per_sqrt_s * math.sqrt(dt),) * 3
        if msg.sigma_rotation_rad is not None:
            sr = tuple(msg.sigma_rotation_rad)
        else:
            sr = (p.rotation_density_rad_per_sqrt_s * math.sqrt(dt),) * 3
        hi_p, hi_r = p.max_sigma_position_m, p.max_sigma_rotation_rad
        if max(sp) > hi_p or max(sr) > hi_r:
            self._warn(
                f"Odometry sigmas above {p.max_sigma_position_m:g} m / "
                f"{p.max_sigma_rotation_rad:g} rad taken as those (odometry.max_sigma_*)"
            )
        lo_p, lo_r = p.min_sigma_position_m, p.min_sigma_rotation_rad
        return (
            np.array([min(max(x, lo_p), hi_p) for x in sp]),
            np.array([min(max(x, lo_r), hi_r) for x in sr]),
        )

    def carry(self, tr: DroneTrack, msg: Odometry) -> None:
        """Keep the given sigmas of a message merged into the last keyframe for the next
        increment (variances add: a random walk). Default sigmas need nothing: they come
        from the whole time step of the next increment."""
        if msg.sigma_position_m is None and msg.sigma_rotation_rad is None:
            return
        var_p, var_r = tr.carried_var or (np.zeros(3), np.zeros(3))
        if msg.sigma_position_m is not None:
            var_p = var_p + np.square(msg.sigma_position_m)
        if msg.sigma_rotation_rad is not None:
            var_r = var_r + np.square(msg.sigma_rotation_rad)
        tr.carried_var = (var_p, var_r)

    def step_sigmas(
        self, tr: DroneTrack, msg: Odometry, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation sigmas (per axis) of the increment ending at ``msg``, with
        what messages merged into the last keyframe carried over."""
        sig_p, sig_r = self.increment_sigmas(msg, dt)
        if tr.carried_var is not None:
            o = self.params
            sig_p = np.minimum(
                np.sqrt(np.square(sig_p) + tr.carried_var[0]), o.max_sigma_position_m
            )
            sig_r = np.minimum(
                np.sqrt(np.square(sig_r) + tr.carried_var[1]), o.max_sigma_rotation_rad
            )
            tr.carried_var = None
        return sig_p, sig_r


def between(
    drone: str,
    stamp: float,
    prev_key: int,
    key: int,
    increment: gtsam.Pose3,
    sigmas: np.ndarray,
    sigma_m: float,
) -> Row:
    """The odometry factor from ``prev_key`` to ``key`` (``sigmas``: rotation rad x3, position
    m x3), with its metadata (``sigma_m``: its largest position sigma)."""
    factor = gtsam.BetweenFactorPose3(
        prev_key, key, increment, gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    )
    meta = Measurement(
        MeasurementKind.ODOMETRY, stamp, {"drone": drone}, (prev_key, key), None, 0.0, sigma_m
    )
    return factor, meta
