"""Measurement records of flight-log format v1: frozen, typed, validated when built.

One class per message type of ``log-format-v1.md``. Field names carry their units
(``_m`` metres, ``_s`` seconds, ``_rad`` radians); every record has ``stamp`` in seconds on
the receivers' common clock. Vectors are tuples of floats so records are immutable and
hashable. Quaternions are ``(qx, qy, qz, qw)``. Per-axis sigmas are always stored as a
3-tuple (a scalar in the log is expanded when the record is built).

Building a record with a bad value raises :class:`rfgraph.errors.RecordError` whose message
names the field and the value; readers turn that into a skipped-message warning. A value that
parses but cannot be meant (a position 1e308 m away, a sigma of 1e308) is a bad value too: the
physical bounds below are enforced when a record is built, so that one absurd message is one
skipped message, never an overflow or a singular system somewhere downstream. They are
documented in ``docs/log-format.md`` ("Bounds the reader enforces").
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, TypeAlias

from rfgraph.errors import RecordError

SPEED_OF_LIGHT_M_S = 299_792_458.0
"""c, used to turn a TDOA in seconds into a range difference in metres."""

Vec3: TypeAlias = tuple[float, float, float]
Quat: TypeAlias = tuple[float, float, float, float]

MAX_ABS_STAMP_S = 1e12
"""Largest |stamp| (s): year ~33700 as Unix seconds. Beyond it a stamp is nanoseconds
written as seconds (Unix time in ns is ~1.7e18), or garbage."""

MAX_ABS_POSITION_M = 1e7
"""Largest |coordinate| of any position (m), in the base or an odometry frame: any point of
the Earth lies within 1e7 m of a base on it, on each axis."""

MAX_RANGE_M = 1e7
"""Largest range and largest |c * tdoa| (m), for the same reason."""

MAX_ABS_ALTITUDE_M = 1e5
"""Largest |altitude| (m): 100 km, the Karman line; no drone flies above it, and no base lies
that far below one."""

MAX_SIGMA = 1e6
"""Largest sigma, in metres (positions, ranges, altitudes, c * TDOA sigma) or radians. A
sigma this large already carries no information; a larger one (1e308) overflows to inf or 0
when squared, and the solve fails with it."""

_UNBOUNDED = sys.float_info.max
"""The bound of a value that only has to be finite (inf and NaN fail ``-b <= x <= b``)."""

MAX_SPEED_M_S = 1e4
"""Largest |component| of a velocity (m/s), v1.2: faster than anything in orbit (7.8 km/s);
beyond it a velocity is garbage (or mm/s written as m/s)."""

MAX_CARRIER_HZ = 1e12
"""Largest carrier frequency (Hz), v1.2: 1 THz, above every radio band."""

MAX_SIGMA_HZ = 1e6
"""Largest FDOA sigma (Hz), v1.2: a megahertz of frequency noise carries no Doppler (a
drone at 100 m/s shifts a 1 GHz carrier by 333 Hz)."""

MIN_QUAT_NORM, MAX_QUAT_NORM = 0.9, 1.1
"""A quaternion's norm must lie strictly between these; it is then normalised."""

STAMP_OUT_OF_BOUNDS = f"stamp is beyond ±{MAX_ABS_STAMP_S:g} s"
"""The reason (start of a RecordError message) of a stamp beyond :data:`MAX_ABS_STAMP_S`; the
reader counts these to recognise a log written in nanoseconds."""


def _finite(name: str, value: float, bound: float = _UNBOUNDED, unit: str = "") -> float:
    """``value`` as a float, refused when NaN, infinite or beyond ±``bound`` (``unit`` is
    how the bound is written in the message, e.g. ``" m"``)."""
    if type(value) is float:  # the common case, checked first (record building is hot)
        if -bound <= value <= bound:  # false for NaN too
            return value
        v = value
    else:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise RecordError(f"{name} is not a number ({value!r})")
        try:
            v = float(value)
        except OverflowError:  # a JSON integer beyond the float range (1e400 written out)
            msg = f"{name} is infinite (an integer beyond the float range)"
            raise RecordError(msg) from None
    if not math.isfinite(v):
        raise RecordError(f"{name} is {'NaN' if math.isnan(v) else 'infinite'}")
    if not -bound <= v <= bound:
        raise RecordError(f"{name} is beyond ±{bound:g}{unit}, got {v:g}")
    return v


