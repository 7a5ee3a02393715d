"""Degenerate flights give clear answers (statuses and counted warnings), never exceptions."""

from __future__ import annotations

import dataclasses

import numpy as np
from scenes import cached_run, flight, run

from rfgraph.datasets import loop_team, preset, simulate
from rfgraph.model import Odometry, Range, Tdoa

SHORT = {"duration": 60.0, "seed": 11}


def test_drones_that_never_move_leave_emitters_unobservable(method):
    result = run(method, flight("static", seed=2, duration=40.0).records)
    assert {e.status for e in result.emitters.values()} == {"unobservable"}
    assert all(e.base_p_emitter_m is None and e.reason for e in result.emitters.values())
    assert all(d.status == "ok" for d in result.drones.values())


def test_emitter_heard_by_one_pair_only_gets_a_clear_status(method):
    records = [
        r
        for r in flight("default", **SHORT).records
        if not (isinstance(r, Tdoa) and r.emitter == "e0" and r.receiver_b == "d2")
    ]
    result = run(method, records)
    e0 = result.emitters["e0"]
    assert e0.status in ("ok", "unobservable")
    if e0.status == "ok":
        assert np.all(np.isfinite(e0.base_p_emitter_m))
    assert all(result.emitters[e].status == "ok" for e in ("e1", "e2", "e3"))


def test_coplanar_drones_and_emitters_give_a_clear_answer(method):
    team = loop_team(3, altitudes_m=(30.0, 30.0))
    sc = dataclasses.replace(
        preset("default", duration=60.0, seed=4),
        drones=team,
        emitters=dataclasses.replace(preset("default").emitters, height_m=(30.0, 30.0)),
    )
    result = run(method, simulate(sc).records)
    for est in result.emitters.values():
        assert est.status in ("ok", "unobservable")
        if est.status == "ok":
            assert np.all(np.isfinite(est.covariance_m2))


def test_drone_whose_odometry_stops_mid_flight(method):
    records = [
        r
        for r in flight("default", **SHORT).records
        if not (isinstance(r, Odometry) and r.drone == "d2" and r.stamp > 30.0)
    ]
    result = run(method, records)
    assert result.drones["d2"].stamps_s.max() <= 30.0
    assert any("after the last Odometry" in w for w in result.warnings)
    assert all(e.status == "ok" for e in result.emitters.values())


def test_duplicate_stamps_are_zero_length_increments(method):
    base = flight("default", **SHORT).records
    doubled = []
    for r in base:
        doubled.append(r)
        if isinstance(r, Odometry) and r.drone == "d0":
            doubled.append(r)  # the same stamp again
    result = run(method, doubled)
    reference = cached_run(method, "default", **SHORT)
    assert len(result.drones["d0"].stamps_s) == 2 * len(reference.drones["d0"].stamps_s)
    for e, est in reference.emitters.items():
        tol = 0.5 if method == "batch" else 0.5 * float(np.sqrt(np.trace(est.covariance_m2)))
        assert np.linalg.norm(result.emitters[e].base_p_emitter_m - est.base_p_emitter_m) < tol


def test_peer_range_to_a_drone_without_odometry_is_dropped():
    records = list(flight("default", **SHORT).records)
    records.append(Range(10.0, "d0", 25.0, 0.5, peer="ghost"))
    result = run("batch", sorted(records, key=lambda r: r.stamp))
    assert any("drone ghost has no Odometry" in w for w in result.warnings)
    assert "ghost" not in result.drones


def test_odometry_saying_nothing_known_on_an_axis_is_clamped(method):
    """Wheel-odometry style: z 'unknown' as a 1e6 m sigma on every increment. Taken as is,
    nothing ties the poses' heights together and the solve is numerically indeterminate;
    clamped to odometry.max_sigma_position_m (counted), the barometer and TDOA carry z."""
    records = [
        dataclasses.replace(r, sigma_position_m=(0.02, 0.02, 1e6), sigma_rotation_rad=(0.01,) * 3)
        if isinstance(r, Odometry)
        else r
        for r in flight("default", **SHORT).records
    ]
    result = run(method, records)
    assert any("Odometry sigmas above 100 m" in w for w in result.warnings)
    assert all(d.status == "ok" for d in result.drones.values())
    assert all(np.all(np.isfinite(d.base_p_body_m)) for d in result.drones.values())


