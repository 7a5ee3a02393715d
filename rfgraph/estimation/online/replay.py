"""Replaying a whole log through the online estimator, as fast as it goes."""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from rfgraph.config import OnlineParams, SmootherParams
from rfgraph.errors import EstimationError
from rfgraph.estimation.online.estimator import Estimate, OnlineEstimator
from rfgraph.estimation.shared import checked_records
from rfgraph.model import Odometry, Record, Truth
from rfgraph.results import Result


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Python's full (generation 2) garbage collections walk every object alive, and a replay
    holds the whole log: on a long flight each one stalled an update by tens of ms. Inside
    this context the objects that exist on entry (the records, the imports) are moved out of
    the collector's reach (``gc.freeze``); objects made afterwards are collected as usual."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def replay(
    records: Iterable[Record],
    params: SmootherParams | None = None,
    online: OnlineParams | None = None,
    *,
    update_period_s: float = 1.0,
    progress: Callable[[str, float], None] | None = None,
    on_update: Callable[[Estimate, float], None] | None = None,
) -> tuple[Result, dict]:
    """Replay a log through the OnlineEstimator at full speed (stamp order).

    ``on_update(estimate, latency_ms)`` is called after every update (the live stream, see
    :mod:`rfgraph.live`); its time counts in the realtime factor, not in the latencies.

    Returns:
        The final Result and the ``online`` report section: updates, update latency
        percentiles (ms) and the realtime factor (log duration / processing time).

    Raises:
        EstimationError: the log has no Odometry at all (as
            :func:`rfgraph.estimation.batch.smooth`).
        TypeError: ``records`` are not rfgraph records.
    """
    recs = sorted(
        (r for r in checked_records(records, "replay()") if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    if not any(isinstance(r, Odometry) for r in recs):
        raise EstimationError("the log has no rfgraph.Odometry messages: nothing to smooth")
    est = OnlineEstimator(params, online)
    next_update = recs[0].stamp + update_period_s if recs else 0.0
    span = (recs[-1].stamp - recs[0].stamp) if recs else 0.0
    with frozen_heap():
        t0 = time.perf_counter()
        for r in recs:
            if r.stamp > next_update:
                now = est.update()
                if on_update is not None:
                    on_update(now, est.counters.latencies_ms[-1])
                next_update += update_period_s * math.ceil(
                    (r.stamp - next_update) / update_period_s + 1e-12
                )
                if progress:
                    progress("online", (r.stamp - recs[0].stamp) / max(span, 1e-9))
            est.add(r)
        now = est.finish()
        if on_update is not None:
            on_update(now, est.counters.latencies_ms[-1])
        wall = time.perf_counter() - t0
    result = est.result().with_timing(wall_s=wall)
    lat = np.asarray(est.counters.latencies_ms)
    stats = {
        "updates": int(lat.size),
        "update_latency_ms": {
            "p50": float(np.percentile(lat, 50)) if lat.size else 0.0,
            "p99": float(np.percentile(lat, 99)) if lat.size else 0.0,
            "max": float(lat.max()) if lat.size else 0.0,
        },
        "realtime_factor": span / wall if wall > 0 else math.inf,
    }
    if progress:
        progress("done", 1.0)
    return result, stats
