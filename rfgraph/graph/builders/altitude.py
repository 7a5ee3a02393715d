"""Altitude of a drone's antenna (no robust kernel: `RobustParams.kernel` is on TDOA and ranges)."""

from __future__ import annotations

import gtsam

from rfgraph import factors as F
from rfgraph.graph.builders import Robust
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Levers, Measurement
from rfgraph.model import Altitude


def measurement(r: Altitude, keys: tuple[int, ...], levers: Levers, sigma_m: float) -> Measurement:
    ids = {"drone": r.drone}
    return Measurement(
        MeasurementKind.ALTITUDE, r.stamp, ids, keys, None, r.altitude_m, sigma_m, None, levers
    )


def factor(m: Measurement, emitter_key: None, robust: Robust) -> gtsam.NonlinearFactor:
    arm0 = m.levers[0] if m.levers else None
    return F.altitude_factor(m.pose_keys[0], m.value, m.sigma_m, body_t_antenna=arm0)