def _positive(name: str, value: float, bound: float = MAX_SIGMA, unit: str = "") -> float:
    """A sigma: positive, finite, at most ``bound``."""
    v = _finite(name, value)
    if v <= 0.0:
        raise RecordError(f"{name} must be positive, got {v:g}")
    if v > bound:
        raise RecordError(f"{name} is above {bound:g}{unit}, got {v:g}")
    return v


def _vec(
    name: str, value: Sequence[float], n: int, bound: float = MAX_ABS_POSITION_M
) -> tuple[float, ...]:
    if type(value) in (list, tuple) and len(value) == n:
        v = tuple(value)
        # The common case (floats within bounds), without naming each element; the bound
        # comparison is false for NaN as well. Anything else takes the element-wise path.
        if all(type(x) is float and -bound <= x <= bound for x in v):
            return v
        return tuple(_finite(f"{name}[{i}]", x, bound, " m") for i, x in enumerate(value))
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != n:
        raise RecordError(f"{name} must be a list of {n} numbers, got {value!r}")
    return tuple(_finite(f"{name}[{i}]", x, bound, " m") for i, x in enumerate(value))


def _sigma3(name: str, value: float | Sequence[float]) -> Vec3:
    """A sigma given as one number or three (per axis), stored as three positive floats."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        s = _positive(name, value)
        return (s, s, s)
    v = _vec(name, value, 3, _UNBOUNDED)  # type: ignore[arg-type]  # a bool: refused there
    for i, x in enumerate(v):
        _positive(f"{name}[{i}]", x)
    return v  # type: ignore[return-value]


def _quat(name: str, value: Sequence[float]) -> Quat:
    q = _vec(name, value, 4, _UNBOUNDED)
    norm = math.sqrt(sum(x * x for x in q))
    if not MIN_QUAT_NORM < norm < MAX_QUAT_NORM:
        raise RecordError(f"{name} is not a unit quaternion (norm {norm:.3g})")
    if abs(norm - 1.0) < 1e-12:
        return q  # type: ignore[return-value]  # already unit: keep it bit-exact
    return tuple(x / norm for x in q)  # type: ignore[return-value]


def _id(name: str, value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise RecordError(f"{name} must be a non-empty string id, got {value!r}")
    if not value.isascii():  # JSON's "\ud800" escape gives a lone surrogate: no UTF-8 for it
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            msg = f"{name} is not valid Unicode (a lone surrogate), got {value!r}"
            raise RecordError(msg) from None
    return value


def _stamp(value: float) -> float:
    if type(value) is float and -MAX_ABS_STAMP_S <= value <= MAX_ABS_STAMP_S:
        return value
    v = _finite("stamp", value)
    if not -MAX_ABS_STAMP_S <= v <= MAX_ABS_STAMP_S:
        raise RecordError(f"{STAMP_OUT_OF_BOUNDS}, got {v:.4g}")
    return v


@dataclass(frozen=True, slots=True)
class Odometry:
    """A drone's pose in its own odometry frame (origin arbitrary).

    Only increments between consecutive messages of one drone are used. The sigmas are the
    standard deviations of the increment from the previous message, in the previous body
    frame; ``None`` means "use the configured default". v1.2: ``body_v_m_s`` is the drone's
    velocity at ``stamp`` in its body frame (m/s), ``sigma_velocity_m_s`` its per-body-axis
    sigma; velocity errors are independent between messages.
    """

    SCHEMA: ClassVar[str] = "rfgraph.Odometry"
    stamp: float
    drone: str
    odom_p_body_m: Vec3
    odom_q_body_xyzw: Quat
    sigma_position_m: Vec3 | None = None
    sigma_rotation_rad: Vec3 | None = None
    body_v_m_s: Vec3 | None = None
    sigma_velocity_m_s: Vec3 | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        s(self, "odom_p_body_m", _vec("position", self.odom_p_body_m, 3))
        s(self, "odom_q_body_xyzw", _quat("orientation", self.odom_q_body_xyzw))
        if self.sigma_position_m is not None:
            s(self, "sigma_position_m", _sigma3("sigma_position", self.sigma_position_m))
        if self.sigma_rotation_rad is not None:
            s(self, "sigma_rotation_rad", _sigma3("sigma_rotation", self.sigma_rotation_rad))
        if self.body_v_m_s is not None:
            v = _vec("velocity", self.body_v_m_s, 3, _UNBOUNDED)
            for i, x in enumerate(v):
                _finite(f"velocity[{i}]", x, MAX_SPEED_M_S, " m/s")
            s(self, "body_v_m_s", v)
        if self.sigma_velocity_m_s is not None:
            s(self, "sigma_velocity_m_s", _sigma3("sigma_velocity", self.sigma_velocity_m_s))


_TDOA_UNIT = f" s (c·tdoa {MAX_RANGE_M:g} m)"
_TDOA_SIGMA_UNIT = f" s (c·sigma {MAX_SIGMA:g} m)"


@dataclass(frozen=True, slots=True)
class Tdoa:
    """One emission heard by two drones: ``tdoa_s`` = arrival at a minus arrival at b."""

    SCHEMA: ClassVar[str] = "rfgraph.Tdoa"
    stamp: float
    emitter: str
    receiver_a: str
    receiver_b: str
    tdoa_s: float
    sigma_s: float

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "emitter", _id("emitter", self.emitter))
        s(self, "receiver_a", _id("receiver_a", self.receiver_a))
        s(self, "receiver_b", _id("receiver_b", self.receiver_b))
        if self.receiver_a == self.receiver_b:
            raise RecordError(f"receiver_a and receiver_b are the same drone ({self.receiver_a})")
        c = SPEED_OF_LIGHT_M_S
        s(self, "tdoa_s", _finite("tdoa", self.tdoa_s, MAX_RANGE_M / c, _TDOA_UNIT))
        s(self, "sigma_s", _positive("sigma", self.sigma_s, MAX_SIGMA / c, _TDOA_SIGMA_UNIT))

    @property
    def range_difference_m(self) -> float:
        """c * tdoa: |e - p_a| - |e - p_b| in metres."""
        return SPEED_OF_LIGHT_M_S * self.tdoa_s

    @property
    def sigma_m(self) -> float:
        """The TDOA standard deviation as a range-difference standard deviation, metres."""
        return SPEED_OF_LIGHT_M_S * self.sigma_s


@dataclass(frozen=True, slots=True)
class Fdoa:
    """v1.2: one emission's frequency as measured at a minus as measured at b, Hz.

    ``fdoa_hz = −(carrier / c)·(ṙ_a − ṙ_b) − carrier·(β_a − β_b)`` with ``ṙ_i`` the range rate
    of receiver i to the emitter (m/s) and ``β_i`` its clock's rate error (0 on the base
    clock); ``carrier_hz`` is the emission's nominal carrier frequency.
    """

    SCHEMA: ClassVar[str] = "rfgraph.Fdoa"
    stamp: float
    emitter: str
    receiver_a: str
    receiver_b: str
    fdoa_hz: float
    sigma_hz: float
    carrier_hz: float

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "emitter", _id("emitter", self.emitter))
        s(self, "receiver_a", _id("receiver_a", self.receiver_a))
        s(self, "receiver_b", _id("receiver_b", self.receiver_b))
        if self.receiver_a == self.receiver_b:
            raise RecordError(f"receiver_a and receiver_b are the same drone ({self.receiver_a})")
        carrier = _positive("carrier", self.carrier_hz, MAX_CARRIER_HZ, " Hz")
        s(self, "carrier_hz", carrier)
        # A difference as large as the carrier is no Doppler shift (ṙ would be c).
        s(self, "fdoa_hz", _finite("fdoa", self.fdoa_hz, carrier, " Hz (the carrier)"))
        s(self, "sigma_hz", _positive("sigma", self.sigma_hz, MAX_SIGMA_HZ, " Hz"))

    @property
    def hz_per_m_s(self) -> float:
        """``carrier / c``: the frequency shift of one m/s of range rate, Hz per m/s."""
        return self.carrier_hz / SPEED_OF_LIGHT_M_S


@dataclass(frozen=True, slots=True)
class Range:
    """A distance from ``drone`` to an emitter or to another drone (``peer``)."""

    SCHEMA: ClassVar[str] = "rfgraph.Range"
    stamp: float
    drone: str
    range_m: float
    sigma_m: float
    emitter: str | None = None
    peer: str | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        if (self.emitter is None) == (self.peer is None):
            raise RecordError("a Range needs exactly one of emitter or peer")
        if self.emitter is not None:
            s(self, "emitter", _id("emitter", self.emitter))
        else:
            s(self, "peer", _id("peer", self.peer))
            if self.peer == self.drone:
                raise RecordError(f"peer is the ranging drone itself ({self.drone})")
        r = _finite("range", self.range_m)
        if r < 0.0:
            raise RecordError(f"range must not be negative, got {r:g}")
        if r > MAX_RANGE_M:
            raise RecordError(f"range is above {MAX_RANGE_M:g} m, got {r:g}")
        s(self, "range_m", r)
        s(self, "sigma_m", _positive("sigma", self.sigma_m, MAX_SIGMA, " m"))


@dataclass(frozen=True, slots=True)
class Altitude:
    """The drone's z in the base frame (barometer, laser altimeter)."""

    SCHEMA: ClassVar[str] = "rfgraph.Altitude"
    stamp: float
    drone: str
    altitude_m: float
    sigma_m: float

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        s(self, "altitude_m", _finite("altitude", self.altitude_m, MAX_ABS_ALTITUDE_M, " m"))
        s(self, "sigma_m", _positive("sigma", self.sigma_m, MAX_SIGMA, " m"))


