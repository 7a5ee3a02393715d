"""simulate(): deterministic, consistent with the truth, noise as declared, outliers as asked."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from rfgraph.datasets import DroneSpec, EmitterField, Scenario, TrajectorySpec, simulate, vary
from rfgraph.datasets._lie import inverse, matrix_from_quat, transforms
from rfgraph.model import (
    SPEED_OF_LIGHT_M_S,
    Altitude,
    EmitterPrior,
    Odometry,
    PosePrior,
    Range,
    Tdoa,
    Truth,
)

C = SPEED_OF_LIGHT_M_S


def _of(flight, kind):
    return [r for r in flight.records if isinstance(r, kind)]


def _odom_matrices(flight, drone):
    odo = [r for r in _of(flight, Odometry) if r.drone == drone]
    stamps = np.array([r.stamp for r in odo])
    p = np.array([r.odom_p_body_m for r in odo])
    q = np.array([r.odom_q_body_xyzw for r in odo])
    return stamps, transforms(p, matrix_from_quat(q))


def _true_tdoa_m(flight, r: Tdoa) -> float:
    e = flight.base_p_emitter_m[r.emitter]
    pa = flight.position(r.receiver_a, np.array([r.stamp]))[0]
    pb = flight.position(r.receiver_b, np.array([r.stamp]))[0]
    return float(np.linalg.norm(e - pa) - np.linalg.norm(e - pb))


# --- determinism ---


def test_same_seed_gives_identical_records(short_default):
    sc = replace(short_default, duration_s=15.0, outlier_fraction=0.1)
    a, b = simulate(sc), simulate(sc)
    assert a.records == b.records
    assert repr(a.records) == repr(b.records)  # bit for bit, not just ==
    assert a.late_arrivals == b.late_arrivals


def test_other_seed_gives_other_records(short_default):
    sc = replace(short_default, duration_s=15.0)
    a, b = simulate(sc), simulate(replace(sc, seed=sc.seed + 1))
    assert len(a.records) == len(b.records)
    assert a.records != b.records
    assert not np.allclose(a.emitter_positions(), b.emitter_positions())


def test_outlier_fraction_leaves_the_other_draws_alone(short_default):
    sc = replace(short_default, duration_s=30.0)
    clean, dirty = simulate(sc), simulate(replace(sc, outlier_fraction=0.3))
    late = {x.index for x in dirty.late_arrivals}
    assert late
    for i, (a, b) in enumerate(zip(clean.records, dirty.records, strict=True)):
        assert (a == b) != (i in late)


# --- structure ---


def test_records_are_sorted_and_inside_the_odometry_span(clean_flight):
    stamps = np.array([r.stamp for r in clean_flight.records])
    assert np.all(np.diff(stamps) >= 0.0)
    t_odo = np.array([r.stamp for r in _of(clean_flight, Odometry)])
    assert stamps.min() >= t_odo.min() and stamps.max() <= t_odo.max()


def test_emissions_are_not_aligned_with_odometry(clean_flight):
    t = np.array([r.stamp for r in _of(clean_flight, Tdoa)])
    frac = np.mod(t * 10.0, 1.0)
    assert np.min(np.minimum(frac, 1.0 - frac)) > 1e-6
    phases = {r.emitter: r.stamp % 1.0 for r in _of(clean_flight, Tdoa)}
    assert len(set(np.round(list(phases.values()), 9))) == 4  # one phase per emitter


def test_default_tdoa_pairs_share_the_reference(clean_flight):
    pairs = {(r.receiver_a, r.receiver_b) for r in _of(clean_flight, Tdoa)}
    assert pairs == {("d0", "d1"), ("d0", "d2")}
    n_emissions = len({(r.emitter, r.stamp) for r in _of(clean_flight, Tdoa)})
    assert len(_of(clean_flight, Tdoa)) == 2 * n_emissions


def test_truth_records_cover_every_odometry_stamp_and_emitter(clean_flight):
    truth = _of(clean_flight, Truth)
    for d in clean_flight.drone_ids:
        t_truth = [r.stamp for r in truth if r.drone == d]
        t_odo = [r.stamp for r in _of(clean_flight, Odometry) if r.drone == d]
        assert t_truth == t_odo
    emitters = {r.emitter: r.base_p_m for r in truth if r.emitter is not None}
    assert set(emitters) == set(clean_flight.emitter_ids)
    for e, p in emitters.items():
        np.testing.assert_allclose(p, clean_flight.base_p_emitter_m[e])
    dist = np.linalg.norm(clean_flight.emitter_positions()[:, :2], axis=1)
    assert np.all((dist >= 50.0) & (dist <= 600.0))


# --- noise-free consistency ---


def test_noise_free_tdoa_is_the_range_difference(clean_flight):
    tdoa = _of(clean_flight, Tdoa)
    assert tdoa
    err = [C * r.tdoa_s - _true_tdoa_m(clean_flight, r) for r in tdoa]
    assert np.max(np.abs(err)) < 1e-6


def test_noise_free_ranges_altitudes_priors(clean_flight):
    f = clean_flight
    for r in _of(f, Range):
        p = f.position(r.drone, np.array([r.stamp]))[0]
        other = (
            f.base_p_emitter_m[r.emitter]
            if r.emitter is not None
            else f.position(r.peer, np.array([r.stamp]))[0]
        )
        assert r.range_m == pytest.approx(np.linalg.norm(other - p), abs=1e-6)
    for r in _of(f, Altitude):
        assert r.altitude_m == pytest.approx(
            f.position(r.drone, np.array([r.stamp]))[0, 2], abs=1e-6
        )
    for r in _of(f, PosePrior):
        p, rot = f.pose(r.drone, np.array([0.0]))
        np.testing.assert_allclose(r.base_p_body_m, p[0], atol=1e-6)
        np.testing.assert_allclose(
            matrix_from_quat(np.array(r.base_q_body_xyzw)), rot[0], atol=1e-6
        )
    for r in _of(f, EmitterPrior):
        np.testing.assert_allclose(r.base_p_emitter_m, f.base_p_emitter_m[r.emitter], atol=1e-6)
    counts = f.counts()
    assert counts["rfgraph.PosePrior"] == 3 and counts["rfgraph.EmitterPrior"] == 4


def test_noise_free_odometry_composes_to_the_truth(clean_flight):
    f = clean_flight
    for d in f.drone_ids:
        stamps, odom_T_body = _odom_matrices(f, d)
        base_T_body = f.trajectories[d].transforms(stamps)
        np.testing.assert_allclose(odom_T_body[0], np.eye(4), atol=1e-12)
        # increments between consecutive messages are the true increments
        inc_odo = inverse(odom_T_body[:-1]) @ odom_T_body[1:]
        inc_true = inverse(base_T_body[:-1]) @ base_T_body[1:]
        np.testing.assert_allclose(inc_odo, inc_true, atol=1e-6)
        # and the odometry frame sits at the pad pose, rotated away from the base
        np.testing.assert_allclose(f.base_T_odom[d] @ odom_T_body, base_T_body, atol=1e-5)
        yaw = np.arctan2(f.base_T_odom[d][1, 0], f.base_T_odom[d][0, 0])
        assert abs(yaw) > 0.1


# --- noise as declared ---


def _normalised(values):
    z = np.asarray(values)
    return float(np.mean(z)), float(np.std(z))


def test_measurement_noise_matches_the_declared_sigmas(short_default):
    sc = vary(short_default, duration_s=60.0, emitter_ranges=True)
    f = simulate(sc)
    z_tdoa = [(C * r.tdoa_s - _true_tdoa_m(f, r)) / r.sigma_m for r in _of(f, Tdoa)]
    z_alt = [
        (r.altitude_m - f.position(r.drone, np.array([r.stamp]))[0, 2]) / r.sigma_m
        for r in _of(f, Altitude)
    ]
    z_rng = []
    for r in _of(f, Range):
        p = f.position(r.drone, np.array([r.stamp]))[0]
        q = f.base_p_emitter_m[r.emitter] if r.emitter else f.position(r.peer, [r.stamp])[0]
        z_rng.append((r.range_m - np.linalg.norm(q - p)) / r.sigma_m)
    for z in (z_tdoa, z_alt, z_rng):
        mean, std = _normalised(z)
        n = len(z)
        assert abs(mean) < 5.0 / np.sqrt(n) and abs(std - 1.0) < 5.0 / np.sqrt(2 * n)


def test_odometry_noise_is_a_right_perturbation_with_the_declared_sigmas(short_default):
    f = simulate(replace(short_default, duration_s=100.0))
    z = []
    for d in f.drone_ids:
        stamps, odom_T_body = _odom_matrices(f, d)
        base_T_body = f.trajectories[d].transforms(stamps)
        inc_odo = inverse(odom_T_body[:-1]) @ odom_T_body[1:]
        inc_true = inverse(base_T_body[:-1]) @ base_T_body[1:]
        odo = [r for r in _of(f, Odometry) if r.drone == d][1:]
        for k in range(len(odo)):
            # what a gtsam BetweenFactor<Pose3> sees as the error, whitened by the message sigmas
            err = gtsam.Pose3.Logmap(gtsam.Pose3(inc_true[k]).between(gtsam.Pose3(inc_odo[k])))
            z.append(err / np.array(odo[k].sigma_rotation_rad + odo[k].sigma_position_m))
    z = np.array(z)
    n = z.shape[0]
    assert np.all(np.abs(z.mean(axis=0)) < 5.0 / np.sqrt(n))
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 5.0 / np.sqrt(2 * n))
    assert np.all(np.abs(np.corrcoef(z.T) - np.eye(6)) < 0.06)


def test_pose_prior_noise_is_consistent_with_its_sigma(short_default):
    # 12 drones x 40 seeds of priors
    z = []
    for seed in range(40):
        f = simulate(vary(short_default, drones=12, duration_s=0.2, seed=seed, tdoa=False))
        for r in _of(f, PosePrior):
            p, rot = f.pose(r.drone, np.array([0.0]))
            truth = gtsam.Pose3(gtsam.Rot3(rot[0]), p[0])
            prior = gtsam.Pose3(
                gtsam.Rot3(matrix_from_quat(np.array(r.base_q_body_xyzw))),
                np.array(r.base_p_body_m),
            )
            dr = gtsam.Rot3.Logmap(truth.rotation().between(prior.rotation()))
            dp = np.array(r.base_p_body_m) - p[0]
            z.append(np.concatenate([dr / r.sigma_rotation_rad, dp / r.sigma_position_m]))
    std = np.std(np.array(z), axis=0)
    assert np.all(np.abs(std - 1.0) < 0.15)


def test_arrival_noise_model_correlates_pairs_sharing_the_reference(short_default):
    sc = vary(
        short_default,
        duration_s=600.0,
        tdoa_noise_model="arrival",
        peer_ranges=False,
        altitude=False,
        truth=False,
    )
    f = simulate(sc)
    err = {}
    for r in _of(f, Tdoa):
        err.setdefault((r.emitter, r.stamp), {})[r.receiver_b] = C * r.tdoa_s - _true_tdoa_m(f, r)
    both = np.array([(v["d1"], v["d2"]) for v in err.values()])
    rho = np.corrcoef(both.T)[0, 1]
    assert abs(rho - 0.5) < 0.1
    assert abs(both.std() / (C * sc.noise.tdoa_sigma_s) - 1.0) < 0.1


# --- outliers ---


@pytest.mark.parametrize("fraction", [0.0, 0.02, 0.1])
def test_outlier_fraction_and_sign(short_default, fraction):
    sc = vary(
        short_default,
        duration_s=600.0,
        outlier_fraction=fraction,
        emitters=6,
        peer_ranges=False,
        altitude=False,
        truth=False,
    )
    f = simulate(sc)
    tdoa_index = [i for i, r in enumerate(f.records) if isinstance(r, Tdoa)]
    n = len(tdoa_index)
    late = {x.index: x for x in f.late_arrivals}
    assert set(late) <= set(tdoa_index)
    expected, spread = n * fraction, np.sqrt(n * fraction * (1 - fraction))
    assert abs(len(late) - expected) <= 4 * spread + 1e-9
    sigma_m = C * sc.noise.tdoa_sigma_s
    at_a = 0
    for i in tdoa_index:
        r = f.records[i]
        resid = C * r.tdoa_s - _true_tdoa_m(f, r)
        if i in late:
            x = late[i]
            assert 30.0 <= x.delay_m <= 300.0
            assert x.receiver in (r.receiver_a, r.receiver_b)
            sign = 1.0 if x.receiver == r.receiver_a else -1.0
            at_a += sign > 0
            assert resid == pytest.approx(sign * x.delay_m, abs=6 * sigma_m)
        else:
            assert abs(resid) < 6 * sigma_m
    if late:
        assert abs(at_a - len(late) / 2) <= 4 * np.sqrt(len(late) / 4) + 1


# --- hearing range and sensor flags ---


def test_hearing_range_limits_who_hears_an_emitter():
    far = DroneSpec("far", (2000.0, 0.0, 0.0), 0.0, TrajectorySpec(shape="static"))
    near = [
        DroneSpec(f"n{i}", (10.0 * i, 5.0, 0.0), 0.0, TrajectorySpec(shape="static"))
        for i in range(2)
    ]
    sc = Scenario(
        drones=(far, *near),
        emitters=EmitterField(count=1, positions_m=((0.0, 0.0, 0.0),), hearing_range_m=500.0),
        duration_s=20.0,
    )
    f = simulate(vary(sc, emitter_ranges=True))
    tdoa = _of(f, Tdoa)
    assert tdoa and all((r.receiver_a, r.receiver_b) == ("n0", "n1") for r in tdoa)
    assert {r.drone for r in _of(f, Range) if r.emitter} == {"n0", "n1"}


def test_sensor_flags_switch_record_kinds_off(short_default):
    sc = vary(
        short_default,
        duration_s=5.0,
        tdoa=False,
        peer_ranges=False,
        altitude=False,
        pose_priors=False,
        truth=False,
    )
    assert set(simulate(sc).counts()) == {"rfgraph.Odometry"}


def test_single_drone_has_no_tdoa_or_peer_ranges(short_default):
    f = simulate(vary(short_default, drones=1, duration_s=10.0))
    assert "rfgraph.Tdoa" not in f.counts() and "rfgraph.Range" not in f.counts()


def test_progress_rises_to_one_and_changes_nothing(tmp_path):
    from rfgraph.datasets import preset, simulate, write_scenario_log

    sc = preset("default", duration_s=20.0, seed=2)
    seen: list[tuple[str, float]] = []
    write_scenario_log(sc, tmp_path / "f.mcap", lambda stage, f: seen.append((stage, f)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert {"drones", "tdoa", "writing"} <= {s for s, _ in seen}
    assert simulate(sc, lambda *_: None).records == simulate(sc).records
