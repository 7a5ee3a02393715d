"""What the batch smoother and the online estimator share: one place for each rule.

Both build the same graph through the :class:`~rfgraph.graph.assembler.GraphAssembler` and
report the same :class:`~rfgraph.results.Result`; they differ in how they solve. What follows
is the part that does not depend on the solver: how a new pose starts, where an antenna is,
what a TDOA or range predicts (the gates of both), the posterior check of an emitter, the
trajectory of a drone between keyframes, and the records and warnings of the result.
"""

from __future__ import annotations

import dataclasses
import os
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence

import gtsam
import numpy as np

from rfgraph.config import SmootherParams
from rfgraph.estimation.clock_guard import require_shared_clock
from rfgraph.estimation.posterior import Kernel, PosteriorCheck, check_emitter
from rfgraph.factors.clock import clock_offset_m, state_m
from rfgraph.graph.assembler import Measurement, NewPose, antenna_position, xyzw
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.model import RECORD_TYPES, EmitterPrior, Record
from rfgraph.results import DroneTrajectory

PositionOf = Callable[..., np.ndarray]
"""``position_of(key)``: a pose's base-frame position (m); ``position_of(key, lever)``: that of
a lever arm (body frame, m) on it."""


def checked_records(records: object, caller: str, *, clocks: bool = False) -> list[Record]:
    """``records`` as a list, refused with a TypeError naming the first thing that is not a
    record (a path, None, a dict) before it fails deep in the graph.

    Args:
        records: an iterable of :mod:`rfgraph.model` records.
        caller: who asks, for the message (``"smooth()"``).
        clocks: whether the caller estimates receiver clocks (log format v1.1); if not, a
            log with Clock messages is refused (:mod:`rfgraph.estimation.clock_guard`).
    """
    if records is None or isinstance(records, str | bytes | os.PathLike):
        raise TypeError(
            f"{caller} takes records (or a FlightLog), not {type(records).__name__}; "
            "open a log file with rfgraph.io.open_log"
        )
    try:
        out = list(records)  # type: ignore[call-overload]
    except TypeError:
        raise TypeError(
            f"{caller} takes records (or a FlightLog), not {type(records).__name__}"
        ) from None
    for r in out:
        if not isinstance(r, RECORD_TYPES):
            raise TypeError(f"{caller}: {type(r).__name__} {r!r:.60} is not an rfgraph record")
    if clocks:
        return out
    # Receivers on their own clocks (v1.1) solved as one shared clock would be kilometres off.
    return require_shared_clock(out)


def dead_reckoned(new: NewPose, pose_of: Callable[[int], gtsam.Pose3]) -> gtsam.Pose3:
    """The initial value of a new pose: the estimate of the drone's previous pose composed
    with the odometry increment, or the absolute start the assembler gives for a first pose."""
    if new.prev_key is None:
        return new.increment
    return pose_of(new.prev_key).compose(new.increment)


def antenna(pose: gtsam.Pose3, lever: Sequence[float] | None = None) -> np.ndarray:
    """Base-frame position (m) of a pose, or of a lever arm (body frame, m) on it."""
    if lever is None:
        return np.asarray(pose.translation())
    return np.asarray(pose.transformFrom(np.asarray(lever, dtype=float)))


def predicted(
    m: Measurement, position_of: PositionOf, base_p_emitter_m: np.ndarray | None = None
) -> tuple[float, np.ndarray | None]:
    """What a TDOA, range or peer range predicts (m) at the given positions, and for TDOA
    and range its gradient with respect to the emitter's position (a peer range has none).

    Args:
        m: a "tdoa", "range" or "peer_range" measurement.
        position_of: the poses' antenna positions (see :data:`PositionOf`).
        base_p_emitter_m: the emitter's position; unused for a peer range.
    """
    a = antenna_position(position_of, m, 0)
    if m.kind == MeasurementKind.PEER_RANGE:
        return float(np.linalg.norm(a - antenna_position(position_of, m, 1))), None
    if base_p_emitter_m is None:
        raise ValueError(f"a {m.kind} measurement predicts nothing without its emitter")
    da = base_p_emitter_m - a
    na = np.linalg.norm(da)
    gradient = da / max(na, 1e-9)
    if m.kind != MeasurementKind.TDOA:
        return float(na), gradient
    db = base_p_emitter_m - antenna_position(position_of, m, 1)
    nb = np.linalg.norm(db)
    return float(na - nb), gradient - db / max(nb, 1e-9)


