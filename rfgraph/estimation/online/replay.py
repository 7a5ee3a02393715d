"""Replaying a whole log through the online estimator, as fast as it goes."""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence

import numpy as np

from rfgraph.blas import blas_threads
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


MAX_ODOMETRY_PERIOD_S = 1e3
"""Odometry messages further apart than this (median, s) are not a flight in seconds."""


def stamp_scale_warning(records: Sequence[Record]) -> str:
    """A warning when the Odometry stamps are implausibly far apart (nanoseconds written as
    seconds: every interval and the lag then mean nothing), else an empty string."""
    stamps: dict[str, list[float]] = {}
    for r in records:
        if isinstance(r, Odometry):
            stamps.setdefault(r.drone, []).append(r.stamp)
    gaps = [float(np.median(np.diff(s))) for s in stamps.values() if len(s) > 1]
    if not gaps or max(gaps) <= MAX_ODOMETRY_PERIOD_S:
        return ""
    return (
        f"Odometry messages are a median {max(gaps):.3g} s apart: stamps in nanoseconds "
        "written as seconds?"
    )


@contextlib.contextmanager
def _hinted(hint: str) -> Iterator[None]:
    """Add ``hint`` to an EstimationError raised inside (the likely cause of a failure)."""
    try:
        yield
    except EstimationError as exc:
        if not hint:
            raise
        raise EstimationError(f"{exc}; {hint}") from exc


@blas_threads()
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
        (r for r in checked_records(records, "replay()", clocks=True) if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    if not any(isinstance(r, Odometry) for r in recs):
        raise EstimationError("the log has no rfgraph.Odometry messages: nothing to smooth")
    est = OnlineEstimator(params, online)
    odd_stamps = stamp_scale_warning(recs)
    next_update = recs[0].stamp + update_period_s if recs else 0.0
    span = (recs[-1].stamp - recs[0].stamp) if recs else 0.0
    with frozen_heap(), _hinted(odd_stamps):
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
    if odd_stamps:
        result = result.with_warnings([odd_stamps])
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
