"""Named scenarios, and :func:`preset` to build one with overrides (what the CLI calls).

=====================  =============================================================
name                   what it is
=====================  =============================================================
``default``            the paper's experiment: 3 drones on loops, TDOA from 4 ground
                       emitters, barometer, inter-drone ranges, 120 s
``range_only_planar``  a ground robot with wheel odometry ranging 4 unknown UWB
                       beacons; planar: Altitude (z = 0) messages and EmitterPriors
                       that know only z
``drone_base_station`` one drone ranging a base-station emitter of known position
                       (no TDOA)
``team_ranging``       4 robots (loop, lawnmower, waypoints, loop) ranging each other
                       and 3 unknown beacons (no TDOA)
``static``             3 drones on masts that never move, TDOA and peer ranges
``line_formation``     3 drones flying back and forth in line (trail) formation at one
                       altitude: every receiver always on one line
``one_pair``           2 drones on loops: one TDOA pair per emission
``coplanar``           3 drones on loops at one altitude (no climb) and emitters at that
                       same altitude
=====================  =============================================================

The last four are the degenerate geometries of the accuracy benchmark (``--degenerate``):
TDOA from them fixes some emitters only to a curve, a circle or a mirror pair, and an
estimator must say so rather than report a confident position.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from rfgraph.errors import ConfigError

from .scenario import (
    DroneSpec,
    EmitterField,
    NoiseSpec,
    Scenario,
    SensorRates,
    SensorSet,
    TrajectorySpec,
    checked_int,
    loop_team,
    vary,
)


def _default(n: int) -> Scenario:
    return Scenario(drones=loop_team(n))


def _range_only_planar(n: int) -> Scenario:
    robots = []
    for i in range(n):
        traj = TrajectorySpec(
            shape="lawnmower",
            cruise_altitude_m=0.0,
            speed_m_s=1.0,
            yaw_rate_rad_s=0.5,
            hold_s=1.0,
            centre_m=(-10.0 + 2.0 * i, -10.0),
            lanes=5,
            lane_length_m=20.0,
            lane_spacing_m=5.0,
            heading_rad=0.5 * math.pi * i,
        )
        robots.append(DroneSpec(f"r{i}", (2.0 * i, 0.0, 0.0), 0.4 + 1.1 * i, traj))
    return Scenario(
        drones=tuple(robots),
        emitters=EmitterField(
            count=4,
            area_radius_m=25.0,
            min_radius_m=5.0,
            height_m=(0.0, 0.0),
            hearing_range_m=60.0,
            id_prefix="b",
        ),
        rates=SensorRates(altitude_hz=5.0, emitter_range_hz=5.0),
        noise=NoiseSpec(
            odometry_sigma_position_m=0.01,
            odometry_sigma_rotation_rad=0.003,
            altitude_sigma_m=0.01,
            emitter_range_sigma_m=0.1,
            emitter_prior_sigma_z_m=0.05,
        ),
        sensors=SensorSet(tdoa=False, peer_ranges=n > 1, emitter_ranges=True, emitter_priors="z"),
    )


def _drone_base_station(n: int) -> Scenario:
    return Scenario(
        drones=loop_team(n, radii_m=(150.0, 250.0), altitudes_m=(50.0, 90.0)),
        emitters=EmitterField(count=1, positions_m=((0.0, 0.0, 3.0),), id_prefix="base"),
        rates=SensorRates(emitter_range_hz=5.0),
        noise=NoiseSpec(emitter_prior_sigma_xy_m=0.2, emitter_prior_sigma_z_m=0.2),
        sensors=SensorSet(tdoa=False, peer_ranges=n > 1, emitter_ranges=True, emitter_priors="xyz"),
    )


def _team_ranging(n: int) -> Scenario:
    plans = (
        TrajectorySpec(
            shape="loop",
            cruise_altitude_m=20.0,
            speed_m_s=5.0,
            centre_m=(60.0, 0.0),
            radius_m=60.0,
            wobble_rad=0.02,
        ),
        TrajectorySpec(
            shape="lawnmower",
            cruise_altitude_m=25.0,
            speed_m_s=5.0,
            centre_m=(-100.0, -100.0),
            lanes=4,
            lane_length_m=150.0,
            lane_spacing_m=30.0,
            wobble_rad=0.02,
        ),
        TrajectorySpec(
            shape="waypoints",
            cruise_altitude_m=30.0,
            speed_m_s=5.0,
            waypoints_m=((50.0, 80.0, 30.0), (-60.0, 90.0, 40.0), (-80.0, -20.0, 30.0)),
            wobble_rad=0.02,
        ),
        TrajectorySpec(
            shape="loop",
            cruise_altitude_m=35.0,
            speed_m_s=5.0,
            centre_m=(-40.0, 40.0),
            radius_m=50.0,
            clockwise=True,
            wobble_rad=0.02,
        ),
    )
    drones = tuple(
        DroneSpec(
            f"d{i}",
            (3.0 * math.cos(2 * math.pi * i / n), 3.0 * math.sin(2 * math.pi * i / n), 0.0),
            math.remainder(2.0 + 1.7 * i, 2 * math.pi),
            plans[i % len(plans)],
        )
        for i in range(n)
    )
    return Scenario(
        drones=drones,
        emitters=EmitterField(
            count=3, area_radius_m=150.0, min_radius_m=20.0, height_m=(0.0, 2.0), id_prefix="b"
        ),
        rates=SensorRates(peer_range_hz=2.0, emitter_range_hz=1.0),
        noise=NoiseSpec(peer_range_sigma_m=0.3, emitter_range_sigma_m=0.3),
        sensors=SensorSet(tdoa=False, peer_ranges=True, emitter_ranges=True),
    )


def _static(n: int) -> Scenario:
    drones = tuple(
        DroneSpec(
            f"d{i}",
            (
                150.0 * math.cos(2 * math.pi * i / n),
                150.0 * math.sin(2 * math.pi * i / n),
                10.0 + 10.0 * (i % 3),
            ),
            math.remainder(0.3 + 2.1 * i, 2 * math.pi),
            TrajectorySpec(shape="static"),
        )
        for i in range(n)
    )
    return Scenario(drones=drones, duration_s=60.0)


def _line_formation(n: int) -> Scenario:
    """Receivers on the line y = 0, z = 50 for the whole flight (pads at cruise altitude,
    so there is no climb): TDOA is symmetric under any rotation about that line."""
    drones = []
    for i in range(n):
        x0 = 40.0 * i
        traj = TrajectorySpec(
            shape="waypoints",
            cruise_altitude_m=50.0,
            waypoints_m=((x0, 0.0, 50.0), (x0 + 400.0, 0.0, 50.0)),
        )
        drones.append(DroneSpec(f"d{i}", (x0, 0.0, 50.0), 0.0, traj))
    return Scenario(drones=tuple(drones), duration_s=90.0)


def _one_pair(n: int) -> Scenario:
    return Scenario(drones=loop_team(n), duration_s=90.0)


def _coplanar(n: int) -> Scenario:
    """The team and the emitters at z = 30: the mirror of an emitter in the team's plane is
    itself, and the height enters the TDOA only quadratically."""
    team = tuple(
        replace(d, pad_m=(d.pad_m[0], d.pad_m[1], 30.0))
        for d in loop_team(n, altitudes_m=(30.0, 30.0), wobble_rad=0.0)
    )
    return Scenario(drones=team, emitters=EmitterField(height_m=(30.0, 30.0)), duration_s=90.0)


PRESETS: dict[str, tuple[int, Callable[[int], Scenario]]] = {
    "default": (3, _default),
    "range_only_planar": (1, _range_only_planar),
    "drone_base_station": (1, _drone_base_station),
    "team_ranging": (4, _team_ranging),
    "static": (3, _static),
    "line_formation": (3, _line_formation),
    "one_pair": (2, _one_pair),
    "coplanar": (3, _coplanar),
}
"""name -> (default number of drones, builder taking the number of drones)."""


MAX_PRESET_DRONES = 1000
"""The largest team :func:`preset` builds (checking a team's ids costs the square of it)."""


def expected_messages(scenario: Scenario) -> float:
    """An upper bound on the messages :func:`rfgraph.datasets.simulate` makes of ``scenario``
    (every emission and range heard): the size of the log and of the simulation's work."""
    n = len(scenario.drones)
    e = scenario.emitters.count
    r, on = scenario.rates, scenario.sensors
    per_s = n * r.odometry_hz * (2.0 if on.truth else 1.0)
    per_s += n * r.altitude_hz if on.altitude else 0.0
    per_s += n * (n - 1) / 2 * r.peer_range_hz if on.peer_ranges else 0.0
    per_s += e * r.emission_hz * max(n - 1, 0) if on.tdoa else 0.0
    per_s += e * r.emission_hz * max(n - 1, 0) if on.fdoa else 0.0
    per_s += n * e * r.emitter_range_hz if on.emitter_ranges else 0.0
    return per_s * scenario.duration_s + 2.0 * (n + e)


def preset_names() -> tuple[str, ...]:
    """The names :func:`preset` accepts."""
    return tuple(PRESETS)


def preset(
    name: str,
    *,
    drones: int | None = None,
    emitters: int | None = None,
    tdoa_sigma_ns: float | None = None,
    duration: float | None = None,
    **changes: Any,
) -> Scenario:
    """A named scenario, optionally varied.

    Args:
        name: one of :func:`preset_names`.
        drones: number of drones (the preset's own team pattern, resized), or None for the
            preset's default.
        emitters: number of emitters, or None for the preset's. A preset that places its
            emitters explicitly (``drone_base_station``) switches to random placement when
            the count changes.
        tdoa_sigma_ns: TDOA sigma in nanoseconds (the CLI's ``--tdoa-sigma-ns``), or None.
        duration: flight length in seconds (the CLI's ``--duration``; same as ``duration_s``).
        **changes: any other field, as accepted by :func:`rfgraph.datasets.scenario.vary`
            (``seed``, ``duration_s``, ``outlier_fraction``, ``tdoa_sigma_s``,
            ``noise__peer_range_sigma_m``, ...).

    Returns:
        The scenario.

    Raises:
        ConfigError: unknown name or field, or a bad value (more than
            :data:`MAX_PRESET_DRONES` drones among them).

    Example (the CLI's ``--tdoa-sigma-ns 5 --drones 6``)::

        sc = preset("default", drones=6, tdoa_sigma_s=5e-9, seed=2)
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    for alias, field_name, scale in (
        (tdoa_sigma_ns, "tdoa_sigma_s", 1e-9),
        (duration, "duration_s", 1.0),
    ):
        if alias is not None:
            if field_name in changes:
                raise ConfigError(f"preset: give {field_name} or its alias, not both")
            if isinstance(alias, bool) or not isinstance(alias, int | float):
                raise ConfigError(f"preset: {field_name} must be a number, got {alias!r}")
            changes[field_name] = alias * scale
    n_default, build = PRESETS[name]
    n = n_default if drones is None else checked_int("preset drones", drones, lo=1)
    if n > MAX_PRESET_DRONES:
        raise ConfigError(f"preset drones must be <= {MAX_PRESET_DRONES}, got {n}")
    scenario = build(n)
    if emitters is not None:
        field = scenario.emitters
        count = checked_int("preset emitters", emitters, lo=0)
        if field.positions_m is not None and count != field.count:
            field = replace(field, positions_m=None, count=count)
        scenario = replace(scenario, emitters=replace(field, count=count))
    return vary(scenario, **changes)
