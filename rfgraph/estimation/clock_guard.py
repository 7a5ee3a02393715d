"""Refuse what the estimators cannot solve yet: receivers on their own clocks (log format v1.1).

The batch and online estimators model every receiver on the base clock. A log with Clock
messages solved that way would absorb kilometres of clock difference into the trajectories
and emitters and report them as an answer, so it is refused with the size of what would be
ignored. ClockOffset messages in a log without Clock messages measure ``0 − 0`` (every
receiver keeps the base clock; the reader warned about each) and are left out.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from rfgraph.errors import EstimationError
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock, ClockOffset, Record

SIGMAS = 3.0
"""The bound quoted in the refusal is this many sigmas of the clock difference."""


def require_shared_clock(records: Iterable[Record]) -> list[Record]:
    """The records a shared-clock estimator can use, or an EstimationError if any receiver
    runs on its own clock.

    Args:
        records: the log's records (any order).

    Returns:
        The records without ClockOffset messages (they measure nothing without a Clock).

    Raises:
        EstimationError: the log has Clock messages; the message names the drones and what
            solving it as a shared clock would be off by.
    """
    records = list(records)
    clocks = [r for r in records if isinstance(r, Clock)]
    if not clocks:
        if any(isinstance(r, ClockOffset) for r in records):
            return [r for r in records if not isinstance(r, ClockOffset)]
        return records
    drones = sorted({c.drone for c in clocks})
    end = max(r.stamp for r in records)
    raise EstimationError(
        f"this log's receivers run on their own clocks ({len(clocks)} Clock message"
        f"{'s' if len(clocks) > 1 else ''} for {', '.join(drones)}): receiver-clock estimation "
        "is not in this version; solving it as a shared clock would be off by "
        f"{_bound_text(clocks, end)}"
    )


def clock_bound_m(clock: Clock, t_s: float) -> float | None:
    """``|c·mean| + SIGMAS·c·sigma`` of a clock's offset at ``t_s`` from its Clock message
    alone (prior propagated through the rate and both random walks), metres; None when a
    null sigma leaves it unbounded."""
    if clock.offset_sigma_s is None or clock.drift_sigma is None:
        return None
    dt = max(t_s - clock.stamp, 0.0)
    mean = clock.offset_s + clock.drift * dt
    var = (
        clock.offset_sigma_s**2
        + (clock.drift_sigma * dt) ** 2
        + clock.offset_density_s_per_sqrt_s**2 * dt
        + clock.drift_density_per_sqrt_s**2 * dt**3 / 3.0
    )
    return SPEED_OF_LIGHT_M_S * (abs(mean) + SIGMAS * math.sqrt(var))


def _bound_text(clocks: list[Clock], end_s: float) -> str:
    """The worst pair's bound at the end of the log, in words."""
    first: dict[str, Clock] = {}
    for c in sorted(clocks, key=lambda c: c.stamp):
        first.setdefault(c.drone, c)
    bounds = {d: clock_bound_m(c, end_s) for d, c in first.items()}
    unbounded = sorted(d for d, b in bounds.items() if b is None)
    if unbounded:
        return (
            f"an unbounded amount ({', '.join(unbounded)} with a null prior sigma: nothing "
            "known of its clock)"
        )
    worst = sorted((b for b in bounds.values() if b is not None), reverse=True)[:2]
    # Independent clocks: the sigmas of a pair add in quadrature, their means add.
    total = math.sqrt(sum(b * b for b in worst))
    size = f"{total / 1000:.1f} km" if total >= 1000 else f"{total:.0f} m"
    return (
        f"up to {size} of range difference ({SIGMAS:g} sigma of the receivers' clock "
        f"difference by the end of the log, {end_s:.0f} s, from their Clock messages)"
    )