@dataclass(frozen=True, slots=True)
class PosePrior:
    """The drone's pose in the base frame at ``stamp``: what ties the answer to the base."""

    SCHEMA: ClassVar[str] = "rfgraph.PosePrior"
    stamp: float
    drone: str
    base_p_body_m: Vec3
    base_q_body_xyzw: Quat
    sigma_position_m: Vec3
    sigma_rotation_rad: Vec3

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        s(self, "base_p_body_m", _vec("position", self.base_p_body_m, 3))
        s(self, "base_q_body_xyzw", _quat("orientation", self.base_q_body_xyzw))
        s(self, "sigma_position_m", _sigma3("sigma_position", self.sigma_position_m))
        s(self, "sigma_rotation_rad", _sigma3("sigma_rotation", self.sigma_rotation_rad))


@dataclass(frozen=True, slots=True)
class EmitterPrior:
    """What is known of an emitter's position in the base frame.

    ``sigma_m`` entries that are ``None`` mean "nothing known on this axis"; at least one
    axis must be known.
    """

    SCHEMA: ClassVar[str] = "rfgraph.EmitterPrior"
    stamp: float
    emitter: str
    base_p_emitter_m: Vec3
    sigma_m: tuple[float | None, float | None, float | None]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "emitter", _id("emitter", self.emitter))
        s(self, "base_p_emitter_m", _vec("position", self.base_p_emitter_m, 3))
        sig = self.sigma_m
        if isinstance(sig, str) or not isinstance(sig, Sequence) or len(sig) != 3:
            raise RecordError(f"sigma must be a list of 3 numbers or nulls, got {sig!r}")
        out = tuple(None if x is None else _positive(f"sigma[{i}]", x) for i, x in enumerate(sig))
        if all(x is None for x in out):
            raise RecordError("sigma is null on every axis: the prior says nothing")
        s(self, "sigma_m", out)


