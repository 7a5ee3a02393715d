"""Sparse keyframes (GraphAssembler(keyframe_s=...), the online estimator's default): a
measurement between keyframes is put on the nearest one through the odometry."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from rfgraph import factors as F
from rfgraph.config import OdometryParams, SmootherParams
from rfgraph.errors import ConfigError
from rfgraph.graph.assembler import GraphAssembler, antenna_position
from rfgraph.graph.builders.tdoa import CALLER_BUILT
from rfgraph.model import Altitude, Odometry, PosePrior, Range, Tdoa

C = 299_792_458.0
EMITTER = np.array([300.0, -200.0, 40.0])


def _body(t: float) -> gtsam.Pose3:
    """A drone turning and climbing at constant twist (odometry frame = base frame)."""
    xi = np.array([0.0, 0.0, 0.3, 8.0, 0.0, 0.5])  # rad/s, m/s (body frame)
    start = gtsam.Pose3(gtsam.Rot3.Yaw(0.2), np.array([1.0, 2.0, 30.0]))
    return start.compose(gtsam.Pose3.Expmap(t * xi))


def _odometry(drone: str, t: float, offset: np.ndarray | None = None) -> Odometry:
    p = _body(t)
    pos = np.asarray(p.translation()) + (0 if offset is None else offset)
    q = p.rotation().toQuaternion()
    return Odometry(t, drone, tuple(pos), (q.x(), q.y(), q.z(), q.w()))


def _prior(drone: str, t: float, offset: np.ndarray | None = None) -> PosePrior:
    o = _odometry(drone, t, offset)
    return PosePrior(t, drone, o.odom_p_body_m, o.odom_q_body_xyzw, (0.1,) * 3, (0.01,) * 3)


def _assemble(records, keyframe_s=1.0):
    asm = GraphAssembler(SmootherParams(), tdoa=CALLER_BUILT, keyframe_s=keyframe_s)
    asm.expect_priors([r for r in records if isinstance(r, PosePrior)])
    asm.emitter_key_of("e0")
    asm.placed.add("e0")
    poses, factors = {}, []
    for r in sorted(records, key=lambda r: (r.stamp, not isinstance(r, Odometry))):
        out = asm.add(r)
        poses.update({p.key: p.stamp for p in out.poses})
        factors += [(f or _pair_factor(asm, m), m) for f, m in out.factors]
    return asm, poses, factors


def _pair_factor(asm, m):
    """A TDOA as one Python pair factor (zero at the truth without an offset variable)."""
    k = m.pose_keys
    ek = asm.emitter_key_of(m.emitter)
    return F.tdoa_factor(k[0], k[1], ek, m.value, m.sigma_m, body_t_antenna=m.levers or None)


def _truth_values(asm, poses: dict[int, float], offsets: dict[str, np.ndarray]) -> gtsam.Values:
    v = gtsam.Values()
    for key, stamp in poses.items():
        drone = next(d for d, t in asm.tracks.items() if key in t.keys)
        p = _body(stamp)
        v.insert(key, gtsam.Pose3(p.rotation(), np.asarray(p.translation()) + offsets[drone]))
    v.insert(asm.emitter_key_of("e0"), EMITTER)
    return v


def _flight():
    """Two drones (d1 flies d0's path 20 m to the side), odometry at 10 Hz for 3 s, and
    measurements at stamps between odometry messages."""
    side = {"d0": np.zeros(3), "d1": np.array([0.0, 20.0, 0.0])}
    recs: list = [_prior(d, 0.0, side[d]) for d in side]
    recs += [_odometry(d, round(0.1 * i, 10), side[d]) for d in side for i in range(31)]

    def at(d: str, t: float) -> np.ndarray:
        return np.asarray(_body(t).translation()) + side[d]

    for t in (0.37, 0.55, 1.26, 2.81):
        ra, rb = np.linalg.norm(EMITTER - at("d0", t)), np.linalg.norm(EMITTER - at("d1", t))
        recs.append(Tdoa(t, "e0", "d0", "d1", (ra - rb) / C, 1e-9))
        recs.append(Range(t, "d0", float(ra), 0.5, emitter="e0"))
        recs.append(
            Range(t, "d0", float(np.linalg.norm(at("d0", t) - at("d1", t))), 0.1, peer="d1")
        )
        recs.append(Altitude(t, "d1", float(at("d1", t)[2]), 0.5))
    recs.append(_prior("d0", 1.73))
    return recs, side


def test_keyframes_are_sparse_and_every_measurement_fits_the_truth_exactly():
    recs, side = _flight()
    asm, poses, factors = _assemble(recs)
    for tr in asm.tracks.values():
        assert tr.key_stamps == pytest.approx([0.0, 1.0, 2.0, 3.0])
    values = _truth_values(asm, poses, side)
    kinds = set()
    for f, m in factors:
        kinds.add(m.kind)
        # noise-free odometry and measurements: the truth is a zero of every factor
        graph = f if isinstance(f, gtsam.NonlinearFactorGraph) else None
        error = graph.error(values) if graph is not None else f.error(values)
        assert error == pytest.approx(0.0, abs=1e-12), m
    assert kinds == {"odometry", "tdoa", "range", "peer_range", "altitude", "pose_prior"}
    levered = [m for _, m in factors if m.levers]
    assert levered and all(m.kind != "odometry" for m in levered)


def test_a_measurement_sits_on_the_nearest_keyframe_with_the_odometry_offset_as_lever():
    recs, side = _flight()
    asm, poses, factors = _assemble(recs)
    values = _truth_values(asm, poses, side)
    (m,) = [m for _, m in factors if m.kind == "range" and m.stamp == 1.26]
    assert poses[m.pose_keys[0]] == pytest.approx(1.0)  # nearest of 1.0 and 2.0
    pose = values.atPose3(m.pose_keys[0])
    antenna = antenna_position(lambda k, lever=None: pose.transformFrom(np.asarray(lever)), m, 0)
    np.testing.assert_allclose(antenna, _body(1.26).translation(), atol=1e-9)


def test_the_sigma_grows_with_the_odometry_between_keyframe_and_stamp():
    recs, _ = _flight()
    _, poses, factors = _assemble(recs)
    p = OdometryParams()
    alt = {m.stamp: m for _, m in factors if m.kind == "altitude"}
    for t, m in alt.items():
        dt = abs(t - poses[m.pose_keys[0]])  # from its keyframe: random-walk variances
        lever2 = float(np.dot(m.levers[0], m.levers[0]))
        var = dt * (
            p.position_density_m_per_sqrt_s**2 + p.rotation_density_rad_per_sqrt_s**2 * lever2
        )
        assert m.sigma_m == pytest.approx(math.sqrt(0.5**2 + var), rel=1e-9)
    assert alt[0.55].sigma_m > alt[0.37].sigma_m > alt[1.26].sigma_m > 0.5


def test_odometry_between_keyframes_is_one_increment_with_the_summed_variance():
    recs, _ = _flight()
    _, _, factors = _assemble(recs)
    odo = [(f, m) for f, m in factors if m.kind == "odometry" and m.ids["drone"] == "d0"]
    assert len(odo) == 3  # 0 -> 1 -> 2 -> 3 s
    p = OdometryParams()
    for f, _ in odo:
        sig = np.asarray(f.noiseModel().sigmas())
        np.testing.assert_allclose(sig[3:], p.position_density_m_per_sqrt_s * 1.0, rtol=1e-9)
        np.testing.assert_allclose(sig[:3], p.rotation_density_rad_per_sqrt_s * 1.0, rtol=1e-9)


def test_every_odometry_message_keeps_its_pose_relative_to_its_keyframe():
    recs, side = _flight()
    asm, poses, _ = _assemble(recs)
    values = _truth_values(asm, poses, side)
    stamps, keys = asm.odometry_keys("d0")
    offsets = asm.odometry_offsets("d0")
    assert len(stamps) == len(keys) == len(offsets) == 31
    for t, k, off in zip(stamps, keys, offsets, strict=True):
        np.testing.assert_allclose(
            values.atPose3(k).compose(off).matrix(), _body(t).matrix(), atol=1e-9
        )
    assert GraphAssembler(SmootherParams()).keyframe_s == 0.0


def test_a_late_measurement_still_attaches_between_keyframes():
    """Any stamp the odometry has passed attaches, however far back (full-rate keyframes
    drop a measurement once its drone's trajectory moved past it)."""
    recs, _ = _flight()
    asm = GraphAssembler(SmootherParams(), keyframe_s=1.0)
    for r in sorted((r for r in recs if isinstance(r, Odometry)), key=lambda r: r.stamp):
        asm.add(r)
    out = asm.add(Altitude(0.42, "d0", 30.0, 0.5))
    assert [m.kind for _, m in out.factors] == ["altitude"]
    assert not [w for w in asm.warnings if w.startswith("dropped")]


def test_keyframe_s_is_validated():
    from rfgraph.config import AttachParams
    from rfgraph.estimation.online import OnlineEstimator

    with pytest.raises(ConfigError, match="keyframe_s"):
        AttachParams(keyframe_s=-1.0)
    with pytest.raises(ConfigError, match="keyframe_s"):
        OnlineEstimator(SmootherParams(attach=AttachParams(keyframe_s=20.0)))


def test_a_trajectory_between_keyframes_carries_the_odometry_uncertainty():
    """Batch: a message's position sigma between keyframes is its keyframe's moved along the
    lever (checked against samples of GTSAM's retraction), plus the odometry's over the
    offset; at a keyframe it is the keyframe's."""
    from rfgraph.estimation.batch import position_sigmas

    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6))
    full = A @ A.T * 0.01 + np.diag([1e-4, 2e-4, 3e-4, 0.04, 0.09, 0.16])
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.7), np.array([1.0, 2.0, 3.0]))
    R = pose.rotation().matrix()

    def sigmas(lever, var):
        return position_sigmas(full[None], R[None], np.array([lever]), np.array([var]))[0]

    at_key = sigmas([0.0, 0.0, 0.0], np.zeros(6))
    np.testing.assert_allclose(at_key**2, np.diag(R @ full[3:, 3:] @ R.T))
    lever = np.array([5.0, -1.0, 0.5])
    L = np.linalg.cholesky(full)
    scale = 1e-3  # small perturbations: the linear map is what is checked
    samples = np.array(
        [pose.retract(L @ x * scale).transformFrom(lever) for x in rng.normal(size=(20000, 6))]
    )
    empirical = np.var(samples, axis=0) / scale**2
    np.testing.assert_allclose(sigmas(lever, np.zeros(6)) ** 2, empirical, rtol=0.05)
    var = np.array([1e-6] * 3 + [4e-4] * 3)
    assert np.all(sigmas(lever, var) > sigmas(lever, np.zeros(6)))


