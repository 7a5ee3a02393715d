"""Flights whose stated sigmas differ from the noise drawn, per measurement group.

Every sigma in a real log is somebody's guess; these flights are the test bench of the noise
calibration (:mod:`rfgraph.estimation.calibration`). The noise is drawn as the scenario says,
then the sigmas the records state are multiplied by a factor per group: ``{"tdoa": 1/3}``
states every TDOA sigma 3x too small, ``{"odometry_translation/d1": 4}`` states drone d1's
odometry translation 4x too loose. Group names are those of
:mod:`rfgraph.estimation.calibration.groups`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from rfgraph.estimation.calibration.groups import check_scales, scale_records

from .simulate import SimulatedFlight


def misstated(flight: SimulatedFlight, stated_over_drawn: Mapping[str, float]) -> SimulatedFlight:
    """The flight with each group's stated sigma multiplied by its factor (values, truth and
    record order unchanged, so ``late_arrivals`` still index the records).

    Args:
        flight: a :func:`~rfgraph.datasets.simulate` result.
        stated_over_drawn: group name or family prefix -> stated sigma / drawn sigma.

    Raises:
        ConfigError: an unknown group or a factor that is not positive and finite.
    """
    factors = check_scales(stated_over_drawn, "misstated()")
    if not factors:
        return flight
    records = scale_records(flight.records, factors)
    return dataclasses.replace(flight, records=tuple(records))