@dataclass(frozen=True, slots=True)
class Truth:
    """Ground truth of a drone or an emitter, for evaluation only (never read by estimators).

    ``clock_offset_s`` (v1.1, drones only) is the true receiver-clock offset ``δ_drone`` at
    ``stamp``, seconds.
    """

    SCHEMA: ClassVar[str] = "rfgraph.Truth"
    stamp: float
    base_p_m: Vec3
    drone: str | None = None
    emitter: str | None = None
    base_q_xyzw: Quat | None = None
    clock_offset_s: float | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        if (self.drone is None) == (self.emitter is None):
            raise RecordError("a Truth needs exactly one of drone or emitter")
        if self.drone is not None:
            s(self, "drone", _id("drone", self.drone))
        else:
            s(self, "emitter", _id("emitter", self.emitter))
        s(self, "base_p_m", _vec("position", self.base_p_m, 3))
        if self.base_q_xyzw is not None:
            s(self, "base_q_xyzw", _quat("orientation", self.base_q_xyzw))
        if self.clock_offset_s is not None:
            if self.drone is None:
                raise RecordError("clock_offset is a drone's: an emitter's Truth cannot carry it")
            s(self, "clock_offset_s", _finite("clock_offset", self.clock_offset_s))


def _sigma_or_null(name: str, value: float | None) -> float | None:
    """A prior sigma that may be 0 (known exactly) or None (nothing known)."""
    if value is None:
        return None
    v = _finite(name, value)
    if v < 0.0:
        raise RecordError(f"{name} must not be negative, got {v:g}")
    return v


