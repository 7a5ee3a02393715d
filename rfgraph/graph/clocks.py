"""Receiver clocks in the graph (log format v1.1): the states, their factors, their gauge.

The anchored form of ``notes/clocks.md``. A drone's receiver runs on its own clock from its
first Clock message's stamp ``t0`` on. Its states:

- a take-off state ``x0 = [c·δ, c·β]`` at ``t0`` (key ``a``,
  :func:`~rfgraph.graph.keys.clock_anchor_key`), with the Clock message's prior;
- at each keyframe ``k`` after ``t0`` the accumulated noise ``w_k`` (key ``c``, index that of
  the keyframe's pose), zero at ``t0`` and chained by the exact random-walk transition.

The clock at a stamp ``t`` of a measurement attached to keyframe ``k`` is
``c·δ(t) = x0[0] + x0[1]·(t − t0) + w_k[0] + w_k[1]·(t − t_k)``: two reads
(:data:`rfgraph.factors.clock.ClockReads`). The random walk between ``t_k`` and ``t`` is not in
the states; its variance is added to the measurement's, as the odometry's between keyframe and
stamp is for the poses. A stamp before ``t0`` reads the base clock (``δ = 0``).

Why anchored, not one absolute state per keyframe: with stiff oscillators (an OCXO's densities)
the chain of absolute states made GTSAM's elimination indeterminate, and this form kept every
case solvable (``notes/clocks.md``); it also keeps the take-off state, which every measurement
of the drone informs, out of the online window's marginalisation.

The gauge. Only differences of offsets enter a TDOA or a sync between drones. A set of clocked
drones tied to each other by TDOA or ClockOffset has its common offset measured only by syncs
against the base or TDOA with a receiver on the base clock (its common rate by a pairing with
the base clock, or syncs at two stamps). Where nothing measures it, only the Clock priors hold
it, about 1e8 times more loosely than the data hold the differences, and GTSAM's elimination
then finds the system indeterminate. So the mean of the set's take-off states is held at the
mean of their priors (:func:`rfgraph.factors.clock_mean_factor`): for clocks with identical
priors the mean and the differences are independent a priori, and the differences come out
exactly as without the hold. The offsets are then reported relative to a reference drone
(:meth:`ReceiverClocks.expect`; :mod:`rfgraph.estimation.clock_tracks` gives the absolute
ones the priors' spread of the mean back).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from rfgraph import factors as F
from rfgraph.factors.clock import (
    MEAN_HOLD_SIGMA_M,
    ClockReads,
    clock_densities_m,
    clock_state_prior_m,
    state_of_m,
)
from rfgraph.graph.keys import clock_anchor_key, clock_key
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Assembled, Measurement, NewPose, Row
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock, ClockOffset, Record, Tdoa

MIN_DENSITY = 1e-15
"""A density below this (s/√s or 1/√s; zero: a perfect oscillator) is taken as this: far
below any real oscillator's, it keeps the transition's information finite, and in the anchored
form such a wander is merely held near zero."""

HOLD_RANGE_M = (1e-6, 10.0)
"""Bounds (m) of the gauge's hold sigma."""

Warn = Callable[[str], None]


@dataclass
class DroneClock:
    """One drone's clock: its model (the first Clock message) and its states so far."""

    record: Clock
    drone_index: int
    offset_density_m: float
    drift_density_m: float
    pin: tuple[bool, bool] = (False, False)
    """On the first clock of a set whose common mode nothing measures: whether the mean
    take-off offset, rate of the set is held (:meth:`ReceiverClocks.expect`)."""
    anchored: bool = False
    """Whether the take-off state exists in the graph (made at its first use)."""
    wander: dict[int, tuple[int, float]] = field(default_factory=dict)
    """Pose key -> (clock key, keyframe stamp) of the accumulated noise there."""
    last: tuple[int, float] | None = None
    """(key, stamp) of the newest accumulated-noise state."""

    @property
    def t0(self) -> float:
        return self.record.stamp

    @property
    def anchor_key(self) -> int:
        return clock_anchor_key(self.drone_index)

    def walk_variance_m2(self, dt_s: float) -> float:
        """Variance (m²) of the offset's random walk over ``|dt_s|``, from a known state."""
        dt = abs(dt_s)
        q1, q2 = self.offset_density_m**2, self.drift_density_m**2
        return q1 * dt + q2 * dt**3 / 3.0


