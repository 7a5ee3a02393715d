"""Late prior alignment: PosePriors that come after the frame was fixed.

Online, the frame is fixed to the first pose of the gauge drone when no PosePrior was known
yet (the future is not). A PosePrior after that, as a factor, would pull against the gauge
and bend the whole solution (emitters tens of metres off where the batch, which knows every
prior from the start, is right). Instead the solve stays in the gauge frame, and its answers
are moved into the base frame by the rigid transform these priors give.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

from rfgraph.graph.assembler import pose3
from rfgraph.model import PosePrior

MAX_ALIGNMENT_PRIORS = 100
"""At most this many late PosePriors (evenly spread) enter the base-frame alignment."""


class LateAlignment:
    """The late PosePriors and the transform base_T_internal they give (None without one)."""

    def __init__(self, max_priors: int = MAX_ALIGNMENT_PRIORS):
        self.max_priors = max_priors
        self.priors: list[PosePrior] = []
        self.base_T_internal: gtsam.Pose3 | None = None

    def add(self, prior: PosePrior) -> None:
        self.priors.append(prior)

    def refresh(self, pose_at: Callable[[str, float], gtsam.Pose3 | None]) -> None:
        """Fit base_T_internal again to the priors, given ``pose_at(drone, stamp)``: the
        solve-frame estimate at a prior's stamp (None outside the drone's keyframes)."""
        self.base_T_internal = self._fit(pose_at)

    def _fit(self, pose_at: Callable[[str, float], gtsam.Pose3 | None]) -> gtsam.Pose3 | None:
        """The rotation is the chordal mean of the rotations each prior implies, the
        translation the mean residual under it."""
        pairs = []
        priors = self.priors
        if len(priors) > self.max_priors:  # GPS at 10 Hz: the cost stays flat
            pick = np.linspace(0, len(priors) - 1, self.max_priors).round().astype(int)
            priors = [priors[i] for i in pick]
        for prior in priors:
            est = pose_at(prior.drone, prior.stamp)
            if est is not None:
                pairs.append((pose3(prior.base_p_body_m, prior.base_q_body_xyzw), est))
        if not pairs:
            return None
        M = sum(p.rotation().matrix() @ e.rotation().matrix().T for p, e in pairs)
        U, _, Vt = np.linalg.svd(M)
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        t = np.mean([p.translation() - R @ e.translation() for p, e in pairs], axis=0)
        return gtsam.Pose3(gtsam.Rot3(R), t)

    def drones(self) -> set[str]:
        """The drones whose late priors tie them to the base (while there is an alignment)."""
        return {p.drone for p in self.priors} if self.base_T_internal else set()

    def out(self, pose: gtsam.Pose3) -> gtsam.Pose3:
        """A pose of the solve as reported (base frame)."""
        T = self.base_T_internal
        return pose if T is None else T.compose(pose)