def test_online_latest_pose_is_at_the_newest_odometry_not_the_newest_keyframe():
    """Estimate.poses is where a drone is now: with sparse keyframes the newest keyframe is up
    to keyframe_s behind, and the odometry since it is composed on."""
    from scenes import flight

    from rfgraph.estimation.online import OnlineEstimator
    from rfgraph.model import Truth

    fl = flight("default", duration=30.0, seed=3)
    est = OnlineEstimator()
    records = sorted((r for r in fl.records if not isinstance(r, Truth)), key=lambda r: r.stamp)
    for r in records:
        if r.stamp > 25.95:  # processed to 25.45 s (reorder window): keyframe 25 s
            break
        est.add(r)
    now = est.update()
    for d, pose in now.poses.items():
        stamps, traj = est.trajectory(d)
        np.testing.assert_allclose(pose.matrix(), traj[-1].matrix(), atol=1e-9)
        keyframe_stamp = est.asm.tracks[d].key_stamps[-1]
        assert stamps[-1] > keyframe_stamp  # the newest message is past the newest keyframe
        truth, _ = fl.pose(d, np.array([stamps[-1]]))
        assert np.linalg.norm(np.asarray(pose.translation()) - truth[0]) < 5.0


def test_a_pose_prior_between_keyframes_keeps_its_covariance_at_its_own_stamp():
    """A PosePrior at a stamp between keyframes constrains the keyframe, T kf_T_s^-1; drawn
    from that factor's covariance, T_kf kf_T_s has the PosePrior's own covariance (a rotation
    error moves the keyframe by the lever: the adjoint)."""
    from rfgraph.graph.builders.priors import pose_prior_factor

    prior = PosePrior(3.2, "d0", (10.0, -4.0, 30.0), (0.0, 0.0, 0.38, 0.925), (2.0, 1.0, 0.5),
                      (0.02, 0.01, 0.05))  # fmt: skip
    offset = gtsam.Pose3(gtsam.Rot3.Yaw(0.2), np.array([6.0, 1.0, -0.5]))
    at_stamp = pose_prior_factor(1, prior)
    on_key = pose_prior_factor(1, prior, offset)
    cov_s = np.linalg.inv(at_stamp.noiseModel().information())
    cov_k = np.linalg.inv(on_key.noiseModel().information())
    mean_k = on_key.prior()
    L = np.linalg.cholesky(cov_k)
    rng = np.random.default_rng(1)
    scale = 1e-3  # the linear map is what is checked
    xs = rng.normal(size=(20000, 6)) * scale
    errors = np.array(
        [
            gtsam.Pose3.Logmap(at_stamp.prior().between(mean_k.retract(L @ x).compose(offset)))
            for x in xs
        ]
    )
    np.testing.assert_allclose(
        mean_k.compose(offset).matrix(), at_stamp.prior().matrix(), atol=1e-9
    )
    # whitened by the PosePrior's covariance, the samples' covariance is the identity
    W = np.linalg.inv(np.linalg.cholesky(cov_s))
    whitened = W @ (np.cov(errors.T) / scale**2) @ W.T
    np.testing.assert_allclose(whitened, np.eye(6), atol=0.05)
