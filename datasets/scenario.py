"""What to simulate: frozen, validated parameter objects with documented defaults.

A :class:`Scenario` nests one object per concern: the drones and their flight plans
(:class:`DroneSpec`, :class:`TrajectorySpec`), the emitter field (:class:`EmitterField`),
the sensor rates (:class:`SensorRates`), the noise (:class:`NoiseSpec`) and which sensors
exist (:class:`SensorSet`). ``Scenario()`` is the paper's experiment (see
:func:`default_scenario`). Everything is immutable, so Monte Carlo runs vary a scenario with
:func:`dataclasses.replace` or, for nested fields, :func:`vary`::

    sc = vary(default_scenario(), drones=8, tdoa_sigma_s=10e-9, outlier_fraction=0.05)

Bad values raise :class:`rfgraph.errors.ConfigError` with a one-line message naming the
field and the value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from rfgraph.errors import ConfigError

from .clocks import ClockSpec
from .schedules import TeamSchedule

SHAPES = ("loop", "lawnmower", "waypoints", "static")
"""Trajectory shapes a :class:`TrajectorySpec` may name."""

TDOA_NOISE_MODELS = ("pair", "arrival")
"""``pair``: independent noise per TDOA; ``arrival``: noise per arrival time (see NoiseSpec)."""

EMITTER_PRIOR_AXES = ("none", "z", "xyz")
"""Which axes an EmitterPrior knows: none (no prior), only z, or all three."""

MAX_SAMPLES = 20_000_000
"""Upper bound on odometry messages (drones x duration x rate): a guard against typos."""


# --- validation helpers: each returns the cleaned value or raises a one-line ConfigError ---


def _num(where: str, value: Any, *, lo: float | None = None, strict: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ConfigError(f"{where} is NaN")
    if lo is not None and (v <= lo if strict else v < lo):
        rel = ">" if strict else ">="
        raise ConfigError(f"{where} must be {rel} {lo:g}, got {v:g}")
    if math.isinf(v) and lo is None:
        raise ConfigError(f"{where} is infinite")
    return v


def _finite(where: str, value: Any, *, lo: float | None = None, strict: bool = True) -> float:
    v = _num(where, value, lo=lo, strict=strict)
    if math.isinf(v):
        raise ConfigError(f"{where} is infinite")
    return v


def checked_int(where: str, value: Any, *, lo: int) -> int:
    """``value`` as an int of at least ``lo``, or a ConfigError naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if value < lo:
        raise ConfigError(f"{where} must be >= {lo}, got {value}")
    return int(value)