def _density(name: str, value: float) -> float:
    v = _finite(name, value)
    if v < 0.0:
        raise RecordError(f"{name} must not be negative (a noise density), got {v:g}")
    return v


@dataclass(frozen=True, slots=True)
class Clock:
    """v1.1: from ``stamp`` on, ``drone``'s receiver runs on its own clock.

    Its offset ``δ`` (s) from the base clock drifts at rate ``β`` (s/s), and both wander:
    ``dδ/dt = β + w``, ``dβ/dt = v`` with white noises of densities
    ``offset_density_s_per_sqrt_s`` and ``drift_density_per_sqrt_s``. ``offset_s`` ±
    ``offset_sigma_s`` and ``drift`` ± ``drift_sigma`` are what is known of ``δ`` and ``β`` at
    ``stamp``; a sigma of 0 means known exactly, ``None`` nothing known (a receiver switched
    on in flight). ``drift`` and ``drift_sigma`` are dimensionless (s/s: 1e-6 is 1 ppm).
    """

    SCHEMA: ClassVar[str] = "rfgraph.Clock"
    stamp: float
    drone: str
    offset_sigma_s: float | None
    drift_sigma: float | None
    offset_density_s_per_sqrt_s: float
    drift_density_per_sqrt_s: float
    offset_s: float = 0.0
    drift: float = 0.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        s(self, "offset_sigma_s", _sigma_or_null("offset_sigma", self.offset_sigma_s))
        s(self, "drift_sigma", _sigma_or_null("drift_sigma", self.drift_sigma))
        s(
            self,
            "offset_density_s_per_sqrt_s",
            _density("offset_density", self.offset_density_s_per_sqrt_s),
        )
        s(
            self,
            "drift_density_per_sqrt_s",
            _density("drift_density", self.drift_density_per_sqrt_s),
        )
        s(self, "offset_s", _finite("offset", self.offset_s))
        s(self, "drift", _finite("drift", self.drift))


@dataclass(frozen=True, slots=True)
class ClockOffset:
    """v1.1: a measured ``δ_drone − δ_peer`` at ``stamp`` (two-way time transfer between
    drones), or ``δ_drone`` against the base clock when ``peer`` is None (a sync with the base
    station). Seconds."""

    SCHEMA: ClassVar[str] = "rfgraph.ClockOffset"
    stamp: float
    drone: str
    offset_s: float
    sigma_s: float
    peer: str | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "stamp", _stamp(self.stamp))
        s(self, "drone", _id("drone", self.drone))
        if self.peer is not None:
            s(self, "peer", _id("peer", self.peer))
            if self.peer == self.drone:
                raise RecordError(f"peer is the drone itself ({self.drone})")
        s(self, "offset_s", _finite("offset", self.offset_s))
        s(self, "sigma_s", _positive("sigma", self.sigma_s))


Record: TypeAlias = (
    Odometry
    | Tdoa
    | Range
    | Altitude
    | PosePrior
    | EmitterPrior
    | Truth
    | Clock
    | ClockOffset
    | Fdoa
)
"""Any record of log format v1 (v1.1: Clock, ClockOffset; v1.2: Fdoa)."""

RECORD_TYPES: tuple[type, ...] = (
    *(Odometry, Tdoa, Range, Altitude, PosePrior, EmitterPrior, Truth),
    *(Clock, ClockOffset),
    Fdoa,
)
SCHEMA_NAMES: dict[str, type] = {t.SCHEMA: t for t in RECORD_TYPES}  # type: ignore[attr-defined]


def drones_of(record: Record) -> tuple[str, ...]:
    """The drone ids a record involves (both receivers of a Tdoa, both ends of a peer Range)."""
    if isinstance(record, Tdoa | Fdoa):
        return (record.receiver_a, record.receiver_b)
    if isinstance(record, Range | ClockOffset) and record.peer is not None:
        return (record.drone, record.peer)
    drone = getattr(record, "drone", None)
    return (drone,) if drone is not None else ()


def emitter_of(record: Record) -> str | None:
    """The emitter id a record names, if any."""
    return getattr(record, "emitter", None)
