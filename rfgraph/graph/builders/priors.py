"""Priors: a PosePrior on its keyframe, an EmitterPrior, the gauge and the weak start anchor."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement, Row
from rfgraph.graph.poses import pose3
from rfgraph.model import EmitterPrior, Odometry, PosePrior


def start_prior(msg: Odometry, key: int, pose: gtsam.Pose3, sigmas: np.ndarray) -> Row:
    """A prior on a drone's first pose (the gauge, or the weak anchor), with its metadata;
    ``sigmas`` are (rotation rad x3, position m x3)."""
    factor = gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Diagonal.Sigmas(sigmas))
    meas = Measurement(
        MeasurementKind.POSE_PRIOR,
        msg.stamp,
        {"drone": msg.drone},
        (key,),
        None,
        0.0,
        float(sigmas[3]),
    )
    return factor, meas


def pose_prior(r: PosePrior, key: int, kf_T_body: gtsam.Pose3 | None = None) -> Row:
    """A PosePrior on keyframe ``key`` (``kf_T_body``: the prior's pose relative to it, with
    sparse keyframes), with its metadata."""
    sigma = float(min(r.sigma_position_m))
    m = Measurement(
        MeasurementKind.POSE_PRIOR, r.stamp, {"drone": r.drone}, (key,), None, 0.0, sigma
    )
    return pose_prior_factor(key, r, kf_T_body), m


def pose_prior_factor(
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


def emitter_prior(key: int, r: EmitterPrior) -> Row:
    """Prior on an emitter's position; axes with a null sigma carry no information at all
    (an infinite sigma: GTSAM whitens that row to exactly zero, and the factor stays C++)."""
    sig = np.array([math.inf if s is None else s for s in r.sigma_m], dtype=float)
    mean = np.asarray(r.base_p_emitter_m, dtype=float)
    meas = Measurement(
        MeasurementKind.EMITTER_PRIOR,
        r.stamp,
        {"emitter": r.emitter},
        (),
        r.emitter,
        0.0,
        float(sig.min()),
    )
    return gtsam.PriorFactorPoint3(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sig)), meas
