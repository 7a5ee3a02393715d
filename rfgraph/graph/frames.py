"""Frames and gauge: poses from records, and how each drone's odometry frame is put in the base.

A drone's odometry frame is aligned with its first usable PosePrior (at the prior's own stamp,
the odometry pose there interpolated). A log without any PosePrior is solved in the frame of
the first pose of the first drone (the *gauge drone*, held by a tight prior); a drone without a
PosePrior in a log that has some is assumed to start at the base (or in the gauge drone's
odometry frame), and, when asked for (the online estimator), held there by a weak prior until
its TDOA and ranges tie it to the others.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import gtsam
import numpy as np

from rfgraph.graph.builders.priors import start_prior
from rfgraph.graph.measurement import Row
from rfgraph.graph.poses import pose3, pose_at
from rfgraph.graph.track import DroneTrack
from rfgraph.model import Odometry, PosePrior

GAUGE_SIGMA = 1e-3
"""Sigma (m and rad) of the gauge prior put on the first pose when a log has no PosePrior."""
WEAK_ANCHOR_SIGMAS = np.array([1.0, 1.0, 1.0, 1000.0, 1000.0, 1000.0])
"""Sigmas (rad x3, m x3) of the weak prior on the start of a drone without a PosePrior, when
the assembler is made with ``weak_anchor`` (the online estimator)."""


class BaseFrame:
    """The PosePriors that anchor the drones, the gauge drone, and which drones are anchored
    only weakly: everything that puts an odometry frame into the base frame."""

    def __init__(self, snap_tolerance_s: float, warn: Callable[[str], None], *, weak_anchor: bool):
        self.snap_tolerance_s = snap_tolerance_s
        self.weak_anchor = weak_anchor
        self._warn = warn
        self.priors: dict[str, PosePrior] = {}
        """Each drone's anchoring PosePrior (its first)."""
        self.gauge_drone: str | None = None
        self.weakly_anchored: set[str] = set()
        """Drones given the weak start prior."""
        self._any_prior_expected: bool | None = None
        self._prior_odom: dict[str, gtsam.Pose3] = {}  # drone -> odometry pose at its prior

    def expect_priors(
        self, priors: list[PosePrior], odometry: list[Odometry] | None = None
    ) -> None:
        """See :meth:`rfgraph.graph.assembler.GraphAssembler.expect_priors`."""
        tol = self.snap_tolerance_s
        by_drone: dict[str, list[Odometry]] = {}
        for o in odometry or ():
            by_drone.setdefault(o.drone, []).append(o)
        for p in sorted(priors, key=lambda r: r.stamp):
            if odometry is not None:
                odo = by_drone.get(p.drone)
                if not odo or not odo[0].stamp - tol <= p.stamp <= odo[-1].stamp + tol:
                    continue
                if p.drone not in self.priors:

                    def pose_of(i: int, odo: list[Odometry] = odo) -> gtsam.Pose3:
                        return pose3(odo[i].odom_p_body_m, odo[i].odom_q_body_xyzw)

                    self._prior_odom[p.drone] = pose_at([o.stamp for o in odo], pose_of, p.stamp)
            self.priors.setdefault(p.drone, p)
        self._any_prior_expected = bool(self.priors)

    def usable_prior(self, drone: str, first_stamp: float) -> PosePrior | None:
        """The drone's PosePrior unless it lies before the drone's first Odometry stamp
        ``first_stamp`` (it will be dropped, so it neither anchors nor aligns the drone)."""
        prior = self.priors.get(drone)
        if prior is None or prior.stamp < first_stamp - self.snap_tolerance_s:
            return None
        return prior

    def alignment(
        self,
        track: DroneTrack,
        msg: Odometry,
        odom_pose: gtsam.Pose3,
        tracks: dict[str, DroneTrack],
    ) -> gtsam.Pose3:
        """``base_T_odom`` of a drone whose first Odometry message is ``msg``."""
        if self._any_prior_expected is None:
            # The first drone starts now: a prior stamped before now, of any drone, is dropped.
            self._any_prior_expected = any(
                self.usable_prior(d, msg.stamp) is not None for d in self.priors
            )
        prior = self.usable_prior(track.drone, msg.stamp)
        if prior is not None:
            at_prior = self._prior_odom.get(track.drone, odom_pose)
            return pose3(prior.base_p_body_m, prior.base_q_body_xyzw).compose(at_prior.inverse())
        if not self._any_prior_expected and self.gauge_drone is None:
            self.gauge_drone = track.drone
            self._warn(
                "no PosePrior in the log: solved in the frame of the first pose of drone "
                f"{track.drone}"
            )
            return odom_pose.inverse()
        if self.gauge_drone is not None:
            self._warn(
                f"drone {track.drone} has no PosePrior: its odometry frame is assumed "
                f"to be that of drone {self.gauge_drone}"
            )
            return cast(gtsam.Pose3, tracks[self.gauge_drone].base_T_odom)  # it started
        base = next(iter(self.priors.values()), None)
        self._warn(f"drone {track.drone} has no PosePrior: its start is assumed at the base")
        start = np.asarray(base.base_p_body_m) if base is not None else np.zeros(3)
        return gtsam.Pose3(gtsam.Rot3(), start - odom_pose.translation())

    def start_priors(
        self, track: DroneTrack, msg: Odometry, key: int, start: gtsam.Pose3
    ) -> list[Row]:
        """The priors on a drone's first pose ``key`` (initial value ``start``): the weak
        anchor and the gauge, as they apply."""
        out: list[Row] = []
        prior = self.usable_prior(track.drone, msg.stamp)
        # A prior later in the flight (a GPS fix in mid-flight) leaves the solve windows
        # before it with nothing tying the drone down: the weak anchor does until then.
        later = prior is not None and prior.stamp > msg.stamp + self.snap_tolerance_s
        weak = self.weak_anchor and prior is None and track.drone != self.gauge_drone
        if weak or later:
            out.append(start_prior(msg, key, start, WEAK_ANCHOR_SIGMAS))
            self.weakly_anchored.add(track.drone)
        if self.gauge_drone == track.drone and len(track.keys) == 1:
            out.append(start_prior(msg, key, gtsam.Pose3(), np.full(6, GAUGE_SIGMA)))
        return out