def clock_bias_m(m: Measurement, clock_state_of: Callable[[int], np.ndarray]) -> float:
    """``c·(δ_a − δ_b)`` (m) that a TDOA's receiver clocks add at the given clock states
    (``clock_state_of(key)``: a state value, :mod:`rfgraph.factors.clock`); 0 without reads.
    For a measurement with one receiver (a ClockOffset's drone) the first receiver's ``c·δ``."""
    bias = 0.0
    for sign, reads in zip((1.0, -1.0), m.clock_reads, strict=False):
        for key, dt in reads:
            bias += sign * clock_offset_m(clock_state_of(key), dt)
    return bias


def debiased(
    measurements: Sequence[Measurement], clock_state_of: Callable[[int], np.ndarray]
) -> list[Measurement]:
    """The measurements with their receiver clocks' bias at the given states taken out of
    their values: what the emitter fits (placement, posterior, observability), which see
    positions only, are then given."""
    out = []
    for m in measurements:
        if m.clock_reads and m.kind == MeasurementKind.FDOA:
            m = dataclasses.replace(m, value=m.value - clock_rate_bias_m_s(m, clock_state_of))
        elif m.clock_reads:
            m = dataclasses.replace(m, value=m.value - clock_bias_m(m, clock_state_of))
        out.append(m)
    return out


def clock_rate_bias_m_s(m: Measurement, clock_state_of: Callable[[int], np.ndarray]) -> float:
    """``c·(β_a − β_b)`` (m/s) that an FDOA's receiver clocks add at the given states."""
    bias = 0.0
    for sign, reads in zip((1.0, -1.0), m.clock_reads, strict=False):
        for key, _ in reads:
            bias += sign * float(state_m(clock_state_of(key))[1])
    return bias


def check_posterior(
    params: SmootherParams,
    measurements: Sequence[Measurement],
    pose_matrix_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior],
    base_p_emitter_m: np.ndarray,
) -> PosteriorCheck:
    """An emitter's posterior check (:func:`~rfgraph.estimation.posterior.check_emitter`)
    under the configured robust kernel; ``measurements``: the TDOA and range the gate kept."""
    rb = params.robust
    kernel = Kernel.of(rb.kernel, rb.kernel_k)
    return check_emitter(measurements, pose_matrix_of, priors, base_p_emitter_m, kernel=kernel)


def trajectory_poses(
    keys: Sequence[int],
    offsets: Sequence[gtsam.Pose3] | None,
    pose_of: Callable[[int], gtsam.Pose3],
) -> list[gtsam.Pose3]:
    """One pose per Odometry message: its keyframe's (``keys``) composed with the message's
    offset from it (sparse keyframes; ``offsets`` None: every message is its keyframe).
    ``pose_of`` is called once per keyframe."""
    cache: dict[int, gtsam.Pose3] = {}

    def keyframe(k: int) -> gtsam.Pose3:
        p = cache.get(k)
        if p is None:
            p = cache[k] = pose_of(k)
        return p

    if offsets is None:
        return [keyframe(k) for k in keys]
    return [keyframe(k).compose(off) for k, off in zip(keys, offsets, strict=True)]


def trajectory_arrays(poses: Sequence[gtsam.Pose3]) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3, m) and quaternions (n, 4, x y z w) of poses."""
    xyz = np.array([p.translation() for p in poses]).reshape(-1, 3)
    quat = np.array([xyzw(p.rotation()) for p in poses]).reshape(-1, 4)
    return xyz, quat


def unobservable_trajectory(drone: str, stamps_s: Iterable[float]) -> DroneTrajectory:
    """The record of a drone whose trajectory the graph cannot fix: its stamps, no poses."""
    return DroneTrajectory(
        drone, "unobservable", np.asarray(stamps_s), np.zeros((0, 3)), np.zeros((0, 4))
    )


def counted_warnings(counts: Counter[str] | Mapping[str, int]) -> list[str]:
    """One line per distinct warning, with its count when it came more than once."""
    return [f"{reason} (x{n})" if n > 1 else reason for reason, n in counts.items()]


def unobservable_drone_warning(drone: str, reason: str) -> str:
    return f"drone {drone} unobservable: {reason}"


UNTIED_DRONE = "nothing ties its trajectory to the base"
"""Why a drone with only odometry (and a start prior) is unobservable, batch and online."""