@dataclass(frozen=True)
class ClockGauge:
    """What the log ties of its clocks (:meth:`ReceiverClocks.expect`)."""

    reference: str | None
    """The drone relative offsets are reported against (first clocked drone by id)."""
    absolute: dict[str, bool]
    """Per clocked drone, whether its absolute offset is tied to the base clock."""
    pins: dict[str, tuple[bool, bool]]
    """Per set of clocks whose common mode nothing measures, keyed by its first drone:
    whether the mean offset, rate of their take-off states is held (the gauge)."""
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per clocked drone, the clocks tied to it by TDOA or ClockOffset (itself included)."""
    hold_sigma_m: float = MEAN_HOLD_SIGMA_M
    """Sigma (m, m/s) of the hold on a free set's mean: the log's median TDOA sigma, within
    :data:`HOLD_RANGE_M` (:func:`rfgraph.factors.clock_mean_factor`)."""


class ReceiverClocks:
    """The assembler's receiver clocks: a :class:`DroneClock` per drone with a Clock message."""

    def __init__(self, warn: Warn, snap_tolerance_s: float):
        self.clocks: dict[str, DroneClock] = {}
        self.gauge = ClockGauge(None, {}, {}, {})
        self._warn = warn
        self._tol = snap_tolerance_s
        self._expected = False

    # ------------------------------------------------------------------ the gauge
    def expect(self, records: Iterable[Record]) -> ClockGauge:
        """Decide the gauge from the log's records (the batch: the whole log; online: what it
        knows), before the clocks' first states are made. Warns once per set of clocks whose
        common offset (or rate) nothing ties to the base clock."""
        first: dict[str, Clock] = {}
        edges: list[tuple[str, str]] = []
        tied: dict[str, set[float]] = {}  # drone -> stamps where something ties it to base
        tied_rate: set[str] = set()
        clocked_pairs: list[tuple[str, str | None, float]] = []
        tdoa_sigmas: list[float] = []
        for r in records:
            if isinstance(r, Clock):
                first.setdefault(r.drone, r)
            elif isinstance(r, Tdoa):
                clocked_pairs.append((r.receiver_a, r.receiver_b, r.stamp))
                tdoa_sigmas.append(r.sigma_m)
            elif isinstance(r, ClockOffset):
                clocked_pairs.append((r.drone, r.peer, r.stamp))
        for a, b, stamp in clocked_pairs:
            ca, cb = a in first, b is not None and b in first
            if ca and cb:
                edges.append((a, b))  # type: ignore[arg-type]  # cb: b is a drone
            elif ca or cb:
                d = a if ca else b
                tied.setdefault(d, set()).add(round(stamp, 3))  # type: ignore[arg-type]
        for d, stamps in tied.items():
            if len(stamps) >= 2:
                tied_rate.add(d)
        absolute: dict[str, bool] = {}
        pins: dict[str, tuple[bool, bool]] = {}
        groups: dict[str, tuple[str, ...]] = {}
        for group in _components(sorted(first), edges):
            offset = any(d in tied for d in group)
            rate = any(d in tied_rate for d in group)
            for d in group:
                absolute[d] = offset and rate
                groups[d] = tuple(group)
            if offset and rate:
                continue
            pins[group[0]] = (not offset, not rate)
            what = " and ".join(
                w for w, free in (("offset", not offset), ("rate", not rate)) if free
            )
            self._warn(
                f"nothing measures the common clock {what} of {', '.join(group)} against the "
                "base clock (no sync with the base, no TDOA with a receiver on it): their mean "
                f"is held at their Clock priors' and offsets are reported relative to {group[0]}"
            )
        hold = float(np.median(tdoa_sigmas)) if tdoa_sigmas else MEAN_HOLD_SIGMA_M
        hold = min(max(hold, HOLD_RANGE_M[0]), HOLD_RANGE_M[1])
        self.gauge = ClockGauge(min(first) if first else None, absolute, pins, groups, hold)
        for d, c in self.clocks.items():
            c.pin = pins.get(d, (False, False))
        self._expected = True
        return self.gauge

    # ------------------------------------------------------------------ records
    def clock(self, record: Clock, drone_index: int) -> bool:
        """Take a drone's first Clock message as its clock's model; False when the drone has
        one already (the caller attaches this one as a prior at its stamp)."""
        if record.drone in self.clocks:
            return False
        q1, q2 = clock_densities_m(record)
        floor = SPEED_OF_LIGHT_M_S * MIN_DENSITY
        if q1 < floor or q2 < floor:
            self._warn(
                f"a Clock density below {MIN_DENSITY:g} (a perfect oscillator) taken as "
                f"{MIN_DENSITY:g}"
            )
        self.clocks[record.drone] = DroneClock(
            record,
            drone_index,
            max(q1, floor),
            max(q2, floor),
            pin=self.gauge.pins.get(record.drone, (False, False)),
        )
        if not self._expected and record.offset_sigma_s is None:
            self._warn(
                f"Clock of {record.drone} states nothing of its offset (null offset_sigma): "
                "only what the measurements tie is known of it"
            )
        return True

    def keyframe(self, new: NewPose, out: Assembled) -> None:
        """A new keyframe of a drone: its clock's accumulated noise there, chained."""
        c = self.clocks.get(new.drone)
        if c is None or new.stamp <= c.t0 + self._tol:
            return
        if c.last is not None and new.stamp <= c.last[1]:
            return  # keyframes come in stamp order; a stamp at or before the last reads it
        self._anchor(c, out)
        key = clock_key(new.key)
        meta = self._meta(MeasurementKind.CLOCK_TRANSITION, new.stamp, new.drone)
        if c.last is None:
            f = F.clock_wander_start_factor(
                key, new.stamp - c.t0, c.offset_density_m, c.drift_density_m
            )
        else:
            f = F.clock_transition_factor(
                c.last[0], key, new.stamp - c.last[1], c.offset_density_m, c.drift_density_m
            )
        out.values.append((key, np.zeros(2)))
        out.factors.append((f, meta))
        c.wander[new.key] = (key, new.stamp)
        c.last = (key, new.stamp)

    def reads(
        self, drone: str, pose_key: int, key_stamp: float, stamp: float, out: Assembled
    ) -> tuple[ClockReads, float]:
        """A receiver's clock at ``stamp`` for a measurement on its keyframe ``pose_key`` (at
        ``key_stamp``): its reads and the variance (m²) of the random walk they leave out;
        ``((), 0.0)`` on the base clock."""
        c = self.clocks.get(drone)
        if c is None or stamp < c.t0 - self._tol:
            return (), 0.0
        self._anchor(c, out)
        reads: list[tuple[int, float]] = [(c.anchor_key, stamp - c.t0)]
        w = c.wander.get(pose_key)
        if w is None:
            return tuple(reads), c.walk_variance_m2(max(stamp - c.t0, 0.0))
        reads.append((w[0], stamp - key_stamp))
        return tuple(reads), c.walk_variance_m2(stamp - key_stamp)

    def rate_walk_variance_m2(self, drone: str, reads: ClockReads) -> float:
        """Variance ((m/s)²) of the rate's random walk that ``reads`` leave out: from the
        state last read to the stamp (an FDOA reads the rate, v1.2)."""
        c = self.clocks.get(drone)
        if c is None or not reads:
            return 0.0
        return c.drift_density_m**2 * abs(reads[-1][1])

    def reading_prior(self, r: Clock, reads: ClockReads, variance_m2: float) -> Row | None:
        """A later Clock message of a drone: a prior on its clock at the message's stamp."""
        mean, sig = clock_state_prior_m(r)
        sig0 = None if sig[0] is None else math.sqrt(sig[0] ** 2 + variance_m2)
        f = F.clock_reading_prior_factor(reads, mean, [sig0, sig[1]])
        if f is None:
            return None
        return f, self._meta(MeasurementKind.CLOCK_PRIOR, r.stamp, r.drone)

    def offset_factor(
        self, r: ClockOffset, reads: tuple[ClockReads, ClockReads], variance_m2: float
    ) -> Row:
        """A ClockOffset between the reads of its drone and its peer (empty: the base)."""
        sigma = math.sqrt((SPEED_OF_LIGHT_M_S * r.sigma_s) ** 2 + variance_m2)
        value = SPEED_OF_LIGHT_M_S * r.offset_s
        f = F.clock_offset_factor(reads[0], reads[1], value, sigma)
        ids = {"drone": r.drone} | ({} if r.peer is None else {"peer": r.peer})
        m = Measurement(
            MeasurementKind.CLOCK_OFFSET, r.stamp, ids, (), None, value, sigma,
            clock_reads=(tuple(reads[0]), tuple(reads[1])),
        )  # fmt: skip
        return f, m

    def unused(self, drones_with_odometry: Iterable[str]) -> list[str]:
        """Clocked drones that never had odometry (their Clock is ignored, warned)."""
        have = set(drones_with_odometry)
        gone = sorted(d for d in self.clocks if d not in have)
        for d in gone:
            self._warn(f"ignored rfgraph.Clock: drone {d} has no Odometry")
            del self.clocks[d]
        return gone

    # ------------------------------------------------------------------ helpers
    def _anchor(self, c: DroneClock, out: Assembled) -> None:
        """Make the take-off state with its prior and the gauge's pin (once)."""
        if c.anchored:
            return
        c.anchored = True
        mean, sig = clock_state_prior_m(c.record)
        out.values.append((c.anchor_key, state_of_m(mean)))
        meta = self._meta(MeasurementKind.CLOCK_PRIOR, c.t0, c.record.drone)
        prior = F.clock_prior_factor(c.anchor_key, mean, sig)
        if prior is not None:
            out.factors.append((prior, meta))
        self._hold_mean(c.record.drone, out)

    def _hold_mean(self, drone: str, out: Assembled) -> None:
        """The gauge of ``drone``'s set, once every clock of the set has its take-off state."""
        group = self.gauge.groups.get(drone, (drone,))
        pin = self.gauge.pins.get(group[0])
        members = [self.clocks.get(d) for d in group]
        if pin is None or not all(m is not None and m.anchored for m in members):
            return
        clocks = [m for m in members if m is not None]
        mean = np.mean([clock_state_prior_m(m.record)[0] for m in clocks], axis=0)
        keys = [m.anchor_key for m in clocks]
        f = F.clock_mean_factor(keys, mean, pin, self.gauge.hold_sigma_m)
        out.factors.append((f, self._meta(MeasurementKind.CLOCK_PRIOR, clocks[0].t0, group[0])))

    @staticmethod
    def _meta(kind: MeasurementKind, stamp: float, drone: str) -> Measurement:
        return Measurement(kind, stamp, {"drone": drone}, (), None, 0.0, 0.0)


def _components(nodes: list[str], edges: list[tuple[str, str]]) -> list[list[str]]:
    """Connected sets of ``nodes`` (each sorted, in order of their first member)."""
    parent = {n: n for n in nodes}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for a, b in edges:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[str, list[str]] = {}
    for n in nodes:
        groups.setdefault(root(n), []).append(n)
    return sorted(groups.values(), key=lambda g: g[0])