def _vec(where: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != n:
        raise ConfigError(f"{where} must be a list of {n} numbers, got {value!r}")
    return tuple(_finite(f"{where}[{i}]", x) for i, x in enumerate(value))


def _choice(where: str, value: Any, options: Sequence[str]) -> str:
    if value not in options:
        raise ConfigError(f"{where} must be one of {', '.join(options)}; got {value!r}")
    return value


def _flag(where: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    return value


def _ident(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where} must be a non-empty string id, got {value!r}")
    return value


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# --- the parameter objects ---


@dataclass(frozen=True)
class TrajectorySpec:
    """A drone's flight plan: hold on the pad, climb, then fly a pattern at constant speed.

    Every plan starts with ``hold_s`` on the pad, a vertical climb at ``climb_rate_m_s`` to
    ``cruise_altitude_m`` (skipped when the pad is already there), and turns in place at
    ``yaw_rate_rad_s`` wherever the heading changes, so position and yaw are continuous
    functions of time. The pattern then repeats until the end of the flight:

    - ``loop``: a circle of ``radius_m`` around ``centre_m`` (entered at the point nearest
      the pad), yaw along the tangent;
    - ``lawnmower``: ``lanes`` parallel lanes of ``lane_length_m``, ``lane_spacing_m`` apart,
      starting at ``centre_m`` along ``heading_rad``, flown forth and back;
    - ``waypoints``: the 3-D ``waypoints_m`` in order, then back to the first, cyclically;
    - ``static``: never leaves the pad (no climb, no pattern).

    Attributes:
        shape: one of ``SHAPES``. Default "loop".
        cruise_altitude_m: base-frame z of the pattern, m. Default 50.
        speed_m_s: ground speed along the pattern and the transit to it, m/s. Default 10.
        climb_rate_m_s: vertical speed of the take-off climb, m/s. Default 3.
        yaw_rate_rad_s: turn-in-place rate, rad/s. Default 0.8.
        hold_s: time on the pad before take-off, s. Default 2.
        centre_m: (x, y) of the loop centre / the lawnmower's first corner, m. Default (0, 0).
        radius_m: loop radius, m. Default 200.
        clockwise: loop direction seen from above. Default False.
        lanes: number of lawnmower lanes. Default 5.
        lane_length_m: lawnmower lane length, m. Default 400.
        lane_spacing_m: lawnmower lane spacing, m. Default 50.
        heading_rad: lawnmower lane direction in the base frame, rad. Default 0.
        waypoints_m: (x, y, z) waypoints in the base frame, m. Default none.
        wobble_rad: amplitude of a slow roll/pitch sway while airborne (vibration-free body
            tilt, so odometry is fully 3-D), rad. Default 0.
    """

    shape: str = "loop"
    cruise_altitude_m: float = 50.0
    speed_m_s: float = 10.0
    climb_rate_m_s: float = 3.0
    yaw_rate_rad_s: float = 0.8
    hold_s: float = 2.0
    centre_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 200.0
    clockwise: bool = False
    lanes: int = 5
    lane_length_m: float = 400.0
    lane_spacing_m: float = 50.0
    heading_rad: float = 0.0
    waypoints_m: tuple[tuple[float, float, float], ...] = ()
    wobble_rad: float = 0.0

    def __post_init__(self) -> None:
        w = "TrajectorySpec"
        _set(self, "shape", _choice(f"{w}.shape", self.shape, SHAPES))
        _set(self, "cruise_altitude_m", _finite(f"{w}.cruise_altitude_m", self.cruise_altitude_m))
        for name in ("speed_m_s", "climb_rate_m_s", "yaw_rate_rad_s", "radius_m"):
            _set(self, name, _finite(f"{w}.{name}", getattr(self, name), lo=0.0))
        for name in ("lane_length_m", "lane_spacing_m"):
            _set(self, name, _finite(f"{w}.{name}", getattr(self, name), lo=0.0))
        _set(self, "hold_s", _finite(f"{w}.hold_s", self.hold_s, lo=0.0, strict=False))
        _set(self, "centre_m", _vec(f"{w}.centre_m", self.centre_m, 2))
        _set(self, "clockwise", _flag(f"{w}.clockwise", self.clockwise))
        _set(self, "lanes", checked_int(f"{w}.lanes", self.lanes, lo=1))
        _set(self, "heading_rad", _finite(f"{w}.heading_rad", self.heading_rad))
        wobble = _finite(f"{w}.wobble_rad", self.wobble_rad, lo=0.0, strict=False)
        if wobble > 0.5:
            raise ConfigError(f"{w}.wobble_rad must be <= 0.5 rad, got {wobble:g}")
        _set(self, "wobble_rad", wobble)
        wps = self.waypoints_m
        if isinstance(wps, str) or not isinstance(wps, Sequence):
            raise ConfigError(f"{w}.waypoints_m must be a list of [x, y, z], got {wps!r}")
        _set(
            self,
            "waypoints_m",
            tuple(_vec(f"{w}.waypoints_m[{i}]", p, 3) for i, p in enumerate(wps)),
        )
        if self.shape == "waypoints" and not self.waypoints_m:
            raise ConfigError(f"{w}.waypoints_m is empty but shape is 'waypoints'")


@dataclass(frozen=True)
class DroneSpec:
    """One drone: its id, its launch pad and its flight plan.

    The drone's odometry frame is its body frame at power-on (t = 0, on the pad), so its
    yaw relative to the base is ``pad_yaw_rad``: the odometry frame is not the base frame.

    Attributes:
        id: drone id (string, unique, never an emitter id).
        pad_m: launch pad (x, y, z) in the base frame, m. Default (0, 0, 0).
        pad_yaw_rad: heading on the pad in the base frame, rad. Default 0.
        trajectory: the flight plan. Default ``TrajectorySpec()``.
    """

    id: str
    pad_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pad_yaw_rad: float = 0.0
    trajectory: TrajectorySpec = TrajectorySpec()

    def __post_init__(self) -> None:
        _set(self, "id", _ident("DroneSpec.id", self.id))
        w = f"DroneSpec({self.id}).pad_m"
        _set(self, "pad_m", _vec(w, self.pad_m, 3))
        _set(self, "pad_yaw_rad", _finite(f"DroneSpec({self.id}).pad_yaw_rad", self.pad_yaw_rad))
        if not isinstance(self.trajectory, TrajectorySpec):
            raise ConfigError(
                f"DroneSpec({self.id}).trajectory must be a TrajectorySpec, "
                f"got {type(self.trajectory).__name__}"
            )


@dataclass(frozen=True)
class EmitterField:
    """The unknown RF emitters on the ground.

    Positions are drawn from the scenario seed (uniform over the annulus
    ``min_radius_m``..``area_radius_m`` around the base origin, z uniform in ``height_m``)
    unless ``positions_m`` gives them. Ids are ``f"{id_prefix}{i}"``.

    Attributes:
        count: number of emitters. Default 4.
        area_radius_m: emitters lie within this distance (xy) of the base, m. Default 600.
        min_radius_m: and at least this far, m. Default 50.
        height_m: (low, high) range of emitter z in the base frame, m. Default (0, 10).
        positions_m: explicit (x, y, z) per emitter (then ``count`` must match). Default none.
        hearing_range_m: a drone hears an emitter (TDOA, emitter range) within this 3-D
            distance, m. Default 3000 (everyone hears everything in the default flight).
        id_prefix: prefix of emitter ids. Default "e".
        continuous_wave: how many emitters (the last ones) are continuous carriers: no
            arrival time to take, so they give FDOA only (``SensorSet.fdoa`` must be on).
            Default 0.
        carrier_hz: every emitter's carrier frequency, Hz (FDOA). Default 433e6.
    """

    count: int = 4
    area_radius_m: float = 600.0
    min_radius_m: float = 50.0
    height_m: tuple[float, float] = (0.0, 10.0)
    positions_m: tuple[tuple[float, float, float], ...] | None = None
    hearing_range_m: float = 3000.0
    id_prefix: str = "e"
    continuous_wave: int = 0
    carrier_hz: float = 433e6

    def __post_init__(self) -> None:
        w = "EmitterField"
        _set(self, "count", checked_int(f"{w}.count", self.count, lo=0))
        _set(self, "area_radius_m", _finite(f"{w}.area_radius_m", self.area_radius_m, lo=0.0))
        r_min = _finite(f"{w}.min_radius_m", self.min_radius_m, lo=0.0, strict=False)
        if r_min > self.area_radius_m:
            raise ConfigError(
                f"{w}.min_radius_m ({r_min:g}) exceeds area_radius_m ({self.area_radius_m:g})"
            )
        _set(self, "min_radius_m", r_min)
        lo, hi = _vec(f"{w}.height_m", self.height_m, 2)
        if lo > hi:
            raise ConfigError(f"{w}.height_m must be (low, high), got ({lo:g}, {hi:g})")
        _set(self, "height_m", (lo, hi))
        _set(self, "hearing_range_m", _num(f"{w}.hearing_range_m", self.hearing_range_m, lo=0.0))
        _set(self, "id_prefix", _ident(f"{w}.id_prefix", self.id_prefix))
        cw = checked_int(f"{w}.continuous_wave", self.continuous_wave, lo=0)
        if cw > self.count:
            raise ConfigError(f"{w}.continuous_wave ({cw}) exceeds count ({self.count})")
        _set(self, "carrier_hz", _finite(f"{w}.carrier_hz", self.carrier_hz, lo=0.0))
        if self.positions_m is not None:
            pos = self.positions_m
            if isinstance(pos, str) or not isinstance(pos, Sequence):
                raise ConfigError(f"{w}.positions_m must be a list of [x, y, z], got {pos!r}")
            points = tuple(_vec(f"{w}.positions_m[{i}]", p, 3) for i, p in enumerate(pos))
            if len(points) != self.count:
                raise ConfigError(
                    f"{w}.count is {self.count} but positions_m gives {len(points)} emitters"
                )
            _set(self, "positions_m", points)

    @property
    def ids(self) -> tuple[str, ...]:
        """The emitter ids, in order."""
        return tuple(f"{self.id_prefix}{i}" for i in range(self.count))


@dataclass(frozen=True)
class SensorRates:
    """How often each sensor reports. Stamps of every sensor but odometry start at a random
    phase (per drone, pair or emitter), so they are not aligned with odometry stamps.

    Attributes:
        odometry_hz: odometry messages per drone per second. Default 10.
        emission_hz: emissions per emitter per second (each gives TDOA). Default 1.
        altitude_hz: barometer messages per drone per second. Default 5.
        peer_range_hz: ranges per pair of drones per second. Default 2.
        emitter_range_hz: ranges per (drone, emitter) per second. Default 1.
    """

    odometry_hz: float = 10.0
    emission_hz: float = 1.0
    altitude_hz: float = 5.0
    peer_range_hz: float = 2.0
    emitter_range_hz: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = _finite(f"SensorRates.{f.name}", getattr(self, f.name), lo=0.0)
            if v > 1000.0:
                raise ConfigError(f"SensorRates.{f.name} must be <= 1000 Hz, got {v:g}")
            _set(self, f.name, v)


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations of every simulated measurement (all Gaussian, zero mean).

    TDOA noise model (``tdoa_noise_model``):

    - ``pair`` (default): every Tdoa message gets its own independent N(0, sigma) noise.
      This is exactly what the estimator models (one independent factor per message).
    - ``arrival``: each receiver's arrival time gets N(0, sigma / sqrt(2)), and a Tdoa is the
      difference of two arrivals: still sigma per message, but the pairs of one emission that
      share the reference receiver are correlated (coefficient 0.5), as in a real receiver
      network. Use it to measure what ignoring that correlation costs.

    Attributes:
        odometry_sigma_position_m: per-axis sigma of the translation part of each odometry
            increment, m. Default 0.02.
        odometry_sigma_rotation_rad: per-axis sigma of the rotation part, rad. Default 0.002.
        altitude_sigma_m: barometer sigma, m. Default 0.5.
        tdoa_sigma_s: TDOA sigma, s. Default 3e-9 (0.9 m of range difference).
        tdoa_noise_model: "pair" or "arrival" (see above). Default "pair".
        peer_range_sigma_m: inter-drone range sigma, m. Default 0.5.
        emitter_range_sigma_m: drone-to-emitter range sigma, m. Default 0.5.
        prior_sigma_position_m: PosePrior position sigma (per base axis), m. Default 0.05.
        prior_sigma_rotation_rad: PosePrior rotation sigma (per body axis), rad. Default 0.01.
        emitter_prior_sigma_xy_m: EmitterPrior x, y sigma when those axes are known, m.
            Default 20.
        emitter_prior_sigma_z_m: EmitterPrior z sigma, m. Default 2.
        fdoa_sigma_hz: FDOA sigma, Hz. Default 0.1.
        velocity_sigma_m_s: per-axis sigma of the odometry's body velocity, m/s. Default 0.05.
    """

    odometry_sigma_position_m: float = 0.02
    odometry_sigma_rotation_rad: float = 0.002
    altitude_sigma_m: float = 0.5
    tdoa_sigma_s: float = 3e-9
    tdoa_noise_model: str = "pair"
    peer_range_sigma_m: float = 0.5
    emitter_range_sigma_m: float = 0.5
    prior_sigma_position_m: float = 0.05
    prior_sigma_rotation_rad: float = 0.01
    emitter_prior_sigma_xy_m: float = 20.0
    emitter_prior_sigma_z_m: float = 2.0
    fdoa_sigma_hz: float = 0.1
    velocity_sigma_m_s: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "tdoa_noise_model":
                _choice(f"NoiseSpec.{f.name}", self.tdoa_noise_model, TDOA_NOISE_MODELS)
                continue
            _set(self, f.name, _finite(f"NoiseSpec.{f.name}", getattr(self, f.name), lo=0.0))


@dataclass(frozen=True)
class SensorSet:
    """Which measurements the flight produces.

    Attributes:
        tdoa: Tdoa messages: for each emission, the pairs (ref, other) of the drones that hear
            it, ref being the first hearing drone in scenario order. Default True.
        peer_ranges: Range messages between every pair of drones. Default True.
        emitter_ranges: Range messages from each drone to each emitter it hears.
            Default False.
        altitude: Altitude (barometer) messages. Default True.
        pose_priors: a PosePrior per drone at t = 0 (on the pad). Default True.
        emitter_priors: "none", "z" (sigma [null, null, s]) or "xyz". Default "none".
        truth: Truth messages (drones at every odometry stamp, emitters once). Default True.
        peer_range_max_m: no peer range beyond this distance, m. Default infinite.
        fdoa: Fdoa messages (log format v1.2) for every emission, on the TDOA pairs, and the
            body velocity in every Odometry message. Default False.
    """

    tdoa: bool = True
    peer_ranges: bool = True
    emitter_ranges: bool = False
    altitude: bool = True
    pose_priors: bool = True
    emitter_priors: str = "none"
    truth: bool = True
    peer_range_max_m: float = math.inf
    fdoa: bool = False

    def __post_init__(self) -> None:
        _flag("SensorSet.fdoa", self.fdoa)
        for name in ("tdoa", "peer_ranges", "emitter_ranges", "altitude", "pose_priors", "truth"):
            _flag(f"SensorSet.{name}", getattr(self, name))
        _choice("SensorSet.emitter_priors", self.emitter_priors, EMITTER_PRIOR_AXES)
        _set(
            self,
            "peer_range_max_m",
            _num("SensorSet.peer_range_max_m", self.peer_range_max_m, lo=0.0),
        )


def loop_team(
    n: int = 3,
    *,
    altitudes_m: tuple[float, float] = (40.0, 80.0),
    radii_m: tuple[float, float] = (150.0, 270.0),
    speed_m_s: float = 10.0,
    pad_spacing_m: float = 5.0,
    wobble_rad: float = 0.02,
) -> tuple[DroneSpec, ...]:
    """``n`` drones ``d0``.. leaving pads around the base on loops that pass near the base.

    Drone i cruises at an altitude and radius spread linearly over ``altitudes_m`` and
    ``radii_m`` (40/60/80 m and 150/210/270 m for three), its loop centred ``radius`` away
    from the base in direction 2*pi*i/n, alternately counter-clockwise and clockwise. Pads lie
    on a circle of ``pad_spacing_m`` around the base origin; pad yaws differ from the base's
    (so each odometry frame is rotated with respect to the base).

    Args:
        n: number of drones, >= 1.
        altitudes_m: (first, last) cruise altitude, m.
        radii_m: (first, last) loop radius, m.
        speed_m_s: cruise speed, m/s.
        pad_spacing_m: radius of the circle of pads, m.
        wobble_rad: roll/pitch sway amplitude while airborne, rad.

    Returns:
        The drone specs, in id order.
    """
    n = checked_int("loop_team n", n, lo=1)
    out = []
    for i in range(n):
        frac = i / (n - 1) if n > 1 else 0.0
        bearing = 2.0 * math.pi * i / n
        radius = radii_m[0] + frac * (radii_m[1] - radii_m[0])
        traj = TrajectorySpec(
            shape="loop",
            cruise_altitude_m=altitudes_m[0] + frac * (altitudes_m[1] - altitudes_m[0]),
            speed_m_s=speed_m_s,
            centre_m=(radius * math.cos(bearing), radius * math.sin(bearing)),
            radius_m=radius,
            clockwise=i % 2 == 1,
            wobble_rad=wobble_rad,
        )
        pad = (pad_spacing_m * math.cos(bearing), pad_spacing_m * math.sin(bearing), 0.0)
        out.append(DroneSpec(f"d{i}", pad, math.remainder(0.9 + 2.3 * i, 2 * math.pi), traj))
    return tuple(out)


@dataclass(frozen=True)
class Scenario:
    """A whole simulated flight. ``Scenario()`` is :func:`default_scenario`.

    Attributes:
        drones: the team, in order (TDOA reference = first hearing drone in this order).
            Default ``loop_team(3)``.
        emitters: the emitter field. Default ``EmitterField()`` (4 within 600 m).
        rates: sensor rates. Default ``SensorRates()``.
        noise: noise sigmas. Default ``NoiseSpec()``.
        sensors: which sensors exist. Default ``SensorSet()``.
        outlier_fraction: fraction of Tdoa messages given a multipath-like late arrival at
            one of their two receivers (chosen with probability 1/2): that arrival is delayed
            by U(30, 300) m / c, so the tdoa shifts by +delay if it is receiver a and by
            -delay if it is b. In [0, 1]. Default 0.
        duration_s: flight length, s (odometry at 0, 1/rate, ... up to duration). Default 120.
        seed: seed of every random draw (emitter positions, phases, noise), >= 0. Default 0.
        clock: the receivers' own clocks (log format v1.1; see
            :mod:`rfgraph.datasets.clocks`), or None: every receiver on the base clock, a
            v1 log. Default None.
        schedule: the team's ranging and TDOA-pair schedule (:mod:`.schedules`); None:
            every pair ranged at ``peer_range_hz``, TDOA against the first hearing drone.
            Default None.
    """

    drones: tuple[DroneSpec, ...] = loop_team(3)
    emitters: EmitterField = EmitterField()
    rates: SensorRates = SensorRates()
    noise: NoiseSpec = NoiseSpec()
    sensors: SensorSet = SensorSet()
    outlier_fraction: float = 0.0
    duration_s: float = 120.0
    seed: int = 0
    clock: ClockSpec | None = None
    schedule: TeamSchedule | None = None

    def __post_init__(self) -> None:
        self._check_drones()
        if self.schedule is not None and not isinstance(self.schedule, TeamSchedule):
            got = type(self.schedule).__name__
            raise ConfigError(f"Scenario.schedule must be a TeamSchedule or None, got {got}")
        for name, kind in (
            ("emitters", EmitterField),
            ("rates", SensorRates),
            ("noise", NoiseSpec),
            ("sensors", SensorSet),
        ):
            if not isinstance(getattr(self, name), kind):
                got = type(getattr(self, name)).__name__
                raise ConfigError(f"Scenario.{name} must be a {kind.__name__}, got {got}")
        clash = set(self.emitters.ids) & {d.id for d in self.drones}
        if clash:
            raise ConfigError(f"Scenario: ids used by both a drone and an emitter: {sorted(clash)}")
        frac = _finite("Scenario.outlier_fraction", self.outlier_fraction, lo=0.0, strict=False)
        if frac > 1.0:
            raise ConfigError(f"Scenario.outlier_fraction must be <= 1, got {frac:g}")
        if self.emitters.continuous_wave and not self.sensors.fdoa:
            raise ConfigError(
                "Scenario: continuous-wave emitters give FDOA only: turn sensors.fdoa on"
            )
        _set(self, "outlier_fraction", frac)
        _set(self, "duration_s", _finite("Scenario.duration_s", self.duration_s, lo=0.0))
        _set(self, "seed", checked_int("Scenario.seed", self.seed, lo=0))
        self._check_clock()
        samples = len(self.drones) * self.duration_s * self.rates.odometry_hz
        if samples > MAX_SAMPLES:
            raise ConfigError(
                f"Scenario: {samples:.3g} odometry messages (drones x duration_s x odometry_hz) "
                f"exceed the limit of {MAX_SAMPLES:.3g}"
            )

    def _check_drones(self) -> None:
        drones = self.drones
        if isinstance(drones, DroneSpec) or not isinstance(drones, Sequence):
            raise ConfigError(f"Scenario.drones must be a list of DroneSpec, got {drones!r}")
        drones = tuple(drones)
        if not drones:
            raise ConfigError("Scenario.drones is empty: a flight needs at least one drone")
        for i, d in enumerate(drones):
            if not isinstance(d, DroneSpec):
                raise ConfigError(f"Scenario.drones[{i}] is not a DroneSpec ({d!r})")
        ids = [d.id for d in drones]
        dup = sorted({x for x in ids if ids.count(x) > 1})
        if dup:
            raise ConfigError(f"Scenario.drones: duplicate drone ids {dup}")
        _set(self, "drones", drones)

    def _check_clock(self) -> None:
        clock = self.clock
        if clock is None:
            return
        if not isinstance(clock, ClockSpec):
            raise ConfigError(f"Scenario.clock must be a ClockSpec or None, got {clock!r}")
        ids = [d.id for d in self.drones]
        if clock.reference_drone is not None and clock.reference_drone not in ids:
            raise ConfigError(
                f"Scenario.clock.reference_drone {clock.reference_drone!r} is not a drone "
                f"({', '.join(ids)})"
            )

    @property
    def drone_ids(self) -> tuple[str, ...]:
        """The drone ids, in scenario order."""
        return tuple(d.id for d in self.drones)


def default_scenario() -> Scenario:
    """The paper's experiment (``/work/shared/notes/initialisation.md``).

    Three drones leave pads at the base for loops of 150/210/270 m radius at 40/60/80 m and
    10 m/s; 10 Hz odometry with 0.02 m / 0.002 rad increment noise; a barometer; inter-drone
    ranges; four ground emitters within 600 m of the base emitting at 1 Hz, each emission
    giving the TDOA pairs (d0, d1) and (d0, d2) with 3 ns noise; 120 s.
    """
    return Scenario()


_SECTION_TYPES: dict[str, type] = {
    "emitters": EmitterField,
    "rates": SensorRates,
    "noise": NoiseSpec,
    "sensors": SensorSet,
}
_SECTIONS = tuple(_SECTION_TYPES)


def vary(scenario: Scenario, **changes: Any) -> Scenario:
    """A copy of ``scenario`` with fields changed, nested fields included.

    Keys are ``Scenario`` fields (``duration_s``, ``seed``, ...), ``section__field`` for a
    field of a section (``noise__tdoa_sigma_s``; sections: emitters, rates, noise,
    sensors), or a bare section field name when only one section has it
    (``tdoa_sigma_s``, ``odometry_hz``). ``drones=<int>`` replaces the team by
    ``loop_team(n)``; ``emitters=<int>`` sets the emitter count.

    Raises:
        ConfigError: unknown or ambiguous key, or a bad value.
    """
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {s: {} for s in _SECTIONS}
    top_names = {f.name for f in fields(Scenario)}
    for key, value in changes.items():
        if key == "drones" and isinstance(value, int) and not isinstance(value, bool):
            top["drones"] = loop_team(value)
        elif key == "emitters" and isinstance(value, int) and not isinstance(value, bool):
            nested["emitters"]["count"] = value
        elif key in top_names:
            top[key] = value
        else:
            section, name = _resolve(key)
            nested[section][name] = value
    for section, sub in nested.items():
        if sub:
            base = top.get(section, getattr(scenario, section))
            top[section] = replace(base, **sub)
    return replace(scenario, **top)


def _resolve(key: str) -> tuple[str, str]:
    """Map ``section__field`` or a unique bare field name to (section, field)."""
    names = {s: {f.name for f in fields(t)} for s, t in _SECTION_TYPES.items()}
    if "__" in key:
        section, name = key.split("__", 1)
        if section in names and name in names[section]:
            return section, name
        raise ConfigError(f"unknown scenario field {key!r}")
    owners = [s for s in _SECTIONS if key in names[s]]
    if len(owners) == 1:
        return owners[0], key
    if owners:
        raise ConfigError(
            f"scenario field {key!r} is ambiguous: use one of "
            + ", ".join(f"{s}__{key}" for s in owners)
        )
    raise ConfigError(f"unknown scenario field {key!r}")
