"""What the assembler hands back: graph rows with their measurement metadata, new poses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from rfgraph.graph.kinds import MeasurementKind

ClockReadsPerPose = tuple[tuple[tuple[int, float], ...], ...]
"""Per pose key of a measurement, the ``(clock key, dt_s)`` reads of its receiver's clock."""
Vec3 = tuple[float, float, float]

Levers = tuple[tuple[float, float, float] | None, ...]
"""Per pose key of a measurement, the antenna's lever arm in that keyframe's body frame (m),
or None at its origin; empty when none has one."""


@dataclass(frozen=True)
class Doppler:
    """What an FDOA measurement reads besides poses and emitter, per receiver (a, b)."""

    velocity_reads: tuple[tuple[tuple[int, float], ...], tuple[tuple[int, float], ...]]
    """``(velocity key, weight)`` reads whose sum is the body velocity at the stamp."""
    key_R_body: tuple[tuple[float, ...] | None, tuple[float, ...] | None]
    """The body at the stamp relative to the pose variable (3x3 row-major), or None."""
    key_v_body_m_s: tuple[Vec3, Vec3]
    """The measured velocity at the stamp in the pose variable's body frame, m/s (what a
    placement uses before any solve)."""


@dataclass(frozen=True)
class Measurement:
    """One measurement factor's metadata: what it measured, with which keys and ids."""

    kind: MeasurementKind
    """What was measured (a ``str`` enum: compares equal to "tdoa", "range", ...)."""
    stamp: float
    ids: dict[str, str]
    pose_keys: tuple[int, ...]
    emitter: str | None
    value: float
    """tdoa in metres (c * tdoa_s), range or altitude in metres; 0 for priors."""
    sigma_m: float
    offset_key: int | None = None
    """TDOA in pseudo-range form only: the key of the pair's offset variable
    (:mod:`rfgraph.graph.keys`)."""
    levers: Levers = ()
    """Per pose key, the antenna's position in that keyframe's body frame (m), or None at its
    origin; empty when none has one (sparse keyframes, :mod:`rfgraph.graph.keyframes`)."""
    clock_reads: ClockReadsPerPose = ()
    """Per pose key, that receiver's clock at the stamp as ``(clock key, dt_s)`` reads
    (:mod:`rfgraph.graph.clocks`; empty for a receiver on the base clock); empty when no
    receiver of the measurement has a clock. A TDOA with reads has no offset key."""

    doppler: Doppler | None = None
    """FDOA only (``value`` and ``sigma_m`` are then m/s): velocities and rotations read."""
    new_variable: tuple[int, Vec3] | None = None
    """A row that introduces a variable (a velocity prior): its key and initial value, which
    whoever adds the row inserts unless it exists."""

    @property
    def clock_keys(self) -> tuple[int, ...]:
        """The clock states the measurement reads."""
        return tuple(k for reads in self.clock_reads for k, _ in reads)


@dataclass(frozen=True)
class NewPose:
    """A new pose variable and how to initialise it.

    Either ``prev_key`` is set and the initial value is ``estimate(prev_key) * increment``
    (dead reckoning from the current estimate), or ``prev_key`` is None and ``increment`` is
    the absolute initial pose in the base frame.
    """

    key: int
    drone: str
    stamp: float
    prev_key: int | None
    increment: gtsam.Pose3


Row = tuple[gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph | None, Measurement]
"""A factor (a graph of two for a pseudo-range TDOA; None for a TDOA the caller builds) and
its measurement."""


@dataclass
class Assembled:
    """What one call to the assembler produced."""

    poses: list[NewPose] = field(default_factory=list)
    factors: list[Row] = field(default_factory=list)
    """Each measurement's factor (``None`` for a TDOA when the assembler builds none)."""
    values: list[tuple[int, np.ndarray]] = field(default_factory=list)
    """New variables other than poses, with their initial values: receiver clock states
    (``Vector2``, :mod:`rfgraph.graph.clocks`); insert them before the factors that use them."""

    def extend(self, other: Assembled) -> None:
        self.poses.extend(other.poses)
        self.factors.extend(other.factors)
        self.values.extend(other.values)


def antenna_position(position_of: Callable[..., np.ndarray], m: Measurement, i: int) -> np.ndarray:
    """Base-frame antenna position of the ``i``-th pose of ``m``: ``position_of(key)`` (a
    pose's translation) without a lever arm, ``position_of(key, lever)`` with one (sparse
    keyframes; the caller's function then applies the pose's rotation)."""
    lever = m.levers[i] if m.levers else None
    key = m.pose_keys[i]
    return position_of(key) if lever is None else position_of(key, lever)
