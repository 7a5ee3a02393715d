"""Range between the antennas of two drones."""

from __future__ import annotations

from typing import cast

import gtsam

from rfgraph import factors as F
from rfgraph.graph.builders import Robust
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Levers, Measurement
from rfgraph.model import Range


def measurement(r: Range, keys: tuple[int, ...], levers: Levers, sigma_m: float) -> Measurement:
    ids = {"drone": r.drone, "peer": cast(str, r.peer)}  # a Range to a drone
    return Measurement(
        MeasurementKind.PEER_RANGE, r.stamp, ids, keys, None, r.range_m, sigma_m, None, levers
    )


def factor(m: Measurement, emitter_key: None, robust: Robust) -> gtsam.NonlinearFactor:
    k = m.pose_keys
    return F.peer_range_factor(
        k[0], k[1], m.value, m.sigma_m,
        robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=m.levers or None,
    )  # fmt: skip
