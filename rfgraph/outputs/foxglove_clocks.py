"""The receiver clocks of an estimate as plottable Foxglove messages (log format v1.1).

One JSON message per keyframe of each clock on ``/estimate/<drone>/clock``
(:data:`CLOCK_SCHEMA`), in nanoseconds and ppb so that Foxglove's Plot panel shows readable
numbers: ``/estimate/d1/clock.relative_offset_ns`` against the reference, or
``.offset_ns`` from the base clock. A value the estimate does not determine is null (a gap
in the plot): every value of an unobservable clock, and the absolute ones when only
relative offsets are observed (``ClockTrack.absolute`` False). With truth,
``/truth/<drone>/clock`` carries the true offsets at the same stamps. Plain dicts here:
:mod:`rfgraph.outputs.foxglove` writes them on JSON channels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rfgraph.evaluation.clock_metrics import clock_truth, true_offset_at
from rfgraph.model import Truth
from rfgraph.results import Result

_NUMBER = {"type": ["number", "null"]}

CLOCK_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "rfgraph.ClockState",
    "properties": {
        "stamp_s": {"type": "number", "description": "keyframe stamp on the base clock, s"},
        "offset_ns": {**_NUMBER, "description": "offset from the base clock, ns"},
        "sigma_offset_ns": {**_NUMBER, "description": "its standard deviation, ns"},
        "drift_ppb": {**_NUMBER, "description": "rate error, ppb (1e-9 s/s)"},
        "sigma_drift_ppb": {**_NUMBER, "description": "its standard deviation, ppb"},
        "relative_offset_ns": {**_NUMBER, "description": "offset minus the reference's, ns"},
        "sigma_relative_offset_ns": {**_NUMBER, "description": "its standard deviation, ns"},
        "reference": {"type": ["string", "null"]},
        "absolute": {"type": "boolean", "description": "offsets tied to the base clock"},
        "status": {"type": "string"},
    },
}

TRUTH_CLOCK_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "rfgraph.ClockTruth",
    "properties": {
        "stamp_s": {"type": "number"},
        "offset_ns": {**_NUMBER, "description": "true offset from the base clock, ns"},
        "relative_offset_ns": {**_NUMBER, "description": "true offset minus the reference's"},
    },
}


def _scaled(values: np.ndarray | None, i: int, scale: float, keep: bool) -> float | None:
    if not keep or values is None:
        return None
    v = float(values[i])
    return scale * v if math.isfinite(v) else None


def clock_messages(
    result: Result, truths: Sequence[Truth] | None = None
) -> list[tuple[str, float, dict[str, Any], dict[str, Any]]]:
    """(topic, stamp s, JSON message, its schema) of every clock message, drones sorted."""
    out: list[tuple[str, float, dict[str, Any], dict[str, Any]]] = []
    truth = clock_truth(truths) if truths is not None else {}
    for drone, track in sorted(result.clocks.items()):
        ok = track.status == "ok"
        absolute = ok and track.absolute
        for i, stamp in enumerate(np.asarray(track.stamps_s, dtype=float)):
            message = {
                "stamp_s": float(stamp),
                "offset_ns": _scaled(track.offset_s, i, 1e9, absolute),
                "sigma_offset_ns": _scaled(track.sigma_offset_s, i, 1e9, absolute),
                "drift_ppb": _scaled(track.drift, i, 1e9, absolute),
                "sigma_drift_ppb": _scaled(track.sigma_drift, i, 1e9, absolute),
                "relative_offset_ns": _scaled(track.relative_offset_s, i, 1e9, ok),
                "sigma_relative_offset_ns": _scaled(track.sigma_relative_offset_s, i, 1e9, ok),
                "reference": track.reference,
                "absolute": track.absolute,
                "status": track.status,
            }
            out.append((f"/estimate/{drone}/clock", float(stamp), message, CLOCK_SCHEMA))
        own = true_offset_at(truth, result, drone, track.stamps_s) if drone in truth else None
        if own is None:
            continue
        ref = None
        if track.reference is not None:
            ref = true_offset_at(truth, result, track.reference, track.stamps_s)
        for i, stamp in enumerate(np.asarray(track.stamps_s, dtype=float)):
            rel = None if ref is None else own[i] - ref[i]
            message = {
                "stamp_s": float(stamp),
                "offset_ns": 1e9 * own[i] if math.isfinite(own[i]) else None,
                "relative_offset_ns": None if rel is None or not math.isfinite(rel) else 1e9 * rel,
            }
            out.append((f"/truth/{drone}/clock", float(stamp), message, TRUTH_CLOCK_SCHEMA))
    return out
