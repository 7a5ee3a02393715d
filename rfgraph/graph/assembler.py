"""The assembler: records in stamp order in, new poses and factors with their metadata out.

The batch smoother feeds it the whole log, the online estimator a reordered stream, the CRLB
the log at the truth; each through its named constructor (:meth:`GraphAssembler.for_batch`,
:meth:`~GraphAssembler.for_online`, :meth:`~GraphAssembler.for_crlb`). What it delegates:

- keys: :mod:`rfgraph.graph.keys`; measurement kinds: :mod:`rfgraph.graph.kinds`;
- which odometry becomes a pose and where a measurement attaches:
  :mod:`rfgraph.graph.keyframes` (dense or sparse);
- how each drone's odometry is put in the base frame, the gauge: :mod:`rfgraph.graph.frames`;
- each factor family: :mod:`rfgraph.graph.builders`.

Measurements before a drone's first or after its last Odometry stamp are dropped with a
counted warning. Factors on an emitter that is not yet placed are held back until
:meth:`GraphAssembler.place_emitter` releases them.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections import Counter
from collections.abc import Callable, Iterable
from typing import cast

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.config import SmootherParams
from rfgraph.graph.builders import Robust
from rfgraph.graph.builders import altitude as _altitude
from rfgraph.graph.builders import fdoa as _fdoa
from rfgraph.graph.builders import peer_range as _peer_range
from rfgraph.graph.builders import range as _range
from rfgraph.graph.builders import tdoa as _tdoa
from rfgraph.graph.builders.odometry import OdometryNoise
from rfgraph.graph.builders.priors import emitter_prior as _emitter_prior_factor
from rfgraph.graph.builders.priors import pose_prior
from rfgraph.graph.builders.tdoa import CALLER_BUILT, PSEUDORANGE, TdoaForm
from rfgraph.graph.clocks import ClockGauge, ReceiverClocks
from rfgraph.graph.frames import GAUGE_SIGMA, WEAK_ANCHOR_SIGMAS, BaseFrame
from rfgraph.graph.keyframes import Attach, KeyframeStrategy, keyframes
from rfgraph.graph.keys import (
    EMITTER_CHAR,
    OFFSET_CHAR,
    POSE_CHAR,
    drone_index_of,
    emitter_key,
    is_emitter_key,
    is_offset_key,
    is_pose_key,
    offset_key,
    point_in,
    pose_key,
)
from rfgraph.graph.kinds import EMITTER_FIT_KINDS, MeasurementKind
from rfgraph.graph.measurement import (
    Assembled,
    Levers,
    Measurement,
    NewPose,
    Row,
    antenna_position,
)
from rfgraph.graph.poses import interpolate_pose, pose3, pose_at, xyzw
from rfgraph.graph.track import DroneTrack
from rfgraph.model import (
    Altitude,
    Clock,
    ClockOffset,
    EmitterPrior,
    Fdoa,
    Odometry,
    PosePrior,
    Range,
    Record,
    Tdoa,
    Truth,
    drones_of,
)

__all__ = [  # the names batch, online, crlb and the tests import from here
    "EMITTER_CHAR",
    "GAUGE_SIGMA",
    "OFFSET_CHAR",
    "POSE_CHAR",
    "WEAK_ANCHOR_SIGMAS",
    "Assembled",
    "DroneTrack",
    "GraphAssembler",
    "Levers",
    "Measurement",
    "MeasurementKind",
    "NewPose",
    "antenna_position",
    "drone_index_of",
    "emitter_key",
    "interpolate_pose",
    "is_emitter_key",
    "is_offset_key",
    "is_pose_key",
    "offset_key",
    "point_in",
    "pose3",
    "pose_at",
    "pose_key",
    "xyzw",
]

_Track = DroneTrack
"""The old private name, kept until batch and online use :class:`DroneTrack`."""

MEASUREMENTS: dict[MeasurementKind, Callable[..., Measurement]] = {
    MeasurementKind.TDOA: _tdoa.measurement,
    MeasurementKind.RANGE: _range.measurement,
    MeasurementKind.PEER_RANGE: _peer_range.measurement,
    MeasurementKind.ALTITUDE: _altitude.measurement,
    MeasurementKind.FDOA: _fdoa.measurement,
}
"""The measurement builder of each kind of measurement record."""
FACTORS: dict[MeasurementKind, Callable[..., gtsam.NonlinearFactor]] = {
    MeasurementKind.RANGE: _range.factor,
    MeasurementKind.PEER_RANGE: _peer_range.factor,
    MeasurementKind.ALTITUDE: _altitude.factor,
    MeasurementKind.FDOA: _fdoa.factor,
}
"""The factor builder of each kind but TDOA (whose form the assembler is made with)."""


def _kind_of(r: Record) -> MeasurementKind | None:
    if isinstance(r, Tdoa):
        return MeasurementKind.TDOA
    if isinstance(r, Range):
        return MeasurementKind.RANGE if r.emitter is not None else MeasurementKind.PEER_RANGE
    if isinstance(r, Altitude):
        return MeasurementKind.ALTITUDE
    if isinstance(r, Fdoa):
        return MeasurementKind.FDOA
    return None  # pragma: no cover - every v1 measurement kind is handled above


class GraphAssembler:
    """Builds keyframes and factors from records fed in stamp order."""

    def __init__(
        self,
        params: SmootherParams | None = None,
        *,
        pseudorange_tdoa: bool = True,
        tdoa_factors: bool = True,
        weak_anchor: bool = False,
        keyframe_s: float = 0.0,
        tdoa: TdoaForm | None = None,
    ):
        """Prefer the named constructors. ``tdoa``: how a TDOA becomes factors
        (:mod:`rfgraph.graph.builders.tdoa`; default: pseudo-range form). The older spelling
        ``pseudorange_tdoa=False`` (which must come with ``tdoa_factors=False``) is the
        caller-built form. ``weak_anchor``: a drone without a PosePrior (other than the
        gauge drone) gets a weak prior at its assumed start (:data:`WEAK_ANCHOR_SIGMAS`),
        which keeps a solver without damping (iSAM2) determinate before its TDOA and ranges
        tie it to the others; the batch's LM is damped and reports such a drone unobservable
        instead. ``keyframe_s``: sparse keyframes at least this far apart (s; 0: one per
        Odometry message), see :mod:`rfgraph.graph.keyframes`."""
        if tdoa is None:
            if not pseudorange_tdoa and tdoa_factors:
                raise TypeError(
                    "the Python pair-factor TDOA form is gone: pass tdoa=CALLER_BUILT and "
                    "build the factors (rfgraph.factors.tdoa_pairs_factor), or keep the default"
                )
            tdoa = PSEUDORANGE if pseudorange_tdoa else CALLER_BUILT
        self.params = params or SmootherParams()
        self.tdoa = tdoa
        self.warnings: Counter[str] = Counter()
        tol = self.params.attach.snap_tolerance_s
        self.frames = BaseFrame(tol, self.warn, weak_anchor=weak_anchor)
        self.keyframes: KeyframeStrategy = keyframes(
            float(keyframe_s), tol, OdometryNoise(self.params.odometry, self.warn)
        )
        self.robust = Robust.of(self.params.robust)
        self.tracks: dict[str, DroneTrack] = {}
        self.emitter_index: dict[str, int] = {}
        self.placed: set[str] = set()
        self.held: dict[str, list[Measurement]] = {}
        self.velocities = _fdoa.Velocities(self.params.odometry.sigma_velocity_m_s)  # v1.2
        self.emitter_priors: dict[str, list[EmitterPrior]] = {}
        # Indices in keys, never reused (an iSAM2 key is never reused).
        self._emitter_indices = itertools.count()
        self._track_indices = itertools.count()
        self._offset_indices = itertools.count()
        self._waiting: dict[str, list[Record]] = {}  # drone -> records waiting on its odometry
        self._seen: set[Record] = set()  # measurements and priors consumed (duplicates)
        self.clocks = ReceiverClocks(self.warn, tol)
        """The receivers' own clocks (log format v1.1; :mod:`rfgraph.graph.clocks`)."""

    # ----------------------------------------------------------------- named constructors
    @classmethod
    def for_batch(cls, params: SmootherParams) -> GraphAssembler:
        """The batch smoother's graph: sparse keyframes as configured, TDOA in pseudo-range
        form (COLAMD eliminates the offsets first), no weak anchor (LM is damped)."""
        return cls(params, keyframe_s=params.attach.keyframe_s)

    @classmethod
    def for_online(cls, params: SmootherParams) -> GraphAssembler:
        """The online estimator's graph: sparse keyframes as configured, TDOA factors left
        to the caller (it groups the pairs of one emission; an offset would be eliminated
        after its poses by iSAM2), and the weak anchor (iSAM2 is not damped)."""
        return cls(params, tdoa=CALLER_BUILT, weak_anchor=True, keyframe_s=params.attach.keyframe_s)

    @classmethod
    def for_crlb(cls, params: SmootherParams) -> GraphAssembler:
        """The CRLB's graph: every Odometry message a keyframe (the bound of the full
        problem), TDOA in pseudo-range form."""
        return cls(params)

    # ----------------------------------------------------------------- configuration
    @property
    def keyframe_s(self) -> float:
        return self.keyframes.keyframe_s

    @property
    def pseudorange_tdoa(self) -> bool:
        return self.tdoa.needs_offset

    @property
    def tdoa_factors(self) -> bool:
        return self.tdoa.needs_offset

    @property
    def weak_anchor(self) -> bool:
        return self.frames.weak_anchor

    # ----------------------------------------------------------------- frames (views)
    @property
    def priors(self) -> dict[str, PosePrior]:
        """Each drone's anchoring PosePrior (the live dict of :attr:`frames`)."""
        return self.frames.priors

    @property
    def gauge_drone(self) -> str | None:
        return self.frames.gauge_drone

    @property
    def weakly_anchored(self) -> set[str]:
        return self.frames.weakly_anchored

    # ----------------------------------------------------------------- bookkeeping
    def expect_priors(
        self, priors: list[PosePrior], odometry: list[Odometry] | None = None
    ) -> None:
        """Tell the assembler the PosePriors ahead of time (batch: the whole log's).

        With the log's ``odometry`` too, only the priors that will attach count (stamp
        within their drone's Odometry span; the others are dropped, warned, when they come),
        and a drone's odometry frame is aligned with its first such prior at the prior's
        own stamp (a GPS fix in mid-flight), its odometry pose there interpolated."""
        self.frames.expect_priors(priors, odometry)

    def expect_clocks(self, records: Iterable[Record]) -> ClockGauge:
        """Tell the assembler the log's records ahead of time (batch: the whole log's), so
        the receiver clocks' gauge is decided before their first states
        (:meth:`rfgraph.graph.clocks.ReceiverClocks.expect`)."""
        return self.clocks.expect(records)

    def track(self, drone: str) -> DroneTrack:
        """The drone's track (made at its first mention)."""
        t = self.tracks.get(drone)
        if t is None:
            t = self.tracks[drone] = DroneTrack(drone, next(self._track_indices))
        return t

    def drone_of_key(self, key: int) -> str:
        """The drone whose pose ``key`` is."""
        index = drone_index_of(key)
        for name, tr in self.tracks.items():
            if tr.index == index:
                return name
        raise KeyError(key)

    def emitter_of_key(self, key: int) -> str:
        """The emitter whose current key ``key`` is."""
        for name in self.emitter_index:
            if self.emitter_key_of(name) == key:
                return name
        raise KeyError(key)

    def emitter_key_of(self, emitter: str) -> int:
        if emitter not in self.emitter_index:
            self.emitter_index[emitter] = next(self._emitter_indices)
            self.held.setdefault(emitter, [])
        return emitter_key(self.emitter_index[emitter])

    def odometry_keys(self, drone: str) -> tuple[list[float], list[int]]:
        """Stamps and keys of the drone's Odometry messages (one per message)."""
        t = self.tracks[drone]
        return t.odometry_stamps, t.odometry_keys

    def odometry_offsets(self, drone: str) -> list[gtsam.Pose3] | None:
        """With sparse keyframes, each Odometry message's pose relative to its keyframe
        (``odometry_keys``), else None (every message is its keyframe)."""
        return self.keyframes.offsets(self.tracks[drone])

    def odometry_offset_variances(self, drone: str) -> list[np.ndarray] | None:
        """With sparse keyframes, the variances ([rotation x3, position x3], body frame) of
        each message's offset from its keyframe: the odometry's between the two."""
        return self.keyframes.offset_variances(self.tracks[drone])

    def warn(self, reason: str) -> None:
        self.warnings[reason] += 1

    # ----------------------------------------------------------------- records
    def add(self, record: Record) -> Assembled:
        """Consume one record (stamp order); return the poses and factors it completes."""
        out = Assembled()
        if isinstance(record, Truth):
            return out
        if isinstance(record, Odometry):
            self.velocities.add(record)
            made = self._odometry(record)
            for new in list(made.poses):
                self.clocks.keyframe(new, made)
            out.extend(made)
            out.extend(self._retry_waiting(record.drone))
            return out
        if record in self._seen:
            # A logger that wrote a message twice: counting it twice would halve its
            # variance (two independent measurements are never bit-identical).
            self.warn(f"dropped a duplicate {record.SCHEMA} (identical to an earlier one)")
            return out
        self._seen.add(record)
        if isinstance(record, PosePrior):
            self.priors.setdefault(record.drone, record)
        if isinstance(record, Clock) and self.clocks.clock(record, self.track(record.drone).index):
            return out  # a drone's first Clock is its clock's model; a later one, a prior
        if isinstance(record, EmitterPrior):
            key = self.emitter_key_of(record.emitter)
            self.emitter_priors.setdefault(record.emitter, []).append(record)
            if record.emitter in self.placed:
                out.factors.append(_emitter_prior_factor(key, record))
            return out
        self._route(record, out)
        return out

    def _route(self, record: Record, out: Assembled) -> None:
        """Attach a measurement now, park it on the drone whose odometry it waits for, or
        drop it (warned)."""
        status, drone = self._attach_status(record)
        if status is Attach.READY:
            out.extend(self._measurement(record))
        elif status is Attach.WAIT and drone is not None:  # WAIT always names its drone
            self._waiting.setdefault(drone, []).append(record)

    def finish(self) -> None:
        """Drop what still waits for odometry that will never come (end of the log)."""
        for r in (r for waiting in self._waiting.values() for r in waiting):
            silent = [d for d in drones_of(r) if not self.tracks[d].started]
            if silent:
                self.warn(f"dropped {r.SCHEMA}: drone {silent[0]} has no Odometry")
            else:
                self.warn(f"dropped {r.SCHEMA}: stamp after the last Odometry of its drone")
        self._waiting.clear()
        for d in [d for d, t in self.tracks.items() if not t.started]:
            del self.tracks[d]
        self.clocks.unused(self.tracks)

    # ----------------------------------------------------------------- odometry
    def _odometry(self, msg: Odometry) -> Assembled:
        out = Assembled()
        tol = self.params.attach.snap_tolerance_s
        tr = self.track(msg.drone)
        odom_pose = pose3(msg.odom_p_body_m, msg.odom_q_body_xyzw)
        if not tr.started:
            tr.base_T_odom = self.frames.alignment(tr, msg, odom_pose, self.tracks)
            key = tr.new_key(msg.stamp)
            start = tr.base_T_odom.compose(odom_pose)
            out.poses.append(NewPose(key, tr.drone, msg.stamp, None, start))
            out.factors.extend(self.frames.start_priors(tr, msg, key, start))
            tr.pending_stamps = [s for s in tr.pending_stamps if s > msg.stamp + tol]
            self.keyframes.start(tr, msg, odom_pose, key)
        elif msg.stamp < tr.last_odom_stamp - tol:
            self.warn(f"dropped rfgraph.Odometry: stamp goes back in time (drone {msg.drone})")
            return out
        elif msg.stamp <= tr.last_odom_stamp + tol:
            # A repeated stamp (a zero-length increment), or one within the tolerance of the
            # last keyframe (odometry faster than 1/tol): the same keyframe. The next
            # increment still starts from the keyframe's own message, so the chain of
            # odometry loses nothing, and a non-zero increment's sigmas carry over to it.
            if msg.stamp > tr.last_odom_stamp:
                self.keyframes.noise.carry(tr, msg)
            tr.odometry_stamps.append(msg.stamp)
            tr.odometry_keys.append(tr.keys[-1])
            self.keyframes.repeat(tr)
            return out
        else:
            key = self.keyframes.advance(tr, msg, odom_pose, out)
        tr.last_odom_pose, tr.last_odom_stamp = odom_pose, msg.stamp
        tr.odometry_stamps.append(msg.stamp)
        tr.odometry_keys.append(key)
        return out

    # ----------------------------------------------------------------- measurements
    def _attach_status(self, record: Record) -> tuple[Attach, str | None]:
        """(READY, None) when every drone has a keyframe at the stamp; (WAIT, drone) when the
        odometry of ``drone`` has not reached the stamp yet (dense keyframes: the stamp is
        then registered with every such drone, so each inserts a keyframe there); (DROP,
        None), warned, when the stamp is outside a drone's odometry span."""
        tol = self.params.attach.snap_tolerance_s
        waiting_on: list[DroneTrack] = []
        for drone in drones_of(record):
            tr = self.track(drone)
            if not tr.started:
                waiting_on.append(tr)
                continue
            if record.stamp < tr.key_stamps[0] - tol:
                self.warn(f"dropped {record.SCHEMA}: stamp before the first Odometry of its drone")
                return Attach.DROP, None
            status = self.keyframes.status(tr, record.stamp, self.warn, record.SCHEMA)
            if status is Attach.DROP:
                return Attach.DROP, None
            if status is Attach.WAIT:
                waiting_on.append(tr)
        if not waiting_on:
            return Attach.READY, None
        self.keyframes.waiting(waiting_on, record.stamp)
        return Attach.WAIT, waiting_on[0].drone

    def _retry_waiting(self, drone: str) -> Assembled:
        """Re-route the records that waited on ``drone``'s odometry (now advanced)."""
        out = Assembled()
        waiting = self._waiting.pop(drone, None)
        for r in waiting or ():
            self._route(r, out)
        return out

    def _measurement(self, r: Record) -> Assembled:
        out = Assembled()
        if isinstance(r, PosePrior):
            key, offset = self.keyframes.prior_key(self.tracks[r.drone], r.stamp)
            out.factors.append(pose_prior(r, key, offset))
            return out
        if isinstance(r, Clock | ClockOffset):
            self._clock_measurement(r, out)
            return out
        kind = _kind_of(r)
        if kind is None:  # pragma: no cover - every v1 kind is handled
            return out
        if isinstance(r, Fdoa):  # in m/s, with its velocities (builders/fdoa.py)
            return _fdoa.assemble(self, r)
        r = cast(Tdoa | Range | Altitude, r)
        sigma = r.sigma_m
        floor = self.params.attach.min_measurement_sigma_m
        if sigma < floor:
            self.warn(
                f"{r.SCHEMA} sigma below {floor:g} m taken as {floor:g} m "
                "(attach.min_measurement_sigma_m)"
            )
            sigma = floor
        tracks = [self.tracks[d] for d in drones_of(r)]
        keys, levers, sigma = self.keyframes.attach(tracks, r.stamp, sigma)
        m = MEASUREMENTS[kind](r, keys, levers, sigma)
        if kind is MeasurementKind.TDOA:
            m = self._with_clocks(m, tracks, out)
            if self.tdoa.needs_offset and not m.clock_reads:
                m = self._new_offset(m)
        if m.emitter is not None:
            self.emitter_key_of(m.emitter)
            if m.emitter not in self.placed:
                self.held[m.emitter].append(m)
                return out
        out.factors.append((self.factor(m), m))
        return out

    def factor(self, m: Measurement) -> gtsam.NonlinearFactor | gtsam.NonlinearFactorGraph | None:
        """The GTSAM factor of a TDOA, range, peer-range or altitude measurement (emitter
        measurements use the emitter's current key). A TDOA gives a graph of its two
        pseudo-range factors, on ``m.offset_key`` too, or None in the caller-built form."""
        ek = None if m.emitter is None else self.emitter_key_of(m.emitter)
        if m.kind == MeasurementKind.TDOA:
            return self.tdoa.factor(m, cast(int, ek), self.robust)  # a TDOA has an emitter
        build = FACTORS.get(m.kind)
        if build is None:  # pragma: no cover
            raise ValueError(f"no factor is built from a {m.kind!r} measurement")
        return build(m, ek, self.robust)

    # ----------------------------------------------------------------- clocks
    def clock_reads_at(
        self, tracks: list[DroneTrack], keys: tuple[int, ...], stamp: float, out: Assembled
    ) -> tuple[tuple[tuple[tuple[int, float], ...], ...], float]:
        """Each receiver's clock reads at ``stamp`` on its keyframe, and the summed variance
        (m²) of the offsets' random walk they leave out (the builders of measurements that
        read clocks call it)."""
        reads: list[tuple[tuple[int, float], ...]] = []
        var = 0.0
        for tr, key in zip(tracks, keys, strict=True):
            kf = tr.key_stamps[gtsam.Symbol(key).index() & 0xFFFFFFFF]
            r, v = self.clocks.reads(tr.drone, key, kf, stamp, out)
            reads.append(tuple(r))
            var += v
        return tuple(reads), var

    def _with_clocks(self, m: Measurement, tracks: list[DroneTrack], out: Assembled) -> Measurement:
        """A TDOA with its receivers' clock reads, its sigma grown by their random walk."""
        if not self.clocks.clocks:
            return m
        reads, var = self.clock_reads_at(tracks, m.pose_keys, m.stamp, out)
        if not any(reads):
            return m
        sigma = float(np.sqrt(m.sigma_m**2 + var))
        return dataclasses.replace(m, clock_reads=reads, sigma_m=sigma)

    def _clock_measurement(self, r: Clock | ClockOffset, out: Assembled) -> None:
        """A drone's later Clock message (a prior at its stamp) or a ClockOffset."""
        tracks = [self.tracks[d] for d in drones_of(r)]
        keys, _, _ = self.keyframes.attach(tracks, r.stamp, 0.0)
        reads, var = self.clock_reads_at(tracks, keys, r.stamp, out)
        if isinstance(r, Clock):
            row = self.clocks.reading_prior(r, reads[0], var) if reads[0] else None
            if row is not None:
                out.factors.append(row)
            return
        if not any(reads):
            self.warn(
                "dropped rfgraph.ClockOffset: neither receiver runs on its own clock at its "
                "stamp (it measures 0 - 0)"
            )
            return
        peer = reads[1] if r.peer is not None else ()
        out.factors.append(self.clocks.offset_factor(r, (reads[0], peer), var))

    # ----------------------------------------------------------------- emitters
    def place_emitter(self, emitter: str) -> list[Row]:
        """Mark ``emitter`` as placed (its variable now exists): the factors of its held
        measurements and of its priors, on its current key."""
        self.placed.add(emitter)
        key = self.emitter_key_of(emitter)
        released = [(self.factor(m), m) for m in self.held.get(emitter, [])]
        released += [_emitter_prior_factor(key, r) for r in self.emitter_priors.get(emitter, [])]
        self.held[emitter] = []
        return released

    def replace_emitter(self, emitter: str, measurements: list[Measurement]) -> int:
        """Take a placed emitter back to unplaced, on a new key, holding ``measurements``
        (re-initialisation of a misplaced emitter). Returns the retired key."""
        old = self.emitter_key_of(emitter)
        self.placed.discard(emitter)
        self.emitter_index[emitter] = next(self._emitter_indices)
        self.held[emitter] = [
            self._new_offset(m) if m.offset_key is not None else m
            for m in measurements
            if m.kind in EMITTER_FIT_KINDS
        ]
        return old

    def _new_offset(self, m: Measurement) -> Measurement:
        """The same TDOA on a fresh offset key (an iSAM2 key is never reused)."""
        b = offset_key(next(self._offset_indices))
        return dataclasses.replace(m, offset_key=b)

    def offset_initial(self, m: Measurement, position_of: Callable[[int], np.ndarray]) -> float:
        """Initial value of a TDOA's offset given ``position_of(key) -> (3,)`` of the poses
        and the emitter: the offset that splits the pair residual evenly."""
        e = position_of(self.emitter_key_of(cast(str, m.emitter)))  # a TDOA's
        da = float(np.linalg.norm(e - position_of(m.pose_keys[0])))
        db = float(np.linalg.norm(e - position_of(m.pose_keys[1])))
        return F.tdoa_offset_initial(da, db, m.value)

    def unplaced(self) -> list[str]:
        return [e for e in self.emitter_index if e not in self.placed]

    def held_measurements(self, emitter: str) -> list[Measurement]:
        """The measurements of an emitter that wait for it to be placed."""
        return list(self.held.get(emitter, []))
