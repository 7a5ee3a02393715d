"""Turning records into GTSAM factors: keys, keyframes, noise models.

Keys (``gtsam.symbol``): ``x`` = a drone pose (Pose3, base frame), index
``drone_index << 32 | keyframe_index``; ``l`` = an emitter position (Point3, base frame);
``b`` = the offset (float, metres) of one TDOA pair in its pseudo-range form
(:func:`rfgraph.factors.tdoa_pseudorange_factors`): a nuisance the solve minimises out, which
makes TDOA two C++ factors instead of a Python callback. Whoever adds a TDOA's factors also
inserts its offset (:meth:`GraphAssembler.offset_initial`) and removes it with them.

Sparse keyframes (``keyframe_s > 0``; the default of both smoothers is
``AttachParams.keyframe_s`` = 1 s). A keyframe is made only when an Odometry message is at
least ``keyframe_s`` after the drone's last one; the odometry between keyframes becomes one
increment whose variances are the sum of its messages' (a random walk, the same model as the
chain of per-message increments with the poses in between marginalised). A measurement at
any stamp is put on the nearest keyframe, at the pose the odometry gives relative to it
(``kf_T_s``, interpolated at constant twist between the messages around the stamp): its
antenna is a lever arm ``kf_T_s.translation()`` of the keyframe (``Measurement.levers``), and
its sigma grows by the odometry's uncertainty over that offset (position variance, plus
rotation variance times the lever's length squared). A measurement is thus attached as soon
as its drones' odometry has passed its stamp, and a late one anywhere in the odometry kept so
far. Each message keeps its pose relative to its keyframe (:meth:`GraphAssembler.odometry_offsets`).
Measured on a 10-minute 3-drone flight: 3 pose variables a second instead of ~64.

Keyframes with ``keyframe_s = 0``: every Odometry message of a drone is a keyframe, except
one whose stamp repeats the last keyframe's or is within ``snap_tolerance_s`` after it: that
one shares the keyframe, and the next increment is taken from the keyframe's own message (so
the odometry chain loses nothing; the merged increment's sigmas are added to the next one's).
A measurement whose stamp is within ``snap_tolerance_s`` of a keyframe uses the nearest;
otherwise a keyframe is inserted at the measurement's stamp by splitting the odometry
increment that spans it: the pose is interpolated on SE(3) and the increment's sigmas are
shared as sqrt(fraction) (a random walk), so the association error is that of constant-twist
motion between odometry messages, far below the measurement noise.

Either way, measurements before a drone's first or after its last Odometry stamp are dropped
with a counted warning.

The assembler consumes records in stamp order (the batch smoother feeds the whole log, the
online estimator a reordered stream) and hands back new poses (with how to initialise them)
and factors with their measurement metadata. Factors on an emitter that is not yet placed
are held back until :meth:`GraphAssembler.place_emitter` releases them.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.config import SmootherParams
from rfgraph.model import (
    Altitude,
    EmitterPrior,
    Odometry,
    PosePrior,
    Range,
    Record,
    Tdoa,
    Truth,
    drones_of,
)

POSE_CHAR = "x"
EMITTER_CHAR = "l"
OFFSET_CHAR = "b"
GAUGE_SIGMA = 1e-3
"""Sigma (m and rad) of the gauge prior put on the first pose when a log has no PosePrior."""
WEAK_ANCHOR_SIGMAS = np.array([1.0, 1.0, 1.0, 1000.0, 1000.0, 1000.0])
"""Sigmas (rad x3, m x3) of the weak prior on the start of a drone without a PosePrior, when
the assembler is made with ``weak_anchor`` (the online estimator)."""


def pose_key(drone_index: int, keyframe_index: int) -> int:
    """Key of keyframe ``keyframe_index`` of drone number ``drone_index``."""
    return gtsam.symbol(POSE_CHAR, (drone_index << 32) | keyframe_index)


def emitter_key(emitter_index: int) -> int:
    """Key of emitter number ``emitter_index``."""
    return gtsam.symbol(EMITTER_CHAR, emitter_index)


def offset_key(tdoa_index: int) -> int:
    """Key of the offset of TDOA measurement number ``tdoa_index``."""
    return gtsam.symbol(OFFSET_CHAR, tdoa_index)


def is_emitter_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == EMITTER_CHAR


def is_offset_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == OFFSET_CHAR


def is_pose_key(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == POSE_CHAR


def point_in(values: gtsam.Values, key: int) -> np.ndarray:
    """The base-frame position at ``key``: an emitter's point or a pose's translation."""
    if is_emitter_key(key):
        return np.asarray(values.atPoint3(key))
    return np.asarray(values.atPose3(key).translation())


def drone_index_of(key: int) -> int:
    return gtsam.Symbol(key).index() >> 32


def pose3(position: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> gtsam.Pose3:
    """A Pose3 from a position and a quaternion (qx, qy, qz, qw)."""
    qx, qy, qz, qw = quat_xyzw
    return gtsam.Pose3(gtsam.Rot3.Quaternion(qw, qx, qy, qz), np.asarray(position, dtype=float))


def interpolate_pose(p0: gtsam.Pose3, p1: gtsam.Pose3, alpha: float) -> gtsam.Pose3:
    """The pose a fraction ``alpha`` of the way from ``p0`` to ``p1`` at constant twist."""
    return p0.compose(gtsam.Pose3.Expmap(alpha * gtsam.Pose3.Logmap(p0.between(p1))))


def xyzw(rot: gtsam.Rot3) -> np.ndarray:
    """The quaternion (qx, qy, qz, qw) of a rotation (the inverse of :func:`pose3`'s)."""
    q = rot.toQuaternion()
    return np.array([q.x(), q.y(), q.z(), q.w()])


Levers = tuple[tuple[float, float, float] | None, ...]
"""Per pose key of a measurement, the antenna's lever arm in that keyframe's body frame (m),
or None at its origin; empty when none has one."""


@dataclass(frozen=True)
class Measurement:
    """One measurement factor's metadata: what it measured, with which keys and ids."""

    kind: str
    """"odometry", "tdoa", "range", "peer_range", "altitude", "pose_prior", "emitter_prior"."""
    stamp: float
    ids: dict[str, str]
    pose_keys: tuple[int, ...]
    emitter: str | None
    value: float
    """tdoa in metres (c * tdoa_s), range or altitude in metres; 0 for priors."""
    sigma_m: float
    offset_key: int | None = None
    """TDOA only: the key of the pair's offset variable (see the module docstring)."""
    levers: Levers = ()
    """Per pose key, the antenna's position in that keyframe's body frame (m), or None at its
    origin; empty when none has one (sparse keyframes, see the module docstring)."""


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


@dataclass
class _Track:
    drone: str
    index: int
    base_T_odom: gtsam.Pose3 | None = None
    key_stamps: list[float] = field(default_factory=list)
    keys: list[int] = field(default_factory=list)
    last_odom_pose: gtsam.Pose3 | None = None
    last_odom_stamp: float = -math.inf
    odometry_stamps: list[float] = field(default_factory=list)
    odometry_keys: list[int] = field(default_factory=list)
    pending_stamps: list[float] = field(default_factory=list)
    carried_var: tuple[np.ndarray, np.ndarray] | None = None
    """Position and rotation variances (per axis) of the increments of the messages merged
    into the last keyframe (see :meth:`GraphAssembler._odometry`), added to the next one's."""
    # Sparse keyframes only: every odometry sample (stamp, odometry-frame pose, cumulative
    # increment variances [rotation x3, position x3]), the sample of each keyframe, and the
    # pose of each Odometry message relative to its keyframe.
    sample_stamps: list[float] = field(default_factory=list)
    sample_poses: list[gtsam.Pose3] = field(default_factory=list)
    sample_var: list[np.ndarray] = field(default_factory=list)
    key_sample: dict[int, int] = field(default_factory=dict)
    odometry_offsets: list[gtsam.Pose3] = field(default_factory=list)
    odometry_offset_var: list[np.ndarray] = field(default_factory=list)
    """Per message, the variances ([rotation x3, position x3]) of its offset's odometry."""

    @property
    def started(self) -> bool:
        return bool(self.keys)

    def key_at(self, stamp: float, tol: float) -> int | None:
        """The keyframe nearest to ``stamp`` when it is within ``tol``, else None."""
        stamps = self.key_stamps
        i = bisect.bisect_left(stamps, stamp)
        if i > 0 and (i == len(stamps) or stamp - stamps[i - 1] <= stamps[i] - stamp):
            i -= 1
        if i < len(stamps) and abs(stamps[i] - stamp) <= tol:
            return self.keys[i]
        return None


@dataclass
class Assembled:
    """What one call to the assembler produced."""

    poses: list[NewPose] = field(default_factory=list)
    factors: list[tuple[gtsam.NonlinearFactor | None, Measurement]] = field(default_factory=list)
    """Each measurement's factor (``None`` for a TDOA when the assembler builds none)."""

    def extend(self, other: Assembled) -> None:
        self.poses.extend(other.poses)
        self.factors.extend(other.factors)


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
    ):
        """``pseudorange_tdoa``: TDOA as two C++ factors and an offset variable (default; the
        caller inserts the offsets), else as one Python ``tdoa_factor``. ``tdoa_factors=False``
        (with ``pseudorange_tdoa=False``): a TDOA comes with ``None`` for its factor and the
        caller builds it (the online estimator groups the pairs of one emission into one
        :func:`~rfgraph.factors.tdoa_pairs_factor`). ``weak_anchor``: a
        drone without a PosePrior (other than the gauge drone) gets a weak prior at its
        assumed start (:data:`WEAK_ANCHOR_SIGMAS`), which keeps a solver without damping
        (iSAM2) determinate before its TDOA and ranges tie it to the others; the batch's LM is
        damped and reports such a drone unobservable instead. ``keyframe_s``: sparse
        keyframes at least this far apart (s; 0: one per Odometry message), see the module
        docstring."""
        self.params = params or SmootherParams()
        self.keyframe_s = float(keyframe_s)
        self.pseudorange_tdoa = pseudorange_tdoa
        self.tdoa_factors = tdoa_factors or pseudorange_tdoa
        self.weak_anchor = weak_anchor
        self.tracks: dict[str, _Track] = {}
        self.emitter_index: dict[str, int] = {}
        self.placed: set[str] = set()
        self.held: dict[str, list[Measurement]] = {}
        self._next_emitter_index = 0
        self._next_track_index = 0
        self._next_offset_index = 0
        self.warnings: Counter[str] = Counter()
        self.priors: dict[str, PosePrior] = {}
        self.emitter_priors: dict[str, list[EmitterPrior]] = {}
        self.gauge_drone: str | None = None
        self.weakly_anchored: set[str] = set()  # drones given the weak start prior
        self._waiting: dict[str, list[Record]] = {}  # drone -> records waiting on its odometry
        self._any_prior_expected: bool | None = None
        self._prior_odom: dict[str, gtsam.Pose3] = {}  # drone -> odometry pose at its prior
        self._seen: set[Record] = set()  # measurements and priors consumed (duplicates)

    # ----------------------------------------------------------------- bookkeeping
    def expect_priors(
        self, priors: list[PosePrior], odometry: list[Odometry] | None = None
    ) -> None:
        """Tell the assembler the PosePriors ahead of time (batch: the whole log's).

        With the log's ``odometry`` too, only the priors that will attach count (stamp
        within their drone's Odometry span; the others are dropped, warned, when they come),
        and a drone's odometry frame is aligned with its first such prior at the prior's
        own stamp (a GPS fix in mid-flight), its odometry pose there interpolated."""
        tol = self.params.attach.snap_tolerance_s
        by_drone: dict[str, list[Odometry]] = {}
        for o in odometry or ():
            by_drone.setdefault(o.drone, []).append(o)
        for p in sorted(priors, key=lambda r: r.stamp):
            if odometry is not None:
                odo = by_drone.get(p.drone)
                if not odo or not odo[0].stamp - tol <= p.stamp <= odo[-1].stamp + tol:
                    continue
                if p.drone not in self.priors:
                    self._prior_odom[p.drone] = pose_at(
                        [o.stamp for o in odo],
                        lambda i, odo=odo: pose3(odo[i].odom_p_body_m, odo[i].odom_q_body_xyzw),
                        p.stamp,
                    )
            self.priors.setdefault(p.drone, p)
        self._any_prior_expected = bool(self.priors)

    def track(self, drone: str) -> _Track:
        t = self.tracks.get(drone)
        if t is None:
            t = self.tracks[drone] = _Track(drone, self._next_track_index)
            self._next_track_index += 1
        return t

    def emitter_key_of(self, emitter: str) -> int:
        if emitter not in self.emitter_index:
            self.emitter_index[emitter] = self._next_emitter_index
            self._next_emitter_index += 1
            self.held.setdefault(emitter, [])
        return emitter_key(self.emitter_index[emitter])

    def odometry_keys(self, drone: str) -> tuple[list[float], list[int]]:
        """Stamps and keys of the drone's Odometry messages (one per message)."""
        t = self.tracks[drone]
        return t.odometry_stamps, t.odometry_keys

    def odometry_offsets(self, drone: str) -> list[gtsam.Pose3] | None:
        """With sparse keyframes, each Odometry message's pose relative to its keyframe
        (``odometry_keys``), else None (every message is its keyframe)."""
        return self.tracks[drone].odometry_offsets if self.keyframe_s > 0 else None

    def odometry_offset_variances(self, drone: str) -> list[np.ndarray] | None:
        """With sparse keyframes, the variances ([rotation x3, position x3], body frame) of
        each message's offset from its keyframe: the odometry's between the two."""
        return self.tracks[drone].odometry_offset_var if self.keyframe_s > 0 else None

    def warn(self, reason: str) -> None:
        self.warnings[reason] += 1

    # ----------------------------------------------------------------- records
    def add(self, record: Record) -> Assembled:
        """Consume one record (stamp order); return the poses and factors it completes."""
        out = Assembled()
        if isinstance(record, Truth):
            return out
        if isinstance(record, Odometry):
            out.extend(self._odometry(record))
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
        if status == "ready":
            out.extend(self._measurement(record))
        elif status == "wait":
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

    # ----------------------------------------------------------------- odometry
    def _usable_prior(self, drone: str, first_stamp: float) -> PosePrior | None:
        """The drone's PosePrior unless it lies before the drone's first Odometry stamp
        ``first_stamp`` (it will be dropped, so it neither anchors nor aligns the drone)."""
        prior = self.priors.get(drone)
        if prior is None or prior.stamp < first_stamp - self.params.attach.snap_tolerance_s:
            return None
        return prior

    def _alignment(self, track: _Track, msg: Odometry, odom_pose: gtsam.Pose3) -> gtsam.Pose3:
        if self._any_prior_expected is None:
            # The first drone starts now: a prior stamped before now, of any drone, is dropped.
            self._any_prior_expected = any(
                self._usable_prior(d, msg.stamp) is not None for d in self.priors
            )
        prior = self._usable_prior(track.drone, msg.stamp)
        if prior is not None:
            at_prior = self._prior_odom.get(track.drone, odom_pose)
            return pose3(prior.base_p_body_m, prior.base_q_body_xyzw).compose(at_prior.inverse())
        if not self._any_prior_expected and self.gauge_drone is None:
            self.gauge_drone = track.drone
            self.warn(
                "no PosePrior in the log: solved in the frame of the first pose of drone "
                f"{track.drone}"
            )
            return odom_pose.inverse()
        if self.gauge_drone is not None:
            self.warn(
                f"drone {track.drone} has no PosePrior: its odometry frame is assumed "
                f"to be that of drone {self.gauge_drone}"
            )
            return self.tracks[self.gauge_drone].base_T_odom
        base = next(iter(self.priors.values()), None)
        self.warn(f"drone {track.drone} has no PosePrior: its start is assumed at the base")
        start = np.asarray(base.base_p_body_m) if base is not None else np.zeros(3)
        return gtsam.Pose3(gtsam.Rot3(), start - odom_pose.translation())

    def _odometry(self, msg: Odometry) -> Assembled:
        out = Assembled()
        tol = self.params.attach.snap_tolerance_s
        tr = self.track(msg.drone)
        odom_pose = pose3(msg.odom_p_body_m, msg.odom_q_body_xyzw)
        if not tr.started:
            tr.base_T_odom = self._alignment(tr, msg, odom_pose)
            key = self._new_key(tr, msg.stamp)
            out.poses.append(
                NewPose(key, tr.drone, msg.stamp, None, tr.base_T_odom.compose(odom_pose))
            )
            start = out.poses[-1].increment
            prior = self._usable_prior(tr.drone, msg.stamp)
            # A prior later in the flight (a GPS fix in mid-flight) leaves the solve windows
            # before it with nothing tying the drone down: the weak anchor does until then.
            later = prior is not None and prior.stamp > msg.stamp + tol
            if (self.weak_anchor and prior is None and tr.drone != self.gauge_drone) or later:
                out.factors.append(_start_prior(msg, key, start, WEAK_ANCHOR_SIGMAS))
                self.weakly_anchored.add(tr.drone)
            if self.gauge_drone == tr.drone and len(tr.keys) == 1:
                out.factors.append(_start_prior(msg, key, gtsam.Pose3(), np.full(6, GAUGE_SIGMA)))
            tr.pending_stamps = [s for s in tr.pending_stamps if s > msg.stamp + tol]
            if self.keyframe_s > 0:
                self._sample(tr, msg.stamp, odom_pose, np.zeros(6))
                tr.key_sample[key] = 0
                tr.odometry_offsets.append(gtsam.Pose3())
                tr.odometry_offset_var.append(np.zeros(6))
        elif msg.stamp < tr.last_odom_stamp - tol:
            self.warn(f"dropped rfgraph.Odometry: stamp goes back in time (drone {msg.drone})")
            return out
        elif msg.stamp <= tr.last_odom_stamp + tol:
            # A repeated stamp (a zero-length increment), or one within the tolerance of the
            # last keyframe (odometry faster than 1/tol): the same keyframe. The next
            # increment still starts from the keyframe's own message, so the chain of
            # odometry loses nothing, and a non-zero increment's sigmas carry over to it.
            if msg.stamp > tr.last_odom_stamp:
                self._carry(tr, msg)
            tr.odometry_stamps.append(msg.stamp)
            tr.odometry_keys.append(tr.keys[-1])
            if self.keyframe_s > 0:
                tr.odometry_offsets.append(tr.odometry_offsets[-1])
                tr.odometry_offset_var.append(tr.odometry_offset_var[-1])
            return out
        elif self.keyframe_s > 0:
            key = self._advance_sparse(tr, msg, odom_pose, out)
        else:
            out.extend(self._advance(tr, msg, odom_pose))
            key = tr.keys[-1]
        tr.last_odom_pose, tr.last_odom_stamp = odom_pose, msg.stamp
        tr.odometry_stamps.append(msg.stamp)
        tr.odometry_keys.append(key)
        return out

    def _step_sigmas(self, tr: _Track, msg: Odometry, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation sigmas (per axis) of the increment ending at ``msg``, with
        what messages merged into the last keyframe carried over."""
        sig_p, sig_r = self._increment_sigmas(msg, dt)
        if tr.carried_var is not None:
            o = self.params.odometry
            sig_p = np.minimum(
                np.sqrt(np.square(sig_p) + tr.carried_var[0]), o.max_sigma_position_m
            )
            sig_r = np.minimum(
                np.sqrt(np.square(sig_r) + tr.carried_var[1]), o.max_sigma_rotation_rad
            )
            tr.carried_var = None
        return sig_p, sig_r

    def _sample(self, tr: _Track, stamp: float, odom_pose: gtsam.Pose3, var: np.ndarray) -> None:
        tr.sample_stamps.append(stamp)
        tr.sample_poses.append(odom_pose)
        tr.sample_var.append(var)

    def _advance_sparse(
        self, tr: _Track, msg: Odometry, odom_pose: gtsam.Pose3, out: Assembled
    ) -> int:
        """Sparse keyframes: keep the message as an odometry sample, and make it a keyframe
        (one increment from the last keyframe) when it is ``keyframe_s`` past the last one.
        Returns the message's keyframe key (its offset is appended to the track)."""
        sig_p, sig_r = self._step_sigmas(tr, msg, msg.stamp - tr.last_odom_stamp)
        var = tr.sample_var[-1] + np.square(np.concatenate([sig_r, sig_p]))
        self._sample(tr, msg.stamp, odom_pose, var)
        prev_key = tr.keys[-1]
        i0 = tr.key_sample[prev_key]
        increment = tr.sample_poses[i0].between(odom_pose)
        tol = self.params.attach.snap_tolerance_s
        if msg.stamp - tr.key_stamps[-1] < self.keyframe_s - tol:
            tr.odometry_offsets.append(increment)
            tr.odometry_offset_var.append(var - tr.sample_var[i0])
            return prev_key
        sig = np.sqrt(var - tr.sample_var[i0])
        key = self._new_key(tr, msg.stamp)
        tr.key_sample[key] = len(tr.sample_stamps) - 1
        between = gtsam.BetweenFactorPose3(
            prev_key, key, increment, gtsam.noiseModel.Diagonal.Sigmas(sig)
        )
        meta = Measurement(
            "odometry",
            msg.stamp,
            {"drone": tr.drone},
            (prev_key, key),
            None,
            0.0,
            float(sig[3:].max()),
        )
        out.factors.append((between, meta))
        out.poses.append(NewPose(key, tr.drone, msg.stamp, prev_key, increment))
        tr.odometry_offsets.append(gtsam.Pose3())
        tr.odometry_offset_var.append(np.zeros(6))
        return key

    def _anchor(self, tr: _Track, stamp: float) -> tuple[int, gtsam.Pose3, np.ndarray]:
        """Sparse keyframes: the keyframe nearest to ``stamp``, the pose at ``stamp`` relative
        to it (odometry, interpolated at constant twist) and the variances of that offset
        ([rotation x3, position x3]: the odometry's between the two stamps)."""
        key_stamps, stamps = tr.key_stamps, tr.sample_stamps
        i = bisect.bisect_left(key_stamps, stamp)
        if i > 0 and (i == len(key_stamps) or stamp - key_stamps[i - 1] <= key_stamps[i] - stamp):
            i -= 1
        key = tr.keys[i]
        j0 = tr.key_sample[key]
        at = pose_at(stamps, lambda j: tr.sample_poses[j], stamp)
        k = bisect.bisect_left(stamps, stamp)
        if k == 0 or k == len(stamps) or stamps[k] == stamp:
            var = tr.sample_var[min(k, len(stamps) - 1)]
        else:
            a = (stamp - stamps[k - 1]) / (stamps[k] - stamps[k - 1])
            var = (1 - a) * tr.sample_var[k - 1] + a * tr.sample_var[k]
        return key, tr.sample_poses[j0].between(at), np.abs(var - tr.sample_var[j0])

    def _attach(self, drones: Sequence[str], stamp: float) -> tuple[tuple[int, ...], Levers, float]:
        """Sparse keyframes: the keys a measurement at ``stamp`` on ``drones`` sits on, the
        antenna's lever arm on each, and the summed variance (m^2) that the odometry between
        keyframe and stamp adds to the measured distances: per drone, its largest position
        variance plus its largest rotation variance times the squared lever."""
        keys, levers, offset_var = [], [], 0.0
        for d in drones:
            key, offset, var = self._anchor(self.tracks[d], stamp)
            x, y, z = offset.translation().tolist()
            arm2 = x * x + y * y + z * z
            rx, ry, rz, px, py, pz = var.tolist()
            keys.append(key)
            if arm2 < 1e-6:  # under 1 mm: the keyframe itself
                levers.append(None)
                offset_var += max(px, py, pz)
            else:
                levers.append((x, y, z))
                offset_var += max(px, py, pz) + max(rx, ry, rz) * arm2
        return tuple(keys), (tuple(levers) if any(levers) else ()), offset_var

    def _advance(self, tr: _Track, msg: Odometry, odom_pose: gtsam.Pose3) -> Assembled:
        tol = self.params.attach.snap_tolerance_s
        t0, t1 = tr.last_odom_stamp, msg.stamp
        dt = t1 - t0
        inner = sorted({s for s in tr.pending_stamps if t0 + tol < s < t1 - tol})
        tr.pending_stamps = [s for s in tr.pending_stamps if s > t1 + tol]
        sig_p, sig_r = self._step_sigmas(tr, msg, dt)
        out = Assembled()
        prev_pose, prev_stamp = tr.last_odom_pose, t0
        for s in [*inner, t1]:
            alpha = (s - t0) / dt
            pose = interpolate_pose(tr.last_odom_pose, odom_pose, alpha) if s != t1 else odom_pose
            frac = (s - prev_stamp) / dt
            prev_key = tr.keys[-1]
            key = self._new_key(tr, s)
            increment = prev_pose.between(pose)
            noise = gtsam.noiseModel.Diagonal.Sigmas(
                np.concatenate([sig_r * math.sqrt(frac), sig_p * math.sqrt(frac)])
            )
            between = gtsam.BetweenFactorPose3(prev_key, key, increment, noise)
            meta = Measurement(
                "odometry",
                s,
                {"drone": tr.drone},
                (prev_key, key),
                None,
                0.0,
                float(sig_p.max() * math.sqrt(frac)),
            )
            out.factors.append((between, meta))
            out.poses.append(NewPose(key, tr.drone, s, prev_key, increment))
            prev_pose, prev_stamp = pose, s
        return out

    def _increment_sigmas(self, msg: Odometry, dt: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.params.odometry
        if msg.sigma_position_m is not None:
            sp = np.asarray(msg.sigma_position_m)
        else:
            sp = np.full(3, p.position_density_m_per_sqrt_s * math.sqrt(dt))
        if msg.sigma_rotation_rad is not None:
            sr = np.asarray(msg.sigma_rotation_rad)
        else:
            sr = np.full(3, p.rotation_density_rad_per_sqrt_s * math.sqrt(dt))
        if np.any(sp > p.max_sigma_position_m) or np.any(sr > p.max_sigma_rotation_rad):
            self.warn(
                f"Odometry sigmas above {p.max_sigma_position_m:g} m / "
                f"{p.max_sigma_rotation_rad:g} rad taken as those (odometry.max_sigma_*)"
            )
        sp = np.clip(sp, p.min_sigma_position_m, p.max_sigma_position_m)
        sr = np.clip(sr, p.min_sigma_rotation_rad, p.max_sigma_rotation_rad)
        return sp, sr

    def _carry(self, tr: _Track, msg: Odometry) -> None:
        """Keep the given sigmas of a message merged into the last keyframe for the next
        increment (variances add: a random walk). Default sigmas need nothing: they come
        from the whole time step of the next increment."""
        if msg.sigma_position_m is None and msg.sigma_rotation_rad is None:
            return
        var_p, var_r = tr.carried_var or (np.zeros(3), np.zeros(3))
        if msg.sigma_position_m is not None:
            var_p = var_p + np.square(msg.sigma_position_m)
        if msg.sigma_rotation_rad is not None:
            var_r = var_r + np.square(msg.sigma_rotation_rad)
        tr.carried_var = (var_p, var_r)

    def _new_key(self, tr: _Track, stamp: float) -> int:
        key = pose_key(tr.index, len(tr.keys))
        tr.keys.append(key)
        tr.key_stamps.append(stamp)
        return key

    # ----------------------------------------------------------------- measurements
    def _attach_status(self, record: Record) -> tuple[str, str | None]:
        """("ready", None) when every drone has a keyframe at the stamp; ("wait", drone)
        when the odometry of ``drone`` has not reached the stamp yet (the stamp is then
        registered with every such drone, so each inserts a keyframe there); ("drop", None),
        warned, when the stamp is outside a drone's odometry span."""
        tol = self.params.attach.snap_tolerance_s
        waiting_on: list[_Track] = []
        for drone in drones_of(record):
            tr = self.track(drone)
            if not tr.started:
                waiting_on.append(tr)
                continue
            if record.stamp < tr.key_stamps[0] - tol:
                self.warn(f"dropped {record.SCHEMA}: stamp before the first Odometry of its drone")
                return "drop", None
            if self.keyframe_s > 0:  # any stamp the odometry has passed attaches
                if record.stamp > tr.last_odom_stamp + tol:
                    waiting_on.append(tr)
                continue
            if tr.key_at(record.stamp, tol) is not None:
                continue
            if record.stamp < tr.last_odom_stamp:
                self.warn(
                    f"dropped {record.SCHEMA}: arrived after its drone's trajectory moved past it"
                )
                return "drop", None
            waiting_on.append(tr)
        if not waiting_on:
            return "ready", None
        if self.keyframe_s > 0:
            return "wait", waiting_on[0].drone
        for tr in waiting_on:  # repeats are harmless: _advance takes the set
            tr.pending_stamps.append(record.stamp)
        return "wait", waiting_on[0].drone

    def _retry_waiting(self, drone: str) -> Assembled:
        """Re-route the records that waited on ``drone``'s odometry (now advanced)."""
        out = Assembled()
        waiting = self._waiting.pop(drone, None)
        for r in waiting or ():
            self._route(r, out)
        return out

    def _measurement(self, r: Record) -> Assembled:
        out = Assembled()
        drones = drones_of(r)
        if isinstance(r, PosePrior):
            tr = self.tracks[r.drone]
            if self.keyframe_s > 0:
                key, offset, _ = self._anchor(tr, r.stamp)
            else:
                key, offset = tr.key_at(r.stamp, self.params.attach.snap_tolerance_s), None
            sigma = float(min(r.sigma_position_m))
            m = Measurement("pose_prior", r.stamp, {"drone": r.drone}, (key,), None, 0.0, sigma)
            out.factors.append((_pose_prior_factor(key, r, offset), m))
            return out
        sigma = r.sigma_m
        floor = self.params.attach.min_measurement_sigma_m
        if sigma < floor:
            self.warn(
                f"{r.SCHEMA} sigma below {floor:g} m taken as {floor:g} m "
                "(attach.min_measurement_sigma_m)"
            )
            sigma = floor
        levers: Levers = ()
        if self.keyframe_s > 0:
            keys, levers, offset_var = self._attach(drones, r.stamp)
            sigma = math.sqrt(sigma * sigma + offset_var)
        else:
            tol = self.params.attach.snap_tolerance_s
            keys = tuple(self.tracks[d].key_at(r.stamp, tol) for d in drones)
        if isinstance(r, Tdoa):
            ids = {"emitter": r.emitter, "receiver_a": r.receiver_a, "receiver_b": r.receiver_b}
            m = Measurement(
                "tdoa", r.stamp, ids, keys, r.emitter, r.range_difference_m, sigma, None, levers
            )
            if self.pseudorange_tdoa:
                m = self._new_offset(m)
        elif isinstance(r, Range) and r.emitter is not None:
            ids = {"drone": r.drone, "emitter": r.emitter}
            m = Measurement("range", r.stamp, ids, keys, r.emitter, r.range_m, sigma, None, levers)
        elif isinstance(r, Range):
            ids = {"drone": r.drone, "peer": r.peer}
            m = Measurement("peer_range", r.stamp, ids, keys, None, r.range_m, sigma, None, levers)
        elif isinstance(r, Altitude):
            ids = {"drone": r.drone}
            m = Measurement("altitude", r.stamp, ids, keys, None, r.altitude_m, sigma, None, levers)
        else:  # pragma: no cover - every v1 kind is handled above
            return out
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
        pseudo-range factors, on ``m.offset_key`` too (one Python factor when the assembler
        was made with ``pseudorange_tdoa=False``, None with ``tdoa_factors=False`` too)."""
        if m.kind == "tdoa" and not self.tdoa_factors:
            return None
        rb = self.params.robust
        kernel = None if rb.kernel == "none" else rb.kernel
        robust = {"robust": kernel, "robust_k": rb.kernel_k}
        k = m.pose_keys
        arms = m.levers or None
        arm0 = arms[0] if arms else None
        if m.kind == "tdoa" and m.offset_key is None:
            return F.tdoa_factor(
                k[0],
                k[1],
                self.emitter_key_of(m.emitter),
                m.value,
                m.sigma_m,
                **robust,
                body_t_antenna=arms,
            )
        if m.kind == "tdoa":
            ek = self.emitter_key_of(m.emitter)
            return F.tdoa_pseudorange_factors(
                k[0], k[1], ek, m.offset_key, m.value, m.sigma_m, **robust, body_t_antenna=arms
            )
        if m.kind == "range":
            return F.range_factor(
                k[0],
                self.emitter_key_of(m.emitter),
                m.value,
                m.sigma_m,
                **robust,
                body_t_antenna=arm0,
            )
        if m.kind == "peer_range":
            return F.peer_range_factor(
                k[0], k[1], m.value, m.sigma_m, **robust, body_t_antenna=arms
            )
        if m.kind == "altitude":
            return F.altitude_factor(k[0], m.value, m.sigma_m, body_t_antenna=arm0)
        raise ValueError(f"no factor is built from a {m.kind!r} measurement")  # pragma: no cover

    # ----------------------------------------------------------------- emitters
    def place_emitter(self, emitter: str) -> list[tuple[gtsam.NonlinearFactor | None, Measurement]]:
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
        self.emitter_index[emitter] = self._next_emitter_index
        self._next_emitter_index += 1
        self.held[emitter] = [
            self._new_offset(m) if m.offset_key is not None else m
            for m in measurements
            if m.kind in ("tdoa", "range")
        ]
        return old

    def _new_offset(self, m: Measurement) -> Measurement:
        """The same TDOA on a fresh offset key (an iSAM2 key is never reused)."""
        b = offset_key(self._next_offset_index)
        self._next_offset_index += 1
        return dataclasses.replace(m, offset_key=b)

    def offset_initial(self, m: Measurement, position_of) -> float:
        """Initial value of a TDOA's offset given ``position_of(key) -> (3,)`` of the poses
        and the emitter: the offset that splits the pair residual evenly."""
        e = position_of(self.emitter_key_of(m.emitter))
        da = float(np.linalg.norm(e - position_of(m.pose_keys[0])))
        db = float(np.linalg.norm(e - position_of(m.pose_keys[1])))
        return F.tdoa_offset_initial(da, db, m.value)

    def unplaced(self) -> list[str]:
        return [e for e in self.emitter_index if e not in self.placed]

    def held_measurements(self, emitter: str) -> list[Measurement]:
        """The measurements of an emitter that wait for it to be placed."""
        return list(self.held.get(emitter, []))


def pose_at(
    stamps: Sequence[float], pose_of: Callable[[int], gtsam.Pose3], stamp: float
) -> gtsam.Pose3:
    """The pose at ``stamp`` of a track whose i-th pose (``pose_of(i)``) is at ``stamps[i]``
    (ascending): interpolated at constant twist between the two around it, the end pose
    outside the span."""
    i = bisect.bisect_left(stamps, stamp)
    if i == len(stamps):
        return pose_of(i - 1)
    if i == 0 or stamps[i] == stamp:
        return pose_of(i)
    t0, t1 = stamps[i - 1], stamps[i]
    return interpolate_pose(pose_of(i - 1), pose_of(i), (stamp - t0) / (t1 - t0))


def antenna_position(position_of: Callable[..., np.ndarray], m: Measurement, i: int) -> np.ndarray:
    """Base-frame antenna position of the ``i``-th pose of ``m``: ``position_of(key)`` (a
    pose's translation) without a lever arm, ``position_of(key, lever)`` with one (sparse
    keyframes; the caller's function then applies the pose's rotation)."""
    lever = m.levers[i] if m.levers else None
    key = m.pose_keys[i]
    return position_of(key) if lever is None else position_of(key, lever)


def _start_prior(
    msg: Odometry, key: int, pose: gtsam.Pose3, sigmas: np.ndarray
) -> tuple[gtsam.NonlinearFactor, Measurement]:
    """A prior on a drone's first pose (the gauge, or the weak anchor), with its metadata;
    ``sigmas`` are (rotation rad x3, position m x3)."""
    factor = gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Diagonal.Sigmas(sigmas))
    meas = Measurement(
        "pose_prior", msg.stamp, {"drone": msg.drone}, (key,), None, 0.0, float(sigmas[3])
    )
    return factor, meas


def _pose_prior_factor(
    key: int, r: PosePrior, kf_T_body: gtsam.Pose3 | None = None
) -> gtsam.NonlinearFactor:
    """Prior on a Pose3 with per-axis position sigmas given in the base frame.

    GTSAM's Pose3 prior error is in the body frame ([rotation, translation]), so the base-axes
    position covariance is rotated into the body frame: R^T diag(s^2) R. With ``kf_T_body``
    (sparse keyframes) the prior is on the keyframe that pose is relative to: the pose
    ``T kf_T_body^-1``, whose body-frame error is the adjoint of ``kf_T_body`` applied to T's
    (a rotation error moves the keyframe by the lever), so the covariance is carried over by it.
    """
    pose = pose3(r.base_p_body_m, r.base_q_body_xyzw)
    R = pose.rotation().matrix()
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag(np.square(r.sigma_rotation_rad))
    cov[3:, 3:] = R.T @ np.diag(np.square(r.sigma_position_m)) @ R
    if kf_T_body is not None:
        pose = pose.compose(kf_T_body.inverse())
        adjoint = kf_T_body.AdjointMap()
        cov = adjoint @ cov @ adjoint.T
    return gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Gaussian.Covariance(cov))


def _emitter_prior_factor(key: int, r: EmitterPrior) -> tuple[gtsam.NonlinearFactor, Measurement]:
    """Prior on an emitter's position; axes with a null sigma carry no information at all
    (an infinite sigma: GTSAM whitens that row to exactly zero, and the factor stays C++)."""
    sig = np.array([math.inf if s is None else s for s in r.sigma_m], dtype=float)
    mean = np.asarray(r.base_p_emitter_m, dtype=float)
    meas = Measurement(
        "emitter_prior", r.stamp, {"emitter": r.emitter}, (), r.emitter, 0.0, float(sig.min())
    )
    return gtsam.PriorFactorPoint3(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sig)), meas
