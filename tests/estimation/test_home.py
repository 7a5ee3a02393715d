"""Home vectors against hand-computed cases, and the covariance transport against GTSAM."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from rfgraph.estimation.home import covariance_after, home_at, home_vector


def _pose(yaw_deg: float, t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = gtsam.Rot3.Yaw(math.radians(yaw_deg)).matrix()
    T[:3, 3] = t
    return T


def test_hand_computed_case() -> None:
    # Nose along base +y (yaw 90 deg), 30 m east and 40 m north of the base, on its level;
    # body-frame position variances 4, 9, 1 m^2 and a yaw variance of 0.01 rad^2.
    P = np.diag([0.0, 0.0, 0.01, 4.0, 9.0, 1.0])
    h = home_vector(_pose(90.0, [30.0, 40.0, 0.0]), P)
    np.testing.assert_allclose(h.base_v_home_m, [-30.0, -40.0, 0.0])
    assert h.distance_m == pytest.approx(50.0)
    # body x is base y: the base-axes variances swap
    np.testing.assert_allclose(h.covariance_m2, np.diag([9.0, 4.0, 1.0]), atol=1e-12)
    # sigma_d^2 = (30/50)^2 * 9 + (40/50)^2 * 4 = 5.8
    assert h.sigma_distance_m == pytest.approx(math.sqrt(5.8))
    # in the heading frame home is 40 m behind and 30 m to the left: atan2(30, -40)
    np.testing.assert_allclose(h.heading_v_home_m, [-40.0, 30.0, 0.0], atol=1e-12)
    assert h.bearing_deg == pytest.approx(math.degrees(math.atan2(30.0, -40.0)))
    assert h.elevation_deg == pytest.approx(0.0)
    # azimuth variance (40^2 * 9 + 30^2 * 4) / 50^4 plus the yaw variance
    var = (40.0**2 * 9.0 + 30.0**2 * 4.0) / 50.0**4 + 0.01
    assert h.sigma_bearing_deg == pytest.approx(math.degrees(math.sqrt(var)))


def test_straight_ahead_and_below() -> None:
    h = home_vector(_pose(0.0, [-100.0, 0.0, 100.0]), np.eye(6) * 1e-4)
    assert h.bearing_deg == pytest.approx(0.0)
    assert h.elevation_deg == pytest.approx(-45.0)
    assert h.distance_m == pytest.approx(100.0 * math.sqrt(2.0))


def test_bearing_wraps_into_half_open_interval() -> None:
    # home straight behind: +180, never -180
    h = home_vector(_pose(0.0, [10.0, 0.0, 0.0]), None)
    assert h.bearing_deg == pytest.approx(180.0)
    assert math.isnan(h.sigma_distance_m) and np.isnan(h.covariance_m2).all()


def test_at_the_origin_the_angles_are_zero_and_their_sigmas_undefined() -> None:
    h = home_vector(np.eye(4), np.eye(6))
    assert h.distance_m == 0.0 and h.bearing_deg == 0.0 and h.elevation_deg == 0.0
    assert math.isnan(h.sigma_distance_m) and math.isnan(h.sigma_bearing_deg)


def test_matches_monte_carlo_of_the_pose() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6)) * 0.05
    P = A @ A.T
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 2.0), np.array([120.0, -80.0, 40.0]))
    h = home_vector(pose.matrix(), P)
    xis = rng.multivariate_normal(np.zeros(6), P, size=20000)
    vs = np.array([-pose.retract(xi).translation() for xi in xis])
    np.testing.assert_allclose(np.cov(vs.T), h.covariance_m2, rtol=0.05, atol=1e-4)
    assert np.linalg.norm(vs, axis=1).std() == pytest.approx(h.sigma_distance_m, rel=0.05)


def test_covariance_after_matches_gtsam_adjoint() -> None:
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    P = A @ A.T
    off = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, 0.1, -0.7), np.array([2.0, -1.0, 0.5]))
    Ad = off.inverse().AdjointMap()
    np.testing.assert_allclose(covariance_after(P, off.matrix()), Ad @ P @ Ad.T, atol=1e-10)


def test_online_estimate_carries_the_way_home_of_every_drone() -> None:
    from scenes import flight

    from rfgraph.estimation.online import OnlineEstimator
    from rfgraph.model import Truth

    records = sorted(flight("default", duration=40.0, seed=11).records, key=lambda r: r.stamp)
    est = OnlineEstimator()
    next_update, estimates = records[0].stamp + 1.0, []
    for r in records:
        est.add(r)
        if r.stamp > next_update:
            estimates.append(est.update())
            next_update += 1.0
    final = est.finish()
    assert set(final.home) == set(final.poses) and final.home
    with_sigma = [h for e in estimates for h in e.home.values() if np.isfinite(h.sigma_distance_m)]
    assert len(with_sigma) > len(estimates)  # from the first updates on
    truths = [r for r in records if isinstance(r, Truth) and r.drone]
    for d, h in final.home.items():
        pose = final.poses[d]
        np.testing.assert_allclose(h.base_v_home_m, -np.asarray(pose.translation()))
        assert 0.0 < h.sigma_distance_m < 50.0
        true_p = max((t for t in truths if t.drone == d), key=lambda t: t.stamp).base_p_m
        true_d = float(np.linalg.norm(true_p))
        assert abs(true_d - h.distance_m) < 5.0 * h.sigma_distance_m + 0.5
    result = est.result()
    for traj in result.drones.values():
        if traj.status == "ok":
            assert traj.final_covariance is not None and traj.final_covariance.shape == (6, 6)


def test_home_at_a_quaternion_equals_home_at_its_matrix() -> None:
    rot = gtsam.Rot3.RzRyRx(0.2, -0.1, 1.3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot.matrix(), [5.0, -7.0, 3.0]
    q = rot.toQuaternion()
    a = home_at(T[:3, 3], np.array([q.x(), q.y(), q.z(), q.w()]), np.eye(6))
    b = home_vector(T, np.eye(6))
    assert a.bearing_deg == pytest.approx(b.bearing_deg)
    assert a.sigma_bearing_deg == pytest.approx(b.sigma_bearing_deg)


def test_report_gives_the_way_home_from_the_last_pose() -> None:
    from rfgraph.outputs.report import build_report, to_json_value
    from rfgraph.results import DroneTrajectory, Result, SolverReport

    c = math.sqrt(0.5)
    P = np.diag([0.0, 0.0, 0.0, 4.0, 9.0, 1.0])
    traj = DroneTrajectory(
        "d1",
        "ok",
        np.array([0.0, 1.0]),
        np.array([[0.0, 0.0, 0.0], [30.0, 40.0, 0.0]]),
        np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, c, c]]),  # yaw 90 deg at the end
        final_covariance=P,
    )
    lost = DroneTrajectory(
        "d2", "unobservable", np.array([0.0]), np.zeros((0, 3)), np.zeros((0, 4))
    )
    result = Result({"d1": traj, "d2": lost}, {}, SolverReport("converged", 1, 1.0, 0.5))
    report = to_json_value(build_report(result))
    home = report["drones"]["d1"]["home"]
    assert home["distance_m"] == pytest.approx(50.0)
    assert home["sigma_distance_m"] == pytest.approx(math.sqrt(5.8))
    assert home["bearing_deg"] == pytest.approx(math.degrees(math.atan2(30.0, -40.0)))
    assert home["elevation_deg"] == pytest.approx(0.0)
    np.testing.assert_allclose(home["base_v_home_m"], [-30.0, -40.0, 0.0])
    np.testing.assert_allclose(home["covariance_m2"], np.diag([9.0, 4.0, 1.0]), atol=1e-12)
    assert "home" not in report["drones"]["d2"]