def test_an_absurdly_small_tdoa_sigma_is_floored(method):
    """A few TDOA claiming 1e-20 s (3e-12 m) would outweigh the flight; they are taken at
    attach.min_measurement_sigma_m (counted) and the solve goes through."""
    records = []
    for i, r in enumerate(flight("default", **SHORT).records):
        if isinstance(r, Tdoa) and i % 50 == 0:
            r = dataclasses.replace(r, sigma_s=1e-20)
        records.append(r)
    result = run(method, records)
    assert any("rfgraph.Tdoa sigma below 0.0001 m taken as 0.0001 m" in w for w in result.warnings)
    assert all(np.all(np.isfinite(d.base_p_body_m)) for d in result.drones.values())


def test_no_pose_prior_at_all(method):
    """Without any PosePrior the answer is in the first drone's frame (gauge prior); the
    other drones' starts are assumed, and online they get a weak prior so that iSAM2 (no
    damping) stays determinate until TDOA ties them to the first."""
    records = [r for r in flight("default", **SHORT).records if type(r).__name__ != "PosePrior"]
    result = run(method, records)
    assert any("no PosePrior in the log" in w for w in result.warnings)
    assert set(result.drones) == {"d0", "d1", "d2"}
    assert all(np.all(np.isfinite(d.base_p_body_m)) for d in result.drones.values())


def test_a_covariance_gtsam_cannot_compute_is_missing_not_fatal():
    """Marginals of a numerically indeterminate system fail only for some keys: those get no
    covariance, and one warning says so."""
    from rfgraph.config import SmootherParams
    from rfgraph.estimation.batch import _covariance, _State
    from rfgraph.graph.assembler import GraphAssembler

    st = _State(SmootherParams(), GraphAssembler())

    class Marginals:
        def marginalCovariance(self, key):  # noqa: N802 - GTSAM's name
            if key == 2:
                raise RuntimeError("\nIndeterminate linear system detected near variable 2")
            return np.eye(3)

    assert np.array_equal(_covariance(st, Marginals(), 1), np.eye(3))
    assert _covariance(st, Marginals(), 2) is None
    assert _covariance(st, Marginals(), 2) is None
    assert st.warnings == [
        "some covariances unavailable (Indeterminate linear system detected near variable 2)"
    ]


def test_emitters_of_dropped_drones_are_unobservable_not_an_exception():
    """With the odometry cap lifted, a z-unknown log leaves every drone unobservable; the
    emitters only those drones measured are then unobservable too (was an IndexError)."""
    from rfgraph.config import AttachParams, OdometryParams, SmootherParams

    records = [
        dataclasses.replace(r, sigma_position_m=(0.02, 0.02, 1e6), sigma_rotation_rad=(0.01,) * 3)
        if isinstance(r, Odometry)
        else r
        for r in flight("default", **SHORT).records
    ]
    no_cap = OdometryParams(max_sigma_position_m=1e12, max_sigma_rotation_rad=1e12)
    # A keyframe per Odometry message: with sparse keyframes the barometer pins every
    # keyframe's z (the drones are then observable, their sigmas huge between keyframes).
    full_rate = AttachParams(keyframe_s=0.0)
    result = run("batch", records, SmootherParams(odometry=no_cap, attach=full_rate))
    assert {d.status for d in result.drones.values()} == {"unobservable"}
    for e in result.emitters.values():
        assert e.status == "unobservable" and e.base_p_emitter_m is None
        assert e.reason == "unobservable: every drone that measured it was dropped"
