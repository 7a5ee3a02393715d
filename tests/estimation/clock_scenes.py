"""Synthetic clocked flights as the clock-aware placement takes them: each emitter's TDOA as
Measurements on receivers at their TRUE positions (tests only), optionally perturbed by a
dead-reckoning-like drift, and the Clock priors and syncs of the log."""

from __future__ import annotations

import functools

import numpy as np

from rfgraph.datasets import SimulatedFlight, preset, simulate
from rfgraph.datasets.clocks import clock_class
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import Clock, ClockOffset, Tdoa


@functools.cache
def clocked_flight(
    seed: int,
    clock: str = "tcxo",
    duration_s: float = 120.0,
    outlier_fraction: float = 0.0,
    **changes,
):
    """The default 3-drone, 4-emitter flight with receivers on their own clocks (``clock``
    a class of :mod:`rfgraph.datasets.clocks`, varied by ``changes``; "none": shared)."""
    spec = clock_class(clock, **changes) if clock != "none" else None
    sc = preset(
        "default", clock=spec, seed=seed, duration_s=duration_s, outlier_fraction=outlier_fraction
    )
    return simulate(sc)


def held_tdoa(
    flight: SimulatedFlight,
    t_end_s: float | None = None,
    emitters: tuple[str, ...] | None = None,
    drift_m_s: float = 0.0,
    seed: int = 0,
):
    """({emitter: TDOA Measurements up to t_end_s}, pose_of): one pose key per receiver per
    measurement, at the true position plus ``v·t`` with ``v`` a velocity bias drawn per drone
    (``drift_m_s`` per axis: a stand-in for dead reckoning; 0.15 m/s gives ~16 m at 60 s
    and ~31 m at 120 s, what notes/initialisation.md measured)."""
    rng = np.random.default_rng(seed)
    bias = {d: rng.normal(0.0, drift_m_s, 3) for d in flight.drone_ids}
    poses: list[np.ndarray] = []
    held: dict[str, list[Measurement]] = {}
    for r in flight.records:
        if not isinstance(r, Tdoa) or (t_end_s is not None and r.stamp > t_end_s):
            continue
        if emitters is not None and r.emitter not in emitters:
            continue
        keys = []
        for d in (r.receiver_a, r.receiver_b):
            T = np.eye(4)
            T[:3, 3] = flight.position(d, np.array([r.stamp]))[0] + bias[d] * r.stamp
            keys.append(len(poses))
            poses.append(T)
        ids = {"emitter": r.emitter, "receiver_a": r.receiver_a, "receiver_b": r.receiver_b}
        held.setdefault(r.emitter, []).append(
            Measurement(
                MeasurementKind.TDOA,
                r.stamp,
                ids,
                tuple(keys),
                r.emitter,
                r.range_difference_m,
                r.sigma_m,
            )
        )
    table = np.array(poses)
    return held, lambda key: table[key]


def clock_records(flight: SimulatedFlight, t_end_s: float | None = None):
    """(Clock messages, ClockOffset syncs up to t_end_s) of a flight."""
    clocks = [r for r in flight.records if isinstance(r, Clock)]
    syncs = [
        r
        for r in flight.records
        if isinstance(r, ClockOffset) and (t_end_s is None or r.stamp <= t_end_s)
    ]
    return clocks, syncs
