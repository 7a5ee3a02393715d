"""Keyframe strategies: which Odometry messages become pose variables, and where a
measurement at any stamp attaches.

:class:`SparseKeyframes` (``AttachParams.keyframe_s`` > 0; the default of both smoothers is
1 s). A keyframe is made only when an Odometry message is at least ``keyframe_s`` after the
drone's last one; the odometry between keyframes becomes one increment whose variances are the
sum of its messages' (a random walk, the same model as the chain of per-message increments
with the poses in between marginalised). A measurement at any stamp is put on the nearest
keyframe, at the pose the odometry gives relative to it (``kf_T_s``, interpolated at constant
twist between the messages around the stamp): its antenna is a lever arm
``kf_T_s.translation()`` of the keyframe (``Measurement.levers``), and its sigma grows by the
odometry's uncertainty over that offset (position variance, plus rotation variance times the
lever's length squared). A measurement is thus attached as soon as its drones' odometry has
passed its stamp, and a late one anywhere in the odometry kept so far. Each message keeps its
pose relative to its keyframe (:meth:`KeyframeStrategy.offsets`).

:class:`DenseKeyframes` (``keyframe_s = 0``, the CRLB): every Odometry message of a drone is a
keyframe, except one whose stamp repeats the last keyframe's or is within
``snap_tolerance_s`` after it: that one shares the keyframe, and the next increment is taken
from the keyframe's own message (so the odometry chain loses nothing; the merged increment's
sigmas are added to the next one's). A measurement whose stamp is within ``snap_tolerance_s``
of a keyframe uses the nearest; otherwise a keyframe is inserted at the measurement's stamp by
splitting the odometry increment that spans it: the pose is interpolated on SE(3) and the
increment's sigmas are shared as sqrt(fraction) (a random walk), so the association error is
that of constant-twist motion between odometry messages, far below the measurement noise.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Callable, Sequence
from typing import cast

import gtsam
import numpy as np

from rfgraph.graph.builders.odometry import OdometryNoise, between
from rfgraph.graph.measurement import Assembled, Levers, NewPose
from rfgraph.graph.poses import interpolate_pose, pose_at
from rfgraph.graph.track import DroneTrack
from rfgraph.model import Odometry

Warn = Callable[[str], None]
"""Counts a warning (the assembler's)."""


class Attach(enum.Enum):
    """Whether a measurement can attach to one of its drones now."""

    READY = "ready"
    WAIT = "wait"
    """The drone's odometry has not reached the stamp yet."""
    DROP = "drop"
    """It never will (warned)."""


class KeyframeStrategy:
    """What the two strategies share; see the module docstring for what differs."""

    keyframe_s: float
    """Least spacing of keyframes (s); 0: one per Odometry message."""

    def __init__(self, snap_tolerance_s: float, noise: OdometryNoise):
        self.tol = snap_tolerance_s
        self.noise = noise

    def start(self, tr: DroneTrack, msg: Odometry, odom_pose: gtsam.Pose3, key: int) -> None:
        """After the drone's first keyframe ``key`` (at ``msg``) is made."""

    def repeat(self, tr: DroneTrack) -> None:
        """After a message that shares the last keyframe was recorded."""

    def advance(self, tr: DroneTrack, msg: Odometry, odom_pose: gtsam.Pose3, out: Assembled) -> int:
        """Take a message past the last one; returns its keyframe key."""
        raise NotImplementedError

    def status(
        self, tr: DroneTrack, stamp: float, warn: Callable[[str], None], what: str
    ) -> Attach:
        """Whether a measurement (``what``: its schema) at ``stamp`` attaches to a started
        drone now."""
        raise NotImplementedError

    def waiting(self, tracks: Sequence[DroneTrack], stamp: float) -> None:
        """A measurement at ``stamp`` waits on the odometry of ``tracks``."""

    def attach(
        self, tracks: Sequence[DroneTrack], stamp: float, sigma_m: float
    ) -> tuple[tuple[int, ...], Levers, float]:
        """The keys a measurement at ``stamp`` on ``tracks`` sits on, the antenna's lever arm
        on each, and its sigma (m) there."""
        raise NotImplementedError

    def prior_key(self, tr: DroneTrack, stamp: float) -> tuple[int, gtsam.Pose3 | None]:
        """The keyframe a PosePrior at ``stamp`` sits on, and the prior's pose relative to it
        (None: the keyframe itself)."""
        raise NotImplementedError

    def offset_at(self, tr: DroneTrack, stamp: float) -> tuple[gtsam.Pose3, np.ndarray] | None:
        """The body at ``stamp`` relative to the keyframe an attached measurement sits on,
        and that offset's variances ([rotation x3, position x3]); None: the keyframe is at
        the stamp (FDOA rotates a velocity by it)."""
        return None

    def offsets(self, tr: DroneTrack) -> list[gtsam.Pose3] | None:
        """Each Odometry message's pose relative to its keyframe; None when every message
        is its keyframe."""
        return None

    def offset_variance_at(self, tr: DroneTrack, stamp: float) -> tuple[np.ndarray, int] | None:
        """The variances of :meth:`offset_at` alone (no pose interpolated; the noise
        calibration reads them), and how many odometry messages that offset spans (partly
        or wholly); None: the keyframe is at the stamp."""
        return None

    def offset_variances(self, tr: DroneTrack) -> list[np.ndarray] | None:
        """The variances ([rotation x3, position x3], body frame) of each message's offset
        from its keyframe (the odometry's between the two); None when there are none."""
        return None


class DenseKeyframes(KeyframeStrategy):
    """Every Odometry message a keyframe, and one inserted at each measurement's stamp."""

    keyframe_s = 0.0

    def advance(self, tr: DroneTrack, msg: Odometry, odom_pose: gtsam.Pose3, out: Assembled) -> int:
        tol = self.tol
        t0, t1 = tr.last_odom_stamp, msg.stamp
        dt = t1 - t0
        inner = sorted({s for s in tr.pending_stamps if t0 + tol < s < t1 - tol})
        tr.pending_stamps = [s for s in tr.pending_stamps if s > t1 + tol]
        sig_p, sig_r = self.noise.step_sigmas(tr, msg, dt)
        last_pose = cast(gtsam.Pose3, tr.last_odom_pose)  # the drone has started
        prev_pose = last_pose
        prev_stamp = t0
        for s in [*inner, t1]:
            alpha = (s - t0) / dt
            pose = interpolate_pose(last_pose, odom_pose, alpha) if s != t1 else odom_pose
            frac = (s - prev_stamp) / dt
            prev_key = tr.keys[-1]
            key = tr.new_key(s)
            increment = prev_pose.between(pose)
            sigmas = np.concatenate([sig_r * math.sqrt(frac), sig_p * math.sqrt(frac)])
            sigma_m = float(sig_p.max() * math.sqrt(frac))
            out.factors.append(between(tr.drone, s, prev_key, key, increment, sigmas, sigma_m))
            out.poses.append(NewPose(key, tr.drone, s, prev_key, increment))
            prev_pose, prev_stamp = pose, s
        return tr.keys[-1]

    def status(
        self, tr: DroneTrack, stamp: float, warn: Callable[[str], None], what: str
    ) -> Attach:
        if tr.key_at(stamp, self.tol) is not None:
            return Attach.READY
        if stamp < tr.last_odom_stamp:
            warn(f"dropped {what}: arrived after its drone's trajectory moved past it")
            return Attach.DROP
        return Attach.WAIT

    def waiting(self, tracks: Sequence[DroneTrack], stamp: float) -> None:
        for tr in tracks:  # repeats are harmless: advance takes the set
            tr.pending_stamps.append(stamp)

    def attach(
        self, tracks: Sequence[DroneTrack], stamp: float, sigma_m: float
    ) -> tuple[tuple[int, ...], Levers, float]:
        keys = (tr.key_at(stamp, self.tol) for tr in tracks)  # READY: each has one there
        return tuple(cast(int, k) for k in keys), (), sigma_m

    def prior_key(self, tr: DroneTrack, stamp: float) -> tuple[int, gtsam.Pose3 | None]:
        return cast(int, tr.key_at(stamp, self.tol)), None  # READY: there is one there


class SparseKeyframes(KeyframeStrategy):
    """Keyframes at least ``keyframe_s`` apart; measurements on lever arms between them."""

    def __init__(self, keyframe_s: float, snap_tolerance_s: float, noise: OdometryNoise):
        super().__init__(snap_tolerance_s, noise)
        self.keyframe_s = float(keyframe_s)

    def start(self, tr: DroneTrack, msg: Odometry, odom_pose: gtsam.Pose3, key: int) -> None:
        tr.sample(msg.stamp, odom_pose, np.zeros(6))
        tr.key_sample[key] = 0
        tr.odometry_offsets.append(gtsam.Pose3())
        tr.odometry_offset_var.append(np.zeros(6))

    def repeat(self, tr: DroneTrack) -> None:
        tr.odometry_offsets.append(tr.odometry_offsets[-1])
        tr.odometry_offset_var.append(tr.odometry_offset_var[-1])

    def advance(self, tr: DroneTrack, msg: Odometry, odom_pose: gtsam.Pose3, out: Assembled) -> int:
        """Keep the message as an odometry sample, and make it a keyframe (one increment from
        the last keyframe) when it is ``keyframe_s`` past the last one. Returns the message's
        keyframe key (its offset is appended to the track)."""
        sig_p, sig_r = self.noise.step_sigmas(tr, msg, msg.stamp - tr.last_odom_stamp)
        var = tr.sample_var[-1] + np.square(np.concatenate([sig_r, sig_p]))
        tr.sample(msg.stamp, odom_pose, var)
        prev_key = tr.keys[-1]
        i0 = tr.key_sample[prev_key]
        increment = tr.sample_poses[i0].between(odom_pose)
        if msg.stamp - tr.key_stamps[-1] < self.keyframe_s - self.tol:
            tr.odometry_offsets.append(increment)
            tr.odometry_offset_var.append(var - tr.sample_var[i0])
            return prev_key
        sig = np.sqrt(var - tr.sample_var[i0])
        key = tr.new_key(msg.stamp)
        tr.key_sample[key] = len(tr.sample_stamps) - 1
        out.factors.append(
            between(tr.drone, msg.stamp, prev_key, key, increment, sig, float(sig[3:].max()))
        )
        out.poses.append(NewPose(key, tr.drone, msg.stamp, prev_key, increment))
        tr.odometry_offsets.append(gtsam.Pose3())
        tr.odometry_offset_var.append(np.zeros(6))
        return key

    def status(
        self, tr: DroneTrack, stamp: float, warn: Callable[[str], None], what: str
    ) -> Attach:
        # any stamp the odometry has passed attaches
        return Attach.WAIT if stamp > tr.last_odom_stamp + self.tol else Attach.READY

    def attach(
        self, tracks: Sequence[DroneTrack], stamp: float, sigma_m: float
    ) -> tuple[tuple[int, ...], Levers, float]:
        """The summed variance (m^2) that the odometry between keyframe and stamp adds to the
        measured distances: per drone, its largest position variance plus its largest
        rotation variance times the squared lever."""
        keys: list[int] = []
        levers: list[tuple[float, float, float] | None] = []
        offset_var = 0.0
        for tr in tracks:
            key, offset, var = self._anchor(tr, stamp)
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
        out_levers: Levers = tuple(levers) if any(levers) else ()
        return tuple(keys), out_levers, math.sqrt(sigma_m * sigma_m + offset_var)

    def prior_key(self, tr: DroneTrack, stamp: float) -> tuple[int, gtsam.Pose3 | None]:
        key, offset, _ = self._anchor(tr, stamp)
        return key, offset

    def offsets(self, tr: DroneTrack) -> list[gtsam.Pose3] | None:
        return tr.odometry_offsets

    def offset_at(self, tr: DroneTrack, stamp: float) -> tuple[gtsam.Pose3, np.ndarray] | None:
        _, offset, var = self._anchor(tr, stamp)
        return offset, var

    def offset_variances(self, tr: DroneTrack) -> list[np.ndarray] | None:
        return tr.odometry_offset_var

    def offset_variance_at(self, tr: DroneTrack, stamp: float) -> tuple[np.ndarray, int] | None:
        """As :meth:`_anchor` without the pose, and the odometry messages the offset spans."""
        j0 = tr.key_sample[tr.keys[_nearest_keyframe(tr, stamp)]]
        var, k = _sample_variance(tr, stamp)
        stamps = tr.sample_stamps
        if k > j0:  # after the keyframe: the messages up to the one at or after the stamp
            spanned = k - j0
        else:  # before it: those after the stamp, and the one it falls in
            spanned = j0 - k + (0 if k < len(stamps) and stamps[k] == stamp else 1)
        return np.abs(var - tr.sample_var[j0]), spanned

    def _anchor(self, tr: DroneTrack, stamp: float) -> tuple[int, gtsam.Pose3, np.ndarray]:
        """The keyframe nearest to ``stamp``, the pose at ``stamp`` relative to it (odometry,
        interpolated at constant twist) and the variances of that offset ([rotation x3,
        position x3]: the odometry's between the two stamps)."""
        key = tr.keys[_nearest_keyframe(tr, stamp)]
        j0 = tr.key_sample[key]
        at = pose_at(tr.sample_stamps, lambda j: tr.sample_poses[j], stamp)
        var, _ = _sample_variance(tr, stamp)
        return key, tr.sample_poses[j0].between(at), np.abs(var - tr.sample_var[j0])


def _nearest_keyframe(tr: DroneTrack, stamp: float) -> int:
    """The index (in ``tr.keys``) of the keyframe nearest to ``stamp`` (the earlier on a tie)."""
    key_stamps = tr.key_stamps
    i = bisect.bisect_left(key_stamps, stamp)
    if i > 0 and (i == len(key_stamps) or stamp - key_stamps[i - 1] <= key_stamps[i] - stamp):
        i -= 1
    return i


def _sample_variance(tr: DroneTrack, stamp: float) -> tuple[np.ndarray, int]:
    """The odometry's accumulated variances at ``stamp`` (interpolated between messages) and
    the index of the first message at or after it."""
    stamps = tr.sample_stamps
    k = bisect.bisect_left(stamps, stamp)
    if k == 0 or k == len(stamps) or stamps[k] == stamp:
        return tr.sample_var[min(k, len(stamps) - 1)], k
    a = (stamp - stamps[k - 1]) / (stamps[k] - stamps[k - 1])
    return (1 - a) * tr.sample_var[k - 1] + a * tr.sample_var[k], k


def keyframes(keyframe_s: float, snap_tolerance_s: float, noise: OdometryNoise) -> KeyframeStrategy:
    """The strategy for ``keyframe_s`` (s; 0: dense)."""
    if keyframe_s > 0:
        return SparseKeyframes(keyframe_s, snap_tolerance_s, noise)
    return DenseKeyframes(snap_tolerance_s, noise)
