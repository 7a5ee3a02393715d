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


EMITTER_FIT_KINDS = frozenset({MeasurementKind.TDOA, MeasurementKind.RANGE})
"""Kinds that place an emitter (its fit rows) and move with it when it is re-initialised."""
GATED_KINDS = frozenset({MeasurementKind.TDOA, MeasurementKind.RANGE, MeasurementKind.PEER_RANGE})
"""Kinds whose residuals the outlier gate judges."""
