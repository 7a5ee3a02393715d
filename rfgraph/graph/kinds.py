"""The kinds of measurement a graph row can be.

A ``StrEnum``, so a kind compares equal to its name (``MeasurementKind.TDOA == "tdoa"``),
hashes like it, and prints and serialises as it: results and reports keep plain names.
"""

from __future__ import annotations

import enum


class MeasurementKind(enum.StrEnum):
    """What a :class:`~rfgraph.graph.measurement.Measurement` measured."""

    ODOMETRY = "odometry"
    TDOA = "tdoa"
    RANGE = "range"
    PEER_RANGE = "peer_range"
    ALTITUDE = "altitude"
    POSE_PRIOR = "pose_prior"
    EMITTER_PRIOR = "emitter_prior"
    CLOCK_PRIOR = "clock_prior"
    """A Clock message's prior on a receiver clock, or the gauge's pin (log format v1.1)."""
    CLOCK_TRANSITION = "clock_transition"
    """The random walk of a receiver clock between two keyframes."""
    CLOCK_OFFSET = "clock_offset"
    """A measured offset between two receiver clocks, or against the base (ClockOffset)."""
    FDOA = "fdoa"
    """v1.2: a frequency difference of arrival, as a range-rate difference (m/s)."""
    VELOCITY = "velocity"
    """v1.2: the prior of a velocity nuisance variable (an Odometry message's velocity)."""


EMITTER_FIT_KINDS = frozenset({MeasurementKind.TDOA, MeasurementKind.RANGE, MeasurementKind.FDOA})
"""Kinds that place an emitter (its fit rows) and move with it when it is re-initialised."""
GATED_KINDS = frozenset(
    {MeasurementKind.TDOA, MeasurementKind.RANGE, MeasurementKind.PEER_RANGE, MeasurementKind.FDOA}
)
"""Kinds whose residuals the outlier gate judges."""
