"""Range from a drone's antenna to an emitter."""

from __future__ import annotations

from typing import cast

import gtsam

from rfgraph import factors as F
from rfgraph.graph.builders import Robust
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Levers, Measurement
from rfgraph.model import Range


def measurement(r: Range, keys: tuple[int, ...], levers: Levers, sigma_m: float) -> Measurement:
    emitter = cast(str, r.emitter)  # a Range to an emitter
    ids = {"drone": r.drone, "emitter": emitter}
    return Measurement(
        MeasurementKind.RANGE, r.stamp, ids, keys, emitter, r.range_m, sigma_m, None, levers
    )


def factor(m: Measurement, emitter_key: int, robust: Robust) -> gtsam.NonlinearFactor:
    arm0 = m.levers[0] if m.levers else None
    return F.range_factor(
        m.pose_keys[0], emitter_key, m.value, m.sigma_m,
        robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=arm0,
    )  # fmt: skip
