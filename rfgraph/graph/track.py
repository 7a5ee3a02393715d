"""One drone's keyframes and odometry as the assembler has consumed them."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from rfgraph.graph.keys import pose_key


@dataclass
class DroneTrack:
    """A drone's keyframes (pose keys and stamps) and where each Odometry message sits.

    Public for the estimators: :attr:`keys` / :attr:`key_stamps` are the keyframes in stamp
    order, :attr:`odometry_stamps` / :attr:`odometry_keys` each Odometry message's stamp and
    keyframe. The rest is the keyframe strategy's working state
    (:mod:`rfgraph.graph.keyframes`).
    """

    drone: str
    index: int
    """The drone's number in its pose keys (:func:`rfgraph.graph.keys.pose_key`)."""
    base_T_odom: gtsam.Pose3 | None = None
    key_stamps: list[float] = field(default_factory=list)
    keys: list[int] = field(default_factory=list)
    last_odom_pose: gtsam.Pose3 | None = None
    last_odom_stamp: float = -math.inf
    odometry_stamps: list[float] = field(default_factory=list)
    odometry_keys: list[int] = field(default_factory=list)
    pending_stamps: list[float] = field(default_factory=list)
    """Dense keyframes: stamps of measurements waiting for a keyframe to be inserted there."""
    carried_var: tuple[np.ndarray, np.ndarray] | None = None
    """Position and rotation variances (per axis) of the increments of the messages merged
    into the last keyframe, added to the next one's (:mod:`rfgraph.graph.builders.odometry`)."""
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
        """Whether the drone has a keyframe (its first Odometry message came)."""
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

    def keys_from(self, stamp: float) -> list[int]:
        """The keyframes at or after ``stamp``."""
        return self.keys[bisect.bisect_left(self.key_stamps, stamp) :]

    def spans(self, stamp: float) -> bool:
        """Whether ``stamp`` lies within the keyframes (first to last, inclusive)."""
        return bool(self.keys) and self.key_stamps[0] <= stamp <= self.key_stamps[-1]

    def new_key(self, stamp: float) -> int:
        """Append a keyframe at ``stamp``; returns its key."""
        key = pose_key(self.index, len(self.keys))
        self.keys.append(key)
        self.key_stamps.append(stamp)
        return key

    def sample(self, stamp: float, odom_pose: gtsam.Pose3, var: np.ndarray) -> None:
        """Sparse keyframes: keep an odometry sample."""
        self.sample_stamps.append(stamp)
        self.sample_poses.append(odom_pose)
        self.sample_var.append(var)
