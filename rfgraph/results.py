"""What an estimator returns: typed, frozen result records in the base frame.

These are plain NumPy records (no GTSAM objects), so reports, plots and users can consume
them without knowing the graph. Statuses, never exceptions, say what could not be estimated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

EmitterStatus = Literal["ok", "unobservable"]
DroneStatus = Literal["ok", "unobservable"]
SolverStatusName = Literal["converged", "max_iterations", "failed"]


@dataclass(frozen=True)
class DroneTrajectory:
    """A drone's estimated trajectory: one row per Odometry message of the drone.

    Attributes:
        drone: drone id.
        status: "ok", or "unobservable" when the graph could not fix this drone.
        stamps_s: (n,) stamps of the drone's Odometry messages, seconds.
        base_p_body_m: (n, 3) positions in the base frame, metres.
        base_q_body_xyzw: (n, 4) orientations in the base frame, quaternions (x, y, z, w).
        position_sigma_m: (n, 3) marginal standard deviations of the positions (base axes),
            or None when covariances were not computed.
        final_covariance: (6, 6) marginal covariance of the last pose (GTSAM's convention:
            body frame, [rotation (rad), translation (m)]), or None; the way home is
            computed from it (:mod:`rfgraph.estimation.home`).
    """

    drone: str
    status: DroneStatus
    stamps_s: np.ndarray
    base_p_body_m: np.ndarray
    base_q_body_xyzw: np.ndarray
    position_sigma_m: np.ndarray | None = None
    final_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class EmitterEstimate:
    """An emitter's estimated position in the base frame.

    Attributes:
        emitter: emitter id.
        status: "ok", or "unobservable" (then position and covariance are None).
        base_p_emitter_m: (3,) position, metres.
        covariance_m2: (3, 3) marginal covariance, square metres.
        reason: why an emitter is unobservable (one line), empty when ok.
    """

    emitter: str
    status: EmitterStatus
    base_p_emitter_m: np.ndarray | None = None
    covariance_m2: np.ndarray | None = None
    reason: str = ""

    @property
    def sigma_m(self) -> np.ndarray | None:
        """Per-axis standard deviations (x, y, z), metres."""
        if self.covariance_m2 is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance_m2), 0.0, None))


@dataclass(frozen=True)
class ClockTrack:
    """A drone's estimated receiver clock (log format v1.1): one row per keyframe of the
    drone from its Clock message's stamp on (all stamps on the base clock).

    Only differences of offsets enter a TDOA: when no measurement ties the common offset to
    the base clock, the solve holds the mean of the clocks' take-off states (the gauge,
    :mod:`rfgraph.graph.clocks`) and only the relative offsets are observed.

    Attributes:
        drone: drone id.
        status: "ok", or "unobservable" (then ``reason`` says why; the arrays still hold the
            estimate, whose sigmas are then at or near their priors).
        stamps_s: (n,) keyframe stamps, seconds.
        offset_s: (n,) offset ``δ`` from the base clock at each stamp, seconds.
        drift: (n,) rate error ``β``, s/s (1e-6 is 1 ppm).
        sigma_offset_s: (n,) marginal standard deviation of ``offset_s``, seconds, or None when
            covariances were not computed.
        sigma_drift: (n,) of ``drift``, s/s, or None.
        reference: the drone the relative offsets are taken against (the same for every
            drone of a result), or None when no two drones have clocks.
        relative_offset_s: (n,) ``δ_drone − δ_reference`` at each stamp, seconds (zeros for
            the reference itself), or None without a reference.
        sigma_relative_offset_s: (n,) its standard deviation, seconds, or None.
        absolute: whether a measurement ties the absolute offsets to the base clock (a
            sync against the base, or TDOA with a receiver on it); False: only
            ``relative_offset_s`` is observed, and the absolute offsets are known only as
            well as the Clock priors say (their sigmas then carry the priors' spread).
        reason: why the clock is unobservable (one line), empty when ok.
    """

    drone: str
    status: DroneStatus
    stamps_s: np.ndarray
    offset_s: np.ndarray
    drift: np.ndarray
    sigma_offset_s: np.ndarray | None = None
    sigma_drift: np.ndarray | None = None
    reference: str | None = None
    relative_offset_s: np.ndarray | None = None
    sigma_relative_offset_s: np.ndarray | None = None
    absolute: bool = True
    reason: str = ""


@dataclass(frozen=True)
class SolverReport:
    """How the optimisation went (a status, never an exception)."""

    status: SolverStatusName
    iterations: int
    initial_error: float
    final_error: float
    message: str = ""


@dataclass(frozen=True)
class RejectedMeasurement:
    """A measurement the outlier gate removed, with the ids the message had."""

    kind: Literal["tdoa", "range", "peer_range", "fdoa"]
    stamp: float
    ids: dict[str, str]
    residual_sigmas: float
    """|whitened residual| when it was rejected (in sigmas)."""


@dataclass(frozen=True)
class Result:
    """The estimate of one flight: trajectories, emitters, solver status and warnings.

    Built complete by the estimator and not changed afterwards: to add warnings or timings,
    make a new one (:meth:`with_warnings`, :meth:`with_timing`, or ``dataclasses.replace``).
    """

    drones: dict[str, DroneTrajectory]
    emitters: dict[str, EmitterEstimate]
    solver: SolverReport
    warnings: list[str] = field(default_factory=list)
    rejected: list[RejectedMeasurement] = field(default_factory=list)
    timing_s: dict[str, float] = field(default_factory=dict)
    clocks: dict[str, ClockTrack] = field(default_factory=dict)
    """Each free-running receiver's clock (log format v1.1); empty when every receiver keeps
    the base clock."""

    def with_warnings(self, extra: Iterable[str]) -> Result:
        """The same result with ``extra`` warnings after its own (a new record: a Result is
        not changed once built)."""
        return dataclasses.replace(self, warnings=[*self.warnings, *extra])

    def with_timing(self, **timing_s: float) -> Result:
        """The same result with these timings (s) added to its own (a new record)."""
        return dataclasses.replace(self, timing_s={**self.timing_s, **timing_s})
